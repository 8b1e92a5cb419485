//! Small dense linear solves for the network's Newton iterations.
//!
//! Solves `J Δ = r` for the handful-to-tens of unknowns a lumped network has, by LU
//! factorisation with partial (row) pivoting after row equilibration (each row divided by its
//! largest magnitude). Equilibration matters here: one network mixes pressure rows (~1e5
//! dyn/cm²), flow rows (~1e2 ml/s) and stiff coefficients (R up to 1e9), and partial pivoting
//! alone would choose pivots by the units of a row rather than by its conditioning.
//! Reference: Golub & Van Loan, *Matrix Computations*, 4th ed., §3.4 (GEPP) and §3.5.2 (scaling).
//!
//! Storage is row-major `n × n` in a caller-owned buffer; nothing allocates inside the solve.

#![allow(clippy::needless_range_loop)] // index loops read like the algorithm

/// An LU factorisation of a square matrix, in place, with its row permutation.
#[derive(Debug, Clone, Default)]
pub struct Lu {
    n: usize,
    lu: Vec<f64>,
    perm: Vec<usize>,
    row_scale: Vec<f64>,
}

/// Index of the row whose pivot vanished (the network is singular there).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Singular {
    pub row: usize,
}

impl Lu {
    pub fn new(n: usize) -> Lu {
        Lu { n, lu: vec![0.0; n * n], perm: (0..n).collect(), row_scale: vec![1.0; n] }
    }

    /// Factorise `a` (row-major, `n × n`). On a zero pivot returns the original row index.
    pub fn factor(&mut self, a: &[f64]) -> Result<(), Singular> {
        let n = self.n;
        debug_assert_eq!(a.len(), n * n);
        self.lu.copy_from_slice(a);
        for i in 0..n {
            self.perm[i] = i;
            let m = self.lu[i * n..(i + 1) * n].iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if m == 0.0 || !m.is_finite() {
                return Err(Singular { row: i });
            }
            self.row_scale[i] = 1.0 / m;
            for v in &mut self.lu[i * n..(i + 1) * n] {
                *v /= m;
            }
        }
        for k in 0..n {
            // Pivot: largest magnitude in column k at or below the diagonal.
            let mut p = k;
            let mut best = self.lu[k * n + k].abs();
            for i in k + 1..n {
                let v = self.lu[i * n + k].abs();
                if v > best {
                    best = v;
                    p = i;
                }
            }
            // Relative to the equilibrated rows (entries ≤ 1), a pivot below 1e-14 is numerically zero.
            if best < 1e-14 || !best.is_finite() {
                return Err(Singular { row: self.perm[k] });
            }
            if p != k {
                for j in 0..n {
                    self.lu.swap(k * n + j, p * n + j);
                }
                self.perm.swap(k, p);
            }
            let piv = self.lu[k * n + k];
            for i in k + 1..n {
                let l = self.lu[i * n + k] / piv;
                if l != 0.0 {
                    self.lu[i * n + k] = l;
                    for j in k + 1..n {
                        self.lu[i * n + j] -= l * self.lu[k * n + j];
                    }
                } else {
                    self.lu[i * n + k] = 0.0;
                }
            }
        }
        Ok(())
    }

    /// Solve `A x = b` with the factorisation; `b` is overwritten by `x`. `work` has length n.
    pub fn solve(&self, b: &mut [f64], work: &mut [f64]) {
        let n = self.n;
        for i in 0..n {
            work[i] = b[self.perm[i]] * self.row_scale[self.perm[i]];
        }
        for i in 0..n {
            let mut s = work[i];
            for j in 0..i {
                s -= self.lu[i * n + j] * work[j];
            }
            work[i] = s;
        }
        for i in (0..n).rev() {
            let mut s = work[i];
            for j in i + 1..n {
                s -= self.lu[i * n + j] * work[j];
            }
            work[i] = s / self.lu[i * n + i];
        }
        b.copy_from_slice(&work[..n]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Identity: for a well-conditioned matrix with badly scaled rows, A·solve(A, b) = b to
    // round-off. Tolerance 1e-12 relative: cond of the equilibrated matrix is O(10).
    #[test]
    fn solves_badly_scaled_system() {
        let a = vec![1e9, -1e9, 0.0, 1.0, 2.0, -1.0, 0.0, 1e-3, 3e-3];
        let x_true = [1.5, -2.0, 0.25];
        let mut b = vec![0.0; 3];
        for i in 0..3 {
            for j in 0..3 {
                b[i] += a[i * 3 + j] * x_true[j];
            }
        }
        let mut lu = Lu::new(3);
        lu.factor(&a).unwrap();
        let mut w = vec![0.0; 3];
        lu.solve(&mut b, &mut w);
        for i in 0..3 {
            assert!((b[i] - x_true[i]).abs() <= 1e-12 * x_true[i].abs(), "{i}: {} vs {}", b[i], x_true[i]);
        }
    }

    #[test]
    fn reports_singular_row() {
        let a = vec![1.0, 2.0, 2.0, 4.0];
        let mut lu = Lu::new(2);
        assert!(lu.factor(&a).is_err());
    }
}
