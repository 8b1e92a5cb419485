//! The 7-point operator of one multigrid level ([`Op`]: S x, the residual b − S x and its
//! dots), the level's work arrays ([`Level`]), and the red–black Gauss–Seidel half sweeps:
//! the vectorised row kernels, their colour masks and blends, the AVX2 builds, and the
//! cell-by-cell forms they are tested against.

use super::dot_lanes;
use crate::cpu::avx2_available;
use crate::fluid::real::Real;
use rayon::prelude::*;

/// Row block of the vectorised sweep (stack scratch; longer rows are done in blocks).
pub(super) const TB: usize = 256;

/// dst[q] = t[q] where the mask is all ones, else dst[q] unchanged (`m64` is read for f64
/// values, `m32` for f32): the cells of one colour of a block, as bit operations on the values
/// (t & m) | (dst & !m), which the compiler turns into vector loops (a select on a bool array
/// stays a branch per cell).
#[inline(always)]
fn blend_colour<T: Real>(dst: &mut [T], t: &[T], m64: &[u64], m32: &[u32]) {
    let m = dst.len();
    if let Some(d) = T::as_f64_slice(t).map(|s| &s[..m]) {
        let dd = T::as_f64_slice_mut(dst).expect("same type");
        let mk = &m64[..m];
        for q in 0..m {
            dd[q] = f64::from_bits((d[q].to_bits() & mk[q]) | (dd[q].to_bits() & !mk[q]));
        }
    } else if let Some(d) = T::as_f32_slice(t).map(|s| &s[..m]) {
        let dd = T::as_f32_slice_mut(dst).expect("same type");
        let mk = &m32[..m];
        for q in 0..m {
            dd[q] = f32::from_bits((d[q].to_bits() & mk[q]) | (dd[q].to_bits() & !mk[q]));
        }
    }
}

/// The operator of one level: dims and boundary corrections. Side order: x−, x+, y−, y+, z−, z+
/// (as `grid::Side::ALL`).
pub(super) struct Op<T: Real> {
    pub(super) n: [usize; 3],
    /// Per side: diagonal correction (2d − 1) of the boundary cell behind each face sample;
    /// −1 for a wall (the missing neighbour), +1 for a Dirichlet face.
    pub(super) adj: [Vec<T>; 6],
    zero_row: Vec<T>,
    /// Per phase p (0, 1): over the cells q = i + n0·j of a plane, all ones where i + j + p is
    /// even, else zero; in f64 and f32 bit widths. The cells of colour c in plane k are those
    /// of phase (c + k) mod 2 (the blends of [`Op::sweep_plane`] and [`Op::sweep_row`]).
    mask64: [Vec<u64>; 2],
    mask32: [Vec<u32>; 2],
}

/// One multigrid level: its operator and its iterate, right-hand side and residual.
pub(super) struct Level<T: Real> {
    pub(super) op: Op<T>,
    pub(super) x: Vec<T>,
    pub(super) b: Vec<T>,
    /// The residual b − S x on the way down; on the way up, once restricted, the
    /// prolongation's scratch ([`Transfer::prolong_add`](super::transfer::Transfer::prolong_add)).
    pub(super) r: Vec<T>,
    /// Restriction scratch (coarse levels): fine residual reduced along x, then along x and y;
    /// the prolongation's y–z scratch on the way up.
    pub(super) t1: Vec<T>,
    pub(super) t2: Vec<T>,
}

/// Raw pointer for the in-place red–black sweep. Each task writes only cells of one colour in
/// its own z-plane and reads only cells of the other colour, so no value is read and written
/// concurrently.
#[derive(Clone, Copy)]
struct SharedMut<T>(*mut T);
unsafe impl<T> Send for SharedMut<T> {}
unsafe impl<T> Sync for SharedMut<T> {}

impl<T: Real> Op<T> {
    pub(super) fn new(n: [usize; 3], adj: [Vec<T>; 6]) -> Self {
        let on = |p: usize, q: usize| (q % n[0] + q / n[0] + p) % 2 == 0;
        let pl = n[0] * n[1];
        Op {
            n,
            adj,
            zero_row: vec![T::ZERO; n[0]],
            mask64: std::array::from_fn(|p| (0..pl).map(|q| if on(p, q) { u64::MAX } else { 0 }).collect()),
            mask32: std::array::from_fn(|p| (0..pl).map(|q| if on(p, q) { u32::MAX } else { 0 }).collect()),
        }
    }

    pub(super) fn len(&self) -> usize {
        self.n[0] * self.n[1] * self.n[2]
    }

    fn side_dims(&self, s: usize) -> [usize; 2] {
        let n = self.n;
        match s / 2 {
            0 => [n[1], n[2]],
            1 => [n[0], n[2]],
            _ => [n[0], n[1]],
        }
    }

    /// Diagonal-correction rows for row (j, k): y−, y+, z−, z+ (zero row when not on that
    /// side) and the x− / x+ corrections for the row's end cells.
    #[inline(always)]
    pub(super) fn adj_rows(&self, j: usize, k: usize) -> ([&[T]; 4], T, T) {
        let [n0, n1, n2] = self.n;
        let z = &self.zero_row[..];
        let ylo = if j == 0 {
            &self.adj[2][n0 * k..n0 * (k + 1)]
        } else {
            z
        };
        let yhi = if j + 1 == n1 {
            &self.adj[3][n0 * k..n0 * (k + 1)]
        } else {
            z
        };
        let zlo = if k == 0 {
            &self.adj[4][n0 * j..n0 * (j + 1)]
        } else {
            z
        };
        let zhi = if k + 1 == n2 {
            &self.adj[5][n0 * j..n0 * (j + 1)]
        } else {
            z
        };
        (
            self_rows4(ylo, yhi, zlo, zhi),
            self.adj[0][j + n1 * k],
            self.adj[1][j + n1 * k],
        )
    }

    /// out = b − S x (when `b` is given) or out = S x, for all cells, in parallel over planes.
    /// With `dots` (one slot per plane), also returns Σ x·out (summed plane by plane, in order).
    pub(super) fn apply(&self, x: &[T], b: Option<&[T]>, out: &mut [T]) {
        self.apply_dot(x, b, out, None);
    }

    pub(super) fn apply_dot(&self, x: &[T], b: Option<&[T]>, out: &mut [T], dots: Option<&mut [f64]>) -> f64 {
        self.apply_dot_with(x, b, out, dots, avx2_available())
    }

    /// [`Op::apply_dot`], its planes compiled for AVX2 when `avx2` (which the CPU must have).
    pub(super) fn apply_dot_with(&self, x: &[T], b: Option<&[T]>, out: &mut [T], dots: Option<&mut [f64]>, avx2: bool) -> f64 {
        let pl = self.n[0] * self.n[1];
        let want_dot = dots.is_some();
        let plane = |k: usize, oplane: &mut [T]| -> f64 {
            // SAFETY (AVX2): the caller asked the CPU.
            #[cfg(target_arch = "x86_64")]
            if avx2 {
                return unsafe { self.apply_plane_avx2(x, b, k, oplane, want_dot) };
            }
            let _ = avx2;
            self.apply_plane(x, b, k, oplane, want_dot)
        };
        match dots {
            Some(dv) => {
                out.par_chunks_mut(pl)
                    .zip(dv.par_iter_mut())
                    .enumerate()
                    .for_each(|(k, (op, d))| *d = plane(k, op));
                dv.iter().sum()
            }
            None => {
                out.par_chunks_mut(pl).enumerate().for_each(|(k, op)| {
                    plane(k, op);
                });
                0.0
            }
        }
    }

    /// Plane k of [`Op::apply_dot`] into `oplane`; returns Σ x·out over the plane (row by row,
    /// each row by [`dot_lanes`], in order) when `want_dot`, else 0.
    ///
    /// In an interior plane the interior rows are one flat loop over the plane,
    /// 6 x − (x− + x+ + y− + y+ + z− + z+); the end cells of those rows (whose x∓ neighbour
    /// there is the end of the next row) are then recomputed by the general form. The other
    /// rows take 6 + corrections as the diagonal and missing neighbours from the zero row, in
    /// the general form's sum order, and their end cells from the general form: bitwise the
    /// cell-by-cell operator (tested against it, `apply_matches_the_cell_by_cell_operator`).
    #[inline(always)]
    fn apply_plane(&self, x: &[T], b: Option<&[T]>, k: usize, oplane: &mut [T], want_dot: bool) -> f64 {
        let [n0, n1, n2] = self.n;
        let pl = n0 * n1;
        let six = T::from_f64(6.0);
        let flat = k > 0 && k + 1 < n2 && n1 >= 3 && n0 >= 3;
        if flat {
            let (p0, p1) = (pl * k + n0, pl * k + pl - n0);
            let o = &mut oplane[n0..pl - n0];
            let (c, cm, cp) = (&x[p0..p1], &x[p0 - 1..p1 - 1], &x[p0 + 1..p1 + 1]);
            let (jm, jp, km, kp) = (&x[p0 - n0..p1 - n0], &x[p0 + n0..p1 + n0], &x[p0 - pl..p1 - pl], &x[p0 + pl..p1 + pl]);
            for i in 0..o.len() {
                o[i] = six * c[i] - (cm[i] + cp[i] + jm[i] + jp[i] + km[i] + kp[i]);
            }
        }
        for j in 0..n1 {
            let o = pl * k + n0 * j;
            let c = &x[o..o + n0];
            let row = |off: Option<usize>| off.map_or(&self.zero_row[..], |q| &x[q..q + n0]);
            let jm = row((j > 0).then(|| o - n0));
            let jp = row((j + 1 < n1).then(|| o + n0));
            let km = row((k > 0).then(|| o - pl));
            let kp = row((k + 1 < n2).then(|| o + pl));
            let (ad, xl, xh) = self.adj_rows(j, k);
            let orow = &mut oplane[n0 * j..n0 * (j + 1)];
            let nb = [jm, jp, km, kp];
            orow[0] = self.apply_cell(c, &nb, &ad, xl, xh, 0);
            orow[n0 - 1] = self.apply_cell(c, &nb, &ad, xl, xh, n0 - 1);
            if !(flat && j > 0 && j + 1 < n1) && n0 > 2 {
                let m = n0 - 1;
                let (o1, c1, cm, cp) = (&mut orow[1..m], &c[1..m], &c[..m - 1], &c[2..]);
                let (jm, jp, km, kp) = (&jm[1..m], &jp[1..m], &km[1..m], &kp[1..m]);
                let (a0, a1, a2, a3) = (&ad[0][1..m], &ad[1][1..m], &ad[2][1..m], &ad[3][1..m]);
                for i in 0..m - 1 {
                    let diag = six + a0[i] + a1[i] + a2[i] + a3[i];
                    o1[i] = diag * c1[i] - (jm[i] + jp[i] + km[i] + kp[i] + cm[i] + cp[i]);
                }
            }
        }
        let mut acc = 0.0f64;
        for j in 0..n1 {
            let orow = &mut oplane[n0 * j..n0 * (j + 1)];
            if let Some(b) = b {
                let br = &b[pl * k + n0 * j..pl * k + n0 * (j + 1)];
                for (o, &bv) in orow.iter_mut().zip(br) {
                    *o = bv - *o;
                }
            }
            if want_dot {
                acc += dot_lanes(&x[pl * k + n0 * j..pl * k + n0 * (j + 1)], orow);
            }
        }
        acc
    }

    /// (S x)ᵢ of cell i of a row `c` with the neighbour rows `nb` (y−, y+, z−, z+; the zero
    /// row where missing) and the corrections of [`Op::adj_rows`]: the general form, for any
    /// cell, diag·x − (((y− + y+) + z−) + z+ + x− + x+), x∓ left out at the ends.
    #[inline(always)]
    fn apply_cell(&self, c: &[T], nb: &[&[T]; 4], ad: &[&[T]; 4], xl: T, xh: T, i: usize) -> T {
        let mut off = nb[0][i] + nb[1][i] + nb[2][i] + nb[3][i];
        if i > 0 {
            off += c[i - 1];
        }
        if i + 1 < c.len() {
            off += c[i + 1];
        }
        self.cell_diag(ad, xl, xh, i) * c[i] - off
    }

    /// S x cell by cell, the reference of [`Op::apply_plane`]'s test. A cell with all six
    /// neighbours: 6 x − (x− + x+ + y− + y+ + z− + z+). Any other cell: diag·x −
    /// (y− + y+ + z− + z+ + x− + x+), a missing neighbour read as 0 in the y / z terms and
    /// left out in x.
    #[cfg(test)]
    pub(super) fn apply_per_cell(&self, x: &[T], out: &mut [T]) {
        let [n0, n1, n2] = self.n;
        let at = |i: usize, j: usize, k: usize| x[i + n0 * (j + n1 * k)];
        let six = T::from_f64(6.0);
        for k in 0..n2 {
            for j in 0..n1 {
                let (ad, xl, xh) = self.adj_rows(j, k);
                for i in 0..n0 {
                    let c = at(i, j, k);
                    let inner = i > 0 && i + 1 < n0 && j > 0 && j + 1 < n1 && k > 0 && k + 1 < n2;
                    out[i + n0 * (j + n1 * k)] = if inner {
                        let s = at(i - 1, j, k) + at(i + 1, j, k) + at(i, j - 1, k) + at(i, j + 1, k);
                        six * c - (s + at(i, j, k - 1) + at(i, j, k + 1))
                    } else {
                        let nb = |ok: bool, f: &dyn Fn() -> T| if ok { f() } else { T::ZERO };
                        let mut off = nb(j > 0, &|| at(i, j - 1, k)) + nb(j + 1 < n1, &|| at(i, j + 1, k));
                        off = off + nb(k > 0, &|| at(i, j, k - 1)) + nb(k + 1 < n2, &|| at(i, j, k + 1));
                        if i > 0 {
                            off += at(i - 1, j, k);
                        }
                        if i + 1 < n0 {
                            off += at(i + 1, j, k);
                        }
                        self.cell_diag(&ad, xl, xh, i) * c - off
                    };
                }
            }
        }
    }

    /// [`Op::apply_plane`] compiled for AVX2; no FMA, so the same bits.
    ///
    /// # Safety
    /// The CPU must have AVX2 ([`avx2_available`]).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn apply_plane_avx2(&self, x: &[T], b: Option<&[T]>, k: usize, oplane: &mut [T], want_dot: bool) -> f64 {
        self.apply_plane(x, b, k, oplane, want_dot)
    }

    /// One red–black Gauss–Seidel half sweep over colour `colour` (0 = red: i+j+k even),
    /// in place on x. With `first`, x is taken as zero on entry: red cells get b/diag and the
    /// black cells are zeroed in the same pass (saves clearing x).
    ///
    /// Vectorised form: the planes are visited in two parallel passes, even k then odd k, so
    /// while plane k is updated its neighbour planes k ± 1 are not written by anyone. For an
    /// interior row the Jacobi value (b + Σ nbrs)/6 is then computed for *every* interior cell
    /// of the row in one contiguous, branch-free loop over i (SIMD; twice the arithmetic, but
    /// unit stride), and only the cells of colour `colour` are stored. The neighbours of a
    /// colour cell are all of the other colour, unchanged in this half sweep, so the result
    /// is bitwise that of the strided cell-by-cell sweep (same summation order), checked by
    /// test `poisson_vector_sweep_matches_scalar`.
    pub(super) fn sweep(&self, x: &mut [T], b: &[T], colour: usize, first: bool) {
        self.sweep_with(x, b, colour, first, avx2_available())
    }

    /// [`Op::sweep`], its planes compiled for AVX2 when `avx2` (which the CPU must have).
    pub(super) fn sweep_with(&self, x: &mut [T], b: &[T], colour: usize, first: bool, avx2: bool) {
        let [n0, _, n2] = self.n;
        assert_eq!(x.len(), self.len());
        assert_eq!(b.len(), self.len());
        if first {
            return self.first_sweep(x, b, colour);
        }
        if n0 < 3 {
            return self.sweep_planes(x, b, colour);
        }
        let xp = SharedMut(x.as_mut_ptr());
        for parity in 0..2 {
            (0..n2.div_ceil(2))
                .into_par_iter()
                .map(|h| 2 * h + parity)
                .filter(|&k| k < n2)
                .for_each(|k| {
                    // SAFETY (AVX2): the caller asked the CPU.
                    #[cfg(target_arch = "x86_64")]
                    if avx2 {
                        return unsafe { self.sweep_plane_avx2(xp, b, k, colour) };
                    }
                    let _ = avx2;
                    self.sweep_plane(xp, b, k, colour)
                });
        }
    }

    /// The diagonal of cell i of a row with the corrections `ad`, `xl`, `xh` of
    /// [`Op::adj_rows`]: 6, plus one correction per boundary face, in a fixed order.
    #[inline(always)]
    fn cell_diag(&self, ad: &[&[T]; 4], xl: T, xh: T, i: usize) -> T {
        let mut d = T::from_f64(6.0) + ad[0][i] + ad[1][i] + ad[2][i] + ad[3][i];
        if i == 0 {
            d += xl;
        }
        if i + 1 == self.n[0] {
            d += xh;
        }
        d
    }

    /// The Gauss–Seidel value (b + Σ neighbours) / diag of cell c = (i, j, k), any cell (the
    /// missing neighbours of a boundary cell are its diagonal corrections `ad`, `xl`, `xh`,
    /// from [`Op::adj_rows`] for row (j, k)).
    ///
    /// # Safety
    /// `xp` points at an array of [`Op::len`] values, and none of the six neighbours of c is
    /// being written concurrently.
    #[inline(always)]
    unsafe fn gs_cell(&self, xp: SharedMut<T>, b: &[T], c: [usize; 3], ad: &[&[T]; 4], xl: T, xh: T) -> T {
        let [n0, n1, n2] = self.n;
        let pl = n0 * n1;
        let [i, j, k] = c;
        let o = pl * k + n0 * j;
        let rd = |idx: usize| unsafe { *xp.0.add(idx) };
        let mut off = T::ZERO;
        if j > 0 {
            off += rd(o + i - n0);
        }
        if j + 1 < n1 {
            off += rd(o + i + n0);
        }
        if k > 0 {
            off += rd(o + i - pl);
        }
        if k + 1 < n2 {
            off += rd(o + i + pl);
        }
        if i > 0 {
            off += rd(o + i - 1);
        }
        if i + 1 < n0 {
            off += rd(o + i + 1);
        }
        (b[o + i] + off) / self.cell_diag(ad, xl, xh, i)
    }

    /// Plane k of [`Op::sweep`] (its safety argument holds for the caller's pass).
    ///
    /// In an interior plane the interior rows (0 < j < n1 − 1) are one flat range of the plane,
    /// done in blocks of up to [`TB`] cells: the Jacobi value (b + Σ nbrs)/6, in the sum order
    /// of [`Op::sweep_planes`], of *every* cell of the block goes into a stack scratch in one
    /// branch-free loop, and [`blend_colour`] writes it into the cells of the colour (the
    /// plane's mask), keeping the others. The end cells of those rows (i = 0, n0 − 1) get a
    /// wrong value there (their x∓ neighbour is the end of the next row), which is not read by
    /// any cell of the colour and is then overwritten with their own value from
    /// [`Op::gs_cell`]. Against the earlier row-by-row form with strided scalar stores:
    /// 0.88 → 0.53 ns per cell at n0 = 72, 1.28 → 0.67 at n0 = 24, one thread
    /// (`bench_sweep_row_length`; BENCHMARKS.md, fluid solver). The other rows go through
    /// [`Op::sweep_row`].
    #[inline(always)]
    fn sweep_plane(&self, xp: SharedMut<T>, b: &[T], k: usize, colour: usize) {
        let [n0, n1, n2] = self.n;
        let pl = n0 * n1;
        let mut t = [T::ZERO; TB];
        let flat = k > 0 && k + 1 < n2 && n1 >= 3;
        for j in 0..n1 {
            if !(flat && j > 0 && j + 1 < n1) {
                self.sweep_row(xp, b, j, k, colour, &mut t);
            }
        }
        if !flat {
            return;
        }
        let sixth = T::from_f64(1.0 / 6.0);
        let ph = (colour + k) & 1;
        let (p0, p1) = (pl * k + n0, pl * k + pl - n0);
        let mut s = p0;
        while s < p1 {
            let e = (s + TB).min(p1);
            let m = e - s;
            // SAFETY: s − pl − 1 ≥ 0 and e + pl ≤ pl·(k + 2) ≤ len (0 < k < n2 − 1, rows
            // 1 … n1 − 2); plane k is written only by this task and planes k ± 1 by nobody in
            // this pass (see `sweep_row`); the slices are dropped before the block is written.
            {
                let at = |off: usize| unsafe { std::slice::from_raw_parts(xp.0.add(off) as *const T, m) };
                let (cm, cp, jm, jp, km, kp) = (at(s - 1), at(s + 1), at(s - n0), at(s + n0), at(s - pl), at(s + pl));
                let bb = &b[s..e];
                let t = &mut t[..m];
                for i in 0..m {
                    let off = cm[i] + cp[i] + jm[i] + jp[i] + km[i] + kp[i];
                    t[i] = (bb[i] + off) * sixth;
                }
            }
            // SAFETY: the block [s, e) lies in plane k, written only by this task; no slice
            // of it is alive (the reads above are dropped).
            let dst = unsafe { std::slice::from_raw_parts_mut(xp.0.add(s), m) };
            let q = s - pl * k;
            blend_colour(dst, &t[..m], &self.mask64[ph][q..q + m], &self.mask32[ph][q..q + m]);
            s = e;
        }
        for j in 1..n1 - 1 {
            self.sweep_row_ends(xp, b, j, k, colour);
        }
    }

    /// The end cells (i = 0, n0 − 1) of row j of plane k that have colour `colour`, by
    /// [`Op::gs_cell`] (the x− / x+ corrections); under [`Op::sweep_plane`]'s safety argument.
    #[inline(always)]
    fn sweep_row_ends(&self, xp: SharedMut<T>, b: &[T], j: usize, k: usize, colour: usize) {
        let n0 = self.n[0];
        let o = self.n[0] * self.n[1] * k + n0 * j;
        let (ad, xl, xh) = self.adj_rows(j, k);
        let i0 = (colour + j + k) & 1;
        // SAFETY: (i, j, k) is a cell of plane k, which only the calling task writes in this
        // pass; its neighbours are of the other colour, not written in this half sweep.
        let general = |i: usize| -> T { unsafe { self.gs_cell(xp, b, [i, j, k], &ad, xl, xh) } };
        let wr = |idx: usize, v: T| unsafe { *xp.0.add(idx) = v };
        if i0 == 0 {
            wr(o, general(0));
        }
        if (n0 - 1) & 1 == i0 {
            wr(o + n0 - 1, general(n0 - 1));
        }
    }

    /// Row j of plane k of [`Op::sweep`], a row with a side in y or z (or any row of a plane
    /// too thin for the flat form): in blocks of up to [`TB`] cells between its two end cells,
    /// (b + off)/diag with off = ((((0 + y−) + y+) + z−) + z+) + x− + x+ and a missing
    /// neighbour read as +0 from the zero row, which is the exact sum of [`Op::gs_cell`] (off
    /// never becomes −0 from +0, so adding +0 changes nothing), and diag the [`Op::cell_diag`]
    /// sum in its order: bitwise the cell-by-cell value, tested. The end cells (x− / x+
    /// corrections) go through [`Op::gs_cell`]. Blended into the row with the plane's mask, as
    /// the flat form.
    #[inline(always)]
    fn sweep_row(&self, xp: SharedMut<T>, b: &[T], j: usize, k: usize, colour: usize, t: &mut [T; TB]) {
        let [n0, n1, n2] = self.n;
        let pl = n0 * n1;
        let six = T::from_f64(6.0);
        let o = pl * k + n0 * j;
        let (ad, _, _) = self.adj_rows(j, k);
        // The end cells first: they are not read by the colour cells of the blocks.
        self.sweep_row_ends(xp, b, j, k, colour);
        // SAFETY: all offsets are inside x (len n0·n1·n2, asserted by the caller; the
        // neighbour rows are taken only where they exist). In this pass only planes of parity
        // `parity` are written, each by one task, so the planes k ± 1 read here are not
        // written concurrently; within plane k this task works row by row and block by
        // block, and the row slices below are dropped before the block is written.
        let row = |off: usize| unsafe { std::slice::from_raw_parts(xp.0.add(off) as *const T, n0) };
        let zr = &self.zero_row[..];
        let mut s = 1;
        while s + 1 < n0 {
            let e = (s + TB).min(n0 - 1);
            let m = e - s;
            {
                let c = row(o);
                let jm = if j > 0 { row(o - n0) } else { zr };
                let jp = if j + 1 < n1 { row(o + n0) } else { zr };
                let km = if k > 0 { row(o - pl) } else { zr };
                let kp = if k + 1 < n2 { row(o + pl) } else { zr };
                let (cm, cp) = (&c[s - 1..e - 1], &c[s + 1..e + 1]);
                let (jm, jp, km, kp) = (&jm[s..e], &jp[s..e], &km[s..e], &kp[s..e]);
                let (a0, a1, a2, a3) = (&ad[0][s..e], &ad[1][s..e], &ad[2][s..e], &ad[3][s..e]);
                let bb = &b[o + s..o + e];
                let t = &mut t[..m];
                for i in 0..m {
                    let off = T::ZERO + jm[i] + jp[i] + km[i] + kp[i] + cm[i] + cp[i];
                    let diag = six + a0[i] + a1[i] + a2[i] + a3[i];
                    t[i] = (bb[i] + off) / diag;
                }
            }
            // SAFETY: as above; the block [o + s, o + e) lies inside row j of plane k.
            let dst = unsafe { std::slice::from_raw_parts_mut(xp.0.add(o + s), m) };
            let (p, q) = ((colour + k) & 1, n0 * j + s);
            blend_colour(dst, &t[..m], &self.mask64[p][q..q + m], &self.mask32[p][q..q + m]);
            s = e;
        }
    }

    /// [`Op::sweep_plane`] compiled for AVX2 (8 f32 lanes instead of SSE2's 4). No FMA: the
    /// same IEEE operations in the same order, so the same bits.
    ///
    /// # Safety
    /// The CPU must have AVX2 ([`avx2_available`]).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn sweep_plane_avx2(&self, xp: SharedMut<T>, b: &[T], k: usize, colour: usize) {
        self.sweep_plane(xp, b, k, colour)
    }

    /// The first half sweep from x = 0: cells of colour `colour` get b/diag, the others 0.
    /// No cell reads another, so each plane is one task writing its own slice; in the interior
    /// of a row diag is 6 and the row is one branch-free loop. Bitwise
    /// [`Op::first_sweep_per_cell`] (the same quotient b/diag), tested.
    fn first_sweep(&self, x: &mut [T], b: &[T], colour: usize) {
        let [n0, n1, _] = self.n;
        assert_eq!(x.len(), self.len());
        assert_eq!(b.len(), self.len());
        let pl = n0 * n1;
        let six = T::from_f64(6.0);
        x.par_chunks_mut(pl).zip(b.par_chunks(pl)).enumerate().for_each(|(k, (xpl, bpl))| {
            for j in 0..n1 {
                let (ad, xl, xh) = self.adj_rows(j, k);
                let i0 = (colour + j + k) & 1;
                let (xr, br) = (&mut xpl[n0 * j..n0 * (j + 1)], &bpl[n0 * j..n0 * (j + 1)]);
                let diag = |i: usize| self.cell_diag(&ad, xl, xh, i);
                let on = |i: usize| (i & 1) == i0;
                let interior_row = ad.iter().all(|r| std::ptr::eq(r.as_ptr(), self.zero_row.as_ptr()));
                if !interior_row || n0 < 3 {
                    for i in 0..n0 {
                        xr[i] = if on(i) { br[i] / diag(i) } else { T::ZERO };
                    }
                    continue;
                }
                xr[0] = if on(0) { br[0] / diag(0) } else { T::ZERO };
                xr[n0 - 1] = if on(n0 - 1) { br[n0 - 1] / diag(n0 - 1) } else { T::ZERO };
                for i in 1..n0 - 1 {
                    let v = br[i] / six;
                    xr[i] = if on(i) { v } else { T::ZERO };
                }
            }
        });
    }

    /// [`Op::first_sweep`] cell by cell: b/diag on colour `colour`, 0 elsewhere (the reference
    /// of its test).
    #[cfg(test)]
    pub(super) fn first_sweep_per_cell(&self, x: &mut [T], b: &[T], colour: usize) {
        let [n0, n1, n2] = self.n;
        for k in 0..n2 {
            for j in 0..n1 {
                let (ad, xl, xh) = self.adj_rows(j, k);
                for i in 0..n0 {
                    let c = i + n0 * (j + n1 * k);
                    x[c] = if (i + j + k + colour) & 1 == 0 { b[c] / self.cell_diag(&ad, xl, xh, i) } else { T::ZERO };
                }
            }
        }
    }

    /// Cell-by-cell (strided) half sweep, one task per plane: rows too short for the vector
    /// form, and the reference of [`Op::sweep`] (bitwise test, side-by-side benchmark).
    pub(super) fn sweep_planes(&self, x: &mut [T], b: &[T], colour: usize) {
        let [n0, n1, n2] = self.n;
        assert_eq!(x.len(), self.len());
        assert_eq!(b.len(), self.len());
        let pl = n0 * n1;
        let sixth = T::from_f64(1.0 / 6.0);
        let xp = SharedMut(x.as_mut_ptr());
        (0..n2).into_par_iter().for_each(|k| {
            let xp = xp;
            for j in 0..n1 {
                let o = pl * k + n0 * j;
                let (ad, xl, xh) = self.adj_rows(j, k);
                let i0 = (colour + j + k) & 1;
                let interior = j > 0 && j + 1 < n1 && k > 0 && k + 1 < n2;
                // SAFETY: every index is inside x (x.len() = n0·n1·n2, asserted above; the
                // neighbour reads are guarded by the range tests); this task writes only
                // colour-`colour` cells of plane k, and reads only other-colour cells, which no
                // task writes during this half sweep.
                unsafe {
                    let rd = |idx: usize| *xp.0.add(idx);
                    let wr = |idx: usize, v: T| *xp.0.add(idx) = v;
                    let general = |i: usize| -> T { self.gs_cell(xp, b, [i, j, k], &ad, xl, xh) };
                    if interior {
                        let mut i = i0;
                        if i == 0 {
                            wr(o, general(0));
                            i += 2;
                        }
                        while i + 1 < n0 {
                            let c = o + i;
                            let off = rd(c - 1)
                                + rd(c + 1)
                                + rd(c - n0)
                                + rd(c + n0)
                                + rd(c - pl)
                                + rd(c + pl);
                            wr(c, (b[c] + off) * sixth);
                            i += 2;
                        }
                        if i + 1 == n0 {
                            wr(o + i, general(i));
                        }
                    } else {
                        let mut i = i0;
                        while i < n0 {
                            wr(o + i, general(i));
                            i += 2;
                        }
                    }
                }
            }
        });
    }

    /// The coarse operator: same box, cells twice as large.
    pub(super) fn coarsen(&self) -> Op<T> {
        let n = [self.n[0] / 2, self.n[1] / 2, self.n[2] / 2];
        let adj: [Vec<T>; 6] = std::array::from_fn(|s| {
            let mf = self.side_dims(s);
            let mc = [mf[0] / 2, mf[1] / 2];
            let mut a = vec![T::ZERO; mc[0] * mc[1]];
            for t1 in 0..mc[1] {
                for t0 in 0..mc[0] {
                    let mut dsum = 0.0;
                    for (q0, q1) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                        let fine = self.adj[s][(2 * t0 + q0) + mf[0] * (2 * t1 + q1)].to_f64();
                        dsum += 0.5 * (fine + 1.0);
                    }
                    a[t0 + mc[0] * t1] = T::from_f64(2.0 * (dsum / 4.0) - 1.0);
                }
            }
            a
        });
        Op::new(n, adj)
    }
}

impl<T: Real> Level<T> {
    pub(super) fn new(op: Op<T>) -> Self {
        let len = op.len();
        Level {
            op,
            x: vec![T::ZERO; len],
            b: vec![T::ZERO; len],
            r: vec![T::ZERO; len],
            t1: Vec::new(),
            t2: Vec::new(),
        }
    }
}

#[inline(always)]
fn self_rows4<'a, T>(a: &'a [T], b: &'a [T], c: &'a [T], d: &'a [T]) -> [&'a [T]; 4] {
    [a, b, c, d]
}
