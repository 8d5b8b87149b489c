//! Sliding-cycle phasor meter for simulated waveforms.
//!
//! The RMS fundamental phasor of a signal `x` over the last exact cycle `T = 1/f`:
//!
//! ```text
//!     X(t) = (sqrt(2) / T) int_{t-T}^{t} x(tau) e^{-j w tau} dtau
//! ```
//!
//! (so that `x = sqrt(2) Re(X e^{j w t})` gives back `X` exactly: the `e^{-2 j w tau}`
//! term integrates to zero over a whole cycle). The integrand is stored per sample and
//! integrated by the trapezoidal rule; the start of the window, which generally falls
//! between two samples (at 50 us a cycle of 60 Hz is 333.3 steps), is handled by linear
//! interpolation, so the window is exactly one cycle and a sinusoid at `f` is measured
//! to the trapezoidal error `O((w h)^2)` (3e-5 at 60 Hz, 50 us) — no leakage of the
//! positive sequence into the negative one. The frequency (and with it the window) can
//! follow the island's ([`CycleMeter::set_frequency`]): off-nominal, a fixed 60 Hz window
//! would leak `~ df/(2 f)` of the positive sequence into the negative one.
//!
//! ```
//! use plant::emt::meter::CycleMeter;
//! use std::f64::consts::PI;
//! let mut m = CycleMeter::new(1, 60.0, 50e-6);
//! for k in 0..700 {
//!     let t = k as f64 * 50e-6;
//!     m.push(t, &[2f64.sqrt() * 100.0 * (2.0 * PI * 60.0 * t + 0.3).cos()]);
//! }
//! let x = m.phasor(0).unwrap();
//! assert!((x.norm() - 100.0).abs() < 0.01 && (x.arg() - 0.3).abs() < 1e-4);
//! ```

use crate::sequence::{fortescue, Sequence};
use num_complex::Complex64;
use std::f64::consts::{PI, SQRT_2};

/// A sliding one-cycle phasor meter for `n` signals sampled together.
#[derive(Debug, Clone)]
pub struct CycleMeter {
    n: usize,
    w: f64,
    period: f64,
    cap: usize,
    /// Ring of sample times.
    t: Vec<f64>,
    /// Ring of samples (`n` per sample).
    x: Vec<f64>,
    head: usize,
    len: usize,
}

impl CycleMeter {
    /// A meter for `n` signals at fundamental `frequency_hz`, sampled about every
    /// `dt` seconds (the buffer holds 1.1 cycles and a few samples more, so the
    /// frequency can later be lowered by up to 10 %).
    pub fn new(n: usize, frequency_hz: f64, dt: f64) -> Self {
        let period = 1.0 / frequency_hz;
        let cap = (1.1 * period / dt).ceil() as usize + 4;
        Self {
            n,
            w: 2.0 * PI * frequency_hz,
            period,
            cap,
            t: vec![0.0; cap],
            x: vec![0.0; cap * n],
            head: 0,
            len: 0,
        }
    }

    /// Sets the fundamental frequency (and so the window length) of the following
    /// queries, e.g. to the island's frequency; within 10 % of the frequency given to
    /// [`CycleMeter::new`].
    pub fn set_frequency(&mut self, frequency_hz: f64) {
        self.w = 2.0 * PI * frequency_hz;
        self.period = 1.0 / frequency_hz;
    }

    /// Adds the samples `x` (one per signal) at time `t` (increasing).
    pub fn push(&mut self, t: f64, x: &[f64]) {
        let k = self.head;
        self.t[k] = t;
        for (j, &xj) in x.iter().take(self.n).enumerate() {
            self.x[k * self.n + j] = xj;
        }
        self.head = (self.head + 1) % self.cap;
        self.len = (self.len + 1).min(self.cap);
    }

    /// Index in the ring of the sample `back` samples before the newest.
    fn at(&self, back: usize) -> usize {
        (self.head + self.cap - 1 - back) % self.cap
    }

    /// True once a whole cycle has been seen.
    pub fn ready(&self) -> bool {
        self.len >= 2 && {
            let newest = self.t[self.at(0)];
            let oldest = self.t[self.at(self.len - 1)];
            newest - oldest >= self.period - 1e-12
        }
    }

    /// RMS fundamental phasors of all signals over the last cycle, written into `out`
    /// (`n` of them); false (and `out` untouched) before a whole cycle has been seen.
    pub fn phasors(&self, out: &mut [Complex64]) -> bool {
        if !self.ready() || out.len() < self.n {
            return false;
        }
        let n = self.n;
        let t_end = self.t[self.at(0)];
        let t_start = t_end - self.period;
        let acc = &mut out[..n];
        acc.iter_mut().for_each(|a| *a = Complex64::new(0.0, 0.0));
        // e^{-j w t} at each sample, walking back from the newest: one rotation per
        // sample, the factor recomputed only when the spacing changes (by more than the
        // rounding of the sample times: 1e-9 of the spacing turns the rotation by
        // 2e-11 rad at 60 Hz and 50 us).
        let mut k1 = self.at(0);
        let mut r1 = Complex64::from_polar(1.0, -self.w * t_end);
        let mut last_dt = f64::NAN;
        let mut step = Complex64::new(1.0, 0.0);
        loop {
            let k0 = if k1 == 0 { self.cap - 1 } else { k1 - 1 };
            let (t1, t0) = (self.t[k1], self.t[k0]);
            let dt = t1 - t0;
            if last_dt.is_nan() || (dt - last_dt).abs() > 1e-9 * dt {
                step = Complex64::from_polar(1.0, self.w * dt);
                last_dt = dt;
            }
            let r0 = r1 * step;
            if t0 <= t_start {
                let f = (t_start - t0) / (t1 - t0);
                for j in 0..n {
                    let (y1, y0) = (r1 * self.x[k1 * n + j], r0 * self.x[k0 * n + j]);
                    let ys = y0 + (y1 - y0) * f;
                    acc[j] += (ys + y1) * (0.5 * (t1 - t_start));
                }
                break;
            }
            for j in 0..n {
                let (y1, y0) = (r1 * self.x[k1 * n + j], r0 * self.x[k0 * n + j]);
                acc[j] += (y0 + y1) * (0.5 * (t1 - t0));
            }
            r1 = r0;
            k1 = k0;
        }
        let g = SQRT_2 / self.period;
        acc.iter_mut().for_each(|a| *a *= g);
        true
    }

    /// RMS fundamental phasor of signal `j` over the last cycle; `None` before a whole
    /// cycle has been seen.
    pub fn phasor(&self, j: usize) -> Option<Complex64> {
        let mut out = vec![Complex64::new(0.0, 0.0); self.n];
        (j < self.n && self.phasors(&mut out)).then(|| out[j])
    }

    /// Sequence components of signals 0, 1, 2 (phases a, b, c), RMS.
    pub fn sequence(&self) -> Option<Sequence> {
        let mut out = vec![Complex64::new(0.0, 0.0); self.n.max(3)];
        (self.n >= 3 && self.phasors(&mut out)).then(|| fortescue([out[0], out[1], out[2]]))
    }
}
