//! Sparse LU for the Newton matrices, with the elimination program computed once.
//!
//! A lumped network's Newton matrix has a few entries per row and the same structure at every
//! iteration. The first solve (the *analysis*) runs Gaussian elimination with row
//! equilibration and partial pivoting on the dense matrix, recording, for each column `k`, its
//! pivot row, the rows it eliminates and the columns of the pivot row (structure including
//! fill). Later solves replay that program, touching only structural nonzeros — O(nnz(L+U))
//! work instead of O(n³) — as long as every recorded pivot is still the largest entry of its
//! column, i.e. as long as partial pivoting would pick the same rows: then the replay performs
//! exactly the floating-point operations of dense partial pivoting, in the same order, and
//! gives the same bits. A multiplier larger than [`GROWTH_LIMIT`], a zero pivot, or an entry
//! outside the recorded structure triggers a fresh analysis on the current values.
//!
//! Why not the looser threshold pivoting of sparse direct solvers (u = 0.1, Duff, Erisman &
//! Reid, *Direct Methods for Sparse Matrices*, §7.8)? It was tried: the closed-loop heart's
//! valves switch on the sign of flows that post-solve sets to exactly zero, so rounding-level
//! differences in the Newton updates flip valve states, and one of the project's closed-loop
//! models drifted by 1e-2 from svZeroDSolver (from 7e-15 with partial pivoting).

//! Storage stays dense row-major `n × n` (caller-owned); rows are never moved.

/// Largest multiplier accepted when replaying a pivot sequence (1: partial pivoting).
pub const GROWTH_LIMIT: f64 = 1.0;

/// The sparse LU workspace and elimination program.
#[derive(Debug, Clone)]
pub struct SparseLu {
    n: usize,
    pattern: Vec<bool>,
    analysed: bool,
    piv_row: Vec<usize>,
    lrows: Vec<Vec<usize>>,
    ucols: Vec<Vec<usize>>,
    rowpat: Vec<Vec<usize>>,
    saved_a: Vec<f64>,
    saved_b: Vec<f64>,
    x: Vec<f64>,
    used: Vec<bool>,
    /// Number of analyses so far (statistics).
    pub analyses: u64,
}

impl SparseLu {
    pub fn new(n: usize) -> SparseLu {
        SparseLu {
            n,
            pattern: vec![false; n * n],
            analysed: false,
            piv_row: vec![0; n],
            lrows: vec![vec![]; n],
            ucols: vec![vec![]; n],
            rowpat: vec![vec![]; n],
            saved_a: vec![0.0; n * n],
            saved_b: vec![0.0; n],
            x: vec![0.0; n],
            used: vec![false; n],
            analyses: 0,
        }
    }

    /// Solve `A x = b`; `a` is overwritten, `b` becomes `x`. `Err(k)`: no nonzero pivot for
    /// column (unknown) `k`, or row `k` is all zero.
    pub fn solve(&mut self, a: &mut [f64], b: &mut [f64]) -> Result<(), usize> {
        let n = self.n;
        if !self.analysed || a.iter().zip(&self.pattern).any(|(v, p)| *v != 0.0 && !p) {
            return self.analyse(a, b);
        }
        self.saved_a.copy_from_slice(a);
        self.saved_b.copy_from_slice(b);
        if self.replay(a, b) {
            return Ok(());
        }
        a.copy_from_slice(&self.saved_a);
        b.copy_from_slice(&self.saved_b);
        let _ = n;
        self.analyse(a, b)
    }

    /// Replay the recorded program; `false` if a pivot fails the threshold test.
    fn replay(&mut self, a: &mut [f64], b: &mut [f64]) -> bool {
        let n = self.n;
        for i in 0..n {
            let m = self.rowpat[i]
                .iter()
                .fold(0.0f64, |m, &j| m.max(a[i * n + j].abs()));
            if m == 0.0 || !m.is_finite() {
                return false;
            }
            let s = 1.0 / m;
            for &j in &self.rowpat[i] {
                a[i * n + j] *= s;
            }
            b[i] *= s;
        }
        for k in 0..n {
            let r = self.piv_row[k];
            let piv = a[r * n + k];
            if piv == 0.0 {
                return false;
            }
            let inv = 1.0 / piv;
            let br = b[r];
            for &i in &self.lrows[k] {
                let aik = a[i * n + k];
                if aik != 0.0 {
                    let f = aik * inv;
                    if f.abs() > GROWTH_LIMIT {
                        return false;
                    }
                    a[i * n + k] = 0.0;
                    for &j in &self.ucols[k] {
                        a[i * n + j] -= f * a[r * n + j];
                    }
                    b[i] -= f * br;
                }
            }
        }
        self.back(a, b);
        true
    }

    fn back(&mut self, a: &[f64], b: &mut [f64]) {
        let n = self.n;
        for k in (0..n).rev() {
            let r = self.piv_row[k];
            let mut s = b[r];
            for &j in &self.ucols[k] {
                s -= a[r * n + j] * self.x[j];
            }
            self.x[k] = s / a[r * n + k];
        }
        b.copy_from_slice(&self.x);
    }

    /// Partial pivoting on the current values; records the program for later solves.
    fn analyse(&mut self, a: &mut [f64], b: &mut [f64]) -> Result<(), usize> {
        let n = self.n;
        self.analyses += 1;
        self.analysed = false;
        for (p, v) in self.pattern.iter_mut().zip(a.iter()) {
            *p |= *v != 0.0;
        }
        for i in 0..n {
            self.rowpat[i] = (0..n).filter(|&j| self.pattern[i * n + j]).collect();
            let m = self.rowpat[i]
                .iter()
                .fold(0.0f64, |m, &j| m.max(a[i * n + j].abs()));
            if m == 0.0 || !m.is_finite() {
                return Err(i);
            }
            let s = 1.0 / m;
            for &j in &self.rowpat[i] {
                a[i * n + j] *= s;
            }
            b[i] *= s;
        }
        let mut pat = self.pattern.clone();
        self.used.iter_mut().for_each(|u| *u = false);
        for k in 0..n {
            let mut r = usize::MAX;
            let mut best = 0.0;
            for i in 0..n {
                if !self.used[i] && a[i * n + k].abs() > best {
                    best = a[i * n + k].abs();
                    r = i;
                }
            }
            if r == usize::MAX {
                return Err(k);
            }
            self.used[r] = true;
            self.piv_row[k] = r;
            self.ucols[k] = (k + 1..n).filter(|&j| pat[r * n + j]).collect();
            self.lrows[k] = (0..n)
                .filter(|&i| !self.used[i] && pat[i * n + k])
                .collect();
            let inv = 1.0 / a[r * n + k];
            let br = b[r];
            for &i in &self.lrows[k] {
                for &j in &self.ucols[k] {
                    pat[i * n + j] = true;
                }
                let f = a[i * n + k] * inv;
                a[i * n + k] = 0.0;
                if f != 0.0 {
                    for &j in &self.ucols[k] {
                        a[i * n + j] -= f * a[r * n + j];
                    }
                    b[i] -= f * br;
                }
            }
        }
        // Fill entries join the row patterns used for scaling (they start at zero, harmless).
        self.analysed = true;
        self.back(a, b);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn matvec(a: &[f64], x: &[f64], n: usize) -> Vec<f64> {
        (0..n)
            .map(|i| (0..n).map(|j| a[i * n + j] * x[j]).sum())
            .collect()
    }

    #[test]
    fn replays_and_reanalyses_correctly() {
        // A sparse matrix with a zero leading diagonal (pivoting needed), solved three times:
        // analysis, replay with perturbed values, and values that force re-pivoting.
        // Residuals are compared to n·ε·‖A‖‖x‖ ≈ 1e-14.
        let n = 4;
        let base = vec![
            0.0, 1.0, 0.0, 2.0, 3.0, 0.0, 1.0, 0.0, 0.0, 4.0, 1.0, 0.0, 1.0, 0.0, 0.0, 5.0,
        ];
        let x = [1.0, -2.0, 3.0, 0.5];
        let mut lu = SparseLu::new(n);
        for scale in [1.0, 1.1, 1e-6] {
            let mut a = base.clone();
            a[4] *= scale; // the pivot of column 0 shrinks in the last round
            let mut b = matvec(&a, &x, n);
            let a0 = a.clone();
            lu.solve(&mut a, &mut b).unwrap();
            let r = matvec(&a0, &b, n);
            let rhs = matvec(&a0, &x, n);
            for i in 0..n {
                assert!((r[i] - rhs[i]).abs() < 1e-12, "scale {scale}: {b:?}");
            }
        }
        assert!(
            lu.analyses >= 2,
            "the small pivot must trigger a re-analysis"
        );
    }

    #[test]
    fn replay_gives_the_bits_of_dense_partial_pivoting() {
        // The claim of the module doc: same pivots ⇒ same floating-point operations ⇒ same
        // bits as `solver::lu_solve`. A 12×12 sparse matrix (three entries per row, no zero
        // pivot issue), with pseudo-random values changed between solves.
        let n = 12;
        let mut lu = SparseLu::new(n);
        let mut seed = 12345u64;
        let mut rnd = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        for round in 0..4 {
            let mut a = vec![0.0; n * n];
            for i in 0..n {
                a[i * n + i] = 4.0 + rnd();
                a[i * n + (i + 1) % n] = rnd();
                a[i * n + (i + 5) % n] = rnd();
            }
            let b: Vec<f64> = (0..n).map(|_| rnd()).collect();
            let (mut a1, mut b1) = (a.clone(), b.clone());
            let (mut a2, mut b2) = (a, b);
            lu.solve(&mut a1, &mut b1).unwrap();
            super::super::solver::lu_solve(&mut a2, &mut b2, &mut vec![0; n], &mut vec![], n).unwrap();
            for i in 0..n {
                assert_eq!(b1[i].to_bits(), b2[i].to_bits(), "round {round}, x[{i}]: {} vs {}", b1[i], b2[i]);
            }
        }
    }

    #[test]
    fn singular_is_an_error() {
        let mut lu = SparseLu::new(2);
        let mut a = vec![1.0, 2.0, 2.0, 4.0];
        let mut b = vec![1.0, 2.0];
        assert!(lu.solve(&mut a, &mut b).is_err());
    }
}
