//! Small dense matrices for element primitives (a line's phase impedance matrix, a
//! transformer's primitive admittance) and a Gauss-Jordan inverse with partial pivoting.
//!
//! These are per-element matrices of order at most a few tens; the system matrices live
//! in [`crate::sparse`].

use num_complex::Complex64;

/// A dense square real matrix, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct RMat {
    n: usize,
    data: Vec<f64>,
}

impl RMat {
    /// The n-by-n zero matrix.
    pub fn zeros(n: usize) -> Self {
        Self {
            n,
            data: vec![0.0; n * n],
        }
    }

    /// A matrix with `diag` on the diagonal and `off` everywhere else (the phase matrix of
    /// a transposed element from its self and mutual values).
    pub fn self_mutual(n: usize, diag: f64, off: f64) -> Self {
        let mut m = Self::zeros(n);
        for i in 0..n {
            for j in 0..n {
                m.set(i, j, if i == j { diag } else { off });
            }
        }
        m
    }

    /// Builds a matrix from rows; every row must have `rows.len()` entries.
    pub fn from_rows(rows: &[Vec<f64>]) -> Option<Self> {
        let n = rows.len();
        if rows.iter().any(|r| r.len() != n) {
            return None;
        }
        Some(Self {
            n,
            data: rows.iter().flatten().copied().collect(),
        })
    }

    /// Order of the matrix.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Entry (i, j).
    pub fn get(&self, i: usize, j: usize) -> f64 {
        self.data[i * self.n + j]
    }

    /// Sets entry (i, j).
    pub fn set(&mut self, i: usize, j: usize, v: f64) {
        self.data[i * self.n + j] = v;
    }

    /// Every entry multiplied by `k`.
    pub fn scaled(&self, k: f64) -> Self {
        Self {
            n: self.n,
            data: self.data.iter().map(|v| v * k).collect(),
        }
    }

    /// True when every entry is finite.
    pub fn is_finite(&self) -> bool {
        self.data.iter().all(|v| v.is_finite())
    }
}

/// A dense square complex matrix, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct CMat {
    n: usize,
    data: Vec<Complex64>,
}

impl CMat {
    /// The n-by-n zero matrix.
    pub fn zeros(n: usize) -> Self {
        Self {
            n,
            data: vec![Complex64::new(0.0, 0.0); n * n],
        }
    }

    /// `re + j im` entry by entry; both must have the same order.
    pub fn from_parts(re: &RMat, im: &RMat) -> Self {
        assert_eq!(re.n, im.n, "real and imaginary parts of different order");
        Self {
            n: re.n,
            data: re
                .data
                .iter()
                .zip(&im.data)
                .map(|(&a, &b)| Complex64::new(a, b))
                .collect(),
        }
    }

    /// Order of the matrix.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Entry (i, j).
    pub fn get(&self, i: usize, j: usize) -> Complex64 {
        self.data[i * self.n + j]
    }

    /// Sets entry (i, j).
    pub fn set(&mut self, i: usize, j: usize, v: Complex64) {
        self.data[i * self.n + j] = v;
    }

    /// Adds `v` to entry (i, j).
    pub fn add(&mut self, i: usize, j: usize, v: Complex64) {
        self.data[i * self.n + j] += v;
    }

    /// Every entry multiplied by `k`.
    pub fn scaled(&self, k: Complex64) -> Self {
        Self {
            n: self.n,
            data: self.data.iter().map(|v| v * k).collect(),
        }
    }

    /// Matrix-vector product.
    pub fn mul_vec(&self, x: &[Complex64]) -> Vec<Complex64> {
        (0..self.n)
            .map(|i| (0..self.n).map(|j| self.get(i, j) * x[j]).sum())
            .collect()
    }

    /// Matrix product `self * other`.
    pub fn mul(&self, other: &CMat) -> CMat {
        let n = self.n;
        let mut out = CMat::zeros(n);
        for i in 0..n {
            for k in 0..n {
                let a = self.get(i, k);
                if a == Complex64::new(0.0, 0.0) {
                    continue;
                }
                for j in 0..n {
                    out.data[i * n + j] += a * other.get(k, j);
                }
            }
        }
        out
    }

    /// Inverse by Gauss-Jordan elimination with partial pivoting; `None` when a pivot
    /// falls below `1e-300` in magnitude (singular matrix).
    pub fn inverse(&self) -> Option<CMat> {
        let n = self.n;
        let mut a = self.clone();
        let mut inv = CMat::zeros(n);
        for i in 0..n {
            inv.set(i, i, Complex64::new(1.0, 0.0));
        }
        for col in 0..n {
            let (piv, best) = (col..n)
                .map(|r| (r, a.get(r, col).norm()))
                .max_by(|x, y| x.1.total_cmp(&y.1))?;
            if best.is_nan() || best < 1e-300 {
                return None;
            }
            if piv != col {
                for j in 0..n {
                    a.data.swap(piv * n + j, col * n + j);
                    inv.data.swap(piv * n + j, col * n + j);
                }
            }
            let d = a.get(col, col).inv();
            for j in 0..n {
                a.data[col * n + j] *= d;
                inv.data[col * n + j] *= d;
            }
            for r in 0..n {
                if r == col {
                    continue;
                }
                let f = a.get(r, col);
                if f == Complex64::new(0.0, 0.0) {
                    continue;
                }
                for j in 0..n {
                    let ac = a.data[col * n + j];
                    let ic = inv.data[col * n + j];
                    a.data[r * n + j] -= f * ac;
                    inv.data[r * n + j] -= f * ic;
                }
            }
        }
        Some(inv)
    }

    /// True when every entry is finite.
    pub fn is_finite(&self) -> bool {
        self.data
            .iter()
            .all(|v| v.re.is_finite() && v.im.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_times_matrix_is_identity() {
        let mut m = CMat::zeros(3);
        let vals = [
            [(4.0, 1.0), (1.0, -0.5), (0.2, 0.0)],
            [(1.0, -0.5), (3.0, 2.0), (0.0, 1.0)],
            [(0.0, 0.3), (0.5, 0.0), (0.0, 0.0)],
        ];
        for (i, row) in vals.iter().enumerate() {
            for (j, &(re, im)) in row.iter().enumerate() {
                m.set(i, j, Complex64::new(re, im));
            }
        }
        let p = m.mul(&m.inverse().expect("invertible"));
        for i in 0..3 {
            for j in 0..3 {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((p.get(i, j) - Complex64::new(want, 0.0)).norm() < 1e-12);
            }
        }
    }

    #[test]
    fn singular_matrix_has_no_inverse() {
        let m = CMat::from_parts(&RMat::self_mutual(2, 1.0, 1.0), &RMat::zeros(2));
        assert!(m.inverse().is_none());
    }
}
