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
//! positive sequence into the negative one.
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
    /// Ring of `x e^{-j w t}` per signal (`n` per sample).
    y: Vec<Complex64>,
    head: usize,
    len: usize,
}

impl CycleMeter {
    /// A meter for `n` signals at fundamental `frequency_hz`, sampled about every
    /// `dt` seconds (the buffer holds a cycle and a few samples more).
    pub fn new(n: usize, frequency_hz: f64, dt: f64) -> Self {
        let period = 1.0 / frequency_hz;
        let cap = (period / dt).ceil() as usize + 4;
        Self {
            n,
            w: 2.0 * PI * frequency_hz,
            period,
            cap,
            t: vec![0.0; cap],
            y: vec![Complex64::new(0.0, 0.0); cap * n],
            head: 0,
            len: 0,
        }
    }

    /// Adds the samples `x` (one per signal) at time `t` (increasing).
    pub fn push(&mut self, t: f64, x: &[f64]) {
        let rot = Complex64::from_polar(1.0, -self.w * t);
        let k = self.head;
        self.t[k] = t;
        for (j, &xj) in x.iter().take(self.n).enumerate() {
            self.y[k * self.n + j] = rot * xj;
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

    /// RMS fundamental phasor of signal `j` over the last cycle; `None` before a whole
    /// cycle has been seen.
    pub fn phasor(&self, j: usize) -> Option<Complex64> {
        if !self.ready() || j >= self.n {
            return None;
        }
        let t_end = self.t[self.at(0)];
        let t_start = t_end - self.period;
        let mut acc = Complex64::new(0.0, 0.0);
        let mut back = 0;
        loop {
            let (k1, k0) = (self.at(back), self.at(back + 1));
            let (t1, t0) = (self.t[k1], self.t[k0]);
            let (y1, y0) = (self.y[k1 * self.n + j], self.y[k0 * self.n + j]);
            if t0 <= t_start {
                let f = (t_start - t0) / (t1 - t0);
                let ys = y0 + (y1 - y0) * f;
                acc += (ys + y1) * (0.5 * (t1 - t_start));
                break;
            }
            acc += (y0 + y1) * (0.5 * (t1 - t0));
            back += 1;
        }
        Some(acc * (SQRT_2 / self.period))
    }

    /// Sequence components of signals 0, 1, 2 (phases a, b, c), RMS.
    pub fn sequence(&self) -> Option<Sequence> {
        Some(fortescue([
            self.phasor(0)?,
            self.phasor(1)?,
            self.phasor(2)?,
        ]))
    }
}
