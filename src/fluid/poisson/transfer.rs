//! Grid transfers between multigrid levels: the 1D interpolation weights ([`Interp1`]) and
//! their tensor product ([`Transfer`]), trilinear prolongation P and restriction R = ½ Pᵀ.

use super::operator::Level;
use crate::fluid::real::Real;
use rayon::prelude::*;

/// 1D linear-interpolation weights from nc coarse cells to nf = 2 nc fine cells (cell
/// centred): fine 2I ← ¾ x_I + ¼ x_{I−1}, fine 2I+1 ← ¾ x_I + ¼ x_{I+1}, with the missing
/// neighbour at a side replaced by x_I (constant extrapolation). Prolongation of fine f reads
/// coarse `pc[f]` (weight `pw[f]`) and `pn[f]` (weight 1 − `pw[f]`); restriction to coarse I
/// gathers up to four fine cells `rf[I][..rn[I]]` with weights `rw[I]` (the transpose).
struct Interp1 {
    pc: Vec<usize>,
    pn: Vec<usize>,
    pw: Vec<f64>,
    rf: Vec<[usize; 4]>,
    rw: Vec<[f64; 4]>,
    rn: Vec<usize>,
}

impl Interp1 {
    fn new(nc: usize) -> Self {
        let nf = 2 * nc;
        let (mut pc, mut pn, mut pw) = (
            Vec::with_capacity(nf),
            Vec::with_capacity(nf),
            Vec::with_capacity(nf),
        );
        let (mut rf, mut rw, mut rn) =
            (vec![[0usize; 4]; nc], vec![[0.0; 4]; nc], vec![0usize; nc]);
        for f in 0..nf {
            let c = f / 2;
            let nb = if f % 2 == 0 {
                c.checked_sub(1)
            } else {
                (c + 1 < nc).then_some(c + 1)
            };
            let (n, w) = match nb {
                Some(n) => (n, 0.75),
                None => (c, 1.0),
            };
            pc.push(c);
            pn.push(n);
            pw.push(w);
            let mut add = |ci: usize, wt: f64| {
                if wt > 0.0 {
                    let m = rn[ci];
                    rf[ci][m] = f;
                    rw[ci][m] = wt;
                    rn[ci] = m + 1;
                }
            };
            add(c, w);
            if n != c {
                add(n, 1.0 - w);
            }
        }
        Interp1 {
            pc,
            pn,
            pw,
            rf,
            rw,
            rn,
        }
    }
}

/// Trilinear prolongation P (tensor product of [`Interp1`]) and restriction R = ½ Pᵀ (the
/// transpose keeps the V-cycle symmetric; the ½ rescales the averaged residual to the coarse
/// h², as for the 2×2×2 sum: rows of Pᵀ sum to 8 in the interior).
pub(super) struct Transfer {
    ax: [Interp1; 3],
}

impl Transfer {
    pub(super) fn new(nc: [usize; 3]) -> Self {
        Transfer {
            ax: nc.map(Interp1::new),
        }
    }

    /// b_H = ½ Pᵀ r_h, applied one axis at a time (x, then y, then z) through the coarse
    /// level's scratch arrays: ≈ 3.5 multiply-adds per fine cell instead of 8.
    pub(super) fn restrict<T: Real>(&self, fine: &Level<T>, coarse: &mut Level<T>) {
        self.restrict_impl::<T, false>(fine, coarse)
    }

    /// [`Transfer::restrict`]; with `TABLES`, every coarse cell of the x pass through the
    /// index tables (the reference of the bitwise test).
    pub(super) fn restrict_impl<T: Real, const TABLES: bool>(&self, fine: &Level<T>, coarse: &mut Level<T>) {
        let [f0, f1, _] = fine.op.n;
        let [c0, c1, _] = coarse.op.n;
        let r = &fine.r;
        let ax = &self.ax;
        let Level { b, t1, t2, .. } = coarse;
        // x: t1(ic, j, k)
        t1.par_chunks_mut(c0 * f1).enumerate().for_each(|(k, pl)| {
            let general = |row: &[T], ic: usize| {
                let mut s = T::ZERO;
                for c in 0..ax[0].rn[ic] {
                    s += T::from_f64(ax[0].rw[ic][c]) * row[ax[0].rf[ic][c]];
                }
                s
            };
            let (w, w1) = (T::from_f64(0.75), T::from_f64(0.25));
            let fine = &r[f0 * f1 * k..f0 * f1 * (k + 1)];
            if c0 < 3 || TABLES {
                for j in 0..f1 {
                    let row = &fine[f0 * j..f0 * (j + 1)];
                    pl[c0 * j..c0 * (j + 1)].iter_mut().enumerate().for_each(|(ic, o)| *o = general(row, ic));
                }
                return;
            }
            // Away from the two end cells of a row coarse I gathers fine 2I − 1 … 2I + 2 with
            // weights ¼, ¾, ¾, ¼, added in that order from zero as in `general` (the order
            // [`Interp1`] lists them): the same bits without index tables. As f0 = 2 c0, the
            // coarse cell q of the plane (row-major) reads fine 2q − 1 … 2q + 2 of the plane,
            // so the whole plane is one loop; its row ends (which read across a row boundary
            // there) are then overwritten by `general`.
            let m = pl.len();
            for (o, f) in pl[1..m - 1].iter_mut().zip(fine[1..2 * m - 1].chunks_exact(2).zip(fine[3..2 * m - 1].chunks_exact(2))) {
                let (a, b) = f;
                *o = T::ZERO + w1 * a[0] + w * a[1] + w * b[0] + w1 * b[1];
            }
            for j in 0..f1 {
                let row = &fine[f0 * j..f0 * (j + 1)];
                pl[c0 * j] = general(row, 0);
                pl[c0 * j + c0 - 1] = general(row, c0 - 1);
            }
        });
        // y: t2(ic, jc, k)
        let t1 = &*t1;
        t2.par_chunks_mut(c0 * c1).enumerate().for_each(|(k, pl)| {
            for jc in 0..c1 {
                let out = &mut pl[c0 * jc..c0 * (jc + 1)];
                out.iter_mut().for_each(|v| *v = T::ZERO);
                for c in 0..ax[1].rn[jc] {
                    let (j, w) = (ax[1].rf[jc][c], T::from_f64(ax[1].rw[jc][c]));
                    let src = &t1[c0 * (j + f1 * k)..c0 * (j + f1 * k) + c0];
                    for (o, &v) in out.iter_mut().zip(src) {
                        *o += w * v;
                    }
                }
            }
        });
        // z: b(ic, jc, kc), with the ½
        let t2 = &*t2;
        let half = T::from_f64(0.5);
        b.par_chunks_mut(c0 * c1).enumerate().for_each(|(kc, pl)| {
            pl.iter_mut().for_each(|v| *v = T::ZERO);
            for c in 0..ax[2].rn[kc] {
                let (k, w) = (ax[2].rf[kc][c], half * T::from_f64(ax[2].rw[kc][c]));
                let src = &t2[c0 * c1 * k..c0 * c1 * (k + 1)];
                for (o, &v) in pl.iter_mut().zip(src) {
                    *o += w * v;
                }
            }
        });
    }

    /// x_h += P x_H. Per fine row, the y–z interpolation of the four coarse rows it reads is
    /// done once per coarse cell into a plane of the coarse level's scratch `t1` (one
    /// unit-stride loop a row), then the x interpolation per fine cell reads it: the same
    /// expressions as interpolating per fine cell, so the same bits, at about half the
    /// arithmetic. The x interpolation of a whole plane is one loop into the fine level's `r`
    /// (free once restricted; fine pair q reads scratch q − 1, q, q + 1 of the plane, as
    /// f0 = 2 c0), whose row ends, which read across a row boundary there, are then
    /// overwritten, and that is added to the plane in one loop (x + (a + b), the per-cell
    /// form's sum). No allocation.
    pub(super) fn prolong_add<T: Real>(&self, coarse: &mut Level<T>, fine: &mut Level<T>) {
        let [f0, f1, f2] = fine.op.n;
        let [c0, c1, _] = coarse.op.n;
        let ax = &self.ax;
        let one = T::ONE;
        let Level { x: xc, t1, .. } = coarse;
        // Every coarse level's t1 holds c0 × f1 × f2 (the restriction's x pass).
        let t1 = &mut t1[..c0 * f1 * f2];
        let xc = &*xc;
        let Level { x, r, .. } = fine;
        x.par_chunks_mut(f0 * f1)
            .zip(r.par_chunks_mut(f0 * f1))
            .zip(t1.par_chunks_mut(c0 * f1))
            .enumerate()
            .for_each(|(k, ((plane, t), yzp))| {
                let (kc, kn, wk) = (ax[2].pc[k], ax[2].pn[k], T::from_f64(ax[2].pw[k]));
                let wk1 = one - wk;
                for j in 0..f1 {
                    let (jc, jn, wj) = (ax[1].pc[j], ax[1].pn[j], T::from_f64(ax[1].pw[j]));
                    let wj1 = one - wj;
                    let r_cc = &xc[c0 * (jc + c1 * kc)..c0 * (jc + c1 * kc) + c0];
                    let r_nc = &xc[c0 * (jn + c1 * kc)..c0 * (jn + c1 * kc) + c0];
                    let r_cn = &xc[c0 * (jc + c1 * kn)..c0 * (jc + c1 * kn) + c0];
                    let r_nn = &xc[c0 * (jn + c1 * kn)..c0 * (jn + c1 * kn) + c0];
                    let yz = &mut yzp[c0 * j..c0 * (j + 1)];
                    for m in 0..c0 {
                        yz[m] = wk * (wj * r_cc[m] + wj1 * r_nc[m]) + wk1 * (wj * r_cn[m] + wj1 * r_nn[m]);
                    }
                }
                // The contribution to fine i of a row from its y–z row (the per-cell form).
                let general = |yz: &[T], i: usize| {
                    let wi = T::from_f64(ax[0].pw[i]);
                    wi * yz[ax[0].pc[i]] + (one - wi) * yz[ax[0].pn[i]]
                };
                if c0 < 2 {
                    for (j, row) in plane.chunks_mut(f0).enumerate() {
                        let yz = &yzp[c0 * j..c0 * (j + 1)];
                        row.iter_mut().enumerate().for_each(|(i, v)| *v += general(yz, i));
                    }
                    return;
                }
                // Away from the two end cells of a row every fine pair (2I, 2I + 1) reads
                // coarse I − 1, I, I + 1 with weights ¾ and ¼ ([`Interp1`]).
                let (w, w1) = (T::from_f64(0.75), one - T::from_f64(0.75));
                let m = c0 * f1;
                for (pair, y) in t[2..2 * m - 2].chunks_exact_mut(2).zip(yzp.windows(3)) {
                    pair[0] = w * y[1] + w1 * y[0];
                    pair[1] = w * y[1] + w1 * y[2];
                }
                for j in 0..f1 {
                    let yz = &yzp[c0 * j..c0 * (j + 1)];
                    let tr = &mut t[f0 * j..f0 * (j + 1)];
                    tr[0] = general(yz, 0);
                    tr[1] = w * yz[0] + w1 * yz[1];
                    tr[f0 - 2] = w * yz[c0 - 1] + w1 * yz[c0 - 2];
                    tr[f0 - 1] = general(yz, f0 - 1);
                }
                for (v, &tv) in plane.iter_mut().zip(t.iter()) {
                    *v += tv;
                }
            });
    }

    /// The per-fine-cell form of [`Transfer::prolong_add`] it replaced (reference for the
    /// bitwise test).
    #[cfg(test)]
    pub(super) fn prolong_add_per_cell<T: Real>(&self, coarse: &Level<T>, fine: &mut Level<T>) {
        let [f0, f1, _] = fine.op.n;
        let [c0, c1, _] = coarse.op.n;
        let xc = &coarse.x;
        let ax = &self.ax;
        let one = T::ONE;
        for (k, plane) in fine.x.chunks_mut(f0 * f1).enumerate() {
            let (kc, kn, wk) = (ax[2].pc[k], ax[2].pn[k], T::from_f64(ax[2].pw[k]));
            for j in 0..f1 {
                let (jc, jn, wj) = (ax[1].pc[j], ax[1].pn[j], T::from_f64(ax[1].pw[j]));
                let at = |jj: usize, kk: usize, m: usize| xc[c0 * (jj + c1 * kk) + m];
                let (wj1, wk1) = (one - wj, one - wk);
                for i in 0..f0 {
                    let (ic, inb, wi) = (ax[0].pc[i], ax[0].pn[i], T::from_f64(ax[0].pw[i]));
                    let yz = |m: usize| wk * (wj * at(jc, kc, m) + wj1 * at(jn, kc, m)) + wk1 * (wj * at(jc, kn, m) + wj1 * at(jn, kn, m));
                    plane[f0 * j + i] += wi * yz(ic) + (one - wi) * yz(inb);
                }
            }
        }
    }
}
