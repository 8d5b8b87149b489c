//! The EMT counterpart of [`network::SequenceShunt`]: a three-phase shunt to ground given
//! by its sequence admittances `Y1` (= `Y2`) and `Y0`.
//!
//! # Equations
//!
//! The phase admittance matrix is `Y = Y1 P1 + Y0 P0` with the sequence projectors
//! `P0 = J/3` (`J` the all-ones matrix) and `P1 = I - J/3` — the phasor model's
//! `Y_s = (2 Y1 + Y0)/3`, `Y_m = (Y0 - Y1)/3`. Writing `Y_s = g_s + j b_s` per sequence
//! (`s = 1, 0`), the element is realised in the time domain as
//!
//! ```text
//!     i = G v + Gamma int v dt + C dv/dt,
//!     G     = g1 P1 + g0 P0,
//!     Gamma = -w0 (min(b1, 0) P1 + min(b0, 0) P0)      (inverse inductance, 1/H),
//!     C     = (max(b1, 0) P1 + max(b0, 0) P0) / w0,
//! ```
//!
//! `v` the phase-to-ground voltages, `w0` the base angular frequency. At `w0` it draws
//! exactly `Y V`; each sequence is a conductance in parallel with an inductance or a
//! capacitance. `Gamma` and `C` are positive semi-definite and may be singular: with
//! `Y1 = 0` (a zigzag grounding transformer) `Gamma = w0 |b0| P0` has rank one, a path for
//! the zero sequence only, which an inductance matrix (an [`super::port::RlPort`]) could
//! not represent. The `Gamma` and `C` parts are kept as sequence matrices `x1 P1 + x0 P0`
//! (theta rule: `Gamma`: `i' = G v' + I_h`, `G = theta h Gamma`,
//! `I_h = i + ((1 - theta)/theta) G v`; `C` as [`super::port::CPort`]), three
//! multiply-adds per product instead of nine.
//!
//! ```
//! use num_complex::Complex64;
//! use plant::emt::shunt::SequenceShunt;
//! // A zigzag grounding transformer: no positive-sequence path, 10 ohm zero sequence.
//! let z = SequenceShunt::new("gt", [1, 2, 3], Complex64::new(0.0, 0.0),
//!     Complex64::new(0.0, 10.0).inv(), 60.0).unwrap();
//! assert!(z.has_inductive_part());
//! ```

use super::port::{instantaneous, GPort, Rule};
use super::{Component, EmtError};
use crate::impl_any;
use crate::network;
use crate::sparse::Triplets;
use num_complex::Complex64;
use std::f64::consts::PI;

/// `a P1 + b P0` as a row-major 3 x 3 matrix.
fn sequence_matrix(a1: f64, a0: f64) -> Vec<f64> {
    let s = (2.0 * a1 + a0) / 3.0;
    let m = (a0 - a1) / 3.0;
    (0..9).map(|p| if p % 4 == 0 { s } else { m }).collect()
}

fn identity3() -> Vec<f64> {
    sequence_matrix(1.0, 1.0)
}

/// Which storage element a [`SeqPart`] is.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    /// `i = Gamma int v dt`.
    Gamma,
    /// `i = C dv/dt`.
    C,
}

/// The `Gamma` or the `C` part of the shunt: a 3 x 3 matrix `x1 P1 + x0 P0`, so every
/// product is `x1 v + (x0 - x1) mean(v)` (three multiply-adds, not nine), on three
/// phase-to-ground branches `v_B = v` (theta rule as in [`super::port`]).
#[derive(Debug, Clone)]
struct SeqPart {
    kind: Kind,
    nodes: [usize; 3],
    /// `(x1, x0)`: `Gamma` (1/H) or `C` (F) per sequence.
    x: (f64, f64),
    /// Companion conductance per sequence, S.
    g: (f64, f64),
    /// `(1 - theta) / theta`.
    ratio: f64,
    i: [f64; 3],
    vb: [f64; 3],
    hist: [f64; 3],
}

impl SeqPart {
    fn new(kind: Kind, nodes: [usize; 3], x: (f64, f64)) -> Self {
        Self {
            kind,
            nodes,
            x,
            g: (0.0, 0.0),
            ratio: 1.0,
            i: [0.0; 3],
            vb: [0.0; 3],
            hist: [0.0; 3],
        }
    }

    /// `(a1 P1 + a0 P0) v`.
    #[inline(always)]
    fn seq_mul(a: (f64, f64), v: &[f64; 3]) -> [f64; 3] {
        let m = (v[0] + v[1] + v[2]) * (1.0 / 3.0);
        let d = (a.1 - a.0) * m;
        [a.0 * v[0] + d, a.0 * v[1] + d, a.0 * v[2] + d]
    }

    fn set_step(&mut self, h: f64, rule: Rule) {
        let th = rule.theta();
        self.g = match self.kind {
            Kind::Gamma => (th * h * self.x.0, th * h * self.x.1),
            Kind::C => (self.x.0 / (th * h), self.x.1 / (th * h)),
        };
        self.ratio = (1.0 - th) / th;
        self.refresh();
    }

    fn refresh(&mut self) {
        let gv = Self::seq_mul(self.g, &self.vb);
        for k in 0..3 {
            self.hist[k] = match self.kind {
                Kind::Gamma => self.i[k] + self.ratio * gv[k],
                Kind::C => -gv[k] - self.ratio * self.i[k],
            };
        }
    }

    fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        let s = (2.0 * self.g.0 + self.g.1) / 3.0;
        let m = (self.g.1 - self.g.0) / 3.0;
        for a in 0..3 {
            for b in 0..3 {
                g.push(self.nodes[a], self.nodes[b], if a == b { s } else { m });
            }
        }
    }

    #[inline(always)]
    fn stamp_rhs(&self, rhs: &mut [f64]) {
        for k in 0..3 {
            rhs[self.nodes[k]] -= self.hist[k];
        }
    }

    #[inline(always)]
    fn update(&mut self, v: &[f64]) {
        let vb = self.nodes.map(|n| v[n]);
        let gv = Self::seq_mul(self.g, &vb);
        for k in 0..3 {
            let i = gv[k] + self.hist[k];
            self.i[k] = i;
            self.hist[k] = match self.kind {
                Kind::Gamma => i + self.ratio * gv[k],
                Kind::C => -gv[k] - self.ratio * i,
            };
        }
        self.vb = vb;
    }

    /// Steady state of node phasors `v` at `w` (rad/s), time `t`: `I = Gamma V / (j w)`
    /// or `j w C V`.
    fn set_phasor_state(&mut self, v: &[Complex64], w: f64, t: f64) {
        let vp = self.nodes.map(|n| v[n]);
        let m = (vp[0] + vp[1] + vp[2]) / 3.0;
        let (x1, x0) = self.x;
        let j = Complex64::new(0.0, 1.0);
        for k in 0..3 {
            let xv = vp[k] * x1 + m * (x0 - x1);
            let ip = match self.kind {
                Kind::Gamma => xv / (j * w),
                Kind::C => j * w * xv,
            };
            self.vb[k] = instantaneous(vp[k], w, t);
            self.i[k] = instantaneous(ip, w, t);
        }
        self.refresh();
    }

    fn nodal_currents(&self, out: &mut Vec<(usize, f64)>) {
        for k in 0..3 {
            out.push((self.nodes[k], self.i[k]));
        }
    }
}

/// A three-phase sequence-admittance shunt to ground (see the module docs).
#[derive(Debug, Clone)]
pub struct SequenceShunt {
    name: String,
    nodes: [usize; 3],
    y1: Complex64,
    y0: Complex64,
    g: Option<GPort>,
    gamma: Option<SeqPart>,
    /// `(1/gamma1, 1/gamma0)` (0 where gamma is 0), for the stored energy.
    gamma_inv: (f64, f64),
    c: Option<SeqPart>,
}

impl SequenceShunt {
    /// A shunt at the three phase nodes `nodes` with sequence admittances `y1`, `y0` (S)
    /// given at `frequency_hz`. Conductances must not be negative.
    pub fn new(
        name: &str,
        nodes: [usize; 3],
        y1: Complex64,
        y0: Complex64,
        frequency_hz: f64,
    ) -> Result<Self, EmtError> {
        if !(y1.re.is_finite() && y1.im.is_finite() && y0.re.is_finite() && y0.im.is_finite()) {
            return Err(EmtError::bad(name, "sequence admittances must be finite"));
        }
        if y1.re < 0.0 || y0.re < 0.0 {
            return Err(EmtError::bad(
                name,
                format!("negative sequence conductance (Y1 = {y1} S, Y0 = {y0} S)"),
            ));
        }
        if !(frequency_hz > 0.0 && frequency_hz.is_finite()) {
            return Err(EmtError::bad(name, "the base frequency must be positive"));
        }
        let w = 2.0 * PI * frequency_hz;
        let nv = nodes.to_vec();
        let bad = || EmtError::bad(name, "bad sequence shunt");
        let g = (y1.re != 0.0 || y0.re != 0.0)
            .then(|| GPort::new(nv.clone(), identity3(), sequence_matrix(y1.re, y0.re)))
            .map(|p| p.ok_or_else(bad))
            .transpose()?;
        let (gm1, gm0) = (-w * y1.im.min(0.0), -w * y0.im.min(0.0));
        let gamma =
            (gm1 != 0.0 || gm0 != 0.0).then(|| SeqPart::new(Kind::Gamma, nodes, (gm1, gm0)));
        let inv = |x: f64| if x != 0.0 { 1.0 / x } else { 0.0 };
        let (c1, c0) = (y1.im.max(0.0) / w, y0.im.max(0.0) / w);
        let c = (c1 != 0.0 || c0 != 0.0).then(|| SeqPart::new(Kind::C, nodes, (c1, c0)));
        Ok(Self {
            name: name.into(),
            nodes,
            y1,
            y0,
            g,
            gamma,
            gamma_inv: (inv(gm1), inv(gm0)),
            c,
        })
    }

    /// From a [`network::SequenceShunt`] whose three conductors land on `nodes`.
    pub fn from_shunt(
        sh: &network::SequenceShunt,
        nodes: &[usize],
        frequency_hz: f64,
    ) -> Result<Self, EmtError> {
        let name = format!("SequenceShunt.{}", sh.name);
        let nodes: [usize; 3] = nodes
            .try_into()
            .map_err(|_| EmtError::bad(&name, "three phase conductors expected"))?;
        Self::new(&name, nodes, sh.y1_s, sh.y0_s, frequency_hz)
    }

    /// Sequence admittances `(Y1, Y0)`, S.
    pub fn admittances(&self) -> (Complex64, Complex64) {
        (self.y1, self.y0)
    }

    /// True when some sequence has an inductive path (a `Gamma` part).
    pub fn has_inductive_part(&self) -> bool {
        self.gamma.is_some()
    }

    /// Phase currents drawn from the three nodes at node voltages `v`, A.
    pub fn phase_currents(&self, v: &[f64]) -> [f64; 3] {
        let mut out = Vec::with_capacity(9);
        self.nodal_currents(v, &mut out);
        let mut i = [0.0; 3];
        for (n, c) in out {
            for k in 0..3 {
                if self.nodes[k] == n {
                    i[k] += c;
                    break;
                }
            }
        }
        i
    }
}

impl Component for SequenceShunt {
    fn name(&self) -> &str {
        &self.name
    }
    fn set_step(&mut self, h: f64, rule: Rule) -> Result<(), EmtError> {
        if let Some(p) = &mut self.gamma {
            p.set_step(h, rule);
        }
        if let Some(p) = &mut self.c {
            p.set_step(h, rule);
        }
        Ok(())
    }
    fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        if let Some(p) = &self.g {
            p.stamp_matrix(g);
        }
        if let Some(p) = &self.gamma {
            p.stamp_matrix(g);
        }
        if let Some(p) = &self.c {
            p.stamp_matrix(g);
        }
    }
    fn stamp_rhs(&self, _t: f64, rhs: &mut [f64]) {
        if let Some(p) = &self.gamma {
            p.stamp_rhs(rhs);
        }
        if let Some(p) = &self.c {
            p.stamp_rhs(rhs);
        }
    }
    fn update(&mut self, _t: f64, v: &[f64]) {
        if let Some(p) = &mut self.gamma {
            p.update(v);
        }
        if let Some(p) = &mut self.c {
            p.update(v);
        }
    }
    fn set_state_from_phasor(&mut self, v: &[Complex64], f: f64, t: f64) -> Result<(), EmtError> {
        let w = 2.0 * PI * f;
        if let Some(p) = &mut self.gamma {
            p.set_phasor_state(v, w, t);
        }
        if let Some(p) = &mut self.c {
            p.set_phasor_state(v, w, t);
        }
        Ok(())
    }
    fn nodal_currents(&self, v: &[f64], out: &mut Vec<(usize, f64)>) {
        if let Some(p) = &self.g {
            p.nodal_currents(v, out);
        }
        if let Some(p) = &self.gamma {
            p.nodal_currents(out);
        }
        if let Some(p) = &self.c {
            p.nodal_currents(out);
        }
    }
    /// Magnetic energy `i^T Gamma^+ i / 2` (the current lies in the range of `Gamma`)
    /// plus the electric energy of `C`, J.
    fn stored_energy(&self) -> f64 {
        // C: v^T C v / 2 = (c1 |v1|^2 + c0 3 v0^2) / 2 per the projectors.
        let mut e = self.c.as_ref().map_or(0.0, |p| {
            let v0 = (p.vb[0] + p.vb[1] + p.vb[2]) / 3.0;
            let sq1: f64 = p.vb.iter().map(|x| (x - v0) * (x - v0)).sum();
            0.5 * (p.x.0 * sq1 + p.x.1 * 3.0 * v0 * v0)
        });
        if let Some(p) = &self.gamma {
            let i = p.i;
            let i0 = (i[0] + i[1] + i[2]) / 3.0;
            let i1 = [i[0] - i0, i[1] - i0, i[2] - i0];
            let sq1: f64 = i1.iter().map(|x| x * x).sum();
            e += 0.5 * (self.gamma_inv.1 * 3.0 * i0 * i0 + self.gamma_inv.0 * sq1);
        }
        e
    }
    impl_any!();
}
