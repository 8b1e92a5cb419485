//! # Pressure Poisson solver: multigrid-preconditioned conjugate gradients
//!
//! Solves the cell-centred 7-point problem of the projection,
//!
//! ```text
//! S p = Σ_{interior nbrs} (p_c − p_nb) + Σ_{Dirichlet boundary faces} 2 d_f p_c = b
//! ```
//!
//! i.e. S = −h²Δ_h with, per boundary face sample, either a homogeneous Neumann condition
//! (walls, d = 0) or a Dirichlet condition imposed through the ghost value p_g = 2P − p_c
//! (pressure patches, d = 1; the inhomogeneous part 2P is in b). S is symmetric positive
//! definite when at least one face is Dirichlet, and positive semi-definite with the constants
//! as its null space otherwise (then b and every iterate are kept mean-free).
//!
//! Scheme: preconditioned CG (Hestenes–Stiefel) with one symmetric geometric-multigrid V-cycle
//! as the preconditioner (Tatebe 1993, "The multigrid preconditioned conjugate gradient
//! method"). Cell-centred coarsening by 2×2×2 agglomeration while every dimension stays even
//! and ≥ 2 (72×48×112 → 36×24×56 → 18×12×28 → 9×6×14); coarse operators are rediscretised with
//! H = 2h and, on the boundary, the Dirichlet fraction d of a coarse face = mean of its four
//! fine faces. Restriction: b_H = ½ Σ_children r_h (the average, rescaled to the coarse h²);
//! prolongation: piecewise constant. Smoother: red–black Gauss–Seidel, red-then-black before
//! and black-then-red after the coarse correction, so the V-cycle is a symmetric operator and a
//! valid CG preconditioner. Coarsest level: banded Cholesky (f64), factored once.
//!
//! Precision: the CG (iterate, residual, matvec, dots) runs in the storage precision T; the
//! whole V-cycle runs in f32 whatever T is (the preconditioner need not be exact; it halves
//! the memory traffic of the cycle, ≈ 70 % of an iteration's). Since f32 rounding makes the
//! preconditioner slightly input-dependent, β is the flexible (Polak–Ribière) choice, which
//! keeps the convergence of exact MG-PCG (Notay 2000, SIAM J. Sci. Comput. 22:1444). The
//! attainable residual is set by the f64 recurrences, not by the f32 cycle.
//! Smoother kernel: a unit-stride, branch-free loop over each interior row (see
//! [`Op::sweep`]), bitwise equal to the cell-by-cell red–black update.
//!
//! Parallelism: every pass runs over z-planes with rayon; reductions are summed over
//! fixed-size chunks in a fixed order, so results are bitwise identical for any thread count.
//! All work arrays are allocated once in [`Poisson::new`]; [`Poisson::solve`] allocates nothing.

use super::real::Real;
use super::FluidError;
use crate::cpu::avx2_available;
use rayon::prelude::*;

/// Chunk length for deterministic parallel reductions.
const CHUNK: usize = 4096;

/// Row block of the vectorised sweep (stack scratch; longer rows are done in blocks).
const TB: usize = 256;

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

/// Red–black sweep pairs before and after the coarse correction.
const SWEEPS: usize = 2;

/// Σ aᵢ·bᵢ in f64 with four interleaved partial sums (lane i mod 4) combined as
/// (s₀ + s₁) + (s₂ + s₃), then the tail: a fixed order, so the result does not depend on the
/// thread count, and four independent add chains instead of one (a plain sequential sum, which
/// the compiler may not reorder, is bound by the latency of one add per element).
#[inline(always)]
fn dot_lanes<A: Real, B: Real>(a: &[A], b: &[B]) -> f64 {
    let n = a.len().min(b.len());
    let m = n - n % 4;
    let mut s = [0.0f64; 4];
    for (x, y) in a[..m].chunks_exact(4).zip(b[..m].chunks_exact(4)) {
        for l in 0..4 {
            s[l] += x[l].to_f64() * y[l].to_f64();
        }
    }
    let mut tail = 0.0f64;
    for (x, y) in a[m..n].iter().zip(&b[m..n]) {
        tail += x.to_f64() * y.to_f64();
    }
    (s[0] + s[1]) + (s[2] + s[3]) + tail
}

/// The operator of one level: dims and boundary corrections. Side order: x−, x+, y−, y+, z−, z+
/// (as `grid::Side::ALL`).
struct Op<T: Real> {
    n: [usize; 3],
    /// Per side: diagonal correction (2d − 1) of the boundary cell behind each face sample;
    /// −1 for a wall (the missing neighbour), +1 for a Dirichlet face.
    adj: [Vec<T>; 6],
    zero_row: Vec<T>,
    /// Per phase p (0, 1): over the cells q = i + n0·j of a plane, all ones where i + j + p is
    /// even, else zero; in f64 and f32 bit widths. The cells of colour c in plane k are those
    /// of phase (c + k) mod 2 (the blends of [`Op::sweep_plane`] and [`Op::sweep_row`]).
    mask64: [Vec<u64>; 2],
    mask32: [Vec<u32>; 2],
}

/// One multigrid level: its operator and its iterate, right-hand side and residual.
struct Level<T: Real> {
    op: Op<T>,
    x: Vec<T>,
    b: Vec<T>,
    /// The residual b − S x on the way down; on the way up, once restricted, the
    /// prolongation's scratch ([`Transfer::prolong_add`]).
    r: Vec<T>,
    /// Restriction scratch (coarse levels): fine residual reduced along x, then along x and y;
    /// the prolongation's y–z scratch on the way up.
    t1: Vec<T>,
    t2: Vec<T>,
}

/// Raw pointer for the in-place red–black sweep. Each task writes only cells of one colour in
/// its own z-plane and reads only cells of the other colour, so no value is read and written
/// concurrently.
#[derive(Clone, Copy)]
struct SharedMut<T>(*mut T);
unsafe impl<T> Send for SharedMut<T> {}
unsafe impl<T> Sync for SharedMut<T> {}

impl<T: Real> Op<T> {
    fn new(n: [usize; 3], adj: [Vec<T>; 6]) -> Self {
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

    fn len(&self) -> usize {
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
    fn adj_rows(&self, j: usize, k: usize) -> ([&[T]; 4], T, T) {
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
    fn apply(&self, x: &[T], b: Option<&[T]>, out: &mut [T]) {
        self.apply_dot(x, b, out, None);
    }

    fn apply_dot(&self, x: &[T], b: Option<&[T]>, out: &mut [T], dots: Option<&mut [f64]>) -> f64 {
        self.apply_dot_with(x, b, out, dots, avx2_available())
    }

    /// [`Op::apply_dot`], its planes compiled for AVX2 when `avx2` (which the CPU must have).
    fn apply_dot_with(&self, x: &[T], b: Option<&[T]>, out: &mut [T], dots: Option<&mut [f64]>, avx2: bool) -> f64 {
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
    fn apply_per_cell(&self, x: &[T], out: &mut [T]) {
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
    fn sweep(&self, x: &mut [T], b: &[T], colour: usize, first: bool) {
        self.sweep_with(x, b, colour, first, avx2_available())
    }

    /// [`Op::sweep`], its planes compiled for AVX2 when `avx2` (which the CPU must have).
    fn sweep_with(&self, x: &mut [T], b: &[T], colour: usize, first: bool, avx2: bool) {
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
    fn first_sweep_per_cell(&self, x: &mut [T], b: &[T], colour: usize) {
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
    fn sweep_planes(&self, x: &mut [T], b: &[T], colour: usize) {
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
    fn coarsen(&self) -> Op<T> {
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
    fn new(op: Op<T>) -> Self {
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

/// Banded Cholesky factor of the coarsest operator (f64), bandwidth `bw` = n0·n1.
struct BandCholesky {
    n: usize,
    bw: usize,
    /// Row i holds L[i][i−bw ..= i] at l[i*(bw+1) ..].
    l: Vec<f64>,
    y: Vec<f64>,
}

impl BandCholesky {
    fn new<T: Real>(lev: &Op<T>, singular: bool) -> Result<Self, FluidError> {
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

    fn solve<T: Real>(&mut self, b: &[T], x: &mut [T]) {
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

/// Outcome of one solve.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PoissonStats {
    pub iterations: usize,
    /// ‖b − S p‖₂ / ‖b‖₂ at exit.
    pub relative_residual: f64,
    /// max |b − S p| at exit (stencil units, i.e. h²·ρ/Δt × divergence).
    pub max_residual: f64,
}

/// MG-preconditioned CG for the pressure, with all work arrays owned.
pub struct Poisson<T: Real> {
    /// The fine operator in the storage precision (matvec and residual of the CG).
    fine: Op<T>,
    /// The multigrid hierarchy of the preconditioner, always in f32 (see [`Poisson::solve`]).
    levels: Vec<Level<f32>>,
    coarse: BandCholesky,
    singular: bool,
    r: Vec<T>,
    z: Vec<T>,
    d: Vec<T>,
    q: Vec<T>,
    partial: Vec<f64>,
    partial2: Vec<f64>,
    plane_partial: Vec<f64>,
    /// Grid transfers between level l and l + 1.
    transfer: Vec<Transfer>,
    /// Red–black sweep pairs before and after the coarse correction on the finest level and
    /// on the coarser ones (default [`SWEEPS`] both).
    sweeps: usize,
    coarse_sweeps: usize,
    /// Always materialise z in the storage precision (the reference path of a test).
    pub(super) eager_z: bool,
}

impl<T: Real> Poisson<T> {
    /// `dirichlet[s]`: per side s (x−, x+, y−, y+, z−, z+), one flag per boundary face sample
    /// (true = pressure prescribed), ordered as `Grid::side_dims`. `n`: cells per axis.
    pub fn new(n: [usize; 3], dirichlet: &[Vec<bool>; 6]) -> Result<Self, FluidError> {
        if n.iter().any(|&m| m < 2) {
            return Err(FluidError::Poisson(format!(
                "grid {}×{}×{}: need at least 2 cells per axis",
                n[0], n[1], n[2]
            )));
        }
        let adj: [Vec<T>; 6] = std::array::from_fn(|s| {
            dirichlet[s]
                .iter()
                .map(|&d| if d { T::ONE } else { -T::ONE })
                .collect()
        });
        let singular = !dirichlet.iter().any(|s| s.iter().any(|&d| d));
        let len = n[0] * n[1] * n[2];
        let fine = Op::new(n, adj);
        let mut levels = vec![Level::new(Op::new(
            n,
            std::array::from_fn(|s| fine.adj[s].iter().map(|v| v.to_f64() as f32).collect()),
        ))];
        loop {
            let l = levels[levels.len() - 1].op.n;
            let even = l.iter().all(|&m| m % 2 == 0 && m >= 4);
            if !even || l[0] * l[1] * l[2] <= 64 {
                break;
            }
            let c = levels[levels.len() - 1].op.coarsen();
            let mut lev = Level::new(c);
            let cn = lev.op.n;
            lev.t1 = vec![0.0; cn[0] * 2 * cn[1] * 2 * cn[2]];
            lev.t2 = vec![0.0; cn[0] * cn[1] * 2 * cn[2]];
            levels.push(lev);
        }
        let last = &levels[levels.len() - 1].op;
        let bw = last.n[0] * last.n[1];
        if last.len() * (bw + 1) > 20_000_000 {
            return Err(FluidError::Poisson(format!(
                "grid {}×{}×{} coarsens only to {}×{}×{}, too large for the direct coarse solve; use cell counts with more factors of two (e.g. multiples of 8)",
                n[0], n[1], n[2], last.n[0], last.n[1], last.n[2]
            )));
        }
        let coarse = BandCholesky::new(last, singular)?;
        let transfer = levels[1..].iter().map(|l| Transfer::new(l.op.n)).collect();
        Ok(Poisson {
            fine,
            levels,
            coarse,
            singular,
            r: vec![T::ZERO; len],
            z: vec![T::ZERO; len],
            d: vec![T::ZERO; len],
            q: vec![T::ZERO; len],
            partial: vec![0.0; len.div_ceil(CHUNK)],
            partial2: vec![0.0; len.div_ceil(CHUNK)],
            plane_partial: vec![0.0; n[2]],
            transfer,
            sweeps: SWEEPS,
            coarse_sweeps: SWEEPS,
            eager_z: false,
        })
    }

    /// Number of multigrid levels and the coarsest dims.
    pub fn levels(&self) -> (usize, [usize; 3]) {
        (self.levels.len(), self.levels[self.levels.len() - 1].op.n)
    }

    pub fn is_singular(&self) -> bool {
        self.singular
    }

    /// y = S x on the fine grid.
    pub fn apply(&self, x: &[T], y: &mut [T]) {
        self.fine.apply(x, None, y);
    }

    /// The fine-level residual of the last solve (b − S p).
    pub fn residual(&self) -> &[T] {
        &self.r
    }

    /// Deterministic f64 dot product (fixed chunks, each summed by [`dot_lanes`], the chunks
    /// summed in order).
    fn dot<A: Real, B: Real>(partial: &mut [f64], a: &[A], b: &[B]) -> f64 {
        partial
            .par_iter_mut()
            .zip(a.par_chunks(CHUNK).zip(b.par_chunks(CHUNK)))
            .for_each(|(p, (a, b))| {
                *p = dot_lanes(a, b);
            });
        partial.iter().sum()
    }

    /// (a·b, a·c), deterministic as [`Self::dot`], chunk by chunk (the second dot reads the
    /// chunk of a from cache).
    fn dot2<A: Real, B: Real>(p1: &mut [f64], p2: &mut [f64], a: &[A], b: &[B], c: &[B]) -> (f64, f64) {
        p1.par_iter_mut()
            .zip(p2.par_iter_mut())
            .zip(a.par_chunks(CHUNK).zip(b.par_chunks(CHUNK).zip(c.par_chunks(CHUNK))))
            .for_each(|((s1, s2), (a, (b, c)))| {
                *s1 = dot_lanes(a, b);
                *s2 = dot_lanes(a, c);
            });
        (p1.iter().sum(), p2.iter().sum())
    }

    fn mean_free(partial: &mut [f64], v: &mut [T]) {
        partial
            .par_iter_mut()
            .zip(v.par_chunks(CHUNK))
            .for_each(|(p, c)| *p = c.iter().map(|x| x.to_f64()).sum());
        let m = T::from_f64(partial.iter().sum::<f64>() / v.len() as f64);
        v.par_iter_mut().for_each(|x| *x -= m);
    }

    /// levels[0].x = M⁻¹ levels[0].b: one symmetric V-cycle from a zero initial guess.
    fn vcycle(&mut self) {
        let nl = self.levels.len();
        for l in 0..nl - 1 {
            let sweeps = if l == 0 { self.sweeps } else { self.coarse_sweeps };
            let lev = &mut self.levels[l];
            lev.op.sweep(&mut lev.x, &lev.b, 0, true);
            lev.op.sweep(&mut lev.x, &lev.b, 1, false);
            for _ in 1..sweeps {
                lev.op.sweep(&mut lev.x, &lev.b, 0, false);
                lev.op.sweep(&mut lev.x, &lev.b, 1, false);
            }
            lev.op.apply(&lev.x, Some(&lev.b), &mut lev.r);
            let (fine, coarse) = self.levels.split_at_mut(l + 1);
            self.transfer[l].restrict(&fine[l], &mut coarse[0]);
        }
        {
            let lev = &mut self.levels[nl - 1];
            self.coarse.solve(&lev.b, &mut lev.x);
        }
        for l in (0..nl - 1).rev() {
            let sweeps = if l == 0 { self.sweeps } else { self.coarse_sweeps };
            let (fine, coarse) = self.levels.split_at_mut(l + 1);
            self.transfer[l].prolong_add(&mut coarse[0], &mut fine[l]);
            let lev = &mut fine[l];
            for _ in 0..sweeps {
                lev.op.sweep(&mut lev.x, &lev.b, 1, false);
                lev.op.sweep(&mut lev.x, &lev.b, 0, false);
            }
        }
    }

    /// Set the number of sweep pairs per smoothing step on the finest level and on the coarser
    /// ones (benchmark of cycle cost × iterations).
    #[cfg(test)]
    pub(crate) fn set_sweeps(&mut self, fine: usize, coarse: usize) {
        self.sweeps = fine.max(1);
        self.coarse_sweeps = coarse.max(1);
    }

    /// On-CPU nanoseconds of the calling thread (Linux `/proc/thread-self/schedstat`, first
    /// field), or `None` where that is not available. Used by the benchmarks, which run on a
    /// shared, loaded machine where wall time mostly measures the other users.
    #[cfg(test)]
    pub(crate) fn thread_cpu_ns() -> Option<u64> {
        let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
        s.split_whitespace().next()?.parse().ok()
    }

    /// Side-by-side fine-level half sweep, strided scalar (before) vs vectorised (after):
    /// `reps` rounds, each timing one call of each, alternating; returns on-CPU seconds per
    /// call (scalar, vector) of the calling thread, and wall seconds (scalar, vector).
    #[cfg(test)]
    pub(crate) fn sweep_timings(&mut self, reps: usize) -> Option<[f64; 4]> {
        use std::time::Instant;
        let op = &self.fine;
        let b: Vec<T> = (0..op.len())
            .map(|i| T::from_f64(((i * 7919) % 1000) as f64 * 1e-3))
            .collect();
        let mut x = vec![T::ZERO; op.len()];
        let mut acc = [0.0f64; 4];
        for r in 0..reps {
            for which in 0..2 {
                let (c0, t0) = (Self::thread_cpu_ns()?, Instant::now());
                if which == 0 {
                    op.sweep_planes(&mut x, &b, r & 1);
                } else {
                    op.sweep(&mut x, &b, r & 1, false);
                }
                let wall = t0.elapsed().as_secs_f64();
                let cpu = (Self::thread_cpu_ns()? - c0) as f64 * 1e-9;
                acc[which] += cpu / reps as f64;
                acc[2 + which] += wall / reps as f64;
            }
        }
        Some(acc)
    }

    /// Seconds per call of each fine-level kernel, `reps` calls each (benchmark profile).
    #[cfg(test)]
    pub(crate) fn kernel_timings(&mut self, reps: usize) -> Vec<(&'static str, f64)> {
        use std::time::Instant;
        let mut out = Vec::new();
        let time = |f: &mut dyn FnMut()| {
            let t = Instant::now();
            for _ in 0..reps {
                f();
            }
            t.elapsed().as_secs_f64() / reps as f64
        };
        self.r
            .iter_mut()
            .enumerate()
            .for_each(|(i, v)| *v = T::from_f64(((i * 7919) % 1000) as f64 * 1e-3));
        self.d.copy_from_slice(&self.r);
        let (d, q) = (&self.d, &mut self.q);
        let op = &self.fine;
        out.push(("matvec S·d", time(&mut || op.apply(d, None, q))));
        let mut x = vec![T::ZERO; op.len()];
        out.push((
            "red–black half sweep (storage precision)",
            time(&mut || op.sweep(&mut x, d, 0, false)),
        ));
        out.push((
            "red–black half sweep, scalar (before)",
            time(&mut || op.sweep_planes(&mut x, d, 0)),
        ));
        let lev = &mut self.levels[0];
        for (o, i) in lev.b.iter_mut().zip(&self.r) {
            *o = i.to_f64() as f32;
        }
        out.push((
            "f32 red–black half sweep (preconditioner)",
            time(&mut || lev.op.sweep(&mut lev.x, &lev.b, 0, false)),
        ));
        out.push((
            "f32 first half sweep from x = 0 (preconditioner)",
            time(&mut || lev.op.sweep(&mut lev.x, &lev.b, 0, true)),
        ));
        out.push((
            "residual b − S x",
            time(&mut || lev.op.apply(&lev.x, Some(&lev.b), &mut lev.r)),
        ));
        if self.levels.len() > 1 {
            let (fine, coarse) = self.levels.split_at_mut(1);
            let tr = &self.transfer[0];
            out.push((
                "restriction",
                time(&mut || tr.restrict(&fine[0], &mut coarse[0])),
            ));
            out.push((
                "prolongation",
                time(&mut || tr.prolong_add(&mut coarse[0], &mut fine[0])),
            ));
        }
        out.push(("whole V-cycle", time(&mut || self.precondition())));
        out
    }

    /// With f32 storage, swap r ↔ levels[0].b and z ↔ levels[0].x (no copy); returns false
    /// (and does nothing) for any other storage type.
    fn swap_f32(&mut self) -> bool {
        use std::any::Any;
        let lev0 = &mut self.levels[0];
        match (
            (&mut self.r as &mut dyn Any).downcast_mut::<Vec<f32>>(),
            (&mut self.z as &mut dyn Any).downcast_mut::<Vec<f32>>(),
        ) {
            (Some(r), Some(z)) => {
                std::mem::swap(r, &mut lev0.b);
                std::mem::swap(z, &mut lev0.x);
                true
            }
            _ => false,
        }
    }

    /// z = M⁻¹ r: one f32 V-cycle. f32 storage swaps its buffers in and out of level 0;
    /// other storage is rounded to f32 on the way in and widened on the way out (benchmark).
    #[cfg(test)]
    fn precondition(&mut self) {
        if self.precondition_lazy(false) {
            self.widen_z();
        }
    }

    /// Whether z may stay in level 0's f32 iterate during a solve: f64 storage of a
    /// non-singular problem (a singular one makes z mean-free in the storage precision).
    fn lazy_z(&self) -> bool {
        T::NAME != "f32" && !self.singular && !self.eager_z
    }

    /// The V-cycle of [`Self::precondition`]. With `b_ready`, level 0's right-hand side already
    /// holds r rounded to f32 (written by the CG update). Returns true when z was left in
    /// level 0's f32 iterate ([`Self::lazy_z`]), to be widened where it is read (exactly, so
    /// that the CG sees the same bits as from a widened copy); false when z is in `self.z`.
    fn precondition_lazy(&mut self, b_ready: bool) -> bool {
        if self.swap_f32() {
            self.vcycle();
            self.swap_f32();
            if self.singular {
                Self::mean_free(&mut self.partial, &mut self.z);
            }
            return false;
        }
        if !b_ready {
            let lev0 = &mut self.levels[0];
            lev0.b
                .par_chunks_mut(CHUNK)
                .zip(self.r.par_chunks(CHUNK))
                .for_each(|(o, i)| o.iter_mut().zip(i).for_each(|(o, i)| *o = i.to_f64() as f32));
        }
        self.vcycle();
        if self.lazy_z() {
            return true;
        }
        self.widen_z();
        if self.singular {
            Self::mean_free(&mut self.partial, &mut self.z);
        }
        false
    }

    /// z = level 0's f32 iterate, widened to the storage precision.
    fn widen_z(&mut self) {
        let lev0 = &self.levels[0];
        self.z
            .par_chunks_mut(CHUNK)
            .zip(lev0.x.par_chunks(CHUNK))
            .for_each(|(o, i)| o.iter_mut().zip(i).for_each(|(o, &i)| *o = T::from_f64(i as f64)));
    }

    /// Solve S p = b to ‖b − S p‖₂ ≤ rtol·‖b‖₂ from the given `p` (warm start), at most
    /// `max_iter` CG iterations. When the problem is singular (no Dirichlet face), `b` is made
    /// mean-free first (it is, up to round-off, whenever the walls carry no net flux).
    pub fn solve(
        &mut self,
        p: &mut [T],
        b: &mut [T],
        rtol: f64,
        max_iter: usize,
    ) -> Result<PoissonStats, FluidError> {
        if self.singular {
            Self::mean_free(&mut self.partial, b);
        }
        let bnorm = Self::dot(&mut self.partial, b, b).sqrt();
        if !bnorm.is_finite() {
            return Err(FluidError::Poisson(format!(
                "right-hand side is not finite (‖b‖₂ = {bnorm})"
            )));
        }
        if bnorm == 0.0 {
            p.par_iter_mut().for_each(|v| *v = T::ZERO);
            self.r.par_iter_mut().for_each(|v| *v = T::ZERO);
            return Ok(PoissonStats::default());
        }
        let tol = rtol * bnorm;
        self.fine.apply(p, Some(b), &mut self.r);
        let mut res = Self::dot(&mut self.partial, &self.r, &self.r).sqrt();
        let mut it = 0;
        if res > tol {
            // With f64 storage z stays in level 0's f32 iterate (`lazy`): it is widened where
            // it is read, and the update below also writes r rounded to f32 into level 0's
            // right-hand side, so neither conversion pass is needed.
            let lazy = self.precondition_lazy(false);
            let mut rz = if lazy {
                let x32 = &self.levels[0].x;
                self.d.par_iter_mut().zip(x32.par_iter()).for_each(|(d, &z)| *d = T::from_f64(z as f64));
                Self::dot(&mut self.partial, &self.r, x32)
            } else {
                self.d.copy_from_slice(&self.z);
                Self::dot(&mut self.partial, &self.r, &self.z)
            };
            loop {
                it += 1;
                let dq = self.fine.apply_dot(
                    &self.d,
                    None,
                    &mut self.q,
                    Some(&mut self.plane_partial),
                );
                if !(dq > 0.0) || !rz.is_finite() {
                    return Err(FluidError::Poisson(format!(
                        "CG breakdown at iteration {it}: dᵀSd = {dq:e}, rᵀz = {rz:e} (non-finite input or an indefinite preconditioner)"
                    )));
                }
                let alpha = T::from_f64(rz / dq);
                // Fused: p += α d, r −= α q, and ‖r‖² per chunk (and, lazy, r in f32 for the
                // next V-cycle).
                let (d, q) = (&self.d, &self.q);
                let b32: &mut [f32] = if lazy { &mut self.levels[0].b } else { &mut [] };
                let update = |pc: &mut [T], rc: &mut [T], dc: &[T], qc: &[T], bc: &mut [f32]| {
                    for i in 0..pc.len() {
                        pc[i] += alpha * dc[i];
                        rc[i] -= alpha * qc[i];
                    }
                    for (b, r) in bc.iter_mut().zip(rc.iter()) {
                        *b = r.to_f64() as f32;
                    }
                    dot_lanes(rc, rc)
                };
                let parts = self.partial.par_iter_mut().zip(p.par_chunks_mut(CHUNK).zip(self.r.par_chunks_mut(CHUNK))).zip(d.par_chunks(CHUNK).zip(q.par_chunks(CHUNK)));
                if lazy {
                    parts.zip(b32.par_chunks_mut(CHUNK)).for_each(|(((acc, (pc, rc)), (dc, qc)), bc)| *acc = update(pc, rc, dc, qc, bc));
                } else {
                    parts.for_each(|((acc, (pc, rc)), (dc, qc))| *acc = update(pc, rc, dc, qc, &mut []));
                }
                res = self.partial.iter().sum::<f64>().sqrt();
                if res <= tol {
                    break;
                }
                if it >= max_iter {
                    return Err(FluidError::Poisson(format!(
                        "pressure solve did not converge: relative residual {:.3e} after {it} iterations (tolerance {rtol:e})",
                        res / bnorm
                    )));
                }
                self.precondition_lazy(lazy);
                // Flexible (Polak–Ribière) β = z⁺·(r⁺ − r)/(z·r) = −α z⁺·q/(z·r): equal to
                // the Fletcher–Reeves z⁺·r⁺/(z·r) for an exactly symmetric preconditioner, and
                // robust to the rounding of the f32 V-cycle (Notay 2000, "Flexible conjugate
                // gradients"). Both dots in one pass.
                let (rz_new, zq) = if lazy {
                    Self::dot2(&mut self.partial, &mut self.partial2, &self.levels[0].x, &self.r, &self.q)
                } else {
                    Self::dot2(&mut self.partial, &mut self.partial2, &self.z, &self.r, &self.q)
                };
                let beta = T::from_f64(-(rz / dq) * zq / rz);
                rz = rz_new;
                if lazy {
                    let x32 = &self.levels[0].x;
                    self.d.par_iter_mut().zip(x32.par_iter()).for_each(|(d, &zv)| *d = T::from_f64(zv as f64) + beta * *d);
                } else {
                    let z = &self.z;
                    self.d.par_iter_mut().zip(z.par_iter()).for_each(|(d, &zv)| *d = zv + beta * *d);
                }
            }
        }
        if self.singular {
            Self::mean_free(&mut self.partial, p);
        }
        let max_residual = super::field::max_abs(&self.r);
        Ok(PoissonStats {
            iterations: it,
            relative_residual: res / bnorm,
            max_residual,
        })
    }
}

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
struct Transfer {
    ax: [Interp1; 3],
}

impl Transfer {
    fn new(nc: [usize; 3]) -> Self {
        Transfer {
            ax: nc.map(Interp1::new),
        }
    }

    /// b_H = ½ Pᵀ r_h, applied one axis at a time (x, then y, then z) through the coarse
    /// level's scratch arrays: ≈ 3.5 multiply-adds per fine cell instead of 8.
    fn restrict<T: Real>(&self, fine: &Level<T>, coarse: &mut Level<T>) {
        self.restrict_impl::<T, false>(fine, coarse)
    }

    /// [`Transfer::restrict`]; with `TABLES`, every coarse cell of the x pass through the
    /// index tables (the reference of the bitwise test).
    fn restrict_impl<T: Real, const TABLES: bool>(&self, fine: &Level<T>, coarse: &mut Level<T>) {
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
    fn prolong_add<T: Real>(&self, coarse: &mut Level<T>, fine: &mut Level<T>) {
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
    fn prolong_add_per_cell<T: Real>(&self, coarse: &Level<T>, fine: &mut Level<T>) {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Per side s of an n grid, one flag per boundary face sample q: `flag(s, q)`.
    fn side_flags(n: [usize; 3], flag: impl Fn(usize, usize) -> bool) -> [Vec<bool>; 6] {
        std::array::from_fn(|s| {
            let m = match s / 2 {
                0 => n[1] * n[2],
                1 => n[0] * n[2],
                _ => n[0] * n[1],
            };
            (0..m).map(|q| flag(s, q)).collect()
        })
    }

    /// The diagonal corrections of Dirichlet flags: +1 for a Dirichlet face, −1 for a wall.
    fn adj_of<T: Real>(dir: &[Vec<bool>; 6]) -> [Vec<T>; 6] {
        std::array::from_fn(|s| dir[s].iter().map(|&d| if d { T::ONE } else { -T::ONE }).collect())
    }

    /// The vectorised half sweep must reproduce the strided scalar one bit for bit (same
    /// updates, same summation order), on a grid with Dirichlet patches on several sides, odd
    /// and even row lengths, a row longer than the block `TB`, both colours, and 1 / 2 threads.
    /// The four-lane dot covers every element, tail included (integer data: exact sums), and
    /// reads f32 against f64 as the widened values.
    #[test]
    fn dot_lanes_sums_every_element() {
        for n in 0..12usize {
            let a: Vec<f64> = (1..=n).map(|i| i as f64).collect();
            let b = vec![1.0f32; n];
            assert_eq!(dot_lanes(&a, &b), (n * (n + 1) / 2) as f64, "n = {n}");
            let sq: f64 = (1..=n).map(|i| (i * i) as f64).sum();
            assert_eq!(dot_lanes(&a, &a), sq, "n = {n}");
        }
    }

    /// The CG that leaves z in the f32 V-cycle's iterate (f64 storage) gives bitwise the
    /// solution, residual and iteration count of the one that widens z into its own array,
    /// with a patch of Dirichlet faces and with none (singular: z is materialised there).
    #[test]
    fn lazy_z_is_bitwise_the_materialised_z() {
        let n = [16usize, 8, 12];
        for with_patch in [true, false] {
            let dir: [Vec<bool>; 6] = side_flags(n, |s, q| with_patch && s == 4 && q % 5 < 2);
            let len = n[0] * n[1] * n[2];
            let b0: Vec<f64> = (0..len).map(|i| ((i * 7919) % 1013) as f64 * 1e-3 - 0.5).collect();
            let solve = |eager: bool| {
                let mut ps = Poisson::<f64>::new(n, &dir).unwrap();
                assert_eq!(ps.is_singular(), !with_patch);
                ps.eager_z = eager;
                assert_eq!(ps.lazy_z(), with_patch && !eager);
                let (mut p, mut b) = (vec![0.0; len], b0.clone());
                let st = ps.solve(&mut p, &mut b, 1e-10, 200).unwrap();
                (p, ps.r.clone(), st.iterations)
            };
            let (lazy, eager) = (solve(false), solve(true));
            assert!(lazy.2 > 3, "{} iterations", lazy.2);
            assert_eq!(lazy.2, eager.2, "iterations");
            let same = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
            assert!(same(&lazy.0, &eager.0) && same(&lazy.1, &eager.1), "patch {with_patch}: p or r differ");
        }
    }

    /// The restriction's pair loop gives bitwise the restriction through the index tables,
    /// f64 and f32, on coarse rows of 1 to 5 and 36 cells.
    #[test]
    fn restriction_matches_the_table_form() {
        fn check<T: Real>(nc: [usize; 3]) {
            let n = nc.map(|c| 2 * c);
            let mut fine = Level::new(Op::<T>::new(n, std::array::from_fn(|_| Vec::new())));
            fine.r.iter_mut().enumerate().for_each(|(i, v)| *v = T::from_f64(((i * 7919) % 1013) as f64 * 1e-3 - 0.4));
            let coarse = || {
                let mut c = Level::new(Op::<T>::new(nc, std::array::from_fn(|_| Vec::new())));
                c.t1 = vec![T::ZERO; nc[0] * n[1] * n[2]];
                c.t2 = vec![T::ZERO; nc[0] * nc[1] * n[2]];
                c
            };
            let (mut a, mut b) = (coarse(), coarse());
            let tr = Transfer::new(nc);
            tr.restrict(&fine, &mut a);
            tr.restrict_impl::<T, true>(&fine, &mut b);
            assert!(a.b.iter().any(|v| *v != T::ZERO));
            assert!(a.b.iter().zip(&b.b).all(|(p, q)| p.to_f64().to_bits() == q.to_f64().to_bits()), "{} coarse {nc:?}", T::NAME);
        }
        for nc in [[1, 2, 3], [2, 3, 2], [3, 2, 4], [4, 1, 2], [5, 3, 2], [36, 24, 56]] {
            check::<f64>(nc);
            check::<f32>(nc);
        }
    }

    /// The AVX2 builds of the sweep and of the operator (with its dot) give bitwise the
    /// baseline builds, f64 and f32, with Dirichlet patches (checked only where the CPU has
    /// AVX2; the assertion that it ran says so).
    #[test]
    fn avx2_planes_are_bitwise_the_baseline_ones() {
        fn check<T: Real>(n: [usize; 3]) -> bool {
            if !avx2_available() {
                return false;
            }
            let adj: [Vec<T>; 6] = adj_of(&side_flags(n, |s, q| (q * 7 + s) % 3 == 0));
            let op = Op::new(n, adj);
            let len = op.len();
            let b: Vec<T> = (0..len).map(|i| T::from_f64(((i * 7919) % 1013) as f64 * 1e-3 - 0.4)).collect();
            let x0: Vec<T> = (0..len).map(|i| T::from_f64(((i * 104_729) % 997) as f64 * 1e-3)).collect();
            let same = |a: &[T], c: &[T]| a.iter().zip(c).all(|(p, q)| p.to_f64().to_bits() == q.to_f64().to_bits());
            let (mut xa, mut xb) = (x0.clone(), x0.clone());
            for colour in [0, 1, 1, 0] {
                op.sweep_with(&mut xa, &b, colour, false, true);
                op.sweep_with(&mut xb, &b, colour, false, false);
                assert!(same(&xa, &xb), "{} sweep, grid {n:?}", T::NAME);
            }
            let (mut oa, mut ob) = (vec![T::ZERO; len], vec![T::ZERO; len]);
            let (mut da, mut db) = (vec![0.0; n[2]], vec![0.0; n[2]]);
            let sa = op.apply_dot_with(&x0, Some(&b), &mut oa, Some(&mut da), true);
            let sb = op.apply_dot_with(&x0, Some(&b), &mut ob, Some(&mut db), false);
            assert!(same(&oa, &ob) && sa.to_bits() == sb.to_bits(), "{} operator, grid {n:?}", T::NAME);
            true
        }
        let mut ran = false;
        for n in [[7usize, 5, 6], [TB + 9, 3, 4], [72, 6, 5]] {
            ran |= check::<f64>(n);
            ran |= check::<f32>(n);
        }
        assert_eq!(ran, avx2_available(), "the AVX2 builds ran wherever the CPU has AVX2");
    }

    /// The operator, with and without b and its plane dots, gives bitwise the cell-by-cell
    /// form (b − S x, Σ x·out row by row), f64 and f32, 1 and 2 threads, Dirichlet patches on
    /// every side, thin grids (rows and planes that are all boundary).
    #[test]
    fn apply_matches_the_cell_by_cell_operator() {
        fn check<T: Real>(n: [usize; 3]) {
            let adj: [Vec<T>; 6] = adj_of(&side_flags(n, |s, q| (q * 5 + s) % 3 == 0));
            let op = Op::new(n, adj);
            let len = op.len();
            let b: Vec<T> = (0..len).map(|i| T::from_f64(((i * 7919) % 1013) as f64 * 1e-3 - 0.4)).collect();
            let x: Vec<T> = (0..len).map(|i| T::from_f64(((i * 104_729) % 997) as f64 * 1e-3 - 0.3)).collect();
            let mut want = vec![T::ZERO; len];
            op.apply_per_cell(&x, &mut want);
            let bits = |v: &[T]| v.iter().map(|a| a.to_f64().to_bits()).collect::<Vec<_>>();
            let res: Vec<T> = b.iter().zip(&want).map(|(&bv, &w)| bv - w).collect();
            let pl = n[0] * n[1];
            let dot_want: f64 = (0..n[2])
                .map(|k| (0..n[1]).map(|j| {
                    let o = pl * k + n[0] * j;
                    dot_lanes(&x[o..o + n[0]], &res[o..o + n[0]])
                }).fold(0.0, |a, d| a + d))
                .sum();
            for threads in [1, 2] {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
                pool.install(|| {
                    let mut out = vec![T::ZERO; len];
                    op.apply(&x, None, &mut out);
                    assert_eq!(bits(&out), bits(&want), "{} S x, grid {n:?}, {threads} threads", T::NAME);
                    let mut dots = vec![0.0; n[2]];
                    let d = op.apply_dot(&x, Some(&b), &mut out, Some(&mut dots));
                    assert_eq!(bits(&out), bits(&res), "{} b − S x, grid {n:?}", T::NAME);
                    assert_eq!(d.to_bits(), dot_want.to_bits(), "{} Σ x·(b − S x), grid {n:?}", T::NAME);
                });
            }
        }
        for n in [[7usize, 5, 6], [8, 4, 5], [72, 6, 5], [3, 3, 3], [4, 2, 2], [2, 3, 4], [9, 1, 3]] {
            check::<f64>(n);
            check::<f32>(n);
        }
    }

    /// The first half sweep from x = 0 gives bitwise the cell-by-cell `first` pass (b/diag on
    /// one colour, 0 on the other, whatever x held), with Dirichlet patches on several sides.
    #[test]
    fn first_sweep_matches_the_cell_by_cell_pass() {
        for n in [[7usize, 5, 6], [8, 4, 5], [2, 3, 4], [3, 3, 3], [72, 6, 5], [9, 4, 4]] {
            let adj: [Vec<f32>; 6] = adj_of(&side_flags(n, |s, q| (q * 7 + s) % 3 == 0));
            let op = Op::new(n, adj);
            let len = op.len();
            let b: Vec<f32> = (0..len).map(|i| ((i * 7919) % 1013) as f32 * 1e-3 - 0.4).collect();
            for colour in [0, 1] {
                let (mut xa, mut xb) = (vec![9.0f32; len], vec![-3.0f32; len]);
                op.sweep(&mut xa, &b, colour, true);
                op.first_sweep_per_cell(&mut xb, &b, colour);
                assert!(xa.iter().zip(&xb).all(|(p, q)| p.to_bits() == q.to_bits()), "grid {n:?}, colour {colour}");
                assert!(xa.contains(&0.0) && xa.iter().any(|&v| v != 0.0));
            }
        }
    }

    /// The row-wise prolongation reproduces the per-cell one bit for bit (the same expression
    /// per value), f64 and f32, on coarse grids with sides of 1, 2 and odd lengths, and rows
    /// longer than the stack scratch.
    #[test]
    fn prolongation_matches_the_per_cell_form() {
        fn check<T: Real>(nc: [usize; 3]) {
            let level = |n: [usize; 3], seed: usize| {
                let op = Op::<T>::new(n, std::array::from_fn(|_| Vec::new()));
                let mut l = Level::new(op);
                l.x.iter_mut().enumerate().for_each(|(i, v)| *v = T::from_f64(((i * seed) % 1013) as f64 * 1e-3 - 0.4));
                l
            };
            let mut coarse = level(nc, 7919);
            coarse.t1 = vec![T::ZERO; nc[0] * 2 * nc[1] * 2 * nc[2]];
            let (mut a, mut b) = (level(nc.map(|c| 2 * c), 104_729), level(nc.map(|c| 2 * c), 104_729));
            let tr = Transfer::new(nc);
            tr.prolong_add(&mut coarse, &mut a);
            tr.prolong_add_per_cell(&coarse, &mut b);
            assert!(a.x.iter().zip(&b.x).all(|(p, q)| p.to_f64().to_bits() == q.to_f64().to_bits()), "{} coarse {nc:?}", T::NAME);
            assert!(a.x.iter().zip(&level(nc.map(|c| 2 * c), 104_729).x).any(|(p, q)| p != q), "the correction was added");
        }
        for nc in [[3, 2, 4], [5, 3, 2], [1, 2, 3], [2, 3, 2], [36, 24, 56], [TB + 3, 2, 2]] {
            check::<f64>(nc);
            check::<f32>(nc);
        }
    }

    /// The blocked, blended sweep gives bitwise the strided cell-by-cell one, f64 and f32, with
    /// Dirichlet patches on every side (boundary rows through the zero-row form), rows longer
    /// than the block scratch, and 1 and 2 threads.
    #[test]
    fn poisson_vector_sweep_matches_scalar() {
        fn check<T: Real>(n: [usize; 3]) {
            let dir: [Vec<bool>; 6] = side_flags(n, |s, q| (q * 7 + s) % 3 == 0);
            let adj: [Vec<T>; 6] = adj_of(&dir);
            let op = Op::new(n, adj);
            let len = op.len();
            let b: Vec<T> = (0..len).map(|i| T::from_f64(((i * 7919) % 1013) as f64 * 1e-3 - 0.4)).collect();
            let x0: Vec<T> = (0..len).map(|i| T::from_f64(((i * 104729) % 997) as f64 * 1e-3)).collect();
            for threads in [1, 2] {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
                pool.install(|| {
                    let (mut xs, mut xv) = (x0.clone(), x0.clone());
                    for colour in [0, 1, 1, 0, 0, 1] {
                        op.sweep_planes(&mut xs, &b, colour);
                        op.sweep(&mut xv, &b, colour, false);
                        // Exact: identical arithmetic in identical order.
                        assert!(
                            xs.iter().zip(&xv).all(|(a, c)| a.to_f64().to_bits() == c.to_f64().to_bits()),
                            "{} grid {n:?}, colour {colour}, {threads} threads: vector sweep differs",
                            T::NAME
                        );
                    }
                });
            }
        }
        for n in [[7usize, 5, 6], [8, 4, 5], [TB + 9, 3, 4], [3, 3, 3], [4, 2, 2], [72, 6, 5], [9, 6, 5]] {
            check::<f64>(n);
            check::<f32>(n);
        }
    }

    /// Time of the f32 half sweep per cell against the row length (1 thread, a cube-ish box of
    /// Neumann sides): a fixed cost per row shows as time per cell falling with n0. The same
    /// benchmark built on the earlier row-by-row sweep, alternated: 0.88 / 0.76 / 1.28 / 1.06 /
    /// 1.88 ns per cell for the five boxes, this code 0.53 / 0.44 / 0.67 / 0.65 / 1.05 (a fit
    /// a + c/n0: about 14 ns a row before, 5 now, and 0.68 → 0.46 ns per cell).
    #[test]
    #[ignore = "benchmark: cargo test --release --no-default-features --lib fluid::poisson::tests::bench_sweep_row_length -- --ignored --nocapture"]
    fn bench_sweep_row_length() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
        pool.install(|| {
            for n in [[72usize, 48, 112], [250, 48, 32], [24, 48, 112], [36, 24, 56], [18, 12, 28]] {
                let adj: [Vec<f32>; 6] = adj_of(&side_flags(n, |_, _| false));
                let op = Op::new(n, adj);
                let len = op.len();
                let b: Vec<f32> = (0..len).map(|i| ((i * 7919) % 1013) as f32 * 1e-3 - 0.4).collect();
                let mut x = vec![0.0f32; len];
                let reps = (40_000_000 / len).max(10);
                for _ in 0..3 {
                    op.sweep(&mut x, &b, 0, false);
                }
                let t = std::time::Instant::now();
                for r in 0..reps {
                    op.sweep(&mut x, &b, r & 1, false);
                }
                let ns = t.elapsed().as_secs_f64() * 1e9 / (reps * len) as f64;
                println!("f32 half sweep {n:?}: {ns:.3} ns/cell");
            }
        });
    }
}
