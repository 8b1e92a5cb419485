//! The direct solve on the coarsest multigrid level: a banded Cholesky factor of its
//! operator (f64), factored once.

use super::operator::Op;
use crate::fluid::real::Real;
use crate::fluid::FluidError;

/// Banded Cholesky factor of the coarsest operator (f64), bandwidth `bw` = n0·n1.
pub(super) struct BandCholesky {
    n: usize,
    bw: usize,
    /// Row i holds L[i][i−bw ..= i] at l[i*(bw+1) ..].
    l: Vec<f64>,
    y: Vec<f64>,
}

impl BandCholesky {
    pub(super) fn new<T: Real>(lev: &Op<T>, singular: bool) -> Result<Self, FluidError> {
        let [n0, n1, _] = lev.n;
        let n = lev.len();
        let bw = n0 * n1;
        let w = bw + 1;
        // Assemble S into band storage: a[i*w + (j + bw − i)] holds S[i][j] for i−bw ≤ j ≤ i.
        let mut a = vec![0.0; n * w];
        let [_, _, n2] = lev.n;
        let six = 6.0;
        for k in 0..n2 {
            for j in 0..n1 {
                let (ad, xl, xh) = lev.adj_rows(j, k);
                for i in 0..n0 {
                    let c = i + n0 * (j + n1 * k);
                    let mut diag = six
                        + ad[0][i].to_f64()
                        + ad[1][i].to_f64()
                        + ad[2][i].to_f64()
                        + ad[3][i].to_f64();
                    if i == 0 {
                        diag += xl.to_f64();
                    }
                    if i + 1 == n0 {
                        diag += xh.to_f64();
                    }
                    a[c * w + bw] = diag;
                    if i > 0 {
                        a[c * w + bw - 1] = -1.0;
                    }
                    if j > 0 {
                        a[c * w + bw - n0] = -1.0;
                    }
                    if k > 0 {
                        a[c * w] = -1.0;
                    }
                }
            }
        }
        if singular {
            for i in 0..n {
                a[i * w + bw] *= 1.0 + 1e-6;
            }
        }
        // In-place banded Cholesky.
        for i in 0..n {
            let j0 = i.saturating_sub(bw);
            for j in j0..=i {
                let mut s = a[i * w + (j + bw - i)];
                let k0 = j0.max(j.saturating_sub(bw));
                for k in k0..j {
                    s -= a[i * w + (k + bw - i)] * a[j * w + (k + bw - j)];
                }
                if j == i {
                    if !(s > 0.0) {
                        return Err(FluidError::Poisson(format!(
                            "coarsest multigrid operator ({}×{}×{}) is not positive definite at row {i} (pivot {s:e})",
                            lev.n[0], lev.n[1], lev.n[2]
                        )));
                    }
                    a[i * w + bw] = s.sqrt();
                } else {
                    a[i * w + (j + bw - i)] = s / a[j * w + bw];
                }
            }
        }
        Ok(BandCholesky {
            n,
            bw,
            l: a,
            y: vec![0.0; n],
        })
    }

    pub(super) fn solve<T: Real>(&mut self, b: &[T], x: &mut [T]) {
        let (n, bw, w) = (self.n, self.bw, self.bw + 1);
        for i in 0..n {
            let mut s = b[i].to_f64();
            for k in i.saturating_sub(bw)..i {
                s -= self.l[i * w + (k + bw - i)] * self.y[k];
            }
            self.y[i] = s / self.l[i * w + bw];
        }
        for i in (0..n).rev() {
            let mut s = self.y[i];
            for k in i + 1..n.min(i + bw + 1) {
                s -= self.l[k * w + (i + bw - k)] * self.y[k];
            }
            self.y[i] = s / self.l[i * w + bw];
        }
        for i in 0..n {
            x[i] = T::from_f64(self.y[i]);
        }
    }
}
