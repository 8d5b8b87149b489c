//! Averaged three-leg, three-wire inverter with its DC link.
//!
//! Each leg is a controlled voltage `e_k` between the DC midpoint `m` (an internal node)
//! and the leg output, behind the filter inductance (and its resistance) to terminal `k`:
//!
//! ```text
//!     v_m - v_k + e_k = R_f i_k + L_f di_k/dt,      k = a, b, c
//! ```
//!
//! so the three currents sum to the (negligible) current of the common-mode resistance
//! `R_cm` from `m` to ground, which only gives the floating DC side a reference: the
//! inverter carries no zero sequence (3-wire). The filter capacitor is not part of this
//! component; the caller places it (wye or delta) where the design wants it.
//!
//! Modulation (averaged, switching ripple neglected): the command is the set of phase
//! voltages `v*_k` the controller wants with respect to the inverter's own neutral; the
//! legs apply `e_k = clamp(v*_k + v_off, -V_dc/2, V_dc/2)` with the min-max offset
//! `v_off = -(max v* + min v*)/2` (the averaged equivalent of space-vector PWM). The
//! line-to-line voltages equal the command's while the command's line-to-line peak stays
//! within `V_dc`, i.e. a phase peak up to `V_dc/sqrt(3)` (693 V at 1200 V, against 392 V
//! for 480 V line-line). The command is held from one call of
//! [`AveragedInverter::set_command`] to the next (zero-order hold at the control rate).
//!
//! DC link: lossless conversion, `P_dc = P_ac = sum_k e_k i_k`. With `r_batt = 0` (the
//! default) the battery holds `V_dc` and only the energy `E = int P_dc dt` is counted; with
//! `r_batt > 0` and `c_dc > 0`, `C_dc dV_dc/dt = (V_batt - V_dc)/R_batt - P_dc/V_dc`,
//! integrated exactly for the linear part over each step with `P_dc` of the step.
//!
//! ```
//! use plant::emt::inverter::{AveragedInverter, InverterParams};
//! use plant::emt::Circuit;
//! let mut c = Circuit::new();
//! let t = [c.node("inv", 1), c.node("inv", 2), c.node("inv", 3)];
//! let inv = AveragedInverter::new("bess", &mut c, t, &InverterParams::default()).unwrap();
//! assert_eq!(inv.dc_voltage(), 1200.0);
//! ```

use super::port::{instantaneous, GPort, Rl1Bank, Rule};
use super::{Circuit, Component, EmtError, GROUND};
use crate::impl_any;
use crate::sparse::Triplets;
use num_complex::Complex64;
use std::f64::consts::PI;

/// Parameters of [`AveragedInverter`].
#[derive(Debug, Clone)]
pub struct InverterParams {
    /// Filter inductance per phase, H (paper: 350 uH).
    pub lf_h: f64,
    /// Filter resistance per phase, ohm.
    pub rf_ohm: f64,
    /// Battery (open-circuit) voltage, V (paper: 1200 V).
    pub v_batt_v: f64,
    /// Battery internal resistance, ohm; 0 = stiff DC link.
    pub r_batt_ohm: f64,
    /// DC-link capacitance, F (used with `r_batt_ohm > 0`).
    pub c_dc_f: f64,
    /// Common-mode resistance from the DC midpoint to ground, ohm.
    pub r_cm_ohm: f64,
}

impl Default for InverterParams {
    fn default() -> Self {
        Self {
            lf_h: 350e-6,
            rf_ohm: 1e-3,
            v_batt_v: 1200.0,
            r_batt_ohm: 0.0,
            c_dc_f: 0.0,
            r_cm_ohm: 1e6,
        }
    }
}

/// The averaged inverter (see the module docs).
#[derive(Debug, Clone)]
pub struct AveragedInverter {
    name: String,
    terminals: [usize; 3],
    mid: usize,
    /// The three filter branches `m -> k` with the leg EMFs (scalar R-L branches: the
    /// filter has no mutual coupling).
    port: Rl1Bank,
    rcm: GPort,
    command: [f64; 3],
    emf: [f64; 3],
    params: InverterParams,
    v_dc: f64,
    p_dc: f64,
    energy_j: f64,
    h: f64,
    init_currents: [Complex64; 3],
    init_emf: [Complex64; 3],
    saturated: bool,
}

impl AveragedInverter {
    /// An inverter whose filter inductors end at `terminals`; creates its DC midpoint
    /// node in `circuit`. Add it with [`Circuit::add`].
    pub fn new(
        name: &str,
        circuit: &mut Circuit,
        terminals: [usize; 3],
        params: &InverterParams,
    ) -> Result<Self, EmtError> {
        if !(params.lf_h > 0.0 && params.rf_ohm >= 0.0 && params.v_batt_v > 0.0) {
            return Err(EmtError::bad(name, "need Lf > 0, Rf >= 0, V_batt > 0"));
        }
        if !(params.r_cm_ohm > 0.0 && params.r_batt_ohm >= 0.0 && params.c_dc_f >= 0.0) {
            return Err(EmtError::bad(name, "need R_cm > 0, R_batt >= 0, C_dc >= 0"));
        }
        if params.r_batt_ohm > 0.0 && params.c_dc_f == 0.0 {
            return Err(EmtError::bad(
                name,
                "a battery resistance needs a DC-link capacitance",
            ));
        }
        let mid = circuit.internal_node(name);
        let mut port = Rl1Bank::default();
        for &t in &terminals {
            port.push(&[mid, t], &[1.0, -1.0], params.rf_ohm, params.lf_h)
                .ok_or_else(|| EmtError::bad(name, "bad filter"))?;
        }
        let rcm = GPort::new(
            vec![mid, GROUND],
            vec![1.0, -1.0],
            vec![1.0 / params.r_cm_ohm],
        )
        .ok_or_else(|| EmtError::bad(name, "bad common-mode resistance"))?;
        Ok(Self {
            name: name.into(),
            terminals,
            mid,
            port,
            rcm,
            command: [0.0; 3],
            emf: [0.0; 3],
            v_dc: params.v_batt_v,
            params: params.clone(),
            p_dc: 0.0,
            energy_j: 0.0,
            h: 0.0,
            init_currents: [Complex64::new(0.0, 0.0); 3],
            init_emf: [Complex64::new(0.0, 0.0); 3],
            saturated: false,
        })
    }

    /// Sets the phase-voltage command (V, instantaneous, w.r.t. the inverter neutral) held
    /// until the next call.
    pub fn set_command(&mut self, v: [f64; 3]) {
        self.command = v;
        self.apply();
    }

    fn apply(&mut self) {
        let v = self.command;
        let hi = v[0].max(v[1]).max(v[2]);
        let lo = v[0].min(v[1]).min(v[2]);
        let off = -0.5 * (hi + lo);
        let lim = 0.5 * self.v_dc;
        self.saturated = false;
        for k in 0..3 {
            let e = v[k] + off;
            self.emf[k] = e.clamp(-lim, lim);
            if e.abs() > lim {
                self.saturated = true;
            }
        }
        self.port.set_emf(&self.emf);
    }

    /// Present command, V.
    pub fn command(&self) -> [f64; 3] {
        self.command
    }

    /// Leg voltages applied (w.r.t. the DC midpoint), V.
    pub fn leg_voltages(&self) -> [f64; 3] {
        self.emf
    }

    /// True when the last command exceeded the modulation range.
    pub fn saturated(&self) -> bool {
        self.saturated
    }

    /// Filter-inductor currents (into the terminals), A.
    pub fn currents(&self) -> [f64; 3] {
        [0, 1, 2].map(|k| self.port.current(k)[0])
    }

    /// Terminal voltages at the last solution (node voltages), V.
    pub fn terminal_voltages(&self, v: &[f64]) -> [f64; 3] {
        [
            v[self.terminals[0]],
            v[self.terminals[1]],
            v[self.terminals[2]],
        ]
    }

    /// The DC midpoint node.
    pub fn midpoint(&self) -> usize {
        self.mid
    }

    /// DC-link voltage, V.
    pub fn dc_voltage(&self) -> f64 {
        self.v_dc
    }

    /// DC power at the last step (= AC power of the legs), W.
    pub fn dc_power(&self) -> f64 {
        self.p_dc
    }

    /// Energy delivered by the DC side since the start, J.
    pub fn dc_energy_j(&self) -> f64 {
        self.energy_j
    }

    /// Inductor current phasors (RMS) that [`Component::set_state_from_phasor`] will
    /// assume (default 0: a caller with a power-flow solution sets the BESS currents).
    pub fn set_initial_current_phasors(&mut self, i: [Complex64; 3]) {
        self.init_currents = i;
    }

    /// Leg EMF phasors found by the last phasor initialisation, V RMS (what the
    /// controllers' states must reproduce).
    pub fn initial_emf_phasors(&self) -> [Complex64; 3] {
        self.init_emf
    }
}

impl Component for AveragedInverter {
    fn name(&self) -> &str {
        &self.name
    }
    fn set_step(&mut self, h: f64, rule: Rule) -> Result<(), EmtError> {
        self.h = h;
        self.port
            .set_step(h, rule)
            .ok_or_else(|| EmtError::bad(&self.name, "singular filter"))?;
        self.port.set_emf(&self.emf);
        Ok(())
    }
    fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        self.port.stamp_matrix(g);
        self.rcm.stamp_matrix(g);
    }
    fn stamp_rhs(&self, _t: f64, rhs: &mut [f64]) {
        self.port.stamp_rhs(rhs);
    }
    fn update(&mut self, _t: f64, v: &[f64]) {
        self.port.update(v);
        let i = self.currents();
        self.p_dc = self.emf[0] * i[0] + self.emf[1] * i[1] + self.emf[2] * i[2];
        self.energy_j += self.p_dc * self.h;
        let p = &self.params;
        if p.r_batt_ohm > 0.0 {
            let tau = p.r_batt_ohm * p.c_dc_f;
            let v_inf = p.v_batt_v - p.r_batt_ohm * self.p_dc / self.v_dc.max(1.0);
            self.v_dc = v_inf + (self.v_dc - v_inf) * (-self.h / tau).exp();
        }
    }
    fn set_state_from_phasor(&mut self, v: &[Complex64], f: f64, t: f64) -> Result<(), EmtError> {
        let w = 2.0 * PI * f;
        let z = Complex64::new(self.params.rf_ohm, w * self.params.lf_h);
        let mut e = [Complex64::new(0.0, 0.0); 3];
        for k in 0..3 {
            e[k] = v[self.terminals[k]] - v[self.mid] + z * self.init_currents[k];
        }
        self.init_emf = e;
        self.port
            .set_phasor_state(v, Some(&e), w, t)
            .ok_or_else(|| EmtError::bad(&self.name, "singular filter"))?;
        // Hold the EMF of the coming step.
        let th = t + self.h;
        let cmd = [
            instantaneous(e[0], w, th),
            instantaneous(e[1], w, th),
            instantaneous(e[2], w, th),
        ];
        self.set_command(cmd);
        Ok(())
    }
    fn nodal_currents(&self, v: &[f64], out: &mut Vec<(usize, f64)>) {
        self.port.nodal_currents(out);
        self.rcm.nodal_currents(v, out);
    }
    fn stored_energy(&self) -> f64 {
        self.port.energy()
    }
    impl_any!();
}
