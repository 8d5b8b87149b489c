//! The EMT counterpart of [`network::CurrentInverter`]: a grid-following inverter (the PV
//! plant) as a three-phase current source synchronised by a PLL.
//!
//! # Equations
//!
//! Sampled every `T_s` ([`GridFollowingParams::sample_s`], default 100 us). The terminal
//! voltages are measured as their trapezoidal mean over the sample interval (an
//! anti-aliasing filter, see [`super::loads`]; for a sinusoid at `w0` the mean is the
//! value at the interval's midpoint times `F`, which is undone), so with `v_ab` that mean
//! in the amplitude-invariant alpha-beta frame ([`crate::sequence::clarke`]) and
//! `v_dq = park(v_ab, theta_k - w_k-1 T_s/2) / F`:
//!
//! ```text
//!     v^_dq   = N(z) v_dq                       (120 Hz notches: the negative sequence
//!                                                appears at 2 w in the dq+ frame)
//!     w_k     = w0 + PI(v^_q / |v^_dq|),   theta_k+1 = theta_k + T_s w_k      (SRF-PLL)
//!     v~_dq   = LP(v^_dq)                       (first order at f_v, the power loop)
//!     i*_dq   = 2 conj(S) / (3 conj(v~_dq))     (S = P + jQ delivered)
//!     i_dq(k+1) = i_dq(k) + (1 - e^{-T_s/tau}) (i*_dq - i_dq(k))   (current loop)
//!     i_ab(t) = i_dq(t) e^{j (theta_k + w_k (t - t_k))},  i_abc = clarke^-1(i_ab, 0)
//!     i_dq(t) = i_dq(k) + (i_dq(k+1) - i_dq(k)) (t - t_k)/T_s,   t in (t_k, t_k+1]
//! ```
//!
//! (the dq current is ramped over each interval, a first-order hold with one sample of
//! delay, and the angle is continuous, so the injected currents have no jumps: a current
//! source with jumps into a node reached only through inductances would leave the
//! trapezoidal rule's undamped two-step oscillation).
//!
//! The current reference follows the voltage only through the low-pass at
//! [`GridFollowingParams::voltage_filter_hz`] (default 10 Hz): computed from the notched
//! voltage directly, the constant-power reference would act as a fast negative
//! conductance and (with the 2 ms current loop) leave a poorly damped oscillation with the
//! network. The PLL PI is designed for natural frequency `f_n` and damping `zeta`
//! (`kp = 2 zeta w_n`, `ki = w_n^2` on the normalised `v_q`). The currents are injected
//! into the three phase nodes (a three-wire inverter: they sum to zero). In the
//! sinusoidal steady state `v^_dq = sqrt(2) V1 e^{-j theta}`, the positive-sequence
//! voltage, so the injected currents are the balanced positive-sequence set
//! `I1 = conj(S / (3 V1))` of the phasor model whatever the voltage unbalance.
//!
//! # Current limit
//!
//! The current reference saturates in magnitude: `|i*_dq| <= i_max`, with
//! `i_max = i_max_pu * sqrt(2) S_rated / (3 V_rated)` (peak A;
//! [`GridFollowingParams::i_max_pu`], default 1.1 pu of the rated current, the rating at
//! rated phase voltage `V_rated`, RMS). `S_rated` is the network's inverter rating
//! ([`GridFollowingInverter::set_rating`]); `V_rated` is the bus base when the network
//! gives one, otherwise the positive-sequence voltage magnitude of the first phasor
//! initialisation. Without a rating the current is not limited. The initial state is
//! limited the same way.
//!
//! # Breaker
//!
//! A three-pole breaker at the terminals ([`GridFollowingInverter::trip`],
//! [`GridFollowingInverter::close`]). On a trip each pole opens at the first step after
//! its current changes sign (or is zero), then carries exactly zero. The source is
//! three-wire: once one pole (`a`) is open the two others carry equal and opposite
//! currents. The model: the inverter keeps controlling its current, and the injected
//! currents are the reference set projected on what the remaining poles can carry,
//! `i_b = -i_c = (i*_b - i*_c)/2` (the least-squares projection, i.e. the line-line
//! component `i*_b - i*_c` of the controlled currents). At the opening instant
//! `i*_a = 0`, so `i*_b = -i*_c` and the projection equals the reference: the currents
//! are continuous. The line-line current is in quadrature with `i_a`, so the two last
//! poles reach their common current zero a quarter cycle later and open together: every
//! pole is open within three quarters of a cycle of the trip (half a cycle for the first
//! zero, a quarter for the line-line current). Each pole operation is reported as a
//! discontinuity (the current's waveform has a kink; the engine damps it).
//!
//! While the breaker is fully open the current loop is blocked (`i_dq = 0`), while the
//! PLL and the voltage filter keep tracking the grid-side voltage (as an inverter
//! synchronises to the grid before closing its AC breaker). A reclosing (at the next
//! step) restarts the current from zero: `i_dq` ramps to the reference with the current
//! loop's time constant, in the PLL's frame.
//!
//! ```
//! use plant::emt::grid_following::GridFollowingParams;
//! assert_eq!(GridFollowingParams::default().pll_fn_hz, 20.0);
//! assert_eq!(GridFollowingParams::default().i_max_pu, 1.1);
//! ```

use super::control::{complex_signal_parts, small_cos_sin, LowPass, Notch, Pi, Rotor};
use super::loads::trapezoidal_mean_gain;
use super::port::{instantaneous, Rule};
use super::{Component, EmtError};
use crate::impl_any;
use crate::network;
use crate::sequence::{clarke, fortescue, inverse_clarke};
use crate::sparse::Triplets;
use num_complex::Complex64;
use std::f64::consts::{PI, SQRT_2};

/// Parameters of [`GridFollowingInverter`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridFollowingParams {
    /// PLL natural frequency, Hz.
    pub pll_fn_hz: f64,
    /// PLL damping ratio.
    pub pll_zeta: f64,
    /// Quality factor of the 120 Hz notches on the PLL's dq voltages.
    pub notch_q: f64,
    /// Current-loop time constant, s.
    pub tau_s: f64,
    /// Cut-off of the voltage filter of the current reference, Hz.
    pub voltage_filter_hz: f64,
    /// Control sample time, s (a multiple of the EMT step).
    pub sample_s: f64,
    /// Current limit, pu of the rated current (rating at rated voltage).
    pub i_max_pu: f64,
}

impl Default for GridFollowingParams {
    fn default() -> Self {
        Self {
            pll_fn_hz: 20.0,
            pll_zeta: std::f64::consts::FRAC_1_SQRT_2,
            notch_q: 1.0,
            tau_s: 2e-3,
            voltage_filter_hz: 10.0,
            sample_s: 100e-6,
            i_max_pu: 1.1,
        }
    }
}

/// A PLL-synchronised balanced current source (see the module docs).
#[derive(Debug, Clone)]
pub struct GridFollowingInverter {
    name: String,
    nodes: [usize; 3],
    s_va: Complex64,
    params: GridFollowingParams,
    /// `1 / sample_s`, 1/s.
    inv_sample: f64,
    w0: f64,
    alpha: f64,
    pi: Pi,
    nd: Notch,
    nq: Notch,
    lp_d: LowPass,
    lp_q: LowPass,
    /// PLL angle for the next sample, rad.
    /// The angle of the next sample, with its rotor.
    theta_next: Rotor,
    /// Angle, frequency and time of the last sample.
    theta_k: f64,
    /// `(cos, sin)` of `theta_k` (the rotor is advanced between samples by a
    /// polynomial, not by `sin_cos` at every step).
    rot_k: (f64, f64),
    omega_k: f64,
    t_k: f64,
    next_sample: f64,
    /// Time of the last solution, s.
    t_now: f64,
    h: f64,
    /// Present current, dq frame, peak A, and the value at the start of the interval.
    idq: Complex64,
    idq_prev: Complex64,
    /// Last estimate of the dq voltage, peak V.
    vdq: Complex64,
    /// Phase voltages at the last sample and the sum over the steps inside the interval.
    v_last: [f64; 3],
    acc: [f64; 3],
    n_per: f64,
    mean_gain: f64,
    /// Apparent-power rating, VA (0: no current limit).
    rating_va: f64,
    /// Rated phase voltage, RMS V (0: taken at the first phasor initialisation).
    v_rated_v: f64,
    /// The inverter has a breaker ([`Component::can_switch`]).
    breakers: bool,
    /// Breaker poles closed, phases a, b, c.
    poles: [bool; 3],
    /// Poles waiting for their current zero.
    tripping: [bool; 3],
    /// The current changed sign (or was zero) over the last step.
    zero_seen: [bool; 3],
    /// Pole currents at the last step of a pending trip, A (NaN: none yet).
    i_last_a: [f64; 3],
    /// A reclosing is pending.
    closing: bool,
    /// A breaker operation is pending.
    pending: bool,
}

impl GridFollowingInverter {
    /// An inverter at phase nodes `nodes` delivering `s_va` (W + j var) at base frequency
    /// `frequency_hz`.
    pub fn new(
        name: &str,
        nodes: [usize; 3],
        s_va: Complex64,
        frequency_hz: f64,
        params: GridFollowingParams,
    ) -> Result<Self, EmtError> {
        let p = &params;
        if !(p.pll_fn_hz > 0.0 && p.pll_zeta > 0.0 && p.notch_q > 0.0) {
            return Err(EmtError::bad(
                name,
                "PLL frequency, damping and notch Q must be positive",
            ));
        }
        if !(p.tau_s > 0.0
            && p.voltage_filter_hz > 0.0
            && p.sample_s > 0.0
            && 0.5 / p.sample_s > 2.0 * frequency_hz)
        {
            return Err(EmtError::bad(
                name,
                "need tau > 0, a voltage filter and a sample rate above four times the base frequency",
            ));
        }
        if !(s_va.re.is_finite() && s_va.im.is_finite()) {
            return Err(EmtError::bad(name, "non-finite power set point"));
        }
        let w0 = 2.0 * PI * frequency_hz;
        let wn = 2.0 * PI * p.pll_fn_hz;
        let f2 = 2.0 * frequency_hz;
        Ok(Self {
            name: name.into(),
            nodes,
            s_va,
            params,
            w0,
            alpha: 1.0 - (-p.sample_s / p.tau_s).exp(),
            pi: Pi::with_limits(
                2.0 * p.pll_zeta * wn,
                wn * wn,
                p.sample_s,
                -0.5 * w0,
                0.5 * w0,
            ),
            nd: Notch::new(f2, p.notch_q, p.sample_s),
            nq: Notch::new(f2, p.notch_q, p.sample_s),
            lp_d: LowPass::new(p.voltage_filter_hz, p.sample_s),
            lp_q: LowPass::new(p.voltage_filter_hz, p.sample_s),
            theta_next: Rotor::new(0.0),
            theta_k: 0.0,
            rot_k: (1.0, 0.0),
            inv_sample: 1.0 / params.sample_s,
            omega_k: w0,
            t_k: 0.0,
            next_sample: p.sample_s,
            t_now: 0.0,
            h: 0.0,
            idq: Complex64::new(0.0, 0.0),
            idq_prev: Complex64::new(0.0, 0.0),
            vdq: Complex64::new(0.0, 0.0),
            v_last: [0.0; 3],
            acc: [0.0; 3],
            n_per: 1.0,
            mean_gain: 1.0,
            rating_va: 0.0,
            v_rated_v: 0.0,
            breakers: true,
            poles: [true; 3],
            tripping: [false; 3],
            zero_seen: [false; 3],
            i_last_a: [f64::NAN; 3],
            closing: false,
            pending: false,
        })
    }

    /// Sets the rating (VA) and the rated phase voltage (RMS V; 0: the positive-sequence
    /// magnitude of the first phasor initialisation) that define the current limit.
    pub fn set_rating(&mut self, rating_va: f64, v_rated_phase_v: f64) {
        self.rating_va = rating_va.max(0.0);
        self.v_rated_v = v_rated_phase_v.max(0.0);
    }

    /// The current limit `i_max` on `|i_dq|`, peak A (infinite without a rating or before
    /// the rated voltage is known).
    pub fn current_limit_a(&self) -> f64 {
        if self.rating_va > 0.0 && self.v_rated_v > 0.0 {
            self.params.i_max_pu * SQRT_2 * self.rating_va / (3.0 * self.v_rated_v)
        } else {
            f64::INFINITY
        }
    }

    /// With (`true`, the default) or without a breaker; set before the circuit is
    /// simulated.
    pub fn set_breakers(&mut self, on: bool) {
        self.breakers = on;
    }

    /// Opens the breaker, each pole at its current zero (module docs); false without a
    /// breaker.
    pub fn trip(&mut self) -> bool {
        if !self.breakers {
            return false;
        }
        self.closing = false;
        for k in 0..3 {
            if self.poles[k] {
                self.tripping[k] = true;
                self.zero_seen[k] = false;
                self.i_last_a[k] = f64::NAN;
                self.pending = true;
            }
        }
        true
    }

    /// Recloses every pole at the next step (cancels a pending trip); false without a
    /// breaker.
    pub fn close(&mut self) -> bool {
        if !self.breakers {
            return false;
        }
        self.tripping = [false; 3];
        if self.poles.iter().any(|p| !p) {
            self.closing = true;
            self.pending = true;
        }
        true
    }

    /// Breaker pole states, phases a, b, c (true = closed).
    pub fn poles_closed(&self) -> [bool; 3] {
        self.poles
    }

    /// Phase currents injected at the last solution, A.
    pub fn phase_currents_a(&self) -> [f64; 3] {
        self.currents_at(self.t_now)
    }

    /// The reference `conj(S / (1.5 v))` limited to [`Self::current_limit_a`].
    fn limited_reference(&self, v: Complex64) -> Complex64 {
        let target = (self.s_va / (v * 1.5)).conj();
        let lim = self.current_limit_a();
        let m = target.norm();
        if m > lim {
            target * (lim / m)
        } else {
            target
        }
    }

    /// From a [`network::CurrentInverter`] whose three conductors land on `nodes`.
    pub fn from_inverter(
        inv: &network::CurrentInverter,
        nodes: &[usize],
        frequency_hz: f64,
        params: GridFollowingParams,
    ) -> Result<Self, EmtError> {
        let name = format!("CurrentInverter.{}", inv.name);
        let nodes: [usize; 3] = nodes
            .try_into()
            .map_err(|_| EmtError::bad(&name, "three phase conductors expected"))?;
        Self::new(
            &name,
            nodes,
            Complex64::new(inv.p_w, inv.q_var),
            frequency_hz,
            params,
        )
    }

    /// Sets the power delivered (W + j var); the current follows with the current-loop
    /// time constant.
    pub fn set_power(&mut self, s_va: Complex64) {
        self.s_va = s_va;
    }

    /// Power set point, VA.
    pub fn power_setpoint(&self) -> Complex64 {
        self.s_va
    }

    /// PLL frequency estimate, rad/s.
    pub fn omega(&self) -> f64 {
        self.omega_k
    }

    /// Present current in the PLL frame (peak A, d + j q).
    pub fn current_dq(&self) -> Complex64 {
        self.idq
    }

    /// Present voltage estimate in the PLL frame (peak V, d + j q).
    pub fn voltage_dq(&self) -> Complex64 {
        self.vdq
    }

    #[inline]
    fn currents_at(&self, t: f64) -> [f64; 3] {
        let dt = t - self.t_k;
        let f = (dt * self.inv_sample).clamp(0.0, 1.0);
        let i = self.idq_prev + (self.idq - self.idq_prev) * f;
        // e^{j (theta_k + w_k dt)}, |w_k dt| <= w_k T_s (0.04 rad at 100 us).
        let (dc, ds) = small_cos_sin(self.omega_k * dt);
        let (ck, sk) = self.rot_k;
        let (c, s) = (ck * dc - sk * ds, sk * dc + ck * ds);
        let a = i.re * c - i.im * s;
        let b = i.re * s + i.im * c;
        let abc = inverse_clarke([a, b, 0.0]);
        if self.poles == [true; 3] {
            return abc;
        }
        // Three-wire: with one pole open the other two carry +-(i*_j - i*_l)/2; with two
        // or three open, nothing.
        match self.poles.iter().position(|p| !p) {
            Some(k) if self.poles.iter().filter(|p| !**p).count() == 1 => {
                let (j, l) = ((k + 1) % 3, (k + 2) % 3);
                let x = 0.5 * (abc[j] - abc[l]);
                let mut out = [0.0; 3];
                out[j] = x;
                out[l] = -x;
                out
            }
            _ => [0.0; 3],
        }
    }
}

impl Component for GridFollowingInverter {
    fn name(&self) -> &str {
        &self.name
    }
    fn set_step(&mut self, h: f64, rule: Rule) -> Result<(), EmtError> {
        self.h = h;
        if rule == Rule::Trapezoidal {
            let r = self.params.sample_s / h;
            if (r - r.round()).abs() > 1e-6 || r.round() < 1.0 {
                return Err(EmtError::bad(
                    &self.name,
                    format!(
                        "sample time {} s is not a multiple of the step {h} s",
                        self.params.sample_s
                    ),
                ));
            }
            self.n_per = r.round();
            self.mean_gain = trapezoidal_mean_gain(self.w0, h, r.round() as usize);
        }
        Ok(())
    }
    fn stamp_matrix(&self, _g: &mut Triplets<f64>) {}
    fn stamp_rhs(&self, t: f64, rhs: &mut [f64]) {
        let i = self.currents_at(t);
        for k in 0..3 {
            rhs[self.nodes[k]] += i[k];
        }
    }
    fn update(&mut self, t: f64, v: &[f64]) {
        self.t_now = t;
        if self.pending && self.tripping.iter().any(|&x| x) {
            let i = self.currents_at(t);
            for k in (0..3).filter(|&k| self.tripping[k]) {
                let last = self.i_last_a[k];
                if !last.is_nan() && (i[k] == 0.0 || i[k].signum() != last.signum()) {
                    self.zero_seen[k] = true;
                }
                self.i_last_a[k] = i[k];
            }
        }
        let vn = self.nodes.map(|n| v[n]);
        if t < self.next_sample - 0.25 * self.h {
            for k in 0..3 {
                self.acc[k] += vn[k];
            }
            return;
        }
        self.next_sample += self.params.sample_s;
        let th = self.theta_next.theta();
        let g = 1.0 / (self.mean_gain * self.n_per);
        let mean: [f64; 3] = [0, 1, 2].map(|k| g * (0.5 * (self.v_last[k] + vn[k]) + self.acc[k]));
        self.v_last = vn;
        self.acc = [0.0; 3];
        let ab = clarke(mean);
        // Park at the interval's midpoint, th - T_s w_k-1 / 2 = theta_k-1 + T_s w_k-1 / 2:
        // the last sample's rotor advanced by half an interval.
        let (dc, ds) = small_cos_sin(0.5 * self.params.sample_s * self.omega_k);
        let (ck, sk) = self.rot_k;
        let (c, s) = (ck * dc - sk * ds, sk * dc + ck * ds);
        let dq = [ab[0] * c + ab[1] * s, -ab[0] * s + ab[1] * c];
        let vd = self.nd.step(dq[0]);
        let vq = self.nq.step(dq[1]);
        self.vdq = Complex64::new(vd, vq);
        let amp = (vd * vd + vq * vq).sqrt();
        let e = if amp > 0.0 { vq / amp } else { 0.0 };
        let omega = self.w0 + self.pi.step(e);
        let vf = Complex64::new(self.lp_d.step(vd), self.lp_q.step(vq));
        // The ramp of the last interval ended at idq; the new one starts there, in the
        // new frame (the angle is continuous, so the current is too).
        self.idq_prev = self.idq;
        if self.poles == [false; 3] {
            // Fully open: the current loop is blocked.
            self.idq = Complex64::new(0.0, 0.0);
            self.idq_prev = self.idq;
        } else if vf.norm_sqr() > 0.0 {
            let target = self.limited_reference(vf);
            self.idq += (target - self.idq) * self.alpha;
        }
        self.theta_k = th;
        self.rot_k = self.theta_next.cos_sin();
        self.omega_k = omega;
        self.t_k = t;
        self.theta_next.advance(self.params.sample_s * omega);
    }
    fn set_time(&mut self, t: f64) {
        self.next_sample = t + self.params.sample_s;
        self.t_now = t;
    }
    fn set_state_from_phasor(&mut self, v: &[Complex64], _f: f64, t: f64) -> Result<(), EmtError> {
        let vp = [v[self.nodes[0]], v[self.nodes[1]], v[self.nodes[2]]];
        let seq = fortescue(vp);
        let v1 = seq.positive;
        if v1.norm() == 0.0 {
            return Err(EmtError::bad(
                &self.name,
                "no positive-sequence voltage at the terminals to synchronise to",
            ));
        }
        let phi = v1.arg();
        let ts = self.params.sample_s;
        let t_next = t + ts;
        // The last sample was at t: angle w0 t + phi, frequency w0.
        self.theta_k = (self.w0 * t + phi).rem_euclid(2.0 * PI);
        let (s, c) = self.theta_k.sin_cos();
        self.rot_k = (c, s);
        self.omega_k = self.w0;
        self.t_k = t;
        self.theta_next = Rotor::new(self.theta_k + ts * self.w0);
        self.next_sample = t_next;
        self.t_now = t;
        self.pi.set_integrator(0.0);
        // v_dq+ = sqrt2 [V1 e^{-j phi} + conj(V2) e^{-j phi} e^{-j 2 w t}].
        let a = SQRT_2 * v1 * Complex64::from_polar(1.0, -phi);
        let b = SQRT_2 * seq.negative.conj() * Complex64::from_polar(1.0, -phi);
        // Measured at the interval midpoints, with the frame angle there.
        let (pd, pq) = complex_signal_parts(a, b, -1.0, 2.0 * self.w0, t_next - 0.5 * ts);
        self.nd.set_steady_state(&pd);
        self.nq.set_steady_state(&pq);
        self.vdq = a;
        self.lp_d.set(a.re);
        self.lp_q.set(a.im);
        if self.v_rated_v == 0.0 {
            self.v_rated_v = v1.norm();
        }
        self.idq = if self.poles == [false; 3] {
            Complex64::new(0.0, 0.0)
        } else {
            self.limited_reference(a)
        };
        self.idq_prev = self.idq;
        self.v_last = vp.map(|x| instantaneous(x, self.w0, t));
        self.acc = [0.0; 3];
        Ok(())
    }
    fn can_switch(&self) -> bool {
        self.breakers
    }
    fn discontinuity(&mut self, _t: f64) -> bool {
        if !self.pending {
            return false;
        }
        let mut changed = false;
        if self.closing {
            self.closing = false;
            if self.poles == [false; 3] {
                // The current restarts from zero.
                self.idq = Complex64::new(0.0, 0.0);
                self.idq_prev = self.idq;
            }
            self.poles = [true; 3];
            changed = true;
        } else {
            let opening = [0, 1, 2].map(|k| self.tripping[k] && self.zero_seen[k]);
            for k in (0..3).filter(|&k| opening[k]) {
                self.poles[k] = false;
                self.tripping[k] = false;
            }
            // A single pole left cannot carry current (three-wire): it opens with the
            // others.
            if self.poles.iter().filter(|&&p| p).count() == 1 {
                self.poles = [false; 3];
                self.tripping = [false; 3];
            }
            if opening.iter().any(|&x| x) {
                changed = true;
                // The remaining poles' currents change waveform: restart their zero
                // detection from the next step.
                for k in 0..3 {
                    if self.tripping[k] {
                        self.zero_seen[k] = false;
                        self.i_last_a[k] = f64::NAN;
                    }
                }
            }
        }
        self.pending = self.closing || self.tripping.iter().any(|&x| x);
        changed
    }
    fn nodal_currents(&self, _v: &[f64], out: &mut Vec<(usize, f64)>) {
        let i = self.currents_at(self.t_now);
        for k in 0..3 {
            out.push((self.nodes[k], -i[k]));
        }
    }
    impl_any!();
}
