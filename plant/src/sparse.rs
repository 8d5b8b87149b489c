//! Sparse LU factorisation with a fixed symbolic structure, for nodal matrices.
//!
//! Solves `A x = b` for a square sparse `A` with a symmetric (or symmetrised) pattern, as
//! nodal admittance and conductance matrices have:
//!
//! 1. [`Symbolic::analyse`] orders the unknowns by minimum degree on the graph of
//!    `A + A^T` and records the fill-in pattern of `L` and `U` (`P A P^T = L U`, `L` unit
//!    lower triangular, `U` upper triangular with the same pattern as `L^T`), together with
//!    the list of every update `U(a,b) -= L(a,k) U(k,b)` the numeric phase will make.
//! 2. [`Lu::factor`] / [`Lu::refactor`] run that list on new values: no allocation, no
//!    search, so a changed tap or a breaker operation costs one numeric refactorisation.
//! 3. [`Lu::solve_in_place`] does the forward and backward substitutions.
//!
//! There is no numerical pivoting: the order is chosen for sparsity alone. That is sound
//! for nodal matrices, whose diagonals dominate their rows up to ideal-transformer and
//! floating-delta cases; a pivot that falls to `1e-13` of its original row scale is
//! reported as [`SparseError::ZeroPivot`] with the unknown's index, which for a nodal
//! matrix means an isolated or floating node.
//!
//! ```
//! use plant::sparse::{Lu, Symbolic, Triplets};
//! // [[4, 1], [1, 3]] x = [1, 2]
//! let mut a = Triplets::new(2);
//! a.push(0, 0, 4.0);
//! a.push(0, 1, 1.0);
//! a.push(1, 0, 1.0);
//! a.push(1, 1, 3.0);
//! let sym = Symbolic::analyse(2, a.pattern());
//! let lu = Lu::factor(&sym, &a).unwrap();
//! let mut x = vec![1.0, 2.0];
//! lu.solve_in_place(&mut x);
//! assert!((x[0] - 1.0 / 11.0).abs() < 1e-14 && (x[1] - 7.0 / 11.0).abs() < 1e-14);
//! ```

use num_complex::Complex64;
use std::collections::{BTreeSet, BinaryHeap};
use std::ops::{Add, AddAssign, Div, Mul, Sub, SubAssign};
use std::sync::Arc;

/// Field the factorisation works over (real for EMT conductances, complex for phasors).
pub trait Scalar:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + AddAssign
    + SubAssign
    + Send
    + Sync
    + 'static
{
    /// Additive identity.
    fn zero() -> Self;
    /// Multiplicative identity.
    fn one() -> Self;
    /// Magnitude (for pivot checks).
    fn magnitude(self) -> f64;
}

impl Scalar for f64 {
    fn zero() -> Self {
        0.0
    }
    fn one() -> Self {
        1.0
    }
    fn magnitude(self) -> f64 {
        self.abs()
    }
}

impl Scalar for Complex64 {
    fn zero() -> Self {
        Complex64::new(0.0, 0.0)
    }
    fn one() -> Self {
        Complex64::new(1.0, 0.0)
    }
    fn magnitude(self) -> f64 {
        // sqrt(re^2 + im^2) rather than `norm` (libm's hypot, several times dearer and a
        // quarter of a refactorisation's time): admittances and currents here are far from
        // the 1e154 where the squares would overflow.
        (self.re * self.re + self.im * self.im).sqrt()
    }
}

/// Errors of the sparse factorisation.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SparseError {
    /// A pivot vanished: unknown `index` (in the caller's numbering) has no path to the
    /// rest of the system, or the matrix is singular there.
    #[error(
        "zero pivot at unknown {index} (|pivot| = {magnitude:e}): the matrix is singular there"
    )]
    ZeroPivot {
        /// Unknown index in the caller's numbering.
        index: usize,
        /// Magnitude of the pivot that vanished.
        magnitude: f64,
    },
    /// An entry lies outside the analysed pattern.
    #[error("entry ({row}, {col}) is not in the analysed sparsity pattern")]
    NotInPattern {
        /// Row index.
        row: usize,
        /// Column index.
        col: usize,
    },
    /// A value is NaN or infinite.
    #[error("entry ({row}, {col}) is not finite")]
    NotFinite {
        /// Row index.
        row: usize,
        /// Column index.
        col: usize,
    },
}

/// A matrix under assembly: (row, column, value) triplets, duplicates summed.
#[derive(Debug, Clone)]
pub struct Triplets<T> {
    n: usize,
    entries: Vec<(usize, usize, T)>,
}

impl<T: Scalar> Triplets<T> {
    /// An empty n-by-n matrix.
    pub fn new(n: usize) -> Self {
        Self {
            n,
            entries: Vec::new(),
        }
    }

    /// Order of the matrix.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Adds `v` at (row, col).
    pub fn push(&mut self, row: usize, col: usize, v: T) {
        debug_assert!(row < self.n && col < self.n);
        self.entries.push((row, col, v));
    }

    /// Removes every entry, keeping the order.
    pub fn clear(&mut self) {
        self.entries.clear();
    }

    /// Positions of the entries (with repeats).
    pub fn pattern(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.entries.iter().map(|&(r, c, _)| (r, c))
    }

    /// The entries.
    pub fn entries(&self) -> &[(usize, usize, T)] {
        &self.entries
    }

    /// `y = A x` (for residual checks).
    pub fn mul_vec(&self, x: &[T]) -> Vec<T> {
        let mut y = vec![T::zero(); self.n];
        for &(r, c, v) in &self.entries {
            y[r] += v * x[c];
        }
        y
    }
}

/// One update of the numeric phase: `vals[target] -= vals[l] * vals[u]`.
#[derive(Debug, Clone, Copy)]
struct Update {
    l: u32,
    u: u32,
    target: u32,
}

/// Ordering and fill pattern of an LU factorisation, shared by every numeric factor of
/// matrices with that pattern.
#[derive(Debug)]
pub struct Symbolic {
    n: usize,
    /// `perm[k]` = original index of the k-th pivot.
    perm: Vec<usize>,
    /// `iperm[i]` = pivot position of original index i.
    iperm: Vec<usize>,
    /// Off-diagonal pattern of row k of U (= column k of L), permuted indices > k.
    ptr: Vec<usize>,
    idx: Vec<u32>,
    /// Updates made when pivot k is eliminated: `upd[upd_ptr[k]..upd_ptr[k+1]]`.
    upd_ptr: Vec<usize>,
    upd: Vec<Update>,
}

impl Symbolic {
    /// Minimum-degree ordering and symbolic factorisation of an n-by-n pattern (entries
    /// may repeat; the pattern is symmetrised; every diagonal is taken as present).
    pub fn analyse(n: usize, pattern: impl Iterator<Item = (usize, usize)>) -> Arc<Self> {
        let mut adj: Vec<BTreeSet<usize>> = vec![BTreeSet::new(); n];
        for (r, c) in pattern {
            if r != c {
                adj[r].insert(c);
                adj[c].insert(r);
            }
        }
        // Minimum degree with a lazy heap (ties broken by the lower index).
        let mut heap: BinaryHeap<std::cmp::Reverse<(usize, usize)>> = (0..n)
            .map(|i| std::cmp::Reverse((adj[i].len(), i)))
            .collect();
        let mut eliminated = vec![false; n];
        let mut perm = Vec::with_capacity(n);
        let mut pattern_of: Vec<Vec<usize>> = vec![Vec::new(); n];
        while let Some(std::cmp::Reverse((deg, v))) = heap.pop() {
            if eliminated[v] || deg != adj[v].len() {
                continue;
            }
            eliminated[v] = true;
            perm.push(v);
            let nb: Vec<usize> = adj[v].iter().copied().collect();
            for &a in &nb {
                adj[a].remove(&v);
                for &b in &nb {
                    if a != b {
                        adj[a].insert(b);
                    }
                }
            }
            for &a in &nb {
                heap.push(std::cmp::Reverse((adj[a].len(), a)));
            }
            pattern_of[v] = nb;
            adj[v].clear();
        }
        let perm = level_order(&perm, &pattern_of);
        let mut iperm = vec![0; n];
        for (k, &v) in perm.iter().enumerate() {
            iperm[v] = k;
        }
        let mut ptr = Vec::with_capacity(n + 1);
        let mut idx = Vec::new();
        ptr.push(0);
        for &v in &perm {
            let mut cols: Vec<u32> = pattern_of[v].iter().map(|&j| iperm[j] as u32).collect();
            cols.sort_unstable();
            idx.extend_from_slice(&cols);
            ptr.push(idx.len());
        }
        let mut sym = Symbolic {
            n,
            perm,
            iperm,
            ptr,
            idx,
            upd_ptr: Vec::with_capacity(n + 1),
            upd: Vec::new(),
        };
        // Record the updates of the right-looking elimination.
        sym.upd_ptr.push(0);
        let m = sym.idx.len();
        let mut upd = Vec::new();
        for k in 0..n {
            let (s, e) = (sym.ptr[k], sym.ptr[k + 1]);
            for pa in s..e {
                let a = sym.idx[pa] as usize;
                for pb in s..e {
                    let b = sym.idx[pb] as usize;
                    let target = sym
                        .slot_permuted(a, b)
                        .expect("fill pattern is closed under elimination");
                    upd.push(Update {
                        l: (n + m + pa) as u32,
                        u: (n + pb) as u32,
                        target: target as u32,
                    });
                }
            }
            sym.upd_ptr.push(upd.len());
        }
        sym.upd = upd;
        Arc::new(sym)
    }

    /// Order of the matrix.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Number of stored off-diagonal entries in L (equal to that in U).
    pub fn nnz_l(&self) -> usize {
        self.idx.len()
    }

    /// Slot in the value array of permuted position (a, b).
    fn slot_permuted(&self, a: usize, b: usize) -> Option<usize> {
        let n = self.n;
        let m = self.idx.len();
        use std::cmp::Ordering::*;
        match a.cmp(&b) {
            Equal => Some(a),
            Less => {
                let row = &self.idx[self.ptr[a]..self.ptr[a + 1]];
                row.binary_search(&(b as u32))
                    .ok()
                    .map(|p| n + self.ptr[a] + p)
            }
            Greater => {
                let col = &self.idx[self.ptr[b]..self.ptr[b + 1]];
                col.binary_search(&(a as u32))
                    .ok()
                    .map(|p| n + m + self.ptr[b] + p)
            }
        }
    }

    /// Slot of original position (row, col).
    fn slot(&self, row: usize, col: usize) -> Option<usize> {
        self.slot_permuted(self.iperm[row], self.iperm[col])
    }

    /// Precomputes the slot of every triplet of `a`, so that repeated refactorisations of
    /// matrices assembled in the same order skip the search.
    pub fn scatter_map<T: Scalar>(&self, a: &Triplets<T>) -> Result<Vec<u32>, SparseError> {
        a.entries
            .iter()
            .map(|&(r, c, _)| {
                self.slot(r, c)
                    .map(|s| s as u32)
                    .ok_or(SparseError::NotInPattern { row: r, col: c })
            })
            .collect()
    }
}

/// Reorders an elimination order `perm` by levels of its elimination tree: leaves first,
/// then every unknown whose subtree is done, ties kept in `perm`'s order.
///
/// `pattern_of[v]` is the set of unknowns adjacent to `v` when `v` is eliminated (the
/// pattern of its column of `L`). Any topological order of the elimination tree gives
/// the same filled pattern (Liu, "The role of elimination trees in sparse
/// factorization", 1990), so the fill is unchanged; what changes is that consecutive
/// pivots of one level are independent. In the substitutions the row of pivot `k` waits
/// on the rows its entries name, and along a radial feeder min-degree puts a lateral's
/// nodes one after the other: each row then waits on the store of the row before it. In
/// level order consecutive rows lie on different branches and the processor overlaps
/// them, so the substitutions run at the rate of their arithmetic, not of their chain.
fn level_order(perm: &[usize], pattern_of: &[Vec<usize>]) -> Vec<usize> {
    let n = perm.len();
    let mut pos = vec![0; n];
    for (k, &v) in perm.iter().enumerate() {
        pos[v] = k;
    }
    // level(v) = 1 + max level of its children; the parent of v is the neighbour
    // eliminated first after it (every neighbour is eliminated after v).
    let mut level = vec![0usize; n];
    for &v in perm {
        if let Some(&p) = pattern_of[v].iter().min_by_key(|&&j| pos[j]) {
            level[p] = level[p].max(level[v] + 1);
        }
    }
    let mut out = perm.to_vec();
    out.sort_by_key(|&v| (level[v], pos[v]));
    out
}

/// Numeric LU factors of a matrix with a [`Symbolic`] pattern.
#[derive(Debug, Clone)]
pub struct Lu<T> {
    sym: Arc<Symbolic>,
    /// [diag (n) | U off-diagonals (m) | L off-diagonals (m)].
    vals: Vec<T>,
    /// Magnitude scale of each permuted row before elimination (pivot checks).
    scale: Vec<f64>,
    /// 1 / U(k,k), so that the backward substitution multiplies instead of divides.
    inv_diag: Vec<T>,
    /// U by rows without the diagonal: the values, in `Symbolic::idx` order (row k of U
    /// and column k of L share their pattern, so `idx` holds U's columns). Columns and
    /// values are kept apart (20 bytes an entry in the substitutions, not 24).
    urow: Vec<T>,
    /// L by rows: columns and values of row k in `lrow_*[lrow_ptr[k]..lrow_ptr[k+1]]`,
    /// and where each value comes from in `pack` (the forward substitution gathers along
    /// a row instead of scattering down a column: no store-to-load chains).
    lrow_ptr: Vec<usize>,
    lrow_col: Vec<u32>,
    lrow_val: Vec<T>,
    lrow_src: Vec<u32>,
}

impl<T: Scalar> Lu<T> {
    /// Factors `a`, whose pattern must lie within `sym`'s.
    pub fn factor(sym: &Arc<Symbolic>, a: &Triplets<T>) -> Result<Self, SparseError> {
        let map = sym.scatter_map(a)?;
        let mut lu = Lu {
            sym: Arc::clone(sym),
            vals: vec![T::zero(); sym.n + 2 * sym.idx.len()],
            scale: vec![0.0; sym.n],
            inv_diag: vec![T::zero(); sym.n],
            urow: vec![T::zero(); sym.idx.len()],
            lrow_ptr: Vec::new(),
            lrow_col: Vec::new(),
            lrow_val: Vec::new(),
            lrow_src: Vec::new(),
        };
        // Transpose the pattern of L (column k holds rows idx[ptr[k]..ptr[k+1]]).
        let n = sym.n;
        let mut count = vec![0usize; n + 1];
        for &i in &sym.idx {
            count[i as usize + 1] += 1;
        }
        for k in 0..n {
            count[k + 1] += count[k];
        }
        let mut fill = count.clone();
        let m = sym.idx.len();
        lu.lrow_col = vec![0; m];
        lu.lrow_val = vec![T::zero(); m];
        lu.lrow_src = vec![0; m];
        for k in 0..n {
            for p in sym.ptr[k]..sym.ptr[k + 1] {
                let i = sym.idx[p] as usize;
                let at = fill[i];
                fill[i] += 1;
                lu.lrow_col[at] = k as u32;
                lu.lrow_src[at] = p as u32;
            }
        }
        lu.lrow_ptr = count;
        lu.refactor_mapped(a, &map)?;
        Ok(lu)
    }

    /// Refactors with the values of `a` (same pattern as analysed).
    pub fn refactor(&mut self, a: &Triplets<T>) -> Result<(), SparseError> {
        let map = self.sym.scatter_map(a)?;
        self.refactor_mapped(a, &map)
    }

    /// Refactors with the values of `a`, using a map from [`Symbolic::scatter_map`] made
    /// for a matrix assembled in the same order.
    pub fn refactor_mapped(&mut self, a: &Triplets<T>, map: &[u32]) -> Result<(), SparseError> {
        let sym = &*self.sym;
        let n = sym.n;
        self.vals.iter_mut().for_each(|v| *v = T::zero());
        self.scale.iter_mut().for_each(|v| *v = 0.0);
        for (&(r, c, v), &s) in a.entries.iter().zip(map) {
            if !v.magnitude().is_finite() {
                return Err(SparseError::NotFinite { row: r, col: c });
            }
            self.vals[s as usize] += v;
            let k = sym.iperm[r];
            self.scale[k] = self.scale[k].max(v.magnitude());
        }
        let m = sym.idx.len();
        for k in 0..n {
            let piv = self.vals[k];
            let mag = piv.magnitude();
            if mag.is_nan() || mag <= 1e-13 * self.scale[k] || mag == 0.0 {
                return Err(SparseError::ZeroPivot {
                    index: sym.perm[k],
                    magnitude: mag,
                });
            }
            for p in sym.ptr[k]..sym.ptr[k + 1] {
                let l = self.vals[n + m + p] / piv;
                self.vals[n + m + p] = l;
            }
            for u in &sym.upd[sym.upd_ptr[k]..sym.upd_ptr[k + 1]] {
                let d = self.vals[u.l as usize] * self.vals[u.u as usize];
                self.vals[u.target as usize] -= d;
            }
        }
        for k in 0..n {
            self.inv_diag[k] = T::one() / self.vals[k];
        }
        self.urow.copy_from_slice(&self.vals[n..n + m]);
        for (e, &src) in self.lrow_val.iter_mut().zip(&self.lrow_src) {
            *e = self.vals[n + m + src as usize];
        }
        Ok(())
    }

    /// Solves `A x = b`; `x` holds `b` on entry and the solution on return.
    pub fn solve_in_place(&self, x: &mut [T]) {
        let mut work = vec![T::zero(); self.sym.n];
        self.solve_with_work(x, &mut work);
    }

    /// Like [`Lu::solve_in_place`] with a caller-owned work vector of length n (no
    /// allocation: for hot loops).
    pub fn solve_with_work(&self, x: &mut [T], work: &mut [T]) {
        let sym = &*self.sym;
        let n = sym.n;
        assert!(
            x.len() >= n && work.len() >= n,
            "vectors shorter than the order"
        );
        let perm = &sym.perm[..n];
        let ptr = &sym.ptr[..n + 1];
        let lptr = &self.lrow_ptr[..n + 1];
        // SAFETY (every unchecked access below): `perm` is a permutation of 0..n, and
        // every stored column index of a row k of L or U is < n (L: < k, U: > k), as
        // `Symbolic::analyse` builds them; `x` and `work` hold at least n entries
        // (asserted above).
        // Forward: row k of L (gathered), the permutation read on the way.
        for k in 0..n {
            let (lo, hi) = (lptr[k], lptr[k + 1]);
            let cols = &self.lrow_col[lo..hi];
            let vals = &self.lrow_val[lo..hi];
            let mut a = unsafe { *x.get_unchecked(perm[k]) };
            for (&j, &l) in cols.iter().zip(vals) {
                a -= l * unsafe { *work.get_unchecked(j as usize) };
            }
            unsafe { *work.get_unchecked_mut(k) = a };
        }
        // Backward: row k of U, written back through the permutation on the way.
        for k in (0..n).rev() {
            let (lo, hi) = (ptr[k], ptr[k + 1]);
            let cols = &sym.idx[lo..hi];
            let vals = &self.urow[lo..hi];
            let mut a = unsafe { *work.get_unchecked(k) };
            for (&j, &u) in cols.iter().zip(vals) {
                a -= u * unsafe { *work.get_unchecked(j as usize) };
            }
            let y = a * self.inv_diag[k];
            unsafe {
                *work.get_unchecked_mut(k) = y;
                *x.get_unchecked_mut(perm[k]) = y;
            }
        }
    }

    /// Solves `A X = B` for `k` right-hand sides at once, in place: `x` holds them
    /// interleaved, entry `i` of right-hand side `r` at `x[i k + r]` (`x.len() >= n k`).
    /// Each factor entry is read once for all `k` (the substitutions of
    /// [`Lu::solve_with_work`] are memory-bound); each right-hand side sees the same
    /// operations in the same order as a solve of its own, so the results are identical
    /// to `k` separate solves.
    pub fn solve_many(&self, x: &mut [T], k: usize) {
        let sym = &*self.sym;
        let n = sym.n;
        assert!(x.len() >= n * k, "vectors shorter than the order");
        if k == 0 {
            return;
        }
        let mut work = vec![T::zero(); n * k];
        let perm = &sym.perm[..n];
        let ptr = &sym.ptr[..n + 1];
        let lptr = &self.lrow_ptr[..n + 1];
        // Forward: row i of L, gathered from the rows already solved (all < i).
        for i in 0..n {
            let (done, rest) = work.split_at_mut(i * k);
            let a = &mut rest[..k];
            a.copy_from_slice(&x[perm[i] * k..perm[i] * k + k]);
            let (lo, hi) = (lptr[i], lptr[i + 1]);
            for (&j, &l) in self.lrow_col[lo..hi].iter().zip(&self.lrow_val[lo..hi]) {
                let src = &done[j as usize * k..j as usize * k + k];
                for (ar, &s) in a.iter_mut().zip(src) {
                    *ar -= l * s;
                }
            }
        }
        // Backward: row i of U, from the rows already solved (all > i), written back
        // through the permutation.
        for i in (0..n).rev() {
            let (head, later) = work.split_at_mut((i + 1) * k);
            let a = &mut head[i * k..];
            let (lo, hi) = (ptr[i], ptr[i + 1]);
            for (&j, &u) in sym.idx[lo..hi].iter().zip(&self.urow[lo..hi]) {
                let at = (j as usize - i - 1) * k;
                for (ar, &s) in a.iter_mut().zip(&later[at..at + k]) {
                    *ar -= u * s;
                }
            }
            let d = self.inv_diag[i];
            for ar in a.iter_mut() {
                *ar = *ar * d;
            }
            x[perm[i] * k..perm[i] * k + k].copy_from_slice(a);
        }
    }

    /// The symbolic structure.
    pub fn symbolic(&self) -> &Arc<Symbolic> {
        &self.sym
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64) / ((1u64 << 53) as f64)
    }

    /// A random sparse, diagonally dominant, non-symmetric complex matrix: the sparse
    /// solve must match a dense LU (nalgebra) to 1e-10 relative.
    #[test]
    fn matches_dense_solve_on_random_matrix() {
        let n = 60;
        let mut seed = 7;
        let mut a = Triplets::new(n);
        let mut dense = nalgebra::DMatrix::<Complex64>::zeros(n, n);
        for i in 0..n {
            for _ in 0..3 {
                let j = (lcg(&mut seed) * n as f64) as usize % n;
                if j == i {
                    continue;
                }
                let v = Complex64::new(lcg(&mut seed) - 0.5, lcg(&mut seed) - 0.5);
                let w = Complex64::new(lcg(&mut seed) - 0.5, lcg(&mut seed) - 0.5);
                a.push(i, j, v);
                a.push(j, i, w);
                dense[(i, j)] += v;
                dense[(j, i)] += w;
            }
        }
        for i in 0..n {
            let rowsum: f64 = (0..n).map(|j| dense[(i, j)].norm()).sum();
            let d = Complex64::new(rowsum + 1.0, 0.3);
            a.push(i, i, d);
            dense[(i, i)] += d;
        }
        let b: Vec<Complex64> = (0..n)
            .map(|_| Complex64::new(lcg(&mut seed), lcg(&mut seed)))
            .collect();
        let sym = Symbolic::analyse(n, a.pattern());
        let lu = Lu::factor(&sym, &a).unwrap();
        let mut x = b.clone();
        lu.solve_in_place(&mut x);
        let xd = dense
            .lu()
            .solve(&nalgebra::DVector::from_vec(b.clone()))
            .unwrap();
        let err: f64 = (0..n).map(|i| (x[i] - xd[i]).norm()).fold(0.0, f64::max);
        let scale: f64 = (0..n).map(|i| xd[i].norm()).fold(0.0, f64::max);
        assert!(err < 1e-10 * scale, "error {err:e} vs scale {scale:e}");
        // residual
        let r = a.mul_vec(&x);
        let res: f64 = (0..n).map(|i| (r[i] - b[i]).norm()).fold(0.0, f64::max);
        assert!(res < 1e-10, "residual {res:e}");
        // Several right-hand sides at once (b, 2b + j, and a third random one): each
        // the same, to the bit, as its own solve, so also the dense solution's.
        let k = 3;
        let rhs: Vec<Vec<Complex64>> = vec![
            b.clone(),
            b.iter()
                .map(|&v| v * 2.0 + Complex64::new(0.0, 1.0))
                .collect(),
            (0..n)
                .map(|_| Complex64::new(lcg(&mut seed) - 0.5, lcg(&mut seed)))
                .collect(),
        ];
        let mut many = vec![Complex64::new(0.0, 0.0); n * k];
        for (r, v) in rhs.iter().enumerate() {
            for i in 0..n {
                many[i * k + r] = v[i];
            }
        }
        lu.solve_many(&mut many, k);
        for (r, v) in rhs.iter().enumerate() {
            let mut one = v.clone();
            lu.solve_in_place(&mut one);
            for i in 0..n {
                assert_eq!(many[i * k + r], one[i], "right-hand side {r}, entry {i}");
            }
        }
        for i in 0..n {
            assert_eq!(many[i * k], x[i]);
        }
    }

    /// Refactoring with new values on the same pattern gives the new solution.
    #[test]
    fn refactor_reuses_pattern() {
        let mut a = Triplets::new(3);
        for (r, c, v) in [
            (0, 0, 2.0),
            (0, 1, -1.0),
            (1, 0, -1.0),
            (1, 1, 2.0),
            (2, 2, 1.0),
        ] {
            a.push(r, c, v);
        }
        a.push(1, 2, -1.0);
        a.push(2, 1, -1.0);
        let sym = Symbolic::analyse(3, a.pattern());
        let mut lu = Lu::factor(&sym, &a).unwrap();
        let mut x = vec![1.0, 0.0, 0.0];
        lu.solve_in_place(&mut x);
        // [[2,-1,0],[-1,2,-1],[0,-1,1]]^-1 e1 = [1,1,1]
        for v in &x {
            assert!((v - 1.0).abs() < 1e-14);
        }
        let mut b = a.clone();
        b.clear();
        for &(r, c, v) in a.entries() {
            b.push(r, c, 2.0 * v);
        }
        lu.refactor(&b).unwrap();
        let mut x = vec![1.0, 0.0, 0.0];
        lu.solve_in_place(&mut x);
        for v in &x {
            assert!((v - 0.5).abs() < 1e-14);
        }
    }

    /// An isolated unknown (empty row) is reported by its index.
    #[test]
    fn isolated_unknown_is_a_zero_pivot() {
        let mut a = Triplets::new(3);
        a.push(0, 0, 1.0);
        a.push(1, 1, 1.0);
        a.push(2, 2, 0.0);
        let sym = Symbolic::analyse(3, a.pattern());
        match Lu::factor(&sym, &a) {
            Err(SparseError::ZeroPivot { index, .. }) => assert_eq!(index, 2),
            other => panic!("expected a zero pivot, got {other:?}"),
        }
    }

    /// Fill-in on a star graph stays small when the hub is ordered last.
    #[test]
    fn minimum_degree_orders_the_hub_last() {
        let n = 50;
        let mut a = Triplets::new(n);
        for i in 0..n {
            a.push(i, i, 4.0);
            if i > 0 {
                a.push(0, i, 1.0);
                a.push(i, 0, 1.0);
            }
        }
        let sym = Symbolic::analyse(n, a.pattern());
        assert_eq!(sym.nnz_l(), n - 1, "no fill-in beyond the original edges");
    }

    /// A comb: a backbone of 8 nodes with a lateral of 6 at each. A tree has no fill in
    /// any elimination order that takes leaves first, so nnz(L) is the edge count; the
    /// level order must interleave the laterals (consecutive pivots on different
    /// laterals), and the factors must still solve the system.
    #[test]
    fn level_order_keeps_the_fill_and_interleaves_branches() {
        let (nb, nl) = (8, 6);
        let n = nb * (nl + 1);
        let mut a = Triplets::new(n);
        let mut edges = 0;
        let mut edge = |a: &mut Triplets<f64>, i: usize, j: usize| {
            a.push(i, j, -1.0);
            a.push(j, i, -1.0);
            edges += 1;
        };
        for b in 0..nb {
            if b > 0 {
                edge(&mut a, b - 1, b);
            }
            for k in 0..nl {
                let node = nb + b * nl + k;
                let prev = if k == 0 { b } else { node - 1 };
                edge(&mut a, prev, node);
            }
        }
        for i in 0..n {
            a.push(i, i, 4.0);
        }
        let sym = Symbolic::analyse(n, a.pattern());
        assert_eq!(sym.nnz_l(), edges);
        // Min-degree runs along one lateral after another (and ends in the last one,
        // the tree's root); in level order the first pivots are the other laterals'
        // tips, each on a different lateral.
        let lateral = |v: usize| (v >= nb).then(|| (v - nb) / nl);
        let mut first: Vec<usize> = sym.perm[..nb - 1]
            .iter()
            .filter_map(|&v| lateral(v))
            .collect();
        first.sort_unstable();
        first.dedup();
        assert_eq!(first.len(), nb - 1, "first pivots {:?}", &sym.perm[..nb]);
        let lu = Lu::factor(&sym, &a).unwrap();
        let x0: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
        let mut b = a.mul_vec(&x0);
        lu.solve_in_place(&mut b);
        let err = b
            .iter()
            .zip(&x0)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-13, "solve error {err}");
    }
}
