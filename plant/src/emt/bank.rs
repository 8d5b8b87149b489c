//! Banks of many small companion models in one component: the series R-L of a network's
//! line sections ([`RlBank`]) and the shunt capacitances to ground at its buses
//! ([`CBank`]). Same equations as [`super::port::RlPort`] / [`super::port::CPort`] with
//! `K = [I, -I]` (series) or `K = I` (to ground), one, two or three conductors per entry;
//! stored by conductor count in contiguous fixed-size records, so a step is one pass over
//! plain arrays (no dynamic dispatch per line, loops unrolled at compile time).
//!
//! Per entry, step `h`, theta rule (see [`super::port`]):
//!
//! ```text
//!   R-L:  v_B = v_from - v_to,  i' = G v_B' + I_h,  I_h' = ((1-theta)/theta) G v_B' + H2 i',
//!         G = theta (L/h + theta R)^-1,  H2 = (L/h + theta R)^-1 (L/h - (1-theta) R)
//!   C:    v_B = v_node,          i' = G v_B' + I_h,  I_h' = -G v_B' - ((1-theta)/theta) i',
//!         G = C / (theta h)
//! ```
//!
//! ```
//! use plant::emt::bank::RlBank;
//! use plant::linalg::RMat;
//! let mut b = RlBank::new("lines");
//! b.push(0, "l1", &[1], &[2], &RMat::self_mutual(1, 0.1, 0.0), &RMat::self_mutual(1, 1e-3, 0.0)).unwrap();
//! assert_eq!(b.len(), 1);
//! ```

use super::port::{instantaneous, real_inverse, Rule};
use super::{Component, EmtError};
use crate::impl_any;
use crate::linalg::{CMat, RMat};
use crate::sparse::Triplets;
use num_complex::Complex64;
use std::f64::consts::PI;

#[inline(always)]
fn mv<const N: usize>(m: &[[f64; N]; N], x: &[f64; N]) -> [f64; N] {
    let mut y = [0.0; N];
    for a in 0..N {
        let mut s = 0.0;
        for b in 0..N {
            s += m[a][b] * x[b];
        }
        y[a] = s;
    }
    y
}

fn to_arr<const N: usize>(m: &RMat) -> [[f64; N]; N] {
    let mut a = [[0.0; N]; N];
    for i in 0..N {
        for j in 0..N {
            a[i][j] = m.get(i, j);
        }
    }
    a
}

/// One series R-L entry of `N` coupled conductors.
#[derive(Debug, Clone)]
struct Rl<const N: usize> {
    from: [usize; N],
    to: [usize; N],
    r: [[f64; N]; N],
    l: [[f64; N]; N],
    g: [[f64; N]; N],
    h2: [[f64; N]; N],
    i: [f64; N],
    vb: [f64; N],
    hist: [f64; N],
    /// Position in the bank's insertion order.
    slot: usize,
}

impl<const N: usize> Rl<N> {
    fn set_step(&mut self, h: f64, th: f64, ratio: f64) -> Option<()> {
        let a: Vec<f64> = (0..N * N)
            .map(|p| self.l[p / N][p % N] / h + th * self.r[p / N][p % N])
            .collect();
        let inv = real_inverse(&a, N)?;
        for p in 0..N {
            for q in 0..N {
                self.g[p][q] = th * inv[p * N + q];
                self.h2[p][q] = (0..N)
                    .map(|k| inv[p * N + k] * (self.l[k][q] / h - (1.0 - th) * self.r[k][q]))
                    .sum();
            }
        }
        let gv = mv(&self.g, &self.vb);
        let hi = mv(&self.h2, &self.i);
        for p in 0..N {
            self.hist[p] = ratio * gv[p] + hi[p];
        }
        Some(())
    }

    #[inline(always)]
    fn stamp_rhs(&self, rhs: &mut [f64]) {
        for k in 0..N {
            rhs[self.from[k]] -= self.hist[k];
            rhs[self.to[k]] += self.hist[k];
        }
    }

    #[inline(always)]
    fn update(&mut self, v: &[f64], ratio: f64) {
        let mut kv = [0.0; N];
        for k in 0..N {
            kv[k] = v[self.from[k]] - v[self.to[k]];
        }
        let gv = mv(&self.g, &kv);
        for k in 0..N {
            self.i[k] = gv[k] + self.hist[k];
        }
        let hi = mv(&self.h2, &self.i);
        for k in 0..N {
            self.hist[k] = ratio * gv[k] + hi[k];
        }
        self.vb = kv;
    }

    fn set_phasor_state(&mut self, v: &[Complex64], w: f64, t: f64, ratio: f64) -> Option<()> {
        let mut z = CMat::zeros(N);
        for a in 0..N {
            for b in 0..N {
                z.set(a, b, Complex64::new(self.r[a][b], w * self.l[a][b]));
            }
        }
        let vb: Vec<Complex64> = (0..N).map(|k| v[self.from[k]] - v[self.to[k]]).collect();
        let ib = z.inverse()?.mul_vec(&vb);
        for k in 0..N {
            self.vb[k] = instantaneous(vb[k], w, t);
            self.i[k] = instantaneous(ib[k], w, t);
        }
        let gv = mv(&self.g, &self.vb);
        let hi = mv(&self.h2, &self.i);
        for p in 0..N {
            self.hist[p] = ratio * gv[p] + hi[p];
        }
        Some(())
    }

    fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        for a in 0..N {
            for b in 0..N {
                let x = self.g[a][b];
                if x != 0.0 {
                    g.push(self.from[a], self.from[b], x);
                    g.push(self.to[a], self.to[b], x);
                    g.push(self.from[a], self.to[b], -x);
                    g.push(self.to[a], self.from[b], -x);
                }
            }
        }
    }

    fn energy(&self) -> f64 {
        let li = mv(&self.l, &self.i);
        0.5 * (0..N).map(|k| self.i[k] * li[k]).sum::<f64>()
    }

    fn loss(&self) -> f64 {
        let ri = mv(&self.r, &self.i);
        (0..N).map(|k| self.i[k] * ri[k]).sum()
    }

    fn nodal_currents(&self, out: &mut Vec<(usize, f64)>) {
        for k in 0..N {
            out.push((self.from[k], self.i[k]));
            out.push((self.to[k], -self.i[k]));
        }
    }
}

/// Where an entry of a bank went: conductor count and index in that list.
#[derive(Debug, Clone, Copy)]
struct Slot {
    n: u8,
    at: usize,
}

/// Series R-L sections of many lines (see the module docs).
#[derive(Debug, Clone)]
pub struct RlBank {
    name: String,
    e1: Vec<Rl<1>>,
    e2: Vec<Rl<2>>,
    e3: Vec<Rl<3>>,
    slots: Vec<Slot>,
    /// (network index, element name) per entry.
    ids: Vec<(usize, String)>,
    ratio: f64,
}

impl RlBank {
    /// An empty bank.
    pub fn new(name: &str) -> Self {
        Self {
            name: name.into(),
            e1: Vec::new(),
            e2: Vec::new(),
            e3: Vec::new(),
            slots: Vec::new(),
            ids: Vec::new(),
            ratio: 1.0,
        }
    }

    /// Adds coupled branches `from[k] -> to[k]` with R (ohm) and L (H) matrices, for the
    /// network element `index` called `name`; 1 to 3 conductors.
    pub fn push(
        &mut self,
        index: usize,
        name: &str,
        from: &[usize],
        to: &[usize],
        r: &RMat,
        l: &RMat,
    ) -> Result<(), EmtError> {
        let n = from.len();
        if to.len() != n || r.n() != n || l.n() != n || !(1..=3).contains(&n) {
            return Err(EmtError::bad(
                name,
                "1 to 3 conductors, with R and L of that order",
            ));
        }
        if (0..n).any(|a| (0..n).any(|b| !(r.get(a, b).is_finite() && l.get(a, b).is_finite()))) {
            return Err(EmtError::bad(name, "non-finite R or L"));
        }
        let slot = self.slots.len();
        fn mk<const N: usize>(
            from: &[usize],
            to: &[usize],
            r: &RMat,
            l: &RMat,
            slot: usize,
        ) -> Rl<N> {
            Rl {
                from: std::array::from_fn(|k| from[k]),
                to: std::array::from_fn(|k| to[k]),
                r: to_arr(r),
                l: to_arr(l),
                g: [[0.0; N]; N],
                h2: [[0.0; N]; N],
                i: [0.0; N],
                vb: [0.0; N],
                hist: [0.0; N],
                slot,
            }
        }
        let at = match n {
            1 => {
                self.e1.push(mk::<1>(from, to, r, l, slot));
                self.e1.len() - 1
            }
            2 => {
                self.e2.push(mk::<2>(from, to, r, l, slot));
                self.e2.len() - 1
            }
            _ => {
                self.e3.push(mk::<3>(from, to, r, l, slot));
                self.e3.len() - 1
            }
        };
        self.slots.push(Slot { n: n as u8, at });
        self.ids.push((index, name.to_string()));
        Ok(())
    }

    /// Number of entries.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// Reorders the entries so that consecutive ones rarely share a node: the first and
    /// the second half of each list interleaved. A network's lines come in feeder order
    /// (each starting where the last ended), and a step that stamps line after line
    /// into the same node waits on its own stores; interleaved, consecutive stamps land
    /// on different nodes. The results change only by the order of summation.
    pub fn interleave(&mut self) {
        fn mix<T: Clone>(v: &mut Vec<T>) {
            let h = v.len().div_ceil(2);
            let (a, b) = v.split_at(h);
            let mut out = Vec::with_capacity(v.len());
            for k in 0..h {
                out.push(a[k].clone());
                if let Some(x) = b.get(k) {
                    out.push(x.clone());
                }
            }
            *v = out;
        }
        mix(&mut self.e1);
        mix(&mut self.e2);
        mix(&mut self.e3);
        for (at, e) in self.e1.iter().enumerate() {
            self.slots[e.slot].at = at;
        }
        for (at, e) in self.e2.iter().enumerate() {
            self.slots[e.slot].at = at;
        }
        for (at, e) in self.e3.iter().enumerate() {
            self.slots[e.slot].at = at;
        }
    }

    /// Entry of network element `index`, if in the bank.
    fn entry(&self, index: usize) -> Option<Slot> {
        self.ids
            .iter()
            .position(|(i, _)| *i == index)
            .map(|k| self.slots[k])
    }

    /// Branch currents (from -> to) of network element `index`, A.
    pub fn currents(&self, index: usize) -> Option<&[f64]> {
        let s = self.entry(index)?;
        Some(match s.n {
            1 => &self.e1[s.at].i[..],
            2 => &self.e2[s.at].i[..],
            _ => &self.e3[s.at].i[..],
        })
    }

    /// Total series losses, W.
    pub fn loss(&self) -> f64 {
        self.e1.iter().map(|e| e.loss()).sum::<f64>()
            + self.e2.iter().map(|e| e.loss()).sum::<f64>()
            + self.e3.iter().map(|e| e.loss()).sum::<f64>()
    }

    fn name_of(&self, slot: usize) -> &str {
        &self.ids[slot].1
    }
}

impl Component for RlBank {
    fn name(&self) -> &str {
        &self.name
    }
    fn set_step(&mut self, h: f64, rule: Rule) -> Result<(), EmtError> {
        let th = rule.theta();
        let ratio = (1.0 - th) / th;
        self.ratio = ratio;
        let mut failed = None;
        for e in &mut self.e1 {
            failed = failed.or(e.set_step(h, th, ratio).is_none().then_some(e.slot));
        }
        for e in &mut self.e2 {
            failed = failed.or(e.set_step(h, th, ratio).is_none().then_some(e.slot));
        }
        for e in &mut self.e3 {
            failed = failed.or(e.set_step(h, th, ratio).is_none().then_some(e.slot));
        }
        match failed {
            Some(s) => Err(EmtError::bad(self.name_of(s), "L/h + theta R is singular")),
            None => Ok(()),
        }
    }
    fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        self.e1.iter().for_each(|e| e.stamp_matrix(g));
        self.e2.iter().for_each(|e| e.stamp_matrix(g));
        self.e3.iter().for_each(|e| e.stamp_matrix(g));
    }
    fn stamp_rhs(&self, _t: f64, rhs: &mut [f64]) {
        self.e1.iter().for_each(|e| e.stamp_rhs(rhs));
        self.e2.iter().for_each(|e| e.stamp_rhs(rhs));
        self.e3.iter().for_each(|e| e.stamp_rhs(rhs));
    }
    fn update(&mut self, _t: f64, v: &[f64]) {
        let r = self.ratio;
        self.e1.iter_mut().for_each(|e| e.update(v, r));
        self.e2.iter_mut().for_each(|e| e.update(v, r));
        self.e3.iter_mut().for_each(|e| e.update(v, r));
    }
    fn set_state_from_phasor(&mut self, v: &[Complex64], f: f64, t: f64) -> Result<(), EmtError> {
        let w = 2.0 * PI * f;
        let r = self.ratio;
        let mut failed = None;
        for e in &mut self.e1 {
            failed = failed.or(e.set_phasor_state(v, w, t, r).is_none().then_some(e.slot));
        }
        for e in &mut self.e2 {
            failed = failed.or(e.set_phasor_state(v, w, t, r).is_none().then_some(e.slot));
        }
        for e in &mut self.e3 {
            failed = failed.or(e.set_phasor_state(v, w, t, r).is_none().then_some(e.slot));
        }
        match failed {
            Some(s) => Err(EmtError::bad(
                self.name_of(s),
                "singular impedance at the phasor frequency",
            )),
            None => Ok(()),
        }
    }
    fn nodal_currents(&self, _v: &[f64], out: &mut Vec<(usize, f64)>) {
        self.e1.iter().for_each(|e| e.nodal_currents(out));
        self.e2.iter().for_each(|e| e.nodal_currents(out));
        self.e3.iter().for_each(|e| e.nodal_currents(out));
    }
    fn stored_energy(&self) -> f64 {
        self.e1.iter().map(|e| e.energy()).sum::<f64>()
            + self.e2.iter().map(|e| e.energy()).sum::<f64>()
            + self.e3.iter().map(|e| e.energy()).sum::<f64>()
    }
    impl_any!();
}

/// One shunt capacitance entry of `N` conductors to ground.
#[derive(Debug, Clone)]
struct Cg<const N: usize> {
    nodes: [usize; N],
    c: [[f64; N]; N],
    g: [[f64; N]; N],
    i: [f64; N],
    vb: [f64; N],
    hist: [f64; N],
}

impl<const N: usize> Cg<N> {
    fn refresh(&mut self, ratio: f64) {
        let gv = mv(&self.g, &self.vb);
        for k in 0..N {
            self.hist[k] = -gv[k] - ratio * self.i[k];
        }
    }

    #[inline(always)]
    fn update(&mut self, v: &[f64], ratio: f64) {
        let mut kv = [0.0; N];
        for k in 0..N {
            kv[k] = v[self.nodes[k]];
        }
        let gv = mv(&self.g, &kv);
        for k in 0..N {
            let i = gv[k] + self.hist[k];
            self.i[k] = i;
            self.hist[k] = -gv[k] - ratio * i;
        }
        self.vb = kv;
    }
}

/// Shunt capacitances to ground at many buses (see the module docs).
#[derive(Debug, Clone)]
pub struct CBank {
    name: String,
    e1: Vec<Cg<1>>,
    e2: Vec<Cg<2>>,
    e3: Vec<Cg<3>>,
    ratio: f64,
}

impl CBank {
    /// An empty bank.
    pub fn new(name: &str) -> Self {
        Self {
            name: name.into(),
            e1: Vec::new(),
            e2: Vec::new(),
            e3: Vec::new(),
            ratio: 1.0,
        }
    }

    /// Adds capacitances (F, matrix `c`) from `nodes` to ground; 1 to 3 conductors.
    pub fn push(&mut self, name: &str, nodes: &[usize], c: &RMat) -> Result<(), EmtError> {
        let n = nodes.len();
        if c.n() != n || !(1..=3).contains(&n) {
            return Err(EmtError::bad(
                name,
                "1 to 3 conductors, with C of that order",
            ));
        }
        if (0..n).any(|a| (0..n).any(|b| !c.get(a, b).is_finite())) {
            return Err(EmtError::bad(name, "non-finite C"));
        }
        fn mk<const N: usize>(nodes: &[usize], c: &RMat) -> Cg<N> {
            Cg {
                nodes: std::array::from_fn(|k| nodes[k]),
                c: to_arr(c),
                g: [[0.0; N]; N],
                i: [0.0; N],
                vb: [0.0; N],
                hist: [0.0; N],
            }
        }
        match n {
            1 => self.e1.push(mk::<1>(nodes, c)),
            2 => self.e2.push(mk::<2>(nodes, c)),
            _ => self.e3.push(mk::<3>(nodes, c)),
        }
        Ok(())
    }

    /// Number of entries.
    pub fn len(&self) -> usize {
        self.e1.len() + self.e2.len() + self.e3.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

macro_rules! each_c {
    ($s:expr, $e:ident => $body:expr) => {{
        for $e in &$s.e1 {
            $body;
        }
        for $e in &$s.e2 {
            $body;
        }
        for $e in &$s.e3 {
            $body;
        }
    }};
}

macro_rules! each_c_mut {
    ($s:expr, $e:ident => $body:expr) => {{
        for $e in &mut $s.e1 {
            $body;
        }
        for $e in &mut $s.e2 {
            $body;
        }
        for $e in &mut $s.e3 {
            $body;
        }
    }};
}

fn c_set_step<const N: usize>(e: &mut Cg<N>, th: f64, h: f64, ratio: f64) {
    for a in 0..N {
        for b in 0..N {
            e.g[a][b] = e.c[a][b] / (th * h);
        }
    }
    e.refresh(ratio);
}

fn c_stamp<const N: usize>(e: &Cg<N>, g: &mut Triplets<f64>) {
    for a in 0..N {
        for b in 0..N {
            if e.g[a][b] != 0.0 {
                g.push(e.nodes[a], e.nodes[b], e.g[a][b]);
            }
        }
    }
}

fn c_phasor<const N: usize>(e: &mut Cg<N>, v: &[Complex64], w: f64, t: f64, ratio: f64) {
    let vb: [Complex64; N] = std::array::from_fn(|k| v[e.nodes[k]]);
    for p in 0..N {
        let ip: Complex64 = (0..N)
            .map(|q| Complex64::new(0.0, w * e.c[p][q]) * vb[q])
            .sum();
        e.vb[p] = instantaneous(vb[p], w, t);
        e.i[p] = instantaneous(ip, w, t);
    }
    e.refresh(ratio);
}

fn c_energy<const N: usize>(e: &Cg<N>) -> f64 {
    let cv = mv(&e.c, &e.vb);
    0.5 * (0..N).map(|k| e.vb[k] * cv[k]).sum::<f64>()
}

impl Component for CBank {
    fn name(&self) -> &str {
        &self.name
    }
    fn set_step(&mut self, h: f64, rule: Rule) -> Result<(), EmtError> {
        let th = rule.theta();
        let ratio = (1.0 - th) / th;
        self.ratio = ratio;
        each_c_mut!(self, e => c_set_step(e, th, h, ratio));
        Ok(())
    }
    fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        each_c!(self, e => c_stamp(e, g));
    }
    fn stamp_rhs(&self, _t: f64, rhs: &mut [f64]) {
        each_c!(self, e => for k in 0..e.nodes.len() {
            rhs[e.nodes[k]] -= e.hist[k];
        });
    }
    fn update(&mut self, _t: f64, v: &[f64]) {
        let r = self.ratio;
        self.e1.iter_mut().for_each(|e| e.update(v, r));
        self.e2.iter_mut().for_each(|e| e.update(v, r));
        self.e3.iter_mut().for_each(|e| e.update(v, r));
    }
    fn set_state_from_phasor(&mut self, v: &[Complex64], f: f64, t: f64) -> Result<(), EmtError> {
        let w = 2.0 * PI * f;
        let r = self.ratio;
        each_c_mut!(self, e => c_phasor(e, v, w, t, r));
        Ok(())
    }
    fn nodal_currents(&self, _v: &[f64], out: &mut Vec<(usize, f64)>) {
        each_c!(self, e => for k in 0..e.nodes.len() {
            out.push((e.nodes[k], e.i[k]));
        });
    }
    fn stored_energy(&self) -> f64 {
        let mut s = 0.0;
        each_c!(self, e => s += c_energy(e));
        s
    }
    impl_any!();
}
