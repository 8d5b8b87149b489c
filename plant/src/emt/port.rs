//! Companion models shared by every component: a multiport R-L, a multiport C and a
//! multiport conductance, each seen by the network through an incidence matrix `K`.
//!
//! A port set has `nb` branch quantities and touches `m` nodes. Its branch voltages are
//! `v_B = K v_N + e` (`K` is `nb x m`, `e` an optional series EMF), and the current it
//! draws out of node `j` is `(K^T i_B)_j`. With `K = [I, -I]` this is an ordinary set of
//! coupled branches between two conductor groups; a transformer's winding set uses
//! `K = A D^-1` (see [`super::transformer`]).
//!
//! Discretisation, theta rule (theta = 1/2 trapezoidal, theta = 1 backward Euler), step h:
//!
//! - R-L: `v_B = R i + L di/dt` gives `(L/h + theta R) i' = theta v_B' + (1-theta) v_B +
//!   (L/h - (1-theta) R) i`, i.e. `i' = G v_B' + I_h` with `A = (L/h + theta R)^-1`,
//!   `G = theta A`, `I_h = (1-theta) A v_B + A (L/h - (1-theta) R) i`.
//! - C: `i = C dv_B/dt` gives `i' = G v_B' + I_h` with `G = C/(theta h)`,
//!   `I_h = -G v_B - ((1-theta)/theta) i`.
//! - G: `i = G v_B`, no state.
//!
//! The nodal stamp is `K^T G K`; the right-hand side gets `-K^T (G e' + I_h)`. Everything
//! that does not depend on the new solution is computed in `update`/`refresh`, so a step
//! costs `m` additions in `stamp_rhs` and `O(nb m + nb^2)` in `update`.
//!
//! The common small cases have fixed-size forms with the same equations and no heap
//! indirection per step: [`Rl1Bank`] (one-branch R-L ports in an array, with optional
//! series EMF: two-winding transformer leakages, an inverter's filter), [`DiagC`]
//! (uncoupled capacitances), [`DiagGammaPort`] (inverse inductances to ground).

use crate::linalg::CMat;
use crate::sparse::Triplets;
use num_complex::Complex64;
use std::f64::consts::SQRT_2;

/// Largest number of branch quantities in one port set (stack scratch in the hot loop).
pub const MAX_BRANCHES: usize = 8;

/// Integration rule of the companion models.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rule {
    /// Trapezoidal (theta = 1/2): second order, A-stable, no numerical damping.
    Trapezoidal,
    /// Backward Euler (theta = 1): first order, L-stable; used for the two half steps
    /// after a discontinuity (critical damping adjustment).
    BackwardEuler,
}

impl Rule {
    /// The theta of the rule.
    pub fn theta(self) -> f64 {
        match self {
            Rule::Trapezoidal => 0.5,
            Rule::BackwardEuler => 1.0,
        }
    }
}

/// Instantaneous value of an RMS phasor at angular frequency `w` and time `t`:
/// `sqrt(2) Re(X e^{j w t})`.
pub fn instantaneous(x: Complex64, w: f64, t: f64) -> f64 {
    SQRT_2 * (x * Complex64::from_polar(1.0, w * t)).re
}

/// Inverse of a small real matrix (row-major, order n); `None` if singular.
pub fn real_inverse(a: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut c = CMat::zeros(n);
    for i in 0..n {
        for j in 0..n {
            c.set(i, j, Complex64::new(a[i * n + j], 0.0));
        }
    }
    let inv = c.inverse()?;
    let mut out = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            out[i * n + j] = inv.get(i, j).re;
        }
    }
    out.iter().all(|v| v.is_finite()).then_some(out)
}

/// `y = M x`, M row-major r x c.
fn matvec(m: &[f64], r: usize, c: usize, x: &[f64], y: &mut [f64]) {
    for i in 0..r {
        let row = &m[i * c..(i + 1) * c];
        y[i] = row.iter().zip(x).map(|(a, b)| a * b).sum();
    }
}

/// `K^T G K` (m x m) for K nb x m and G nb x nb.
fn congruence(k: &[f64], g: &[f64], nb: usize, m: usize) -> Vec<f64> {
    let mut gk = vec![0.0; nb * m];
    for i in 0..nb {
        for j in 0..m {
            gk[i * m + j] = (0..nb).map(|p| g[i * nb + p] * k[p * m + j]).sum();
        }
    }
    let mut out = vec![0.0; m * m];
    for a in 0..m {
        for b in 0..m {
            out[a * m + b] = (0..nb).map(|i| k[i * m + a] * gk[i * m + b]).sum();
        }
    }
    out
}

/// Stamps a dense m x m nodal block over `nodes` (node 0, ground, included: the engine
/// drops its row and column).
fn stamp_block(g: &mut Triplets<f64>, nodes: &[usize], block: &[f64]) {
    let m = nodes.len();
    for a in 0..m {
        for b in 0..m {
            let v = block[a * m + b];
            if v != 0.0 {
                g.push(nodes[a], nodes[b], v);
            }
        }
    }
}

/// Branch phasors `K V + E` of a port set from node phasors.
fn branch_phasors(
    k: &[f64],
    nb: usize,
    nodes: &[usize],
    v: &[Complex64],
    emf: Option<&[Complex64]>,
) -> Vec<Complex64> {
    let m = nodes.len();
    (0..nb)
        .map(|i| {
            let kv: Complex64 = (0..m).map(|j| v[nodes[j]] * k[i * m + j]).sum();
            kv + emf.map_or(Complex64::new(0.0, 0.0), |e| e[i])
        })
        .collect()
}

/// Builds the incidence `[I, -I]` of `n` branches from group `a` to group `b` (m = 2n).
pub fn series_incidence(n: usize) -> Vec<f64> {
    let m = 2 * n;
    let mut k = vec![0.0; n * m];
    for i in 0..n {
        k[i * m + i] = 1.0;
        k[i * m + n + i] = -1.0;
    }
    k
}

/// The nonzero entries of an incidence matrix by branch (ground columns dropped), for
/// the hot loops: branch `p`'s `(node, value)` pairs are `ent[start[p]..start[p + 1]]`,
/// so a branch voltage `(K v)_p` sums in a register (no store-to-load chain through an
/// accumulator array when several nodes feed one branch).
#[derive(Debug, Clone)]
struct SparseK {
    nb: usize,
    start: [u32; MAX_BRANCHES + 1],
    ent: Vec<(usize, f64)>,
}

impl SparseK {
    fn new(k: &[f64], nb: usize, nodes: &[usize]) -> Self {
        let m = nodes.len();
        let mut start = [0u32; MAX_BRANCHES + 1];
        let mut ent = Vec::new();
        for p in 0..nb {
            for j in 0..m {
                let v = k[p * m + j];
                if v != 0.0 && nodes[j] != GROUND_NODE {
                    ent.push((nodes[j], v));
                }
            }
            start[p + 1] = ent.len() as u32;
        }
        Self { nb, start, ent }
    }

    /// `kv[p] += (K v)_p` for every branch.
    #[inline(always)]
    fn gather_add(&self, v: &[f64], kv: &mut [f64; MAX_BRANCHES]) {
        for p in 0..self.nb {
            let mut a = kv[p];
            for &(n, k) in &self.ent[self.start[p] as usize..self.start[p + 1] as usize] {
                a += k * v[n];
            }
            kv[p] = a;
        }
    }

    /// `rhs -= K^T src`.
    #[inline(always)]
    fn scatter_sub(&self, src: &[f64], rhs: &mut [f64]) {
        for p in 0..self.nb {
            let s = src[p];
            for &(n, k) in &self.ent[self.start[p] as usize..self.start[p + 1] as usize] {
                rhs[n] -= k * s;
            }
        }
    }
}

const GROUND_NODE: usize = 0;

/// `y = M x` for a small square M (order n), unrolled for the usual orders.
#[inline(always)]
fn sq_matvec(m: &[f64], n: usize, x: &[f64], y: &mut [f64]) {
    match n {
        1 => y[0] = m[0] * x[0],
        2 => {
            y[0] = m[0] * x[0] + m[1] * x[1];
            y[1] = m[2] * x[0] + m[3] * x[1];
        }
        3 => {
            y[0] = m[0] * x[0] + m[1] * x[1] + m[2] * x[2];
            y[1] = m[3] * x[0] + m[4] * x[1] + m[5] * x[2];
            y[2] = m[6] * x[0] + m[7] * x[1] + m[8] * x[2];
        }
        _ => matvec(m, n, n, x, y),
    }
}

/// A multiport R-L with optional series EMF (see the module docs).
///
/// What a step reads and writes lives in one allocation, `hot`:
/// `[G (nb x nb) | H2 (nb x nb) | i | vb | e' | I_h | G e' + I_h]` (one pointer, few
/// cache lines per port).
#[derive(Debug, Clone)]
pub struct RlPort {
    nb: usize,
    nodes: Vec<usize>,
    k: Vec<f64>,
    ks: SparseK,
    r: Vec<f64>,
    l: Vec<f64>,
    /// `(1 - theta) / theta`: `H1 = ratio G`.
    ratio: f64,
    gn: Vec<f64>,
    has_emf: bool,
    hot: Vec<f64>,
}

/// Offsets in [`RlPort`]'s `hot` for `nb` branches: (H2, i, vb, e', I_h, source, len).
#[inline(always)]
fn rl_layout(nb: usize) -> [usize; 7] {
    let h2 = nb * nb;
    let i = 2 * nb * nb;
    [
        h2,
        i,
        i + nb,
        i + 2 * nb,
        i + 3 * nb,
        i + 4 * nb,
        i + 5 * nb,
    ]
}

impl RlPort {
    /// A port set over `nodes` with incidence `k` (nb x m, row-major) and R, L (nb x nb).
    /// Returns `None` when the sizes disagree or `nb > MAX_BRANCHES`.
    pub fn new(nodes: Vec<usize>, k: Vec<f64>, r: Vec<f64>, l: Vec<f64>) -> Option<Self> {
        let m = nodes.len();
        if m == 0 || (k.len() / m) * m != k.len() {
            return None;
        }
        let nb = k.len() / m;
        if nb == 0 || nb > MAX_BRANCHES || r.len() != nb * nb || l.len() != nb * nb {
            return None;
        }
        if r.iter().chain(&l).any(|v| !v.is_finite()) {
            return None;
        }
        let ks = SparseK::new(&k, nb, &nodes);
        Some(Self {
            nb,
            ks,
            nodes,
            k,
            r,
            l,
            ratio: 1.0,
            gn: vec![0.0; m * m],
            has_emf: false,
            hot: vec![0.0; rl_layout(nb)[6]],
        })
    }

    /// Number of branch quantities.
    pub fn nb(&self) -> usize {
        self.nb
    }

    /// Nodes touched.
    pub fn nodes(&self) -> &[usize] {
        &self.nodes
    }

    /// Recomputes the companion coefficients for step `h` and `rule`; `None` when
    /// `L/h + theta R` is singular.
    pub fn set_step(&mut self, h: f64, rule: Rule) -> Option<()> {
        let nb = self.nb;
        let th = rule.theta();
        let m: Vec<f64> = (0..nb * nb)
            .map(|p| self.l[p] / h + th * self.r[p])
            .collect();
        let a = real_inverse(&m, nb)?;
        let b: Vec<f64> = (0..nb * nb)
            .map(|p| self.l[p] / h - (1.0 - th) * self.r[p])
            .collect();
        let o = rl_layout(nb);
        for p in 0..nb * nb {
            self.hot[p] = th * a[p];
            self.hot[o[0] + p] = (0..nb)
                .map(|q| a[(p / nb) * nb + q] * b[q * nb + p % nb])
                .sum();
        }
        self.ratio = (1.0 - th) / th;
        self.gn = congruence(&self.k, &self.hot[..nb * nb], nb, self.nodes.len());
        self.refresh();
        Some(())
    }

    /// Recomputes the history source from the stored state and `emf_next`.
    pub fn refresh(&mut self) {
        let nb = self.nb;
        let o = rl_layout(nb);
        let mut gv = [0.0; MAX_BRANCHES];
        let vb: [f64; MAX_BRANCHES] =
            std::array::from_fn(|p| if p < nb { self.hot[o[2] + p] } else { 0.0 });
        sq_matvec(&self.hot[..nb * nb], nb, &vb[..nb], &mut gv[..nb]);
        self.finish(&gv);
    }

    /// History from `G vb` (already computed) and the currents, then the source.
    #[inline(always)]
    fn finish(&mut self, gvb: &[f64; MAX_BRANCHES]) {
        let nb = self.nb;
        let o = rl_layout(nb);
        let (mats, vecs) = self.hot.split_at_mut(o[1]);
        let (g, h2) = mats.split_at(nb * nb);
        let (i, rest) = vecs.split_at_mut(nb);
        let (_vb, rest) = rest.split_at_mut(nb);
        let (e, rest) = rest.split_at_mut(nb);
        let (hist, src) = rest.split_at_mut(nb);
        let mut t = [0.0; MAX_BRANCHES];
        sq_matvec(h2, nb, i, &mut t[..nb]);
        for p in 0..nb {
            hist[p] = self.ratio * gvb[p] + t[p];
        }
        if self.has_emf {
            sq_matvec(g, nb, e, &mut t[..nb]);
            for p in 0..nb {
                src[p] = hist[p] + t[p];
            }
        }
    }

    fn store_emf(&mut self, e: &[f64]) {
        let o = rl_layout(self.nb);
        let dst = &mut self.hot[o[3]..o[3] + self.nb];
        dst.copy_from_slice(e);
        self.has_emf = dst.iter().any(|&x| x != 0.0);
    }

    /// Sets the EMF of the coming step: the source `G e' + I_h` (the history `I_h`
    /// depends on the state only and is already current).
    pub fn set_emf(&mut self, e: &[f64]) {
        self.store_emf(e);
        if self.has_emf {
            let nb = self.nb;
            let o = rl_layout(nb);
            let mut t = [0.0; MAX_BRANCHES];
            sq_matvec(
                &self.hot[..nb * nb],
                nb,
                &self.hot[o[3]..o[3] + nb],
                &mut t[..nb],
            );
            for p in 0..nb {
                self.hot[o[5] + p] = self.hot[o[4] + p] + t[p];
            }
        }
    }

    /// Nodal conductance stamp.
    pub fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        stamp_block(g, &self.nodes, &self.gn);
    }

    /// History current stamp: `rhs -= K^T (G e' + I_h)`.
    #[inline]
    pub fn stamp_rhs(&self, rhs: &mut [f64]) {
        let o = rl_layout(self.nb);
        let at = if self.has_emf { o[5] } else { o[4] };
        self.ks.scatter_sub(&self.hot[at..at + self.nb], rhs);
    }

    /// New state from the solution `v`; the history is refreshed with the same EMF.
    #[inline]
    pub fn update(&mut self, v: &[f64]) {
        let mut gkv = [0.0; MAX_BRANCHES];
        self.advance_state(v, &mut gkv);
        self.finish(&gkv);
    }

    /// New state from the solution `v`, then the EMF of the coming step `e`.
    pub fn update_with_emf(&mut self, v: &[f64], e: &[f64]) {
        let mut gkv = [0.0; MAX_BRANCHES];
        self.advance_state(v, &mut gkv);
        self.store_emf(e);
        self.finish(&gkv);
    }

    /// `vb = K v + e`, `i = G vb + I_h`; leaves `G vb` in `gkv`.
    #[inline(always)]
    fn advance_state(&mut self, v: &[f64], gkv: &mut [f64; MAX_BRANCHES]) {
        let nb = self.nb;
        let o = rl_layout(nb);
        let mut kv = [0.0; MAX_BRANCHES];
        if self.has_emf {
            kv[..nb].copy_from_slice(&self.hot[o[3]..o[3] + nb]);
        }
        self.ks.gather_add(v, &mut kv);
        let (mats, vecs) = self.hot.split_at_mut(o[1]);
        sq_matvec(&mats[..nb * nb], nb, &kv[..nb], &mut gkv[..nb]);
        let (i, rest) = vecs.split_at_mut(nb);
        let (vb, rest) = rest.split_at_mut(nb);
        let hist = &rest[nb..2 * nb];
        for p in 0..nb {
            i[p] = gkv[p] + hist[p];
            vb[p] = kv[p];
        }
    }

    /// Sets the state to the sinusoidal steady state of node phasors `v` (RMS, indexed
    /// by node) and EMF phasors `emf`, at angular frequency `w` and time `t`; returns the
    /// branch current phasors. `emf_next` is left to the caller.
    pub fn set_phasor_state(
        &mut self,
        v: &[Complex64],
        emf: Option<&[Complex64]>,
        w: f64,
        t: f64,
    ) -> Option<Vec<Complex64>> {
        let nb = self.nb;
        let vb = branch_phasors(&self.k, nb, &self.nodes, v, emf);
        let mut z = CMat::zeros(nb);
        for a in 0..nb {
            for b in 0..nb {
                z.set(
                    a,
                    b,
                    Complex64::new(self.r[a * nb + b], w * self.l[a * nb + b]),
                );
            }
        }
        let ib = z.inverse()?.mul_vec(&vb);
        let o = rl_layout(nb);
        for p in 0..nb {
            self.hot[o[2] + p] = instantaneous(vb[p], w, t);
            self.hot[o[1] + p] = instantaneous(ib[p], w, t);
        }
        self.refresh();
        Some(ib)
    }

    /// Sets branch currents and voltages directly.
    pub fn set_state(&mut self, i: &[f64], vb: &[f64]) {
        let (nb, o) = (self.nb, rl_layout(self.nb));
        self.hot[o[1]..o[1] + nb].copy_from_slice(i);
        self.hot[o[2]..o[2] + nb].copy_from_slice(vb);
        self.refresh();
    }

    /// `i^T M i` for a stored nb x nb matrix `M`.
    fn quadratic(&self, m: &[f64]) -> f64 {
        let nb = self.nb;
        let i = self.currents();
        let mut e = 0.0;
        for a in 0..nb {
            for b in 0..nb {
                e += i[a] * m[a * nb + b] * i[b];
            }
        }
        e
    }

    /// Magnetic energy `i^T L i / 2`, J.
    pub fn energy(&self) -> f64 {
        0.5 * self.quadratic(&self.l)
    }

    /// Power dissipated in R, `i^T R i`, W.
    pub fn loss(&self) -> f64 {
        self.quadratic(&self.r)
    }

    /// Appends (node, current drawn out of the node) for every node.
    pub fn nodal_currents(&self, out: &mut Vec<(usize, f64)>) {
        let m = self.nodes.len();
        let i = self.currents();
        for j in 0..m {
            let c: f64 = (0..self.nb).map(|p| self.k[p * m + j] * i[p]).sum();
            out.push((self.nodes[j], c));
        }
    }

    /// Branch currents.
    pub fn currents(&self) -> &[f64] {
        let o = rl_layout(self.nb);
        &self.hot[o[1]..o[1] + self.nb]
    }

    /// Branch voltages (with the EMF) at the last solution.
    pub fn branch_voltages(&self) -> &[f64] {
        let o = rl_layout(self.nb);
        &self.hot[o[2]..o[2] + self.nb]
    }
}

/// A multiport capacitance (see the module docs).
#[derive(Debug, Clone)]
pub struct CPort {
    nb: usize,
    nodes: Vec<usize>,
    k: Vec<f64>,
    ks: SparseK,
    c: Vec<f64>,
    g: Vec<f64>,
    gn: Vec<f64>,
    ratio: f64,
    i: Vec<f64>,
    vb: Vec<f64>,
    hist: Vec<f64>,
}

impl CPort {
    /// A capacitance port set over `nodes` with incidence `k` and C (nb x nb), F.
    pub fn new(nodes: Vec<usize>, k: Vec<f64>, c: Vec<f64>) -> Option<Self> {
        let m = nodes.len();
        if m == 0 || (k.len() / m) * m != k.len() {
            return None;
        }
        let nb = k.len() / m;
        if nb == 0 || nb > MAX_BRANCHES || c.len() != nb * nb || c.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let ks = SparseK::new(&k, nb, &nodes);
        Some(Self {
            nb,
            ks,
            nodes,
            k,
            c,
            g: vec![0.0; nb * nb],
            gn: vec![0.0; m * m],
            ratio: 1.0,
            i: vec![0.0; nb],
            vb: vec![0.0; nb],
            hist: vec![0.0; nb],
        })
    }

    /// Companion coefficients for step `h` and `rule`.
    pub fn set_step(&mut self, h: f64, rule: Rule) {
        let th = rule.theta();
        for p in 0..self.nb * self.nb {
            self.g[p] = self.c[p] / (th * h);
        }
        self.ratio = (1.0 - th) / th;
        self.gn = congruence(&self.k, &self.g, self.nb, self.nodes.len());
        self.refresh();
    }

    fn refresh(&mut self) {
        let nb = self.nb;
        let mut gv = [0.0; MAX_BRANCHES];
        sq_matvec(&self.g, nb, &self.vb, &mut gv[..nb]);
        for p in 0..nb {
            self.hist[p] = -gv[p] - self.ratio * self.i[p];
        }
    }

    /// Nodal conductance stamp.
    pub fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        stamp_block(g, &self.nodes, &self.gn);
    }

    /// History current stamp: `rhs -= K^T I_h`.
    #[inline]
    pub fn stamp_rhs(&self, rhs: &mut [f64]) {
        self.ks.scatter_sub(&self.hist, rhs);
    }

    /// New state from the solution `v`: `i = G vb' + I_h`, then
    /// `I_h' = -G vb' - ((1-theta)/theta) i`.
    #[inline]
    pub fn update(&mut self, v: &[f64]) {
        let nb = self.nb;
        let mut kv = [0.0; MAX_BRANCHES];
        self.ks.gather_add(v, &mut kv);
        let mut gv = [0.0; MAX_BRANCHES];
        sq_matvec(&self.g, nb, &kv[..nb], &mut gv[..nb]);
        for p in 0..nb {
            let i = gv[p] + self.hist[p];
            self.i[p] = i;
            self.vb[p] = kv[p];
            self.hist[p] = -gv[p] - self.ratio * i;
        }
    }

    /// Sinusoidal steady state of node phasors `v` at `w`, time `t`.
    pub fn set_phasor_state(&mut self, v: &[Complex64], w: f64, t: f64) {
        let nb = self.nb;
        let vb = branch_phasors(&self.k, nb, &self.nodes, v, None);
        for p in 0..nb {
            let ip: Complex64 = (0..nb)
                .map(|q| Complex64::new(0.0, w * self.c[p * nb + q]) * vb[q])
                .sum();
            self.vb[p] = instantaneous(vb[p], w, t);
            self.i[p] = instantaneous(ip, w, t);
        }
        self.refresh();
    }

    /// Electric energy `v^T C v / 2`, J.
    pub fn energy(&self) -> f64 {
        let nb = self.nb;
        let mut e = 0.0;
        for a in 0..nb {
            for b in 0..nb {
                e += self.vb[a] * self.c[a * nb + b] * self.vb[b];
            }
        }
        0.5 * e
    }

    /// Appends (node, current drawn out of the node).
    pub fn nodal_currents(&self, out: &mut Vec<(usize, f64)>) {
        let m = self.nodes.len();
        for j in 0..m {
            let c: f64 = (0..self.nb).map(|p| self.k[p * m + j] * self.i[p]).sum();
            out.push((self.nodes[j], c));
        }
    }

    /// Branch currents.
    pub fn currents(&self) -> &[f64] {
        &self.i
    }

    /// Branch voltages.
    pub fn branch_voltages(&self) -> &[f64] {
        &self.vb
    }
}

/// A multiport conductance `i_B = G K v` (no state).
#[derive(Debug, Clone)]
pub struct GPort {
    nb: usize,
    nodes: Vec<usize>,
    k: Vec<f64>,
    g: Vec<f64>,
    gn: Vec<f64>,
}

impl GPort {
    /// A conductance port set over `nodes` with incidence `k` and G (nb x nb), S.
    pub fn new(nodes: Vec<usize>, k: Vec<f64>, g: Vec<f64>) -> Option<Self> {
        let m = nodes.len();
        if m == 0 || (k.len() / m) * m != k.len() {
            return None;
        }
        let nb = k.len() / m;
        if nb == 0 || nb > MAX_BRANCHES || g.len() != nb * nb || g.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let gn = congruence(&k, &g, nb, m);
        Some(Self {
            nb,
            nodes,
            k,
            g,
            gn,
        })
    }

    /// Replaces the conductance matrix (a switch operating).
    pub fn set_g(&mut self, g: &[f64]) {
        self.g.copy_from_slice(g);
        self.gn = congruence(&self.k, &self.g, self.nb, self.nodes.len());
    }

    /// Nodal conductance stamp.
    pub fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        stamp_block(g, &self.nodes, &self.gn);
    }

    /// Branch currents at node voltages `v`.
    pub fn branch_currents(&self, v: &[f64], out: &mut [f64]) {
        let m = self.nodes.len();
        let mut kv = [0.0; MAX_BRANCHES];
        for p in 0..self.nb {
            kv[p] = (0..m).map(|j| self.k[p * m + j] * v[self.nodes[j]]).sum();
        }
        matvec(&self.g, self.nb, self.nb, &kv[..self.nb], out);
    }

    /// Appends (node, current drawn out of the node) at node voltages `v`.
    pub fn nodal_currents(&self, v: &[f64], out: &mut Vec<(usize, f64)>) {
        let m = self.nodes.len();
        for a in 0..m {
            let c: f64 = (0..m).map(|b| self.gn[a * m + b] * v[self.nodes[b]]).sum();
            out.push((self.nodes[a], c));
        }
    }

    /// Power dissipated at node voltages `v`, W.
    pub fn loss(&self, v: &[f64]) -> f64 {
        let m = self.nodes.len();
        let mut p = 0.0;
        for a in 0..m {
            for b in 0..m {
                p += v[self.nodes[a]] * self.gn[a * m + b] * v[self.nodes[b]];
            }
        }
        p
    }

    /// Number of branches.
    pub fn nb(&self) -> usize {
        self.nb
    }
}

/// Inverse inductances to ground, `i_k = gamma_k int v_k dt` (theta rule: `i' = G v' + I_h`,
/// `G = theta h gamma`, `I_h = i + ((1 - theta)/theta) G v`); one pass over plain arrays, e.g.
/// a transformer's anti-floating susceptances at all its terminals.
#[derive(Debug, Clone)]
pub struct DiagGammaPort {
    e: Vec<DiagGamma1>,
    ratio: f64,
}

/// One branch of a [`DiagGammaPort`], its data together (one record per branch).
#[derive(Debug, Clone)]
struct DiagGamma1 {
    node: usize,
    gamma: f64,
    g: f64,
    i: f64,
    vb: f64,
    hist: f64,
}

impl DiagGammaPort {
    /// Branches from `nodes[k]` to ground with inverse inductance `gamma[k]` (1/H);
    /// `None` when the lengths differ or a value is not finite.
    pub fn new(nodes: Vec<usize>, gamma: Vec<f64>) -> Option<Self> {
        let n = nodes.len();
        if n == 0 || gamma.len() != n || gamma.iter().any(|g| !g.is_finite()) {
            return None;
        }
        Some(Self {
            e: nodes
                .iter()
                .zip(&gamma)
                .map(|(&node, &gamma)| DiagGamma1 {
                    node,
                    gamma,
                    g: 0.0,
                    i: 0.0,
                    vb: 0.0,
                    hist: 0.0,
                })
                .collect(),
            ratio: 1.0,
        })
    }

    /// Companion coefficients for step `h` and `rule`.
    pub fn set_step(&mut self, h: f64, rule: Rule) {
        let th = rule.theta();
        self.ratio = (1.0 - th) / th;
        for e in &mut self.e {
            e.g = th * h * e.gamma;
            e.hist = e.i + self.ratio * e.g * e.vb;
        }
    }

    /// Nodal conductance stamp.
    pub fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        for e in &self.e {
            g.push(e.node, e.node, e.g);
        }
    }

    /// History current stamp.
    #[inline]
    pub fn stamp_rhs(&self, rhs: &mut [f64]) {
        for e in &self.e {
            rhs[e.node] -= e.hist;
        }
    }

    /// New state from the solution `v`.
    #[inline]
    pub fn update(&mut self, v: &[f64]) {
        let ratio = self.ratio;
        for e in &mut self.e {
            let vk = v[e.node];
            let gv = e.g * vk;
            let i = gv + e.hist;
            e.i = i;
            e.vb = vk;
            e.hist = i + ratio * gv;
        }
    }

    /// Sinusoidal steady state of node phasors `v` at `w`, time `t`.
    pub fn set_phasor_state(&mut self, v: &[Complex64], w: f64, t: f64) {
        for e in &mut self.e {
            let vp = v[e.node];
            let ip = vp * e.gamma / Complex64::new(0.0, w);
            e.vb = instantaneous(vp, w, t);
            e.i = instantaneous(ip, w, t);
            e.hist = e.i + self.ratio * e.g * e.vb;
        }
    }

    /// Appends (node, current drawn out of the node).
    pub fn nodal_currents(&self, out: &mut Vec<(usize, f64)>) {
        for e in &self.e {
            out.push((e.node, e.i));
        }
    }

    /// Magnetic energy `sum i_k^2 / (2 gamma_k)`, J.
    pub fn energy(&self) -> f64 {
        self.e
            .iter()
            .map(|e| {
                if e.gamma > 0.0 {
                    0.5 * e.i * e.i / e.gamma
                } else {
                    0.0
                }
            })
            .sum()
    }
}

/// Up to four uncoupled capacitances `C_k` between nodes `a[k]` and `b[k]` (a wye
/// filter capacitor, a capacitor bank): the equations of [`CPort`] with a diagonal C, in
/// fixed arrays inside the element.
#[derive(Debug, Clone)]
pub struct DiagC {
    n: usize,
    a: [usize; 4],
    b: [usize; 4],
    c: [f64; 4],
    g: [f64; 4],
    ratio: f64,
    i: [f64; 4],
    vb: [f64; 4],
    hist: [f64; 4],
}

impl DiagC {
    /// Capacitances `c[k]` (F) between `a[k]` and `b[k]`; `None` unless 1 to 4 finite,
    /// non-negative values with matching node lists.
    pub fn new(a: &[usize], b: &[usize], c: &[f64]) -> Option<Self> {
        let n = c.len();
        if n == 0 || n > 4 || a.len() != n || b.len() != n {
            return None;
        }
        if c.iter().any(|x| !(x.is_finite() && *x >= 0.0)) {
            return None;
        }
        let mut d = Self {
            n,
            a: [GROUND_NODE; 4],
            b: [GROUND_NODE; 4],
            c: [0.0; 4],
            g: [0.0; 4],
            ratio: 1.0,
            i: [0.0; 4],
            vb: [0.0; 4],
            hist: [0.0; 4],
        };
        d.a[..n].copy_from_slice(a);
        d.b[..n].copy_from_slice(b);
        d.c[..n].copy_from_slice(c);
        Some(d)
    }

    fn refresh(&mut self) {
        for k in 0..self.n {
            self.hist[k] = -self.g[k] * self.vb[k] - self.ratio * self.i[k];
        }
    }

    /// Companion coefficients for step `h` and `rule`.
    pub fn set_step(&mut self, h: f64, rule: Rule) {
        let th = rule.theta();
        for k in 0..self.n {
            self.g[k] = self.c[k] / (th * h);
        }
        self.ratio = (1.0 - th) / th;
        self.refresh();
    }

    /// Nodal conductance stamp.
    pub fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        for k in 0..self.n {
            let x = self.g[k];
            if x != 0.0 {
                g.push(self.a[k], self.a[k], x);
                g.push(self.b[k], self.b[k], x);
                g.push(self.a[k], self.b[k], -x);
                g.push(self.b[k], self.a[k], -x);
            }
        }
    }

    /// History stamp.
    #[inline]
    pub fn stamp_rhs(&self, rhs: &mut [f64]) {
        for k in 0..self.n {
            rhs[self.a[k]] -= self.hist[k];
            // Capacitors to ground: no write there (see `Rl1Bank::stamp_rhs`).
            if self.b[k] != GROUND_NODE {
                rhs[self.b[k]] += self.hist[k];
            }
        }
    }

    /// New state from the node voltages `v`.
    #[inline]
    pub fn update(&mut self, v: &[f64]) {
        for k in 0..self.n {
            let vb = v[self.a[k]] - v[self.b[k]];
            let gv = self.g[k] * vb;
            let i = gv + self.hist[k];
            self.i[k] = i;
            self.vb[k] = vb;
            self.hist[k] = -gv - self.ratio * i;
        }
    }

    /// Sinusoidal steady state of node phasors `v` at `w` (rad/s), time `t`.
    pub fn set_phasor_state(&mut self, v: &[Complex64], w: f64, t: f64) {
        let j = Complex64::new(0.0, 1.0);
        for k in 0..self.n {
            let vb = v[self.a[k]] - v[self.b[k]];
            self.vb[k] = instantaneous(vb, w, t);
            self.i[k] = instantaneous(j * w * self.c[k] * vb, w, t);
        }
        self.refresh();
    }

    /// Electric energy `sum C v^2 / 2`, J.
    pub fn energy(&self) -> f64 {
        (0..self.n)
            .map(|k| 0.5 * self.c[k] * self.vb[k] * self.vb[k])
            .sum()
    }

    /// Appends (node, current drawn out of the node).
    pub fn nodal_currents(&self, out: &mut Vec<(usize, f64)>) {
        for k in 0..self.n {
            out.push((self.a[k], self.i[k]));
            out.push((self.b[k], -self.i[k]));
        }
    }

    /// Branch currents (a -> b), A.
    pub fn currents(&self) -> &[f64] {
        &self.i[..self.n]
    }

    /// Branch voltages `v_a - v_b`, V.
    pub fn branch_voltages(&self) -> &[f64] {
        &self.vb[..self.n]
    }
}

/// One branch of an [`Rl1Bank`].
#[derive(Debug, Clone)]
struct Rl1 {
    n: [usize; 4],
    k: [f64; 4],
    r: f64,
    l: f64,
    g: f64,
    h2: f64,
    i: f64,
    vb: f64,
    hist: f64,
    /// Series EMF of the coming step, V, and the source `G e + I_h` it gives.
    e: f64,
    src: f64,
}

impl Rl1 {
    #[inline(always)]
    fn refresh(&mut self, ratio: f64) {
        self.hist = ratio * self.g * self.vb + self.h2 * self.i;
        self.src = self.hist + self.g * self.e;
    }
}

/// Many one-branch R-L ports in one array (a two-winding transformer's phase
/// leakages: one branch, four nodes each; an inverter's three filter inductors with
/// their leg EMFs): the equations of [`RlPort`] with scalars, no heap indirection per
/// branch.
#[derive(Debug, Clone, Default)]
pub struct Rl1Bank {
    e: Vec<Rl1>,
    ratio: f64,
}

impl Rl1Bank {
    /// Adds a branch over `nodes` (at most four) with incidence `k` (one value per node),
    /// R (ohm) and L (H); returns its index, `None` for bad sizes or values.
    pub fn push(&mut self, nodes: &[usize], k: &[f64], r: f64, l: f64) -> Option<usize> {
        if nodes.len() > 4 || k.len() != nodes.len() || !(r.is_finite() && l.is_finite()) {
            return None;
        }
        let mut e = Rl1 {
            n: [GROUND_NODE; 4],
            k: [0.0; 4],
            r,
            l,
            g: 0.0,
            h2: 0.0,
            i: 0.0,
            vb: 0.0,
            hist: 0.0,
            e: 0.0,
            src: 0.0,
        };
        for (j, (&n, &kj)) in nodes.iter().zip(k).enumerate() {
            // The ground's voltage is 0 and its row is dropped: no entry needed.
            if n != GROUND_NODE {
                e.n[j] = n;
                e.k[j] = kj;
            }
        }
        self.e.push(e);
        Some(self.e.len() - 1)
    }

    /// Companion coefficients; `None` when some `L/h + theta R` is zero.
    pub fn set_step(&mut self, h: f64, rule: Rule) -> Option<()> {
        let th = rule.theta();
        self.ratio = (1.0 - th) / th;
        for e in &mut self.e {
            let m = e.l / h + th * e.r;
            if m == 0.0 || !m.is_finite() {
                return None;
            }
            e.g = th / m;
            e.h2 = (e.l / h - (1.0 - th) * e.r) / m;
            e.refresh(self.ratio);
        }
        Some(())
    }

    /// Sets the series EMFs of the coming step (one per branch, in order), V.
    pub fn set_emf(&mut self, emf: &[f64]) {
        for (e, &x) in self.e.iter_mut().zip(emf) {
            e.e = x;
            e.src = e.hist + e.g * x;
        }
    }

    /// Nodal conductance stamps.
    pub fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        for e in &self.e {
            for a in 0..4 {
                for b in 0..4 {
                    let x = e.k[a] * e.g * e.k[b];
                    if x != 0.0 {
                        g.push(e.n[a], e.n[b], x);
                    }
                }
            }
        }
    }

    /// Source stamps `rhs -= k (G e + I_h)`.
    #[inline]
    pub fn stamp_rhs(&self, rhs: &mut [f64]) {
        for e in &self.e {
            for j in 0..4 {
                // Unused slots are the ground's (k = 0): no write there, which would
                // chain the stores of every branch through one entry.
                if e.n[j] != GROUND_NODE {
                    rhs[e.n[j]] -= e.k[j] * e.src;
                }
            }
        }
    }

    /// New states from the node voltages `v`.
    #[inline]
    pub fn update(&mut self, v: &[f64]) {
        let ratio = self.ratio;
        for e in &mut self.e {
            let kv = e.e
                + e.k[0] * v[e.n[0]]
                + e.k[1] * v[e.n[1]]
                + e.k[2] * v[e.n[2]]
                + e.k[3] * v[e.n[3]];
            let gkv = e.g * kv;
            let i = gkv + e.hist;
            e.i = i;
            e.vb = kv;
            e.hist = ratio * gkv + e.h2 * i;
            e.src = e.hist + e.g * e.e;
        }
    }

    /// Sinusoidal steady state of node phasors `v` and EMF phasors `emf` (one per
    /// branch) at `w` (rad/s), time `t`; `None` when some impedance is zero. The EMF of
    /// the coming step is left to the caller.
    pub fn set_phasor_state(
        &mut self,
        v: &[Complex64],
        emf: Option<&[Complex64]>,
        w: f64,
        t: f64,
    ) -> Option<()> {
        for (b, e) in self.e.iter_mut().enumerate() {
            let e0 = emf.map_or(Complex64::new(0.0, 0.0), |x| x[b]);
            let vb: Complex64 = e0 + (0..4).map(|j| v[e.n[j]] * e.k[j]).sum::<Complex64>();
            let z = Complex64::new(e.r, w * e.l);
            if z.norm() == 0.0 {
                return None;
            }
            e.vb = instantaneous(vb, w, t);
            e.i = instantaneous(vb / z, w, t);
            e.refresh(self.ratio);
        }
        Some(())
    }

    /// Appends (node, current drawn out of the node).
    pub fn nodal_currents(&self, out: &mut Vec<(usize, f64)>) {
        for e in &self.e {
            for j in 0..4 {
                if e.k[j] != 0.0 {
                    out.push((e.n[j], e.k[j] * e.i));
                }
            }
        }
    }

    /// Magnetic energy, J.
    pub fn energy(&self) -> f64 {
        self.e.iter().map(|e| 0.5 * e.l * e.i * e.i).sum()
    }

    /// Power dissipated in R, W.
    pub fn loss(&self) -> f64 {
        self.e.iter().map(|e| e.r * e.i * e.i).sum()
    }

    /// Current of branch `index` (a slice of one).
    pub fn current(&self, index: usize) -> &[f64] {
        std::slice::from_ref(&self.e[index].i)
    }
}

/// Any of the port kinds.
#[derive(Debug, Clone)]
pub enum AnyPort {
    /// R-L.
    Rl(RlPort),
    /// One-branch R-L ports in an array.
    Rl1(Rl1Bank),
    /// C.
    C(CPort),
    /// G.
    G(GPort),
    /// Diagonal inverse inductances to ground.
    DiagGamma(DiagGammaPort),
}

/// A list of ports acting as one component (no EMFs).
#[derive(Debug, Clone, Default)]
pub struct PortSet {
    /// The ports.
    pub ports: Vec<AnyPort>,
}

impl PortSet {
    /// Companion coefficients for all ports; `None` if an R-L port is singular.
    pub fn set_step(&mut self, h: f64, rule: Rule) -> Option<()> {
        for p in &mut self.ports {
            match p {
                AnyPort::Rl(x) => x.set_step(h, rule)?,
                AnyPort::Rl1(x) => x.set_step(h, rule)?,
                AnyPort::C(x) => x.set_step(h, rule),
                AnyPort::DiagGamma(x) => x.set_step(h, rule),
                AnyPort::G(_) => {}
            }
        }
        Some(())
    }

    /// Conductance stamps.
    pub fn stamp_matrix(&self, g: &mut Triplets<f64>) {
        for p in &self.ports {
            match p {
                AnyPort::Rl(x) => x.stamp_matrix(g),
                AnyPort::Rl1(x) => x.stamp_matrix(g),
                AnyPort::C(x) => x.stamp_matrix(g),
                AnyPort::G(x) => x.stamp_matrix(g),
                AnyPort::DiagGamma(x) => x.stamp_matrix(g),
            }
        }
    }

    /// History stamps.
    #[inline]
    pub fn stamp_rhs(&self, rhs: &mut [f64]) {
        for p in &self.ports {
            match p {
                AnyPort::Rl(x) => x.stamp_rhs(rhs),
                AnyPort::Rl1(x) => x.stamp_rhs(rhs),
                AnyPort::C(x) => x.stamp_rhs(rhs),
                AnyPort::DiagGamma(x) => x.stamp_rhs(rhs),
                AnyPort::G(_) => {}
            }
        }
    }

    /// State updates.
    pub fn update(&mut self, v: &[f64]) {
        for p in &mut self.ports {
            match p {
                AnyPort::Rl(x) => x.update(v),
                AnyPort::Rl1(x) => x.update(v),
                AnyPort::C(x) => x.update(v),
                AnyPort::DiagGamma(x) => x.update(v),
                AnyPort::G(_) => {}
            }
        }
    }

    /// Sinusoidal steady state of node phasors `v`; `None` if an impedance is singular.
    pub fn set_phasor_state(&mut self, v: &[Complex64], w: f64, t: f64) -> Option<()> {
        for p in &mut self.ports {
            match p {
                AnyPort::Rl(x) => {
                    x.set_phasor_state(v, None, w, t)?;
                }
                AnyPort::Rl1(x) => x.set_phasor_state(v, None, w, t)?,
                AnyPort::C(x) => x.set_phasor_state(v, w, t),
                AnyPort::DiagGamma(x) => x.set_phasor_state(v, w, t),
                AnyPort::G(_) => {}
            }
        }
        Some(())
    }

    /// (node, current drawn out of it) of every port.
    pub fn nodal_currents(&self, v: &[f64], out: &mut Vec<(usize, f64)>) {
        for p in &self.ports {
            match p {
                AnyPort::Rl(x) => x.nodal_currents(out),
                AnyPort::Rl1(x) => x.nodal_currents(out),
                AnyPort::C(x) => x.nodal_currents(out),
                AnyPort::G(x) => x.nodal_currents(v, out),
                AnyPort::DiagGamma(x) => x.nodal_currents(out),
            }
        }
    }

    /// Stored energy, J.
    pub fn energy(&self) -> f64 {
        self.ports
            .iter()
            .map(|p| match p {
                AnyPort::Rl(x) => x.energy(),
                AnyPort::Rl1(x) => x.energy(),
                AnyPort::C(x) => x.energy(),
                AnyPort::DiagGamma(x) => x.energy(),
                AnyPort::G(_) => 0.0,
            })
            .sum()
    }

    /// Power dissipated, W.
    pub fn loss(&self, v: &[f64]) -> f64 {
        self.ports
            .iter()
            .map(|p| match p {
                AnyPort::Rl(x) => x.loss(),
                AnyPort::Rl1(x) => x.loss(),
                AnyPort::C(_) | AnyPort::DiagGamma(_) => 0.0,
                AnyPort::G(x) => x.loss(v),
            })
            .sum()
    }
}
