//! Voltage-dependent loads (constant power, constant current) as controlled current
//! sources, all of a network's in one component (one pass per step, no dynamic dispatch
//! per load).
//!
//! # Equations
//!
//! Each load branch (a wye phase or a delta leg) with branch voltage `v(t)` is sampled
//! every `T_s` ([`PowerLoadParams::sample_s`], default 200 us: the loads are plant, not
//! controls, and their time constant is 2 ms; 100 us gives the same results). At sample
//! `k`:
//!
//! ```text
//!     v_m(k) = trapezoidal mean of v over (t_k - T_s, t_k]     (the EMT steps inside)
//!     d(k)  = sqrt(2) v_m(k) e^{-j w0 (t_k - T_s/2)} / F       (demodulation at w0)
//!     V^(k) = N(z) d(k)                              (120 Hz notch on Re and Im)
//!     V~(k+1) = V~(k) + a (V^(k) - V~(k)),   a = 1 - e^{-T_s/tau}   (voltage filter)
//!     I(k+1) = I(k) + a (f(V~(k+1)) - I(k))          (f: the phasor model's load law)
//!     J(k+1) = I(k+1) - G_r V~(k+1)                  (the source's part)
//!     i(t)  = G_r v(t) + sqrt(2) Re(J(t) e^{j w0 t}),
//!     J(t)  = J(k) + (J(k+1) - J(k)) (t - t_k)/T_s,   t in (t_k, t_k+1]
//! ```
//!
//! Each branch is a conductance `G_r = |S|/V_base^2` (its apparent power at rated voltage,
//! from the network data; stamped in the matrix) in parallel with the controlled source
//! `J`, which supplies the rest of the load law's current: the load is passive at high
//! frequencies like a real one (the source follows the voltage only through the filter
//! `V~`, so above `1/tau` the branch is the conductance alone), which damps the trapezoidal rule's undamped two-step
//! oscillation at nodes reached only through inductances (a lumped PCC); the source is
//! ramped linearly over each sample interval (first-order hold, one sample of delay) so
//! that the injected current has no jumps.
//!
//! The mean over the sample interval is an anti-aliasing filter: the trapezoidal rule's
//! two-step numerical oscillation at nodes reached only through inductances (period
//! `2 h`, which sampling at `T_s = 2 h` would fold onto DC and feed back through the
//! constant-power law) averages out exactly; for a sinusoid at `w0` the mean is the value
//! at the interval's midpoint times `F = (1/n) sum_m w_m cos(w0 h (m - n/2))`
//! (`n = T_s/h`, trapezoidal weights `w_m`), which the demodulation undoes.
//!
//! In the sinusoidal steady state at `w0`, `d = V + conj(V) e^{-j 2 w0 t}`: the notch
//! (zeros exactly at `2 w0`, Tustin pre-warped, unity at DC) returns the RMS phasor `V`,
//! and the branch current `G_r V + J` settles on `f(V)`, which is the phasor model's law
//! ([`crate::phasor`]): constant power `conj(S/V)` within `[V_min, V_max]` of the branch
//! base, constant impedance beyond `V_max`, the rated impedance below `V_low` and a linear
//! current blend between `V_low` and `V_min`; constant current
//! `|I| = |S|/V_base` at the power-factor angle from `V`. The EMT steady state therefore
//! equals the phasor solution exactly; after a set-point or voltage change the current
//! approaches its target with time constant `tau` ([`PowerLoadParams::tau_s`], default
//! 2 ms) behind the notch's settling (a few ms at the default `Q = 1`).
//!
//! # Breakers
//!
//! Each load has a breaker on all its branches (unless the bank is built without
//! breakers, [`PowerLoads::set_breakers`]). [`PowerLoads::trip`] opens each pole (branch)
//! at its own next current zero, as EMT tools model an AC breaker: the branch current
//! `i = G_r v + sqrt(2) Re(J e^{j w0 t})` is evaluated at every step while a trip is
//! pending, and a pole whose current changed sign (or is exactly zero) over the last step
//! opens at the start of the next one (so the interrupted current is at most the change
//! of current over one step). An open pole has no conductance in the matrix and no
//! source current (exactly zero current); the opening is reported as a discontinuity, so
//! the engine refactors and damps. While open, the pole's voltage estimator (`V~`, the
//! notch) keeps running on the bus-side voltage and its tracking current `I` is held at
//! zero. [`PowerLoads::close`] recloses every pole at the next step (a discontinuity:
//! the conductance is stamped again) with `I = 0` and `J = -G_r V~`, so the branch
//! current starts from zero (to the estimator's accuracy, `G_r (v - v~)`) and `I` rebuilds
//! towards the load law with the time constant `tau`. A load built at zero power (shed in
//! the phasor solution) has `G_r = 0`; it gets `G_r = |S|/V_base^2` from its set point
//! when it recloses. A pole that carries identically no current (`G_r = 0`, no source
//! current) opens at once. The engine asks the bank about discontinuities at every step;
//! with no operation pending that is one flag test.
//!
//! The injection is evaluated at every EMT step from the held phasor (one `sin_cos` per
//! sample for the whole bank, the rotor advanced between samples by a polynomial), so it
//! is a smooth sinusoid between samples.
//!
//! ```
//! use plant::emt::loads::PowerLoadParams;
//! let p = PowerLoadParams::default();
//! assert_eq!(p.sample_s, 200e-6);
//! ```

use super::control::{complex_signal_parts, small_cos_sin, Biquad, Notch};
use super::elements::branch_pairs;
use super::port::{instantaneous, Rule};
use super::{Component, EmtError};
use crate::impl_any;
use crate::network::{self, LoadModel};
use crate::sparse::Triplets;
use num_complex::Complex64;
use std::f64::consts::{PI, SQRT_2};

/// Dynamics of the controlled loads.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PowerLoadParams {
    /// Time constant of the voltage filter and of the current's approach to its target,
    /// s.
    pub tau_s: f64,
    /// Sample time of the voltage estimate and the current update, s (a multiple of the
    /// EMT step).
    pub sample_s: f64,
    /// Quality factor of the 120 Hz notch of the voltage estimate.
    pub notch_q: f64,
}

impl Default for PowerLoadParams {
    fn default() -> Self {
        Self {
            tau_s: 2e-3,
            sample_s: 200e-6,
            notch_q: 1.0,
        }
    }
}

#[derive(Debug, Clone)]
struct Branch {
    hi: usize,
    lo: usize,
    /// Branch power at rated voltage, VA (multiplier included).
    s: Complex64,
    vbase: f64,
    model: LoadModel,
    vmin: f64,
    vmax: f64,
    vlow: f64,
    n_re: Biquad,
    n_im: Biquad,
    v_hat: Complex64,
    /// Filtered voltage estimate `V~`, RMS V.
    v_f: Complex64,
    /// Present target-tracking current phasor `I`, RMS, A (drawn from `hi` to `lo`).
    i: Complex64,
    /// Conductance in the matrix, S.
    g_r: f64,
    /// Source phasor at the start and at the end of the present sample interval, A.
    j_prev: Complex64,
    j_next: Complex64,
    /// Branch voltage at the last sample, V.
    v_last: f64,
    /// Breaker pole closed.
    closed: bool,
    /// A trip is pending on this pole (it opens at its next current zero).
    tripping: bool,
    /// A reclosing is pending (at the next step).
    closing: bool,
    /// The current changed sign (or was zero) over the last step of a pending trip.
    zero_seen: bool,
    /// Branch current at the last step while a trip is pending, A (NaN: none yet).
    i_last_a: f64,
}

impl Branch {
    /// The phasor model's current law at branch voltage `v` (RMS phasor).
    fn law(&self, v: Complex64) -> Complex64 {
        crate::phasor::load_current(
            self.model, self.s, self.vbase, self.vmin, self.vmax, self.vlow, v,
        )
    }
}

/// What a step reads of a branch, contiguous and small (the branch record holds the
/// estimator and breaker state the samples use): nodes, the sum of the branch voltages
/// inside the sample interval, and the source's ramp `J(t) = j0 + dj (t - t_k)/T_s`.
#[derive(Debug, Clone, Copy)]
struct Src {
    hi: usize,
    lo: usize,
    /// Sum of the branch voltages at the steps strictly inside the sample interval, V.
    acc: f64,
    j0: Complex64,
    dj: Complex64,
}

impl Src {
    fn of(b: &Branch, acc: f64) -> Self {
        Self {
            hi: b.hi,
            lo: b.lo,
            acc,
            j0: b.j_prev,
            dj: b.j_next - b.j_prev,
        }
    }
}

/// One load of the bank: its index in the network's list, its branches, phases and
/// power multiplier.
#[derive(Debug, Clone)]
struct Member {
    index: usize,
    name: String,
    first: usize,
    count: usize,
    mult: f64,
}

/// The controlled (constant-power and constant-current) loads of a network (see the
/// module docs).
#[derive(Debug, Clone)]
pub struct PowerLoads {
    name: String,
    branches: Vec<Branch>,
    /// Per branch, what a step reads (kept equal to `branches` by [`PowerLoads::sync_src`]
    /// after every change outside the sample).
    src: Vec<Src>,
    members: Vec<Member>,
    params: PowerLoadParams,
    w0: f64,
    alpha: f64,
    h: f64,
    /// EMT steps per sample and the sinusoid factor `F` of the trapezoidal mean.
    n_per: f64,
    mean_gain: f64,
    next_sample: f64,
    /// Time of the last sample, s, and `(cos, sin)` of `w0 t_k` (the rotor is advanced
    /// from there by [`small_cos_sin`] at each step: one `sin_cos` per sample).
    t_k: f64,
    rot_k: (f64, f64),
    /// `1 / sample_s`, 1/s.
    inv_sample: f64,
    /// The loads have breakers ([`Component::can_switch`]).
    breakers: bool,
    /// A breaker operation is pending (trip waiting for a current zero, or a reclosing).
    pending: bool,
    /// Time of the last solution, s.
    t_now: f64,
}

impl PowerLoads {
    /// An empty bank at base frequency `frequency_hz`.
    pub fn new(name: &str, frequency_hz: f64, params: PowerLoadParams) -> Result<Self, EmtError> {
        if !(params.tau_s > 0.0 && params.sample_s > 0.0 && params.notch_q > 0.0) {
            return Err(EmtError::bad(
                name,
                "tau, sample time and notch Q must be positive",
            ));
        }
        if !(frequency_hz > 0.0 && 0.5 / params.sample_s > 2.0 * frequency_hz) {
            return Err(EmtError::bad(
                name,
                "the sample rate must exceed four times the base frequency",
            ));
        }
        Ok(Self {
            name: name.into(),
            branches: Vec::new(),
            src: Vec::new(),
            members: Vec::new(),
            params,
            w0: 2.0 * PI * frequency_hz,
            alpha: 1.0 - (-params.sample_s / params.tau_s).exp(),
            inv_sample: 1.0 / params.sample_s,
            h: 0.0,
            n_per: 1.0,
            mean_gain: 1.0,
            next_sample: params.sample_s,
            t_k: 0.0,
            rot_k: (1.0, 0.0),
            breakers: true,
            pending: false,
            t_now: 0.0,
        })
    }

    /// Builds the bank with (`true`, the default) or without breakers; without them the
    /// engine never asks the bank about discontinuities and [`PowerLoads::trip`] and
    /// [`PowerLoads::close`] refuse. Set before the circuit is simulated.
    pub fn set_breakers(&mut self, on: bool) {
        self.breakers = on;
    }

    /// True when the loads have breakers.
    pub fn has_breakers(&self) -> bool {
        self.breakers
    }

    /// Network index of the load named `name` (`name` or `Load.name`, case-insensitive).
    pub fn index_of(&self, name: &str) -> Option<usize> {
        let want = name.to_ascii_lowercase();
        let want = want.strip_prefix("load.").unwrap_or(&want);
        self.members
            .iter()
            .find(|m| m.name[5..].eq_ignore_ascii_case(want))
            .map(|m| m.index)
    }

    /// Opens the breaker of network load `index`: each pole at its next current zero (see
    /// the module docs). Returns false when the load is not in the bank or the bank has
    /// no breakers.
    pub fn trip(&mut self, index: usize) -> bool {
        if !self.breakers {
            return false;
        }
        let Some(m) = self.members.iter().find(|m| m.index == index) else {
            return false;
        };
        for b in &mut self.branches[m.first..m.first + m.count] {
            b.closing = false;
            if !b.closed {
                continue;
            }
            if b.g_r == 0.0 && b.j_prev == Complex64::new(0.0, 0.0) && b.j_next == b.j_prev {
                // No current at all: the pole opens now, nothing changes in the circuit.
                b.closed = false;
                b.i = Complex64::new(0.0, 0.0);
                continue;
            }
            b.tripping = true;
            b.zero_seen = false;
            b.i_last_a = f64::NAN;
            self.pending = true;
        }
        true
    }

    /// Recloses every pole of network load `index` at the next step (see the module
    /// docs; cancels a pending trip). Returns false when the load is not in the bank or
    /// the bank has no breakers.
    pub fn close(&mut self, index: usize) -> bool {
        if !self.breakers {
            return false;
        }
        let Some(m) = self.members.iter().find(|m| m.index == index) else {
            return false;
        };
        for b in &mut self.branches[m.first..m.first + m.count] {
            b.tripping = false;
            if !b.closed {
                b.closing = true;
                self.pending = true;
            }
        }
        true
    }

    /// Breaker pole states (true = closed) of network load `index`, one per branch.
    pub fn poles_closed(&self, index: usize) -> Option<Vec<bool>> {
        let m = self.members.iter().find(|m| m.index == index)?;
        Some(
            self.branches[m.first..m.first + m.count]
                .iter()
                .map(|b| b.closed)
                .collect(),
        )
    }

    /// Instantaneous branch currents of network load `index` at the last solution
    /// (node voltages `v`), A, drawn from `hi` to `lo`: what the circuit carries.
    pub fn branch_currents_a(&self, index: usize, v: &[f64]) -> Option<Vec<f64>> {
        let m = self.members.iter().find(|m| m.index == index)?;
        let (c, s, f) = self.source_phase(self.t_now);
        Some(
            self.branches[m.first..m.first + m.count]
                .iter()
                .map(|b| branch_current(b, c, s, f, v))
                .collect(),
        )
    }

    /// `(cos, sin)` of `w0 t` and the ramp fraction of the source at `t`.
    #[inline]
    fn source_phase(&self, t: f64) -> (f64, f64, f64) {
        let (c, s) = self.rotor_at(t);
        let f = ((t - self.t_k) * self.inv_sample).clamp(0.0, 1.0);
        (c, s, f)
    }

    /// Adds the network load `index` whose conductors land on `nodes` (wye: phases then
    /// neutral; delta: phases), with power multiplier `mult`.
    pub fn add_load(
        &mut self,
        index: usize,
        load: &network::Load,
        nodes: &[usize],
        mult: f64,
    ) -> Result<(), EmtError> {
        let name = format!("Load.{}", load.name);
        let vb = load.branch_vbase_v();
        if vb.is_nan() || vb <= 0.0 {
            return Err(EmtError::bad(&name, "rated kV must be positive"));
        }
        if !(load.vlowpu >= 0.0 && load.vminpu > load.vlowpu && load.vmaxpu > load.vminpu) {
            return Err(EmtError::bad(
                &name,
                "need 0 <= vlowpu < vminpu < vmaxpu for a voltage-dependent load",
            ));
        }
        let pairs = branch_pairs(&name, load.conn, load.phases, nodes)?;
        let s = Complex64::new(load.p_w, load.q_var) * (mult / load.phases as f64);
        let notch = Notch::new(
            2.0 * self.w0 / (2.0 * PI),
            self.params.notch_q,
            self.params.sample_s,
        );
        let first = self.branches.len();
        for (hi, lo) in pairs {
            self.branches.push(Branch {
                hi,
                lo,
                s,
                vbase: vb,
                model: load.model,
                vmin: load.vminpu,
                vmax: load.vmaxpu,
                vlow: load.vlowpu,
                n_re: *notch.biquad(),
                n_im: *notch.biquad(),
                v_hat: Complex64::new(vb, 0.0),
                v_f: Complex64::new(vb, 0.0),
                i: Complex64::new(0.0, 0.0),
                g_r: s.norm() / (vb * vb),
                j_prev: Complex64::new(0.0, 0.0),
                j_next: Complex64::new(0.0, 0.0),
                v_last: 0.0,
                closed: true,
                tripping: false,
                closing: false,
                zero_seen: false,
                i_last_a: f64::NAN,
            });
        }
        self.members.push(Member {
            index,
            name,
            first,
            count: self.branches.len() - first,
            mult,
        });
        self.sync_src();
        Ok(())
    }

    /// Rebuilds the step's view of every branch from the branch records, keeping the
    /// voltage sums of the sample interval in progress.
    fn sync_src(&mut self) {
        let acc: Vec<f64> = (0..self.branches.len())
            .map(|k| self.src.get(k).map_or(0.0, |x| x.acc))
            .collect();
        self.src = self
            .branches
            .iter()
            .zip(acc)
            .map(|(b, a)| Src::of(b, a))
            .collect();
    }

    /// Number of loads in the bank.
    pub fn len(&self) -> usize {
        self.members.len()
    }

    /// True when the bank has no load.
    pub fn is_empty(&self) -> bool {
        self.members.is_empty()
    }

    /// Network indices of the loads in the bank.
    pub fn load_indices(&self) -> Vec<usize> {
        self.members.iter().map(|m| m.index).collect()
    }

    /// Sets the rated power of network load `index` (totals over its phases, before the
    /// multiplier), W and var; the current moves to the new target with `tau`. Returns
    /// false when the load is not in the bank.
    pub fn set_power(&mut self, index: usize, p_w: f64, q_var: f64) -> bool {
        let Some(m) = self.members.iter().find(|m| m.index == index) else {
            return false;
        };
        let s = Complex64::new(p_w, q_var) * (m.mult / m.count as f64);
        for b in &mut self.branches[m.first..m.first + m.count] {
            b.s = s;
        }
        true
    }

    /// Present current phasors (RMS, A) of network load `index`'s branches.
    pub fn current_phasors(&self, index: usize) -> Option<Vec<Complex64>> {
        let m = self.members.iter().find(|m| m.index == index)?;
        Some(
            self.branches[m.first..m.first + m.count]
                .iter()
                .map(|b| b.i)
                .collect(),
        )
    }

    /// Present power drawn by network load `index` from the estimated voltage and the
    /// present current phasors, VA.
    pub fn power(&self, index: usize) -> Option<Complex64> {
        let m = self.members.iter().find(|m| m.index == index)?;
        Some(
            self.branches[m.first..m.first + m.count]
                .iter()
                .map(|b| b.v_f * b.i.conj())
                .sum(),
        )
    }

    /// The name of the load holding branch `b` (for messages).
    fn member_name(&self, b: usize) -> &str {
        self.members
            .iter()
            .find(|m| b >= m.first && b < m.first + m.count)
            .map_or(self.name.as_str(), |m| m.name.as_str())
    }

    /// `(cos, sin)` of `w0 t`, advanced from the last sample.
    #[inline]
    fn rotor_at(&self, t: f64) -> (f64, f64) {
        let (dc, ds) = small_cos_sin(self.w0 * (t - self.t_k));
        let (c, s) = self.rot_k;
        (c * dc - s * ds, s * dc + c * ds)
    }

    /// While a trip is pending: marks the poles whose current changed sign (or is zero)
    /// over the step ending at `t`.
    fn watch_current_zeros(&mut self, t: f64, v: &[f64]) {
        let (c, s, f) = self.source_phase(t);
        for b in self.branches.iter_mut().filter(|b| b.tripping) {
            let i = branch_current(b, c, s, f, v);
            if !b.i_last_a.is_nan() && (i == 0.0 || i.signum() != b.i_last_a.signum()) {
                b.zero_seen = true;
            }
            b.i_last_a = i;
        }
    }

    fn set_sample_time(&mut self, t: f64) {
        self.t_k = t;
        let (s, c) = (self.w0 * t).sin_cos();
        self.rot_k = (c, s);
    }
}

/// The source's instantaneous current, A, at rotor `(c, s)` and ramp fraction `f`.
#[inline]
fn source_current(b: &Branch, c: f64, s: f64, f: f64) -> f64 {
    let j = b.j_prev + (b.j_next - b.j_prev) * f;
    SQRT_2 * (j.re * c - j.im * s)
}

/// The branch current `G_r v + J(t)`, A (zero when the pole is open).
#[inline]
fn branch_current(b: &Branch, c: f64, s: f64, f: f64, v: &[f64]) -> f64 {
    if !b.closed {
        return 0.0;
    }
    b.g_r * (v[b.hi] - v[b.lo]) + source_current(b, c, s, f)
}

/// The trapezoidal mean over `n` intervals of `h`, centred, of `cos(w t)`, relative to
/// its value at the centre: `(1/n) sum_m w_m cos(w h (m - n/2))`, `w_0 = w_n = 1/2`.
pub(crate) fn trapezoidal_mean_gain(w: f64, h: f64, n: usize) -> f64 {
    let nf = n as f64;
    let s: f64 = (0..=n)
        .map(|m| {
            let wm = if m == 0 || m == n { 0.5 } else { 1.0 };
            wm * (w * h * (m as f64 - 0.5 * nf)).cos()
        })
        .sum();
    s / nf
}

impl Component for PowerLoads {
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
            let n = r.round();
            self.n_per = n;
            self.mean_gain = trapezoidal_mean_gain(self.w0, h, n as usize);
        }
        Ok(())
    }
    fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        for b in self.branches.iter().filter(|b| b.closed && b.g_r > 0.0) {
            g.push(b.hi, b.hi, b.g_r);
            g.push(b.lo, b.lo, b.g_r);
            g.push(b.hi, b.lo, -b.g_r);
            g.push(b.lo, b.hi, -b.g_r);
        }
    }
    fn stamp_rhs(&self, t: f64, rhs: &mut [f64]) {
        let (c, s, f) = self.source_phase(t);
        // Open poles hold J = 0: no test needed here.
        for x in &self.src {
            let j = x.j0 + x.dj * f;
            let i = SQRT_2 * (j.re * c - j.im * s);
            rhs[x.hi] -= i;
            // Most loads are wye to ground: no write there (a chain of read-modify-writes
            // on the ground's entry would serialise the loop).
            if x.lo != 0 {
                rhs[x.lo] += i;
            }
        }
    }
    fn update(&mut self, t: f64, v: &[f64]) {
        self.t_now = t;
        if self.pending {
            self.watch_current_zeros(t, v);
        }
        if t < self.next_sample - 0.25 * self.h {
            for x in &mut self.src {
                x.acc += v[x.hi] - v[x.lo];
            }
            return;
        }
        self.next_sample += self.params.sample_s;
        self.set_sample_time(t);
        let (c, s) = self.rotor_at(t - 0.5 * self.params.sample_s);
        let k = SQRT_2 / (self.mean_gain * self.n_per);
        let alpha = self.alpha;
        for (b, x) in self.branches.iter_mut().zip(&mut self.src) {
            let vn = v[b.hi] - v[b.lo];
            let mean = 0.5 * (b.v_last + vn) + x.acc;
            b.v_last = vn;
            // sqrt(2) v_m e^{-j w0 t_mid} / F
            let d_re = k * mean * c;
            let d_im = -k * mean * s;
            b.v_hat = Complex64::new(b.n_re.step(d_re), b.n_im.step(d_im));
            b.v_f += (b.v_hat - b.v_f) * alpha;
            if !b.closed {
                // Open pole: the estimator runs on, the load draws nothing.
                b.i = Complex64::new(0.0, 0.0);
                b.j_prev = b.i;
                b.j_next = b.i;
            } else {
                let target = b.law(b.v_f);
                b.i += (target - b.i) * alpha;
                b.j_prev = b.j_next;
                b.j_next = b.i - b.v_f * b.g_r;
            }
            *x = Src::of(b, 0.0);
        }
    }
    fn set_time(&mut self, t: f64) {
        self.next_sample = t + self.params.sample_s;
        self.set_sample_time(t);
    }
    fn set_state_from_phasor(&mut self, v: &[Complex64], _f: f64, t: f64) -> Result<(), EmtError> {
        let t_next = t + self.params.sample_s;
        self.next_sample = t_next;
        self.set_sample_time(t);
        let ts = self.params.sample_s;
        for k in 0..self.branches.len() {
            let b = &self.branches[k];
            let vp = v[b.hi] - v[b.lo];
            let i = b.law(vp);
            if !(i.re.is_finite() && i.im.is_finite()) {
                return Err(EmtError::bad(
                    self.member_name(k),
                    "the initial branch voltage gives a non-finite current",
                ));
            }
            let (re, im) =
                complex_signal_parts(vp, vp.conj(), -1.0, 2.0 * self.w0, t_next - 0.5 * ts);
            let b = &mut self.branches[k];
            b.n_re.set_steady_state(&re, ts);
            b.n_im.set_steady_state(&im, ts);
            b.v_hat = vp;
            b.v_f = vp;
            b.i = i;
            b.v_last = instantaneous(vp, self.w0, t);
            if b.closed {
                b.j_next = i - vp * b.g_r;
            } else {
                b.i = Complex64::new(0.0, 0.0);
                b.j_next = b.i;
            }
            b.j_prev = b.j_next;
        }
        self.src.iter_mut().for_each(|x| x.acc = 0.0);
        self.sync_src();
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
        for b in &mut self.branches {
            if b.tripping && b.zero_seen {
                b.tripping = false;
                b.closed = false;
                b.i = Complex64::new(0.0, 0.0);
                b.j_prev = b.i;
                b.j_next = b.i;
                changed = true;
            } else if b.closing {
                b.closing = false;
                b.closed = true;
                if b.g_r == 0.0 {
                    b.g_r = b.s.norm() / (b.vbase * b.vbase);
                }
                b.i = Complex64::new(0.0, 0.0);
                b.j_next = -b.v_f * b.g_r;
                b.j_prev = b.j_next;
                changed = true;
            }
            still |= b.tripping || b.closing;
        }
        self.pending = still;
        if changed {
            self.sync_src();
        }
        changed
    }
    fn nodal_currents(&self, v: &[f64], out: &mut Vec<(usize, f64)>) {
        // At the last sample instant (the source's ramp then starts at `j_prev`).
        let (c, s) = self.rot_k;
        let f = 0.0;
        for b in &self.branches {
            let i = branch_current(b, c, s, f, v);
            out.push((b.hi, i));
            out.push((b.lo, -i));
        }
    }
    impl_any!();
}
