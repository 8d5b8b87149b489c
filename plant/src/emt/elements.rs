//! Passive elements, sources and switches of the EMT engine.
//!
//! | component | equation | companion |
//! |---|---|---|
//! | [`Resistor`] | `i = (v_a - v_b) / R` | conductance |
//! | [`Inductor`] | `v_a - v_b = L di/dt` | [`RlPort`] |
//! | [`Capacitor`] | `i = C d(v_a - v_b)/dt` | [`CPort`] |
//! | [`RlBranch`] | `v_from - v_to = R i + L di/dt` (R, L matrices) | [`RlPort`] |
//! | [`ShuntCapacitance`] | `i = C d(v_a - v_b)/dt` (C matrix) | [`CPort`] |
//! | [`PiLine`] | series [`RlBranch`] + half the shunt C at each end | both |
//! | [`TheveninSource`] | `e(t) + v_ref - v_term = R i + L di/dt` | [`RlPort`] with EMF |
//! | [`IdealVoltageSource`] | `v_k = e_k(t)` to ground | identity row |
//! | [`CurrentSource`] | `i` set from outside each step, or a waveform | right-hand side |
//! | [`Breaker`] | per pole `i = g (v_a - v_b)`, `g` = closed or open conductance | conductance |
//! | [`ImpedanceLoad`] | per branch `G || L` (or `G || C`) with `G - jB = S*/V^2` | both |
//! | [`ShuntCapacitor`] | per phase `C` from kvar and kV | [`CPort`] |
//!
//! ```
//! use plant::emt::{Circuit, Simulation, elements::{Resistor, TheveninSource, Waveform}};
//! use num_complex::Complex64;
//! let mut c = Circuit::new();
//! let a = c.node("a", 1);
//! let src = TheveninSource::new("s", &[0], &[a],
//!     vec![Waveform::Sinusoid { rms: Complex64::new(100.0, 0.0), frequency_hz: 60.0 }],
//!     &[1.0], &[0.0]).unwrap();
//! c.add(src);
//! c.add(Resistor::new("r", a, 0, 1.0).unwrap());
//! let mut sim = Simulation::new(c, 50e-6).unwrap();
//! sim.run_until(1.0 / 240.0).unwrap(); // a quarter cycle: cos(pi/2) = 0
//! assert!(sim.voltage(a).abs() < 0.5);
//! ```

use super::port::{instantaneous, series_incidence, CPort, DiagC, GPort, RlPort, Rule};
use super::{Component, EmtError, GROUND};
use crate::impl_any;
use crate::linalg::RMat;
use crate::network::{self, Connection};
use crate::sparse::Triplets;
use num_complex::Complex64;
use std::f64::consts::PI;

fn flat(m: &RMat) -> Vec<f64> {
    let n = m.n();
    (0..n * n).map(|p| m.get(p / n, p % n)).collect()
}

fn diag(v: &[f64]) -> Vec<f64> {
    let n = v.len();
    let mut m = vec![0.0; n * n];
    for i in 0..n {
        m[i * n + i] = v[i];
    }
    m
}

fn rdiag(v: &[f64]) -> RMat {
    let mut m = RMat::zeros(v.len());
    for (i, &x) in v.iter().enumerate() {
        m.set(i, i, x);
    }
    m
}

/// A linear resistor between nodes `a` and `b`.
#[derive(Debug, Clone)]
pub struct Resistor {
    name: String,
    port: GPort,
    r: f64,
}

impl Resistor {
    /// `r` ohm between `a` and `b`.
    pub fn new(name: &str, a: usize, b: usize, r: f64) -> Result<Self, EmtError> {
        if !(r > 0.0 && r.is_finite()) {
            return Err(EmtError::bad(
                name,
                format!("resistance {r} ohm must be positive"),
            ));
        }
        let port = GPort::new(vec![a, b], vec![1.0, -1.0], vec![1.0 / r])
            .ok_or_else(|| EmtError::bad(name, "bad resistor"))?;
        Ok(Self {
            name: name.into(),
            port,
            r,
        })
    }

    /// Resistance, ohm.
    pub fn resistance(&self) -> f64 {
        self.r
    }

    /// Current from `a` to `b` at node voltages `v`, A.
    pub fn current(&self, v: &[f64]) -> f64 {
        let mut i = [0.0];
        self.port.branch_currents(v, &mut i);
        i[0]
    }

    /// Power dissipated at node voltages `v`, W.
    pub fn loss(&self, v: &[f64]) -> f64 {
        self.port.loss(v)
    }
}

impl Component for Resistor {
    fn name(&self) -> &str {
        &self.name
    }
    fn set_step(&mut self, _h: f64, _rule: Rule) -> Result<(), EmtError> {
        Ok(())
    }
    fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        self.port.stamp_matrix(g);
    }
    fn stamp_rhs(&self, _t: f64, _rhs: &mut [f64]) {}
    fn update(&mut self, _t: f64, _v: &[f64]) {}
    fn set_state_from_phasor(&mut self, _: &[Complex64], _: f64, _: f64) -> Result<(), EmtError> {
        Ok(())
    }
    fn nodal_currents(&self, v: &[f64], out: &mut Vec<(usize, f64)>) {
        self.port.nodal_currents(v, out);
    }
    impl_any!();
}

/// Coupled series R-L branches from conductors `from[k]` to `to[k]`:
/// `v_from - v_to = R i + L di/dt` with phase matrices R and L.
#[derive(Debug, Clone)]
pub struct RlBranch {
    name: String,
    port: RlPort,
}

impl RlBranch {
    /// Branches `from[k] -> to[k]` with R (ohm) and L (H) phase matrices.
    pub fn new(
        name: &str,
        from: &[usize],
        to: &[usize],
        r: &RMat,
        l: &RMat,
    ) -> Result<Self, EmtError> {
        let n = from.len();
        if to.len() != n || r.n() != n || l.n() != n || n == 0 {
            return Err(EmtError::bad(
                name,
                "conductor counts and matrix orders differ",
            ));
        }
        let nodes: Vec<usize> = from.iter().chain(to).copied().collect();
        let port = RlPort::new(nodes, series_incidence(n), flat(r), flat(l))
            .ok_or_else(|| EmtError::bad(name, "non-finite R or L, or too many conductors"))?;
        Ok(Self {
            name: name.into(),
            port,
        })
    }

    /// Branch currents (from -> to), A.
    pub fn currents(&self) -> &[f64] {
        self.port.currents()
    }

    /// Power dissipated in R, W.
    pub fn loss(&self) -> f64 {
        self.port.loss()
    }

    pub(crate) fn port(&self) -> &RlPort {
        &self.port
    }
}

impl Component for RlBranch {
    fn name(&self) -> &str {
        &self.name
    }
    fn set_step(&mut self, h: f64, rule: Rule) -> Result<(), EmtError> {
        self.port
            .set_step(h, rule)
            .ok_or_else(|| EmtError::bad(&self.name, "L/h + R/2 is singular"))
    }
    fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        self.port.stamp_matrix(g);
    }
    fn stamp_rhs(&self, _t: f64, rhs: &mut [f64]) {
        self.port.stamp_rhs(rhs);
    }
    fn update(&mut self, _t: f64, v: &[f64]) {
        self.port.update(v);
    }
    fn set_state_from_phasor(&mut self, v: &[Complex64], f: f64, t: f64) -> Result<(), EmtError> {
        self.port
            .set_phasor_state(v, None, 2.0 * PI * f, t)
            .map(|_| ())
            .ok_or_else(|| EmtError::bad(&self.name, "singular impedance at the phasor frequency"))
    }
    fn nodal_currents(&self, _v: &[f64], out: &mut Vec<(usize, f64)>) {
        self.port.nodal_currents(out);
    }
    fn stored_energy(&self) -> f64 {
        self.port.energy()
    }
    impl_any!();
}

/// An inductance between nodes `a` and `b` (current from `a` to `b`).
#[derive(Debug, Clone)]
pub struct Inductor {
    inner: RlBranch,
}

impl Inductor {
    /// `l` henry between `a` and `b`.
    pub fn new(name: &str, a: usize, b: usize, l: f64) -> Result<Self, EmtError> {
        if !(l > 0.0 && l.is_finite()) {
            return Err(EmtError::bad(
                name,
                format!("inductance {l} H must be positive"),
            ));
        }
        Ok(Self {
            inner: RlBranch::new(
                name,
                &[a],
                &[b],
                &RMat::zeros(1),
                &RMat::self_mutual(1, l, 0.0),
            )?,
        })
    }

    /// Current from `a` to `b`, A.
    pub fn current(&self) -> f64 {
        self.inner.currents()[0]
    }

    /// Voltage `v_a - v_b` at the last solution, V.
    pub fn voltage(&self) -> f64 {
        self.inner.port().branch_voltages()[0]
    }
}

impl Component for Inductor {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn set_step(&mut self, h: f64, rule: Rule) -> Result<(), EmtError> {
        self.inner.set_step(h, rule)
    }
    fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        self.inner.stamp_matrix(g);
    }
    fn stamp_rhs(&self, t: f64, rhs: &mut [f64]) {
        self.inner.stamp_rhs(t, rhs);
    }
    fn update(&mut self, t: f64, v: &[f64]) {
        self.inner.update(t, v);
    }
    fn set_state_from_phasor(&mut self, v: &[Complex64], f: f64, t: f64) -> Result<(), EmtError> {
        self.inner.set_state_from_phasor(v, f, t)
    }
    fn nodal_currents(&self, v: &[f64], out: &mut Vec<(usize, f64)>) {
        self.inner.nodal_currents(v, out);
    }
    fn stored_energy(&self) -> f64 {
        self.inner.stored_energy()
    }
    impl_any!();
}

/// Coupled shunt capacitances: `i = C d(v_a - v_b)/dt` with a C matrix over conductor
/// pairs `(a[k], b[k])` (usually `b` = ground: Maxwell's nodal capacitance matrix).
#[derive(Debug, Clone)]
pub struct ShuntCapacitance {
    name: String,
    port: CStore,
}

/// A [`ShuntCapacitance`]'s companion model: the general port, or (uncoupled, up to
/// four conductors: filter capacitors, capacitor banks) the fixed-array one.
#[derive(Debug, Clone)]
enum CStore {
    Port(CPort),
    Diag(DiagC),
}

macro_rules! cstore {
    ($s:expr, $p:ident => $e:expr) => {
        match $s {
            CStore::Port($p) => $e,
            CStore::Diag($p) => $e,
        }
    };
}

impl ShuntCapacitance {
    /// Capacitances (F) between `a[k]` and `b[k]` with matrix `c`.
    pub fn new(name: &str, a: &[usize], b: &[usize], c: &RMat) -> Result<Self, EmtError> {
        let n = a.len();
        if b.len() != n || c.n() != n || n == 0 {
            return Err(EmtError::bad(
                name,
                "conductor counts and matrix order differ",
            ));
        }
        let diagonal = (0..n).all(|i| (0..n).all(|j| i == j || c.get(i, j) == 0.0));
        let diag: Vec<f64> = (0..n).map(|i| c.get(i, i)).collect();
        let port =
            match diagonal.then(|| DiagC::new(a, b, &diag)).flatten() {
                Some(d) => CStore::Diag(d),
                None => {
                    let nodes: Vec<usize> = a.iter().chain(b).copied().collect();
                    CStore::Port(CPort::new(nodes, series_incidence(n), flat(c)).ok_or_else(
                        || EmtError::bad(name, "non-finite C or too many conductors"),
                    )?)
                }
            };
        Ok(Self {
            name: name.into(),
            port,
        })
    }

    /// Branch currents (a -> b), A.
    pub fn currents(&self) -> &[f64] {
        cstore!(&self.port, p => p.currents())
    }

    /// Branch voltages `v_a - v_b`, V.
    pub fn voltages(&self) -> &[f64] {
        cstore!(&self.port, p => p.branch_voltages())
    }
}

impl Component for ShuntCapacitance {
    fn name(&self) -> &str {
        &self.name
    }
    fn set_step(&mut self, h: f64, rule: Rule) -> Result<(), EmtError> {
        cstore!(&mut self.port, p => p.set_step(h, rule));
        Ok(())
    }
    fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        cstore!(&self.port, p => p.stamp_matrix(g));
    }
    fn stamp_rhs(&self, _t: f64, rhs: &mut [f64]) {
        cstore!(&self.port, p => p.stamp_rhs(rhs));
    }
    fn update(&mut self, _t: f64, v: &[f64]) {
        cstore!(&mut self.port, p => p.update(v));
    }
    fn set_state_from_phasor(&mut self, v: &[Complex64], f: f64, t: f64) -> Result<(), EmtError> {
        cstore!(&mut self.port, p => p.set_phasor_state(v, 2.0 * PI * f, t));
        Ok(())
    }
    fn nodal_currents(&self, _v: &[f64], out: &mut Vec<(usize, f64)>) {
        cstore!(&self.port, p => p.nodal_currents(out));
    }
    fn stored_energy(&self) -> f64 {
        cstore!(&self.port, p => p.energy())
    }
    impl_any!();
}

/// A capacitance between nodes `a` and `b`.
#[derive(Debug, Clone)]
pub struct Capacitor {
    inner: ShuntCapacitance,
}

impl Capacitor {
    /// `c` farad between `a` and `b`.
    pub fn new(name: &str, a: usize, b: usize, c: f64) -> Result<Self, EmtError> {
        if !(c > 0.0 && c.is_finite()) {
            return Err(EmtError::bad(
                name,
                format!("capacitance {c} F must be positive"),
            ));
        }
        Ok(Self {
            inner: ShuntCapacitance::new(name, &[a], &[b], &RMat::self_mutual(1, c, 0.0))?,
        })
    }

    /// Voltage `v_a - v_b`, V.
    pub fn voltage(&self) -> f64 {
        self.inner.voltages()[0]
    }

    /// Current from `a` to `b`, A.
    pub fn current(&self) -> f64 {
        self.inner.currents()[0]
    }
}

impl Component for Capacitor {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn set_step(&mut self, h: f64, rule: Rule) -> Result<(), EmtError> {
        self.inner.set_step(h, rule)
    }
    fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        self.inner.stamp_matrix(g);
    }
    fn stamp_rhs(&self, t: f64, rhs: &mut [f64]) {
        self.inner.stamp_rhs(t, rhs);
    }
    fn update(&mut self, t: f64, v: &[f64]) {
        self.inner.update(t, v);
    }
    fn set_state_from_phasor(&mut self, v: &[Complex64], f: f64, t: f64) -> Result<(), EmtError> {
        self.inner.set_state_from_phasor(v, f, t)
    }
    fn nodal_currents(&self, v: &[f64], out: &mut Vec<(usize, f64)>) {
        self.inner.nodal_currents(v, out);
    }
    fn stored_energy(&self) -> f64 {
        self.inner.stored_energy()
    }
    impl_any!();
}

/// A pi section: coupled series R-L between the two ends and half the shunt
/// capacitance matrix at each end (to ground), from a [`network::Line`]:
/// `R = r l`, `L = x l / (2 pi f_x)`, `C/2 = c l / 2`.
#[derive(Debug, Clone)]
pub struct PiLine {
    name: String,
    series: RlBranch,
    shunt: Option<[ShuntCapacitance; 2]>,
}

impl PiLine {
    /// A pi section between conductor groups `bus1` and `bus2` with per-section R (ohm),
    /// L (H) and total shunt C (F) matrices.
    pub fn new(
        name: &str,
        bus1: &[usize],
        bus2: &[usize],
        r: &RMat,
        l: &RMat,
        c_total: &RMat,
    ) -> Result<Self, EmtError> {
        let series = RlBranch::new(name, bus1, bus2, r, l)?;
        let n = bus1.len();
        let half = c_total.scaled(0.5);
        let has_c = (0..n).any(|i| (0..n).any(|j| half.get(i, j) != 0.0));
        let shunt = if has_c {
            let g = vec![GROUND; n];
            Some([
                ShuntCapacitance::new(name, bus1, &g, &half)?,
                ShuntCapacitance::new(name, bus2, &g, &half)?,
            ])
        } else {
            None
        };
        Ok(Self {
            name: name.into(),
            series,
            shunt,
        })
    }

    /// The pi section of a [`network::Line`] between node groups `bus1` and `bus2`.
    pub fn from_line(
        line: &network::Line,
        bus1: &[usize],
        bus2: &[usize],
    ) -> Result<Self, EmtError> {
        Self::from_line_with(line, bus1, bus2, true)
    }

    /// As [`PiLine::from_line`]; with `shunt = false` the shunt capacitance is left out
    /// (the caller lumps it per bus, see [`PiLine::half_shunt`]).
    pub fn from_line_with(
        line: &network::Line,
        bus1: &[usize],
        bus2: &[usize],
        shunt: bool,
    ) -> Result<Self, EmtError> {
        let name = format!("Line.{}", line.name);
        let len = line.length_m;
        if !(len > 0.0 && line.x_frequency_hz > 0.0) {
            return Err(EmtError::bad(
                &name,
                "length and x frequency must be positive",
            ));
        }
        let r = line.r_ohm_per_m.scaled(len);
        let l = line
            .x_ohm_per_m
            .scaled(len / (2.0 * PI * line.x_frequency_hz));
        let c = if shunt {
            line.c_f_per_m.scaled(len)
        } else {
            RMat::zeros(line.phases)
        };
        Self::new(&name, bus1, bus2, &r, &l, &c)
    }

    /// Series R (ohm) and L (H) matrices of a [`network::Line`]: `R = r l`,
    /// `L = x l / (2 pi f_x)`.
    pub fn series_rl(line: &network::Line) -> Result<(RMat, RMat), EmtError> {
        let len = line.length_m;
        if !(len > 0.0 && line.x_frequency_hz > 0.0) {
            return Err(EmtError::bad(
                &format!("Line.{}", line.name),
                "length and x frequency must be positive",
            ));
        }
        Ok((
            line.r_ohm_per_m.scaled(len),
            line.x_ohm_per_m
                .scaled(len / (2.0 * PI * line.x_frequency_hz)),
        ))
    }

    /// Half the shunt capacitance matrix of a line (what sits at each end), F.
    pub fn half_shunt(line: &network::Line) -> RMat {
        line.c_f_per_m.scaled(0.5 * line.length_m)
    }

    /// Series currents (bus1 -> bus2), A.
    pub fn currents(&self) -> &[f64] {
        self.series.currents()
    }

    /// Series losses, W.
    pub fn loss(&self) -> f64 {
        self.series.loss()
    }
}

impl Component for PiLine {
    fn name(&self) -> &str {
        &self.name
    }
    fn set_step(&mut self, h: f64, rule: Rule) -> Result<(), EmtError> {
        self.series.set_step(h, rule)?;
        if let Some(s) = &mut self.shunt {
            s[0].set_step(h, rule)?;
            s[1].set_step(h, rule)?;
        }
        Ok(())
    }
    fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        self.series.stamp_matrix(g);
        if let Some(s) = &self.shunt {
            s[0].stamp_matrix(g);
            s[1].stamp_matrix(g);
        }
    }
    fn stamp_rhs(&self, t: f64, rhs: &mut [f64]) {
        self.series.stamp_rhs(t, rhs);
        if let Some(s) = &self.shunt {
            s[0].stamp_rhs(t, rhs);
            s[1].stamp_rhs(t, rhs);
        }
    }
    fn update(&mut self, t: f64, v: &[f64]) {
        self.series.update(t, v);
        if let Some(s) = &mut self.shunt {
            s[0].update(t, v);
            s[1].update(t, v);
        }
    }
    fn set_state_from_phasor(&mut self, v: &[Complex64], f: f64, t: f64) -> Result<(), EmtError> {
        self.series.set_state_from_phasor(v, f, t)?;
        if let Some(s) = &mut self.shunt {
            s[0].set_state_from_phasor(v, f, t)?;
            s[1].set_state_from_phasor(v, f, t)?;
        }
        Ok(())
    }
    fn nodal_currents(&self, v: &[f64], out: &mut Vec<(usize, f64)>) {
        self.series.nodal_currents(v, out);
        if let Some(s) = &self.shunt {
            s[0].nodal_currents(v, out);
            s[1].nodal_currents(v, out);
        }
    }
    fn stored_energy(&self) -> f64 {
        self.series.stored_energy()
            + self
                .shunt
                .as_ref()
                .map_or(0.0, |s| s[0].stored_energy() + s[1].stored_energy())
    }
    impl_any!();
}

/// A source waveform.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Waveform {
    /// `sqrt(2) |X| cos(2 pi f t + arg X)` from an RMS phasor.
    Sinusoid {
        /// RMS phasor.
        rms: Complex64,
        /// Frequency, Hz.
        frequency_hz: f64,
    },
    /// 0 before `t_on`, `value` from `t_on` on (a discontinuity: damped, see
    /// [`super`]).
    Step {
        /// Value after the step.
        value: f64,
        /// Step time, s.
        t_on: f64,
    },
    /// A constant value.
    Constant(f64),
}

impl Waveform {
    /// Value at time `t`.
    #[inline]
    pub fn value(&self, t: f64) -> f64 {
        match *self {
            Waveform::Sinusoid { rms, frequency_hz } => {
                instantaneous(rms, 2.0 * PI * frequency_hz, t)
            }
            Waveform::Step { value, t_on } => {
                if t >= t_on - 1e-9 {
                    value
                } else {
                    0.0
                }
            }
            Waveform::Constant(x) => x,
        }
    }

    /// The RMS phasor at `frequency_hz` (zero for non-sinusoidal or other frequencies).
    pub fn phasor(&self, frequency_hz: f64) -> Complex64 {
        match *self {
            Waveform::Sinusoid {
                rms,
                frequency_hz: f,
            } if (f - frequency_hz).abs() <= 1e-9 * f.abs().max(1.0) => rms,
            _ => Complex64::new(0.0, 0.0),
        }
    }

    /// True when the waveform jumps within half a step `h` of `t`.
    pub fn jumps_near(&self, t: f64, h: f64) -> bool {
        match *self {
            Waveform::Step { t_on, .. } => t_on > t - 0.5 * h && t_on <= t + 0.5 * h,
            _ => false,
        }
    }
}

/// A voltage source behind a (coupled) R-L impedance: per phase, between the reference
/// conductor `reference[k]` and the terminal `terminal[k]`,
/// `e_k(t) + v_ref - v_term = R i + L di/dt`, `i` flowing into the terminal.
#[derive(Debug, Clone)]
pub struct TheveninSource {
    name: String,
    port: RlPort,
    waves: Vec<Waveform>,
    h: f64,
    t_last: f64,
    e_buf: Vec<f64>,
}

impl TheveninSource {
    /// Per phase EMF waveforms behind diagonal R (ohm) and L (H); R + L/h must be
    /// non-zero.
    pub fn new(
        name: &str,
        reference: &[usize],
        terminal: &[usize],
        waves: Vec<Waveform>,
        r: &[f64],
        l: &[f64],
    ) -> Result<Self, EmtError> {
        let n = terminal.len();
        if r.len() != n || l.len() != n {
            return Err(EmtError::bad(name, "one R and one L per phase"));
        }
        Self::coupled(name, reference, terminal, waves, &rdiag(r), &rdiag(l))
    }

    /// Per phase EMF waveforms behind R and L phase matrices.
    pub fn coupled(
        name: &str,
        reference: &[usize],
        terminal: &[usize],
        waves: Vec<Waveform>,
        r: &RMat,
        l: &RMat,
    ) -> Result<Self, EmtError> {
        let n = terminal.len();
        if reference.len() != n || waves.len() != n || r.n() != n || l.n() != n || n == 0 {
            return Err(EmtError::bad(
                name,
                "conductor, waveform and matrix counts differ",
            ));
        }
        let nodes: Vec<usize> = reference.iter().chain(terminal).copied().collect();
        let port = RlPort::new(nodes, series_incidence(n), flat(r), flat(l))
            .ok_or_else(|| EmtError::bad(name, "non-finite R or L"))?;
        Ok(Self {
            name: name.into(),
            port,
            waves,
            h: 0.0,
            t_last: 0.0,
            e_buf: vec![0.0; n],
        })
    }

    /// The Thevenin equivalent of a [`network::Vsource`]: EMF from its magnitude and
    /// angle, phase matrices `Zs = (2 Z1 + Z0)/3`, `Zm = (Z0 - Z1)/3` split into
    /// `R = Re Z` and `L = Im Z / (2 pi f)`. `bus1`, `bus2` are its terminals' nodes.
    pub fn from_vsource(
        vs: &network::Vsource,
        bus1: &[usize],
        bus2: &[usize],
    ) -> Result<Self, EmtError> {
        let name = format!("Vsource.{}", vs.name);
        let n = vs.phases;
        let f = vs.frequency_hz;
        let emf = crate::phasor::yprim::vsource_emf(vs);
        let zs = (vs.z1_ohm * 2.0 + vs.z0_ohm) / 3.0;
        let zm = (vs.z0_ohm - vs.z1_ohm) / 3.0;
        let w = 2.0 * PI * f;
        let r = RMat::self_mutual(n, zs.re, zm.re);
        let l = RMat::self_mutual(n, zs.im / w, zm.im / w);
        let waves = emf
            .iter()
            .map(|&e| Waveform::Sinusoid {
                rms: e,
                frequency_hz: f,
            })
            .collect();
        Self::coupled(&name, bus2, bus1, waves, &r, &l)
    }

    /// The waveforms.
    pub fn waveforms_mut(&mut self) -> &mut [Waveform] {
        &mut self.waves
    }

    /// Currents delivered into the terminals, A.
    pub fn currents(&self) -> &[f64] {
        self.port.currents()
    }

    fn load_emf(&mut self, t: f64) {
        for (e, w) in self.e_buf.iter_mut().zip(&self.waves) {
            *e = w.value(t);
        }
    }
}

impl Component for TheveninSource {
    fn name(&self) -> &str {
        &self.name
    }
    fn set_step(&mut self, h: f64, rule: Rule) -> Result<(), EmtError> {
        self.h = h;
        self.port
            .set_step(h, rule)
            .ok_or_else(|| EmtError::bad(&self.name, "R + L/h is singular"))?;
        let t = self.t_last + h;
        self.load_emf(t);
        self.port.set_emf(&self.e_buf);
        Ok(())
    }
    fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        self.port.stamp_matrix(g);
    }
    fn stamp_rhs(&self, _t: f64, rhs: &mut [f64]) {
        self.port.stamp_rhs(rhs);
    }
    fn update(&mut self, t: f64, v: &[f64]) {
        self.t_last = t;
        let tn = t + self.h;
        for (e, w) in self.e_buf.iter_mut().zip(&self.waves) {
            *e = w.value(tn);
        }
        let e = std::mem::take(&mut self.e_buf);
        self.port.update_with_emf(v, &e);
        self.e_buf = e;
    }
    fn set_state_from_phasor(&mut self, v: &[Complex64], f: f64, t: f64) -> Result<(), EmtError> {
        let e: Vec<Complex64> = self.waves.iter().map(|w| w.phasor(f)).collect();
        self.port
            .set_phasor_state(v, Some(&e), 2.0 * PI * f, t)
            .ok_or_else(|| EmtError::bad(&self.name, "singular source impedance"))?;
        self.t_last = t;
        self.load_emf(t + self.h);
        self.port.set_emf(&self.e_buf);
        Ok(())
    }
    fn discontinuity(&mut self, t: f64) -> bool {
        self.waves.iter().any(|w| w.jumps_near(t, self.h))
    }
    fn set_time(&mut self, t: f64) {
        self.t_last = t;
        self.load_emf(t + self.h);
        self.port.set_emf(&self.e_buf);
    }
    fn can_switch(&self) -> bool {
        self.waves
            .iter()
            .any(|w| matches!(w, Waveform::Step { .. }))
    }
    fn nodal_currents(&self, _v: &[f64], out: &mut Vec<(usize, f64)>) {
        self.port.nodal_currents(out);
    }
    fn stored_energy(&self) -> f64 {
        self.port.energy()
    }
    impl_any!();
}

/// Ideal voltage sources from ground to `nodes[k]`: `v_k = e_k(t)`.
#[derive(Debug, Clone)]
pub struct IdealVoltageSource {
    name: String,
    nodes: Vec<usize>,
    waves: Vec<Waveform>,
    i: Vec<f64>,
    h: f64,
}

impl IdealVoltageSource {
    /// One waveform per driven node.
    pub fn new(name: &str, nodes: &[usize], waves: Vec<Waveform>) -> Result<Self, EmtError> {
        if nodes.len() != waves.len() || nodes.is_empty() {
            return Err(EmtError::bad(name, "one waveform per node"));
        }
        if nodes.contains(&GROUND) {
            return Err(EmtError::bad(
                name,
                "an ideal source cannot drive the ground",
            ));
        }
        Ok(Self {
            name: name.into(),
            nodes: nodes.to_vec(),
            waves,
            i: vec![0.0; nodes.len()],
            h: 0.0,
        })
    }

    /// Currents delivered into the nodes at the last step, A.
    pub fn currents(&self) -> &[f64] {
        &self.i
    }

    /// The waveforms.
    pub fn waveforms_mut(&mut self) -> &mut [Waveform] {
        &mut self.waves
    }
}

impl Component for IdealVoltageSource {
    fn name(&self) -> &str {
        &self.name
    }
    fn set_step(&mut self, h: f64, _rule: Rule) -> Result<(), EmtError> {
        self.h = h;
        Ok(())
    }
    fn stamp_matrix(&self, _g: &mut Triplets<f64>) {}
    fn stamp_rhs(&self, _t: f64, _rhs: &mut [f64]) {}
    fn update(&mut self, _t: f64, _v: &[f64]) {}
    fn set_state_from_phasor(&mut self, _: &[Complex64], _: f64, _: f64) -> Result<(), EmtError> {
        Ok(())
    }
    fn discontinuity(&mut self, t: f64) -> bool {
        self.waves.iter().any(|w| w.jumps_near(t, self.h))
    }
    fn can_switch(&self) -> bool {
        self.waves
            .iter()
            .any(|w| matches!(w, Waveform::Step { .. }))
    }
    fn driven_nodes(&self) -> Vec<usize> {
        self.nodes.clone()
    }
    fn stamp_driven(&self, t: f64, rhs: &mut [f64]) {
        for (&n, w) in self.nodes.iter().zip(&self.waves) {
            rhs[n] = w.value(t);
        }
    }
    fn set_driven_currents(&mut self, i: &[f64]) {
        self.i.copy_from_slice(i);
    }
    fn nodal_currents(&self, _v: &[f64], out: &mut Vec<(usize, f64)>) {
        for (&n, &i) in self.nodes.iter().zip(&self.i) {
            out.push((n, -i));
        }
    }
    impl_any!();
}

/// Current sources: per branch, `i_k` drawn out of `from[k]` and injected into `to[k]`.
/// Either controlled (value set with [`CurrentSource::set`] before each step) or a
/// waveform.
#[derive(Debug, Clone)]
pub struct CurrentSource {
    name: String,
    from: Vec<usize>,
    to: Vec<usize>,
    waves: Option<Vec<Waveform>>,
    value: Vec<f64>,
}

impl CurrentSource {
    /// A controlled source (all currents 0 until set).
    pub fn controlled(name: &str, from: &[usize], to: &[usize]) -> Result<Self, EmtError> {
        if from.len() != to.len() || from.is_empty() {
            return Err(EmtError::bad(
                name,
                "one `from` and one `to` node per branch",
            ));
        }
        Ok(Self {
            name: name.into(),
            from: from.to_vec(),
            to: to.to_vec(),
            waves: None,
            value: vec![0.0; from.len()],
        })
    }

    /// A source following waveforms.
    pub fn waveform(
        name: &str,
        from: &[usize],
        to: &[usize],
        waves: Vec<Waveform>,
    ) -> Result<Self, EmtError> {
        let mut s = Self::controlled(name, from, to)?;
        if waves.len() != from.len() {
            return Err(EmtError::bad(name, "one waveform per branch"));
        }
        s.waves = Some(waves);
        Ok(s)
    }

    /// Sets the currents of the coming steps, A (controlled sources).
    pub fn set(&mut self, i: &[f64]) {
        self.value.copy_from_slice(i);
    }

    /// Present currents, A.
    pub fn currents(&self) -> &[f64] {
        &self.value
    }
}

impl Component for CurrentSource {
    fn name(&self) -> &str {
        &self.name
    }
    fn set_step(&mut self, _h: f64, _rule: Rule) -> Result<(), EmtError> {
        Ok(())
    }
    fn stamp_matrix(&self, _g: &mut Triplets<f64>) {}
    fn stamp_rhs(&self, t: f64, rhs: &mut [f64]) {
        for k in 0..self.from.len() {
            let i = match &self.waves {
                Some(w) => w[k].value(t),
                None => self.value[k],
            };
            rhs[self.from[k]] -= i;
            rhs[self.to[k]] += i;
        }
    }
    fn update(&mut self, t: f64, _v: &[f64]) {
        if let Some(w) = &self.waves {
            for (x, w) in self.value.iter_mut().zip(w) {
                *x = w.value(t);
            }
        }
    }
    fn set_state_from_phasor(&mut self, _: &[Complex64], _: f64, _: f64) -> Result<(), EmtError> {
        Ok(())
    }
    fn nodal_currents(&self, _v: &[f64], out: &mut Vec<(usize, f64)>) {
        for k in 0..self.from.len() {
            out.push((self.from[k], self.value[k]));
            out.push((self.to[k], -self.value[k]));
        }
    }
    impl_any!();
}

/// How a breaker pole interrupts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interruption {
    /// At the commanded instant, whatever the current (chopping); the critical damping
    /// adjustment keeps the inductive currents from chattering.
    Immediate,
    /// Each pole at the first step after its current changes sign (an AC breaker's
    /// current-zero interruption).
    CurrentZero,
}

/// A multi-pole breaker between `a[k]` and `b[k]`: per pole a conductance `1/R_closed`
/// or `1/R_open`. Operations are scheduled ([`Breaker::schedule`]) or commanded
/// ([`Breaker::command`]); each change refactors the matrix (same pattern).
#[derive(Debug, Clone)]
pub struct Breaker {
    name: String,
    port: GPort,
    a: Vec<usize>,
    b: Vec<usize>,
    g_closed: f64,
    g_open: f64,
    closed: Vec<bool>,
    /// Target state per pole (differs from `closed` while waiting for a current zero).
    target: Vec<bool>,
    mode: Interruption,
    schedule: Vec<(f64, bool)>,
    i: Vec<f64>,
    i_prev: Vec<f64>,
    h: f64,
    gbuf: Vec<f64>,
}

impl Breaker {
    /// Default closed resistance, ohm.
    pub const R_CLOSED: f64 = 1e-4;
    /// Default open resistance, ohm.
    pub const R_OPEN: f64 = 1e9;

    /// A breaker with the default resistances, initially `closed`.
    pub fn new(
        name: &str,
        a: &[usize],
        b: &[usize],
        closed: bool,
        mode: Interruption,
    ) -> Result<Self, EmtError> {
        Self::with_resistances(name, a, b, closed, mode, Self::R_CLOSED, Self::R_OPEN)
    }

    /// A breaker with given closed and open resistances, ohm.
    pub fn with_resistances(
        name: &str,
        a: &[usize],
        b: &[usize],
        closed: bool,
        mode: Interruption,
        r_closed: f64,
        r_open: f64,
    ) -> Result<Self, EmtError> {
        let n = a.len();
        if b.len() != n || n == 0 {
            return Err(EmtError::bad(name, "one `b` node per pole"));
        }
        if !(r_closed > 0.0 && r_open > r_closed && r_open.is_finite()) {
            return Err(EmtError::bad(name, "need 0 < R_closed < R_open < inf"));
        }
        let g0 = if closed { 1.0 / r_closed } else { 1.0 / r_open };
        let nodes: Vec<usize> = a.iter().chain(b).copied().collect();
        let port = GPort::new(nodes, series_incidence(n), diag(&vec![g0; n]))
            .ok_or_else(|| EmtError::bad(name, "too many poles"))?;
        Ok(Self {
            name: name.into(),
            port,
            a: a.to_vec(),
            b: b.to_vec(),
            g_closed: 1.0 / r_closed,
            g_open: 1.0 / r_open,
            closed: vec![closed; n],
            target: vec![closed; n],
            mode,
            schedule: Vec::new(),
            i: vec![0.0; n],
            i_prev: vec![0.0; n],
            h: 0.0,
            gbuf: vec![0.0; n * n],
        })
    }

    /// Schedules an operation at time `t` (`close = false`: open).
    pub fn schedule(&mut self, t: f64, close: bool) {
        self.schedule.push((t, close));
        self.schedule.sort_by(|a, b| b.0.total_cmp(&a.0));
    }

    /// Commands every pole to open (`false`) or close (`true`) from the next step.
    pub fn command(&mut self, close: bool) {
        self.target.iter_mut().for_each(|x| *x = close);
    }

    /// Pole states (true = closed).
    pub fn closed(&self) -> &[bool] {
        &self.closed
    }

    /// Pole currents a -> b at the last step, A.
    pub fn currents(&self) -> &[f64] {
        &self.i
    }

    fn restamp(&mut self) {
        let n = self.closed.len();
        for k in 0..n {
            self.gbuf[k * n + k] = if self.closed[k] {
                self.g_closed
            } else {
                self.g_open
            };
        }
        let g = std::mem::take(&mut self.gbuf);
        self.port.set_g(&g);
        self.gbuf = g;
    }
}

impl Component for Breaker {
    fn name(&self) -> &str {
        &self.name
    }
    fn set_step(&mut self, h: f64, _rule: Rule) -> Result<(), EmtError> {
        self.h = h;
        Ok(())
    }
    fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        self.port.stamp_matrix(g);
    }
    fn stamp_rhs(&self, _t: f64, _rhs: &mut [f64]) {}
    fn update(&mut self, _t: f64, v: &[f64]) {
        std::mem::swap(&mut self.i, &mut self.i_prev);
        self.port.branch_currents(v, &mut self.i);
    }
    fn set_state_from_phasor(&mut self, v: &[Complex64], f: f64, t: f64) -> Result<(), EmtError> {
        let n = self.closed.len();
        let w = 2.0 * PI * f;
        for k in 0..n {
            let g = if self.closed[k] {
                self.g_closed
            } else {
                self.g_open
            };
            let ip = (v[self.a[k]] - v[self.b[k]]) * g;
            self.i[k] = instantaneous(ip, w, t);
            self.i_prev[k] = instantaneous(ip, w, t - self.h);
        }
        Ok(())
    }
    fn discontinuity(&mut self, t: f64) -> bool {
        while let Some(&(ts, close)) = self.schedule.last() {
            if ts <= t + 0.5 * self.h {
                self.command(close);
                self.schedule.pop();
            } else {
                break;
            }
        }
        let mut changed = false;
        for k in 0..self.closed.len() {
            if self.closed[k] == self.target[k] {
                continue;
            }
            let go = self.target[k]
                || self.mode == Interruption::Immediate
                || self.i[k] == 0.0
                || self.i[k].signum() != self.i_prev[k].signum();
            if go {
                self.closed[k] = self.target[k];
                changed = true;
            }
        }
        if changed {
            self.restamp();
        }
        changed
    }
    fn can_switch(&self) -> bool {
        true
    }
    fn nodal_currents(&self, v: &[f64], out: &mut Vec<(usize, f64)>) {
        self.port.nodal_currents(v, out);
    }
    impl_any!();
}

/// Branches of a load or capacitor: (hi, lo) node pairs.
pub(crate) fn branch_pairs(
    name: &str,
    conn: Connection,
    phases: usize,
    nodes: &[usize],
) -> Result<Vec<(usize, usize)>, EmtError> {
    let want = match (conn, phases) {
        (Connection::Wye, _) => phases + 1,
        (Connection::Delta, 1) => 2,
        (Connection::Delta, _) => phases,
    };
    if nodes.len() != want {
        return Err(EmtError::bad(
            name,
            format!("{} conductors given, {want} expected", nodes.len()),
        ));
    }
    Ok((0..phases)
        .map(|p| match (conn, phases) {
            (Connection::Wye, _) => (nodes[p], nodes[phases]),
            (Connection::Delta, 1) => (nodes[0], nodes[1]),
            (Connection::Delta, _) => (nodes[p], nodes[(p + 1) % phases]),
        })
        .collect())
}

/// One branch of an [`ImpedanceLoad`]: `G || L` or `G || C` between `hi` and `lo`, and
/// its breaker pole.
#[derive(Debug, Clone)]
struct ZBranch {
    hi: usize,
    lo: usize,
    /// Conductance, S.
    g_s: f64,
    l: Option<RlPort>,
    c: Option<CPort>,
    /// Capacitance, F (to rebuild the port at zero charge).
    c_f: f64,
    closed: bool,
    tripping: bool,
    closing: bool,
    zero_seen: bool,
    /// Branch current at the last step of a pending trip, A (NaN: none yet).
    i_last_a: f64,
}

impl ZBranch {
    /// Branch current `hi -> lo` at the last solution `v`, A (zero when open).
    fn current(&self, v: &[f64]) -> f64 {
        if !self.closed {
            return 0.0;
        }
        self.g_s * (v[self.hi] - v[self.lo])
            + self.l.as_ref().map_or(0.0, |p| p.currents()[0])
            + self.c.as_ref().map_or(0.0, |p| p.currents()[0])
    }
}

/// A constant-impedance load: per branch (wye phase or delta leg) the admittance
/// `G - jB = S*/V_b^2` at rated branch voltage `V_b`, as a conductance `G = P/V_b^2` in
/// parallel with an inductance `L = V_b^2/(w Q)` (Q > 0) or a capacitance
/// `C = -Q/(w V_b^2)` (Q < 0), `w` the base angular frequency. At that frequency it
/// draws exactly what the phasor model's rated-voltage admittance draws.
///
/// # Breaker
///
/// Each branch is a breaker pole ([`ImpedanceLoad::trip`], [`ImpedanceLoad::close`]),
/// as for the controlled loads ([`super::loads`]): on a trip each pole opens at the first
/// step after its branch current (`G v + i_L + i_C`) changes sign or is zero; an open
/// branch has nothing in the matrix and carries exactly no current. The load side is not
/// modelled once disconnected: the branch's inductor current and capacitor charge are
/// dropped at the opening (their energy would be dissipated in the load's own `G`,
/// invisible to the network), so a reclosing ([`ImpedanceLoad::close`], at the next
/// step) switches the uncharged impedance onto the bus (the conductance draws `G v` at
/// once, an inductance from zero current, a capacitance its inrush). Each operation is
/// a discontinuity (refactor and damping). [`Component::can_switch`] is true unless
/// [`ImpedanceLoad::set_breakers`] turned the breaker off; with nothing pending the
/// engine's question costs one flag test.
#[derive(Debug, Clone)]
pub struct ImpedanceLoad {
    name: String,
    branches: Vec<ZBranch>,
    breakers: bool,
    pending: bool,
    h: f64,
    rule: Rule,
}

impl ImpedanceLoad {
    /// From a [`network::Load`] with its conductors' nodes (`nodes`, as many as the
    /// connection needs: wye phases + neutral, delta phases), power multiplier `mult` and
    /// base frequency.
    pub fn from_load(
        load: &network::Load,
        nodes: &[usize],
        mult: f64,
        frequency_hz: f64,
    ) -> Result<Self, EmtError> {
        let name = format!("Load.{}", load.name);
        let vb = load.branch_vbase_v();
        if vb.is_nan() || vb <= 0.0 {
            return Err(EmtError::bad(&name, "rated kV must be positive"));
        }
        let ph = load.phases;
        let s = Complex64::new(load.p_w, load.q_var) * (mult / ph as f64);
        let pairs = branch_pairs(&name, load.conn, ph, nodes)?;
        Self::from_branches(&name, &pairs, s, vb, frequency_hz)
    }

    /// Equal branches `pairs` each drawing `s_branch` (VA) at `v_branch` (V RMS).
    pub fn from_branches(
        name: &str,
        pairs: &[(usize, usize)],
        s_branch: Complex64,
        v_branch: f64,
        frequency_hz: f64,
    ) -> Result<Self, EmtError> {
        let w = 2.0 * PI * frequency_hz;
        let k = series_incidence(1);
        let v2 = v_branch * v_branch;
        let bad = || EmtError::bad(name, "non-finite load parameters");
        let g_s = s_branch.re / v2;
        let q = s_branch.im;
        let c_f = if q < 0.0 { -q / (w * v2) } else { 0.0 };
        if !(g_s.is_finite() && c_f.is_finite()) {
            return Err(bad());
        }
        let mut branches = Vec::with_capacity(pairs.len());
        for &(hi, lo) in pairs {
            let l = (q > 0.0)
                .then(|| RlPort::new(vec![hi, lo], k.clone(), vec![0.0], vec![v2 / (w * q)]))
                .map(|p| p.ok_or_else(bad))
                .transpose()?;
            let c = (q < 0.0)
                .then(|| CPort::new(vec![hi, lo], k.clone(), vec![c_f]))
                .map(|p| p.ok_or_else(bad))
                .transpose()?;
            branches.push(ZBranch {
                hi,
                lo,
                g_s,
                l,
                c,
                c_f,
                closed: true,
                tripping: false,
                closing: false,
                zero_seen: false,
                i_last_a: f64::NAN,
            });
        }
        Ok(Self {
            name: name.into(),
            branches,
            breakers: true,
            pending: false,
            h: 0.0,
            rule: Rule::Trapezoidal,
        })
    }

    /// With (`true`, the default) or without a breaker; set before the circuit is
    /// simulated (the engine asks switching components once, at its construction).
    pub fn set_breakers(&mut self, on: bool) {
        self.breakers = on;
    }

    /// True when the load has a breaker.
    pub fn has_breakers(&self) -> bool {
        self.breakers
    }

    /// Opens every pole at its next current zero; false without a breaker.
    pub fn trip(&mut self) -> bool {
        if !self.breakers {
            return false;
        }
        for b in &mut self.branches {
            b.closing = false;
            if !b.closed {
                continue;
            }
            if b.g_s == 0.0 && b.l.is_none() && b.c.is_none() {
                // A branch of zero admittance carries nothing: it opens now.
                b.closed = false;
                continue;
            }
            b.tripping = true;
            b.zero_seen = false;
            b.i_last_a = f64::NAN;
            self.pending = true;
        }
        true
    }

    /// Recloses every pole at the next step (cancels a pending trip); false without a
    /// breaker.
    pub fn close(&mut self) -> bool {
        if !self.breakers {
            return false;
        }
        for b in &mut self.branches {
            b.tripping = false;
            if !b.closed {
                b.closing = true;
                self.pending = true;
            }
        }
        true
    }

    /// Pole states (true = closed), one per branch.
    pub fn poles_closed(&self) -> Vec<bool> {
        self.branches.iter().map(|b| b.closed).collect()
    }

    /// Branch currents `hi -> lo` at the last solution `v`, A.
    pub fn branch_currents_a(&self, v: &[f64]) -> Vec<f64> {
        self.branches.iter().map(|b| b.current(v)).collect()
    }
}

impl Component for ImpedanceLoad {
    fn name(&self) -> &str {
        &self.name
    }
    fn set_step(&mut self, h: f64, rule: Rule) -> Result<(), EmtError> {
        self.h = h;
        self.rule = rule;
        for b in &mut self.branches {
            if let Some(l) = &mut b.l {
                l.set_step(h, rule)
                    .ok_or_else(|| EmtError::bad(&self.name, "singular inductance"))?;
            }
            if let Some(c) = &mut b.c {
                c.set_step(h, rule);
            }
        }
        Ok(())
    }
    fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        for b in self.branches.iter().filter(|b| b.closed) {
            if b.g_s != 0.0 {
                g.push(b.hi, b.hi, b.g_s);
                g.push(b.lo, b.lo, b.g_s);
                g.push(b.hi, b.lo, -b.g_s);
                g.push(b.lo, b.hi, -b.g_s);
            }
            if let Some(p) = &b.l {
                p.stamp_matrix(g);
            }
            if let Some(p) = &b.c {
                p.stamp_matrix(g);
            }
        }
    }
    fn stamp_rhs(&self, _t: f64, rhs: &mut [f64]) {
        for b in self.branches.iter().filter(|b| b.closed) {
            if let Some(p) = &b.l {
                p.stamp_rhs(rhs);
            }
            if let Some(p) = &b.c {
                p.stamp_rhs(rhs);
            }
        }
    }
    fn update(&mut self, _t: f64, v: &[f64]) {
        for b in self.branches.iter_mut().filter(|b| b.closed) {
            if let Some(p) = &mut b.l {
                p.update(v);
            }
            if let Some(p) = &mut b.c {
                p.update(v);
            }
        }
        if self.pending {
            for b in self.branches.iter_mut().filter(|b| b.tripping) {
                let i = b.current(v);
                if !b.i_last_a.is_nan() && (i == 0.0 || i.signum() != b.i_last_a.signum()) {
                    b.zero_seen = true;
                }
                b.i_last_a = i;
            }
        }
    }
    fn set_state_from_phasor(&mut self, v: &[Complex64], f: f64, t: f64) -> Result<(), EmtError> {
        let w = 2.0 * PI * f;
        for b in self.branches.iter_mut().filter(|b| b.closed) {
            if let Some(p) = &mut b.l {
                p.set_phasor_state(v, None, w, t)
                    .ok_or_else(|| EmtError::bad(&self.name, "singular inductance"))?;
            }
            if let Some(p) = &mut b.c {
                p.set_phasor_state(v, w, t);
            }
        }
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
        let mut still = false;
        let (h, rule) = (self.h, self.rule);
        for b in &mut self.branches {
            if b.tripping && b.zero_seen {
                b.tripping = false;
                b.closed = false;
                // The disconnected load side is dropped: zero current and charge.
                if let Some(p) = &mut b.l {
                    p.set_state(&[0.0], &[0.0]);
                }
                if let Some(p) = &mut b.c {
                    if let Some(mut fresh) =
                        CPort::new(vec![b.hi, b.lo], series_incidence(1), vec![b.c_f])
                    {
                        fresh.set_step(h, rule);
                        *p = fresh;
                    }
                }
                changed = true;
            } else if b.closing {
                b.closing = false;
                b.closed = true;
                changed = true;
            }
            still |= b.tripping || b.closing;
        }
        self.pending = still;
        changed
    }
    fn nodal_currents(&self, v: &[f64], out: &mut Vec<(usize, f64)>) {
        for b in &self.branches {
            let i = b.current(v);
            out.push((b.hi, i));
            out.push((b.lo, -i));
        }
    }
    fn stored_energy(&self) -> f64 {
        self.branches
            .iter()
            .filter(|b| b.closed)
            .map(|b| {
                b.l.as_ref().map_or(0.0, |p| p.energy()) + b.c.as_ref().map_or(0.0, |p| p.energy())
            })
            .sum()
    }
    impl_any!();
}

/// A shunt capacitor bank from a [`network::Capacitor`]: per phase `C` from its kvar and
/// kV, wye (bus1 k to bus2 k) or delta (bus1 k to bus1 k+1).
#[derive(Debug, Clone)]
pub struct ShuntCapacitor {
    inner: ShuntCapacitance,
}

impl ShuntCapacitor {
    /// From the capacitor and its bus1 and bus2 nodes.
    pub fn from_capacitor(
        cap: &network::Capacitor,
        bus1: &[usize],
        bus2: &[usize],
        frequency_hz: f64,
    ) -> Result<Self, EmtError> {
        let name = format!("Capacitor.{}", cap.name);
        let n = cap.phases;
        if bus1.len() != n || bus2.len() != n {
            return Err(EmtError::bad(&name, "one node per phase on each terminal"));
        }
        let c = cap.phase_capacitance_f(frequency_hz);
        if !(c > 0.0 && c.is_finite()) {
            return Err(EmtError::bad(&name, "kvar and kV must be positive"));
        }
        let (a, b): (Vec<usize>, Vec<usize>) = match (cap.conn, n) {
            (Connection::Delta, n) if n > 1 => (0..n).map(|k| (bus1[k], bus1[(k + 1) % n])).unzip(),
            _ => (bus1.to_vec(), bus2.to_vec()),
        };
        Ok(Self {
            inner: ShuntCapacitance::new(&name, &a, &b, &RMat::self_mutual(n, c, 0.0))?,
        })
    }
}

impl Component for ShuntCapacitor {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn set_step(&mut self, h: f64, rule: Rule) -> Result<(), EmtError> {
        self.inner.set_step(h, rule)
    }
    fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        self.inner.stamp_matrix(g);
    }
    fn stamp_rhs(&self, t: f64, rhs: &mut [f64]) {
        self.inner.stamp_rhs(t, rhs);
    }
    fn update(&mut self, t: f64, v: &[f64]) {
        self.inner.update(t, v);
    }
    fn set_state_from_phasor(&mut self, v: &[Complex64], f: f64, t: f64) -> Result<(), EmtError> {
        self.inner.set_state_from_phasor(v, f, t)
    }
    fn nodal_currents(&self, v: &[f64], out: &mut Vec<(usize, f64)>) {
        self.inner.nodal_currents(v, out);
    }
    fn stored_energy(&self) -> f64 {
        self.inner.stored_energy()
    }
    impl_any!();
}
