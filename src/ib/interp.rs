//! # Interpolation and spreading on the MAC grid
//!
//! The discrete IB coupling operators (Peskin 2002, Acta Numerica §6), component by component on
//! the staggered grid: component a of velocity and force density lives at the faces normal to
//! a (see `crate::grid` for the cell drawing), so each component has its own sample lattice and
//! its own kernel weights. For a marker l at X_l and a face sample x on axis a,
//!
//! ```text
//! w_a(x, X_l) = δ((x−X)/h) δ((y−Y)/h) δ((z−Z)/h)                  (dimensionless, Σ_x w = 1)
//! interpolation  (J u)_a(X_l) = Σ_x u_a(x) w_a(x, X_l)             (cm/s at the marker)
//! spreading      (S F)_a(x)   = Σ_l F_{l,a} w_a(x, X_l) / h³       (dyn/cm³ on the grid)
//! ```
//!
//! with F_l the force on marker l in dyn. Grid fields are `T: Real` (f32 or f64); positions
//! and weights are f64. With f64 fields every sum is in f64. With f32 fields the portable
//! kernels also sum in f64 and round once at the grid, while the AVX2 kernels (`ib::simd`, the
//! ones in use on a CPU that has them) multiply and add in 8 f32 lanes for interior supports:
//! a few f32 roundings of each value, the precision the field is stored in, for 1.4–1.6× the
//! speed (BENCHMARKS.md, immersed boundary). They are adjoint in the inner products
//! the physics uses, ⟨J u, F⟩ = Σ_l U_l·F_l = Σ_x u(x)·(S F)(x) h³ = ⟨u, S F⟩_h, to the
//! round-off of the arithmetic they use, because both use the same weights.
//!
//! Samples outside the stored array (a marker within 2.5 h of the box) are dropped by both
//! operators alike, so adjointness holds everywhere; force and torque are conserved exactly only
//! for markers whose five-sample support lies inside the array.
//!
//! ## Parallel spreading without races
//! [`Stencils`] computes each marker's weights once per configuration (used by spreading and by
//! the interpolation that follows at the same positions) and buckets the markers by the first
//! z-plane of their support (a counting sort). Where the weights serve one interpolation
//! only (the IB step's X^n), [`interpolate_at`] computes them block by block into scratch and
//! uses them at once instead. The spreading is race-free in safe Rust:
//!
//! - [`spread_slabs`] (the default, [`spread`]): two passes over disjoint chunks of 2·5
//!   z-planes, offset by 5 planes between the passes; each chunk scatters the markers whose
//!   support lies wholly inside it. Each marker is visited once; bitwise independent of the
//!   thread count.
//!
//! The alternatives it was chosen over (plane gather, per-thread buffers) live in `ib::baseline`,
//! built for the tests and benchmarks only; `ib::bench` measures them side by side
//! (BENCHMARKS.md, immersed boundary).

use super::kernel::ib5_weights;
#[cfg(target_arch = "x86_64")]
use super::simd;
use crate::cpu::{avx2_available, fma_available};
use crate::fluid::Real;
use crate::grid::{Grid, Loc};
use rayon::prelude::*;

/// One marker's kernel weights for one velocity component: the first sample index of its
/// support per axis and the five weights per axis (a view into [`MarkerWeights`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stencil<'a> {
    pub base: [i64; 3],
    pub w: [&'a [f64; 5]; 3],
}

/// One marker's weights as stored: per axis d the face-centred set (`FACE`, used by component
/// d) and the cell-centred set (`CELL`, shared by the two other components), six sets instead
/// of nine, and each set's first sample index. 264 bytes per marker instead of 432 for three
/// separate stencils: the weights are written once per configuration and read by every
/// interpolation and spreading that follows.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MarkerWeights {
    pub w: [[[f64; 5]; 3]; 2],
    pub base: [[i32; 3]; 2],
}

impl MarkerWeights {
    pub const FACE: usize = 0;
    pub const CELL: usize = 1;

    /// The set (FACE or CELL) that component `a` uses along axis `d`.
    #[inline(always)]
    const fn set(a: usize, d: usize) -> usize {
        if a == d {
            Self::FACE
        } else {
            Self::CELL
        }
    }

    /// The stencil of component `a`.
    #[inline(always)]
    pub fn stencil(&self, a: usize) -> Stencil<'_> {
        // Written out, not `[0, 1, 2].map(..)`: the array map was left as a call in the
        // spreading loop (a profile showed it at 10 % of the operators' time).
        let (k0, k1, k2) = (Self::set(a, 0), Self::set(a, 1), Self::set(a, 2));
        Stencil {
            base: [self.base[k0][0] as i64, self.base[k1][1] as i64, self.base[k2][2] as i64],
            w: [&self.w[k0][0], &self.w[k1][1], &self.w[k2][2]],
        }
    }
}

impl Stencil<'_> {
    /// Whether the whole support lies inside an array of dims `d`.
    #[inline(always)]
    pub(super) fn interior(&self, d: [usize; 3]) -> bool {
        (0..3).all(|ax| self.base[ax] >= 0 && self.base[ax] + 5 <= d[ax] as i64)
    }

    /// Index ranges (into the five weights) that fall inside an array of dims `d`.
    #[inline(always)]
    pub(super) fn clip(&self, d: [usize; 3]) -> [(usize, usize); 3] {
        let mut r = [(0usize, 5usize); 3];
        for ax in 0..3 {
            let b = self.base[ax];
            let lo = (-b).clamp(0, 5) as usize;
            let hi = (d[ax] as i64 - b).clamp(0, 5) as usize;
            r[ax] = (lo, hi.max(lo));
        }
        r
    }
}

/// Every marker finite and inside the box [origin, origin + n·h], or the first that is not.
fn check_markers(grid: &Grid, x: &[[f64; 3]]) -> Result<(), BadMarker> {
    let lo = grid.origin;
    let e = grid.extent();
    let hi = [lo[0] + e[0], lo[1] + e[1], lo[2] + e[2]];
    if let Some((point, p)) = x.iter().enumerate().find(|(_, p)| !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite())) {
        return Err(BadMarker::NonFinite { point, position: *p });
    }
    if let Some((point, p)) = x.iter().enumerate().find(|(_, p)| (0..3).any(|d| p[d] < lo[d] || p[d] > hi[d])) {
        return Err(BadMarker::OutsideGrid { point, position: *p, lo, hi });
    }
    Ok(())
}

/// Markers per rayon task of the weights.
const WEIGHTS_CHUNK: usize = 1024;

/// The weights of markers `x`: per axis d the face weights and the cell-centred ones.
/// Four markers at a time in AVX2 where `avx2` (bitwise the scalar weights), the rest one by
/// one.
fn weights_chunk(out: &mut [MarkerWeights], x: &[[f64; 3]], lo: [f64; 3], inv_h: f64, avx2: bool) {
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if avx2 {
        // SAFETY: `avx2` is true only where the CPU has AVX2 (`avx2_available`).
        done = unsafe { weights_avx2(out, x, lo, inv_h) };
    }
    let _ = avx2;
    for (m, p) in out.iter_mut().zip(x).skip(done) {
        for d in 0..3 {
            let g = (p[d] - lo[d]) * inv_h;
            for (k, s) in [g, g - 0.5].into_iter().enumerate() {
                let (b, w) = ib5_weights(s);
                m.base[k][d] = b as i32;
                m.w[k][d] = w;
            }
        }
    }
}

/// [`weights_chunk`] four markers at a time ([`simd::ib5_weights4`]); returns how many markers
/// it did (a multiple of four).
///
/// # Safety
/// The CPU must have AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn weights_avx2(out: &mut [MarkerWeights], x: &[[f64; 3]], lo: [f64; 3], inv_h: f64) -> usize {
    use std::arch::x86_64::*;
    let n = x.len().min(out.len()) / 4 * 4;
    for (m4, p) in out[..n].chunks_exact_mut(4).zip(x[..n].chunks_exact(4)) {
        for d in 0..3 {
            let g = _mm256_mul_pd(_mm256_sub_pd(_mm256_set_pd(p[3][d], p[2][d], p[1][d], p[0][d]), _mm256_set1_pd(lo[d])), _mm256_set1_pd(inv_h));
            for (k, s) in [g, _mm256_sub_pd(g, _mm256_set1_pd(0.5))].into_iter().enumerate() {
                // SAFETY: the caller's promise (AVX2) is passed on.
                let (b, v) = unsafe { simd::ib5_weights4(s) };
                let mut w = [[0.0f64; 4]; 5];
                for (lanes, v) in w.iter_mut().zip(v) {
                    // SAFETY: `lanes` has room for four values.
                    unsafe { _mm256_storeu_pd(lanes.as_mut_ptr(), v) };
                }
                for (q, m) in m4.iter_mut().enumerate() {
                    m.base[k][d] = b[q] as i32;
                    m.w[k][d] = [w[0][q], w[1][q], w[2][q], w[3][q], w[4][q]];
                }
            }
        }
    }
    n
}

/// Where a marker lies relative to the grid, when it cannot be given a stencil.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BadMarker {
    NonFinite { point: usize, position: [f64; 3] },
    OutsideGrid { point: usize, position: [f64; 3], lo: [f64; 3], hi: [f64; 3] },
}

/// Kernel weights of every marker for the three face lattices, bucketed by z-plane for
/// spreading. Caller-owned scratch: [`Stencils::update`] reuses its buffers and allocates only
/// when the number of markers or the grid grows.
#[derive(Debug, Clone, Default)]
pub struct Stencils {
    grid: Option<Grid>,
    n: usize,
    w: Vec<MarkerWeights>,
    /// Each marker's first z-plane of support per z weight set (`base[FACE][2]`,
    /// `base[CELL][2]`), copied out of `w` while its chunk is in cache, so that the bucketing
    /// reads 8 bytes per marker instead of one cache line of `w` per marker and pass.
    zbase: Vec<[i32; 2]>,
    /// Markers ordered by bucket (first z-plane of the support + 4), per z weight set
    /// ([`MarkerWeights::FACE`] for component 2, `CELL` for 0 and 1).
    order: [Vec<u32>; 2],
    /// Bucket starts into `order`, length planes + 5 + 1.
    start: [Vec<u32>; 2],
    /// Counting-sort cursors (scratch).
    next: [Vec<u32>; 2],
    /// Whether `order`/`start` belong to the current weights ([`Stencils::update`]); false
    /// after [`Stencils::update_weights`], which is enough for interpolation only.
    pub(super) sorted: bool,
}

impl Stencils {
    pub fn new() -> Stencils {
        Stencils::default()
    }

    /// Number of markers.
    pub fn len(&self) -> usize {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// The grid the stencils were computed on.
    pub fn grid(&self) -> Option<&Grid> {
        self.grid.as_ref()
    }

    /// The weights of marker `l`.
    pub fn marker(&self, l: usize) -> &MarkerWeights {
        &self.w[l]
    }

    /// Computes the weights of markers at `x` (cm) on `grid` and buckets them for spreading. A
    /// marker must be finite and inside the box [origin, origin + n·h].
    pub fn update(&mut self, grid: &Grid, x: &[[f64; 3]]) -> Result<(), BadMarker> {
        self.update_weights(grid, x)?;
        self.sort(grid);
        Ok(())
    }

    /// The weights only, without the bucketing that spreading needs (two counting sorts, one
    /// task per z weight set): enough for [`interpolate`]. The spreading functions panic on
    /// stencils left unsorted by this call. (The IB step's interpolation at Xⁿ uses
    /// [`interpolate_at`] instead, which stores no weights.)
    pub fn update_weights(&mut self, grid: &Grid, x: &[[f64; 3]]) -> Result<(), BadMarker> {
        check_markers(grid, x)?;
        let lo = grid.origin;
        self.grid = Some(*grid);
        self.n = x.len();
        let inv_h = 1.0 / grid.h;
        self.w.resize(x.len(), MarkerWeights::default());
        self.zbase.resize(x.len(), [0; 2]);
        let avx2 = avx2_available();
        self.w.par_chunks_mut(WEIGHTS_CHUNK).zip(self.zbase.par_chunks_mut(WEIGHTS_CHUNK)).zip(x.par_chunks(WEIGHTS_CHUNK)).for_each(|((w, zb), p)| {
            weights_chunk(w, p, lo, inv_h, avx2);
            for (z, m) in zb.iter_mut().zip(w.iter()) {
                *z = [m.base[MarkerWeights::FACE][2], m.base[MarkerWeights::CELL][2]];
            }
        });
        self.sorted = false;
        Ok(())
    }

    /// [`Stencils::update`] for one rank's slab: the weights of markers `x` computed on the
    /// whole grid `global` (so the same bits as one process computes), then their z bases moved
    /// down by `z_offset` planes into `local`, the slab's grid (the same x and y, planes
    /// z_offset.. of `global`: `parallel::ib::SlabGrid`). A marker must lie in `global`'s box,
    /// and its support in `local`'s planes for the sums to be the whole-grid ones.
    pub fn update_slab(&mut self, global: &Grid, local: &Grid, z_offset: usize, x: &[[f64; 3]]) -> Result<(), BadMarker> {
        self.update_weights(global, x)?;
        let dz = z_offset as i32;
        for (m, z) in self.w[..self.n].iter_mut().zip(self.zbase.iter_mut()) {
            m.base[0][2] -= dz;
            m.base[1][2] -= dz;
            *z = [z[0] - dz, z[1] - dz];
        }
        self.grid = Some(*local);
        self.sort(local);
        Ok(())
    }

    fn sort(&mut self, grid: &Grid) {
        // Components 0 and 1 share the cell-centred weights along z, so their buckets: two
        // independent counting sorts (z face set, z cell set), one task each.
        let n = self.n;
        let Stencils { zbase, order, start, next, .. } = self;
        order
            .par_iter_mut()
            .zip(start.par_iter_mut())
            .zip(next.par_iter_mut())
            .enumerate()
            .for_each(|(k, ((order, start), next))| {
                // Counting sort by first z-plane of the support, bucket = base_z + 4 clamped
                // into [0, planes + 4]: a marker inside the box has base_z ∈ [−3, planes − 2].
                let a = if k == MarkerWeights::FACE { 2 } else { 0 };
                let planes = grid.dims(Loc::Face(a))[2];
                let nb = planes + 5;
                start.clear();
                start.resize(nb + 1, 0);
                let bucket = |z: &[i32; 2]| (z[k] as i64 + 4).clamp(0, nb as i64 - 1) as usize;
                for z in &zbase[..n] {
                    start[bucket(z) + 1] += 1;
                }
                for b in 0..nb {
                    start[b + 1] += start[b];
                }
                next.clear();
                next.extend_from_slice(start);
                order.resize(n, 0);
                for (l, z) in zbase[..n].iter().enumerate() {
                    let b = bucket(z);
                    order[next[b] as usize] = l as u32;
                    next[b] += 1;
                }
            });
        self.sorted = true;
    }

    /// Component `a`'s markers in bucket order and the bucket starts (see the fields).
    pub(super) fn buckets(&self, a: usize) -> (&[u32], &[u32]) {
        let k = MarkerWeights::set(a, 2);
        (&self.order[k], &self.start[k])
    }
}

/// Interpolates the face-centred field `u` (component a at Face(a), dims `grid.dims`) to the
/// markers: `out[l] = (J u)(X_l)` in the units of `u`. Parallel over markers. On an x86-64 CPU
/// with AVX2 and FMA (detected at run time) the same arithmetic runs with fused multiply–adds
/// and 4-lane vectors; elsewhere the portable build of it ([`interpolate_portable`]). The two
/// differ by round-off only.
pub fn interpolate<T: Real>(st: &Stencils, u: [&[T]; 3], out: &mut [[f64; 3]]) {
    interpolate_with(st, u, out, fma_available())
}

/// [`interpolate`] without the AVX2/FMA path (for comparison and for the tests that pin it).
pub fn interpolate_portable<T: Real>(st: &Stencils, u: [&[T]; 3], out: &mut [[f64; 3]]) {
    interpolate_with(st, u, out, false)
}

/// Markers per rayon task of the interpolation.
const INTERP_CHUNK: usize = 256;

fn interpolate_with<T: Real>(st: &Stencils, u: [&[T]; 3], out: &mut [[f64; 3]], fma: bool) {
    let Some(grid) = st.grid else { return };
    let n = st.n.min(out.len());
    let dims = [grid.dims(Loc::Face(0)), grid.dims(Loc::Face(1)), grid.dims(Loc::Face(2))];
    out[..n].par_chunks_mut(INTERP_CHUNK).zip(st.w[..n].par_chunks(INTERP_CHUNK)).for_each(|(o, w)| interp_block(w, u, dims, o, fma));
}

/// Markers whose weights [`interpolate_at`] holds at a time (4.2 kB of scratch).
const AT_BLOCK: usize = 16;

/// Interpolation at positions whose weights are not needed again: `out[l] = (J u)(x_l)`,
/// each marker's weights computed into a small scratch block and used at once, instead of
/// stored for the whole structure ([`Stencils::update_weights`]) and read back. The same
/// weights and sums as [`Stencils::update_weights`] + [`interpolate`], so the same bits (test
/// `interpolation_at_positions_is_bitwise_the_stored_form`); the same error for a marker that
/// is not finite or lies outside the box.
pub fn interpolate_at<T: Real>(grid: &Grid, x: &[[f64; 3]], u: [&[T]; 3], out: &mut [[f64; 3]]) -> Result<(), BadMarker> {
    check_markers(grid, x)?;
    let (lo, inv_h) = (grid.origin, 1.0 / grid.h);
    let dims = [grid.dims(Loc::Face(0)), grid.dims(Loc::Face(1)), grid.dims(Loc::Face(2))];
    let (avx2, fma) = (avx2_available(), fma_available());
    let n = x.len().min(out.len());
    out[..n].par_chunks_mut(INTERP_CHUNK).zip(x[..n].par_chunks(INTERP_CHUNK)).for_each(|(o, p)| {
        let mut buf = [MarkerWeights::default(); AT_BLOCK];
        for (ob, pb) in o.chunks_mut(AT_BLOCK).zip(p.chunks(AT_BLOCK)) {
            let w = &mut buf[..pb.len()];
            weights_chunk(w, pb, lo, inv_h, avx2);
            interp_block(w, u, dims, ob, fma);
        }
    });
    Ok(())
}

/// `out[i] = (J u)` with the weights `w[i]`, in AVX2 + FMA where `fma`.
#[inline(always)]
fn interp_block<T: Real>(w: &[MarkerWeights], u: [&[T]; 3], dims: [[usize; 3]; 3], out: &mut [[f64; 3]], fma: bool) {
    #[cfg(target_arch = "x86_64")]
    if fma {
        // SAFETY: `fma` is true only when the CPU has AVX2 and FMA (`fma_available`).
        unsafe { interp_chunk_fma(w, u, dims, out) };
        return;
    }
    let _ = fma;
    interp_chunk::<T, false>(w, u, dims, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn interp_chunk_fma<T: Real>(w: &[MarkerWeights], u: [&[T]; 3], dims: [[usize; 3]; 3], out: &mut [[f64; 3]]) {
    interp_chunk::<T, true>(w, u, dims, out)
}

#[inline(always)]
fn interp_chunk<T: Real, const FMA: bool>(w: &[MarkerWeights], u: [&[T]; 3], dims: [[usize; 3]; 3], out: &mut [[f64; 3]]) {
    for (o, m) in out.iter_mut().zip(w) {
        for a in 0..3 {
            o[a] = interp_one::<T, FMA>(&m.stencil(a), u[a], dims[a]);
        }
    }
}

#[inline(always)]
fn interp_one<T: Real, const FMA: bool>(s: &Stencil, u: &[T], d: [usize; 3]) -> f64 {
    let (sx, sxy) = (d[0], d[0] * d[1]);
    if s.interior(d) {
        let o0 = s.base[0] as usize + sx * s.base[1] as usize + sxy * s.base[2] as usize;
        #[cfg(target_arch = "x86_64")]
        if FMA {
            // SAFETY: FMA is true only inside `interp_chunk_fma`, which runs only on a CPU with
            // AVX2 and FMA.
            if let Some(v) = unsafe { simd::interp_interior(u, o0, sx, sxy, s.w) } {
                return v;
            }
        }
        // Fast path: the whole 5×5×5 support is inside; one bounds check per row of five.
        let [wx, wy, wz] = &s.w;
        let mut sum = 0.0;
        for (mk, wzk) in wz.iter().enumerate() {
            let mut sum_j = 0.0;
            for (mj, wyj) in wy.iter().enumerate() {
                let o = o0 + mk * sxy + mj * sx;
                let row = &u[o..o + 5];
                let si = wx[0] * row[0].to_f64() + wx[1] * row[1].to_f64() + wx[2] * row[2].to_f64() + wx[3] * row[3].to_f64() + wx[4] * row[4].to_f64();
                sum_j += wyj * si;
            }
            sum += wzk * sum_j;
        }
        return sum;
    }
    let r = s.clip(d);
    let mut sum = 0.0;
    for mk in r[2].0..r[2].1 {
        let k = (s.base[2] + mk as i64) as usize;
        let mut sum_j = 0.0;
        for mj in r[1].0..r[1].1 {
            let j = (s.base[1] + mj as i64) as usize;
            let row = (s.base[0] + (sx * j + sxy * k) as i64) as isize;
            let mut sum_i = 0.0;
            for mi in r[0].0..r[0].1 {
                sum_i += s.w[0][mi] * u[(row + mi as isize) as usize].to_f64();
            }
            sum_j += s.w[1][mj] * sum_i;
        }
        sum += s.w[2][mk] * sum_j;
    }
    sum
}

/// Spreads marker forces `force` (dyn) onto the face-centred force density `f` (dyn/cm³),
/// ADDING to what `f` holds: the default, [`spread_slabs`].
pub fn spread<T: Real>(st: &Stencils, force: &[[f64; 3]], f: [&mut [T]; 3]) {
    spread_slabs(st, force, f)
}

/// Slab width (z-planes) of [`spread_slabs`]; chunks are 2·W planes. Must be ≥ 4.
pub(super) const SLAB: usize = 5;

/// Spreading by two colours of z-slabs: the output of each component is cut into chunks of
/// 2W planes (W = 5); in the first pass every chunk takes the markers whose whole support
/// lies in it (first support plane in [p₀, p₀ + 2W − 4)), in the second pass the chunks are
/// shifted by W and take the rest (first plane in [p₀ + W − 4, p₀ + W)), which then lie
/// wholly inside them. Within a pass the chunks are disjoint slices (`par_chunks_mut`), so the
/// scatter is race-free in safe Rust; each marker is visited once. The summation order is fixed
/// (pass, then marker number), so the result is bitwise independent of the thread count.
pub fn spread_slabs<T: Real>(st: &Stencils, force: &[[f64; 3]], f: [&mut [T]; 3]) {
    spread_slabs_with(st, force, f, fma_available())
}

/// [`spread_slabs`] without the AVX2/FMA path (for comparison).
pub fn spread_slabs_portable<T: Real>(st: &Stencils, force: &[[f64; 3]], f: [&mut [T]; 3]) {
    spread_slabs_with(st, force, f, false)
}

pub(super) fn spread_slabs_with<T: Real>(st: &Stencils, force: &[[f64; 3]], f: [&mut [T]; 3], fma: bool) {
    let Some(job) = Scatter::new(st, force) else { return };
    let dims = job.dims;
    let scatter = |a: usize, out: &mut [T], p0: usize, markers: &[u32]| job.scatter(a, out, p0, markers, fma);
    // Each pass is one parallel iterator over the chunks of all three components (disjoint
    // slices of three arrays), so that rayon balances the few chunks that hold the valve's
    // markers across the components instead of waiting for them component by component.
    let mut f = f;
    let first = |a: usize, z: i64| {
        let start = st.buckets(a).1;
        start[(z + 4).clamp(0, start.len() as i64 - 1) as usize] as usize
    };
    for pass in 0..2 {
        let tasks = f.par_iter_mut().enumerate().flat_map(|(a, fa)| {
            let plane = dims[a][0] * dims[a][1];
            // Pass 1: chunks of 2W planes from plane 0; pass 2: shifted by W.
            let skip = if pass == 0 { 0 } else { (SLAB * plane).min(fa.len()) };
            fa[skip..].par_chunks_mut(2 * SLAB * plane).enumerate().map(move |(c, out)| (a, c, out))
        });
        tasks.for_each(|(a, c, out)| {
            let order = st.buckets(a).0;
            let (p0, lo, hi) = if pass == 0 {
                // Markers with first plane in [2cW, 2cW + 2W − 4) (chunk 0 also takes first
                // planes < 0).
                let p0 = 2 * SLAB * c;
                (p0, if c == 0 { -4 } else { p0 as i64 }, (p0 + 2 * SLAB - 4) as i64)
            } else {
                // First plane in [2cW + 2W − 4, 2cW + 2W).
                let p0 = 2 * SLAB * c + SLAB;
                (p0, (p0 + SLAB - 4) as i64, (p0 + SLAB) as i64)
            };
            scatter(a, out, p0, &order[first(a, lo)..first(a, hi)]);
        });
    }
}

/// One component's markers scattered into one chunk of z-planes (starting at plane `p0`) by
/// [`spread_slabs`].
pub(super) struct Scatter<'a> {
    stc: &'a [MarkerWeights],
    force: &'a [[f64; 3]],
    pub(super) dims: [[usize; 3]; 3],
    inv_h3: f64,
}

impl<'a> Scatter<'a> {
    /// The spreading of `force` with the stencils `st`; None when they were never updated.
    pub(super) fn new(st: &'a Stencils, force: &'a [[f64; 3]]) -> Option<Self> {
        assert!(st.sorted || st.n == 0, "spreading needs stencils from Stencils::update (these came from update_weights)");
        let grid = st.grid?;
        let inv_h3 = 1.0 / (grid.h * grid.h * grid.h);
        let dims = [0, 1, 2].map(|a| grid.dims(Loc::Face(a)));
        Some(Scatter { stc: &st.w, force, dims, inv_h3 })
    }

    /// Component `a` of `markers` into the chunk `out` starting at plane `p0`, in AVX2 + FMA
    /// where `fma` (which the CPU must have: `fma_available`).
    pub(super) fn scatter<T: Real>(&self, a: usize, out: &mut [T], p0: usize, markers: &[u32], fma: bool) {
        #[cfg(target_arch = "x86_64")]
        if fma {
            // SAFETY: `fma` is true only when the CPU has AVX2 and FMA (`fma_available`).
            unsafe { self.run_fma(a, out, p0, markers) };
            return;
        }
        let _ = fma;
        self.run::<T, false>(a, out, p0, markers);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn run_fma<T: Real>(&self, a: usize, out: &mut [T], p0: usize, markers: &[u32]) {
        self.run::<T, true>(a, out, p0, markers)
    }

    /// Component `a` of `markers` in turn into `out`.
    #[inline(always)]
    fn run<T: Real, const FMA: bool>(&self, a: usize, out: &mut [T], p0: usize, markers: &[u32]) {
        for &l in markers {
            self.one::<T, FMA>(a, out, p0, l as usize);
        }
    }

    #[inline(always)]
    fn one<T: Real, const FMA: bool>(&self, a: usize, out: &mut [T], p0: usize, l: usize) {
        let d = self.dims[a];
        let plane = d[0] * d[1];
        let planes = out.len() / plane;
        let s = &self.stc[l].stencil(a);
        let r = s.clip(d);
        let fl = self.force[l][a] * self.inv_h3;
        #[cfg(target_arch = "x86_64")]
        if FMA && r == [(0, 5); 3] && s.base[2] >= p0 as i64 && s.base[2] as usize + 5 <= p0 + planes && s.base[0] as usize + 8 <= d[0] {
            let o0 = (s.base[2] as usize - p0) * plane + s.base[0] as usize + d[0] * s.base[1] as usize;
            // SAFETY: FMA is true only inside `run_fma` (a CPU with AVX2 and FMA); the whole
            // support lies in this chunk and the eight samples of each row in its grid row.
            if unsafe { simd::spread_support(out, o0, d[0], plane, s.w, fl) } {
                return;
            }
        }
        for mk in r[2].0..r[2].1 {
            let k = (s.base[2] + mk as i64) as usize;
            if k < p0 || k >= p0 + planes {
                continue;
            }
            let fz = fl * s.w[2][mk];
            let o_plane = (k - p0) * plane;
            if r[0] == (0, 5) && r[1] == (0, 5) {
                let o0 = o_plane + s.base[0] as usize + d[0] * s.base[1] as usize;
                #[cfg(target_arch = "x86_64")]
                if FMA {
                    // SAFETY: FMA is true only inside `run_fma`, which runs only on a CPU
                    // with AVX2 and FMA.
                    if unsafe { simd::spread_plane(out, o0, d[0], s.w[0], s.w[1], fz) } {
                        continue;
                    }
                }
                for (mj, wyj) in s.w[1].iter().enumerate() {
                    let fzy = fz * wyj;
                    let o = o0 + mj * d[0];
                    for (v, w) in out[o..o + 5].iter_mut().zip(s.w[0]) {
                        *v = T::from_f64(v.to_f64() + fzy * w);
                    }
                }
            } else {
                for mj in r[1].0..r[1].1 {
                    let j = (s.base[1] + mj as i64) as usize;
                    let fzy = fz * s.w[1][mj];
                    let row = o_plane as i64 + s.base[0] + (d[0] * j) as i64;
                    for mi in r[0].0..r[0].1 {
                        let v = &mut out[(row + mi as i64) as usize];
                        *v = T::from_f64(v.to_f64() + fzy * s.w[0][mi]);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ib::baseline::{spread_plane_gather, spread_thread_buffers};
    use crate::ib::kernel::tests::offsets;

    fn random_markers(grid: &Grid, n: usize, seed: u64, margin: f64) -> Vec<[f64; 3]> {
        let r = offsets(3 * n, seed);
        let e = grid.extent();
        (0..n)
            .map(|l| {
                let mut p = [0.0; 3];
                for d in 0..3 {
                    p[d] = grid.origin[d] + margin + r[3 * l + d] * (e[d] - 2.0 * margin);
                }
                p
            })
            .collect()
    }

    fn random_field(grid: &Grid, seed: u64) -> [Vec<f64>; 3] {
        let f = |a: usize| offsets(grid.len(Loc::Face(a)), seed + a as u64).into_iter().map(|v| 2.0 * v - 1.0).collect();
        [f(0), f(1), f(2)]
    }

    fn test_grid() -> Grid {
        Grid::new([12, 10, 14], 0.1, [-0.3, 0.2, -1.0])
    }

    /// The AVX2 weights (four markers at a time) are bitwise the scalar ones, for markers
    /// anywhere in the box including its faces, half-integer offsets and a remainder of
    /// fewer than four (checked only where the CPU has AVX2; the assertion that it ran says so).
    #[test]
    fn vector_weights_are_bitwise_the_scalar_ones() {
        let grid = test_grid();
        let mut x = random_markers(&grid, 1001, 41, 0.0);
        let e = grid.extent();
        // Markers on the box's faces and at exact half- and whole-cell offsets.
        for (q, f) in [0.0, 1.0, 0.5, 0.25, 0.75, 0.05].into_iter().enumerate() {
            x[q] = [0, 1, 2].map(|d| grid.origin[d] + f * e[d]);
        }
        x[7] = [0, 1, 2].map(|d| grid.origin[d] + 3.5 * grid.h);
        x[8] = [0, 1, 2].map(|d| grid.origin[d] + 4.0 * grid.h);
        let run = |avx2: bool| {
            let mut w = vec![MarkerWeights::default(); x.len()];
            weights_chunk(&mut w, &x, grid.origin, 1.0 / grid.h, avx2);
            w.iter().map(|m| (m.base, m.w.map(|s| s.map(|w| w.map(f64::to_bits))))).collect::<Vec<_>>()
        };
        let scalar = run(false);
        // The scalar chunk is the per-marker weights of the kernel: component 0's y stencil
        // is the cell-centred one, component 1's the face one.
        let g = (x[500][1] - grid.origin[1]) * (1.0 / grid.h);
        for (a, s) in [(0, g - 0.5), (1, g)] {
            let (b, w) = ib5_weights(s);
            assert_eq!(scalar[500].0[MarkerWeights::set(a, 1)][1] as i64, b);
            assert_eq!(scalar[500].1[MarkerWeights::set(a, 1)][1], w.map(f64::to_bits));
        }
        if !avx2_available() {
            eprintln!("this CPU has no AVX2: the scalar weights are the only ones in use");
            return;
        }
        let vector = run(true);
        for l in 0..x.len() {
            assert_eq!(vector[l], scalar[l], "marker {l} at {:?}", x[l]);
        }
    }

    /// A marker's stencil for component a takes the face weights along axis a and the
    /// cell-centred ones along the two others, and buckets by that z set.
    #[test]
    fn stencils_take_the_face_set_along_their_own_axis() {
        let grid = test_grid();
        let x = random_markers(&grid, 9, 5, 0.0);
        let mut st = Stencils::new();
        st.update(&grid, &x).unwrap();
        for (l, p) in x.iter().enumerate() {
            for a in 0..3 {
                let s = st.marker(l).stencil(a);
                for d in 0..3 {
                    let g = (p[d] - grid.origin[d]) * (1.0 / grid.h);
                    let (b, w) = ib5_weights(if a == d { g } else { g - 0.5 });
                    assert_eq!((s.base[d], *s.w[d]), (b, w), "marker {l}, component {a}, axis {d}");
                }
                let (order, start) = st.buckets(a);
                let bucket = (s.base[2] + 4) as usize;
                let pos = order.iter().position(|&q| q as usize == l).unwrap();
                assert!(start[bucket] as usize <= pos && pos < start[bucket + 1] as usize, "marker {l} in its bucket for component {a}");
            }
        }
    }

    /// Interpolation at positions (weights in scratch) gives bitwise stored weights +
    /// `interpolate`, f64 and f32, markers near the sides included, and the same error for a
    /// bad marker.
    #[test]
    fn interpolation_at_positions_is_bitwise_the_stored_form() {
        let grid = test_grid();
        let x = random_markers(&grid, 1003, 77, 0.0);
        let u = random_field(&grid, 5);
        let u32s: Vec<Vec<f32>> = u.iter().map(|v| v.iter().map(|&x| x as f32).collect()).collect();
        let mut st = Stencils::new();
        st.update_weights(&grid, &x).unwrap();
        let bits = |v: &[[f64; 3]]| v.iter().map(|p| p.map(f64::to_bits)).collect::<Vec<_>>();
        let (mut a, mut b) = (vec![[0.0; 3]; x.len()], vec![[0.0; 3]; x.len()]);
        interpolate(&st, [&u[0], &u[1], &u[2]], &mut a);
        interpolate_at(&grid, &x, [&u[0], &u[1], &u[2]], &mut b).unwrap();
        assert_eq!(bits(&a), bits(&b), "f64 fields");
        interpolate(&st, [&u32s[0], &u32s[1], &u32s[2]], &mut a);
        interpolate_at(&grid, &x, [&u32s[0], &u32s[1], &u32s[2]], &mut b).unwrap();
        assert_eq!(bits(&a), bits(&b), "f32 fields");
        assert!(a.iter().any(|p| p[0] != 0.0));
        let mut bad = x.clone();
        bad[600][2] = grid.origin[2] - 0.01;
        assert_eq!(interpolate_at(&grid, &bad, [&u[0], &u[1], &u[2]], &mut b).unwrap_err(), st.update_weights(&grid, &bad).unwrap_err());
    }

    /// ⟨J u, F⟩ = ⟨u, S F⟩_h with the h³ weight, to round-off, including markers whose
    /// support leaves the array (both operators drop the same samples). Relative tolerance 1e-13:
    /// both sides are sums of ~10⁵ products of O(1) terms in f64 (relative error ~1e-14). And
    /// for f32 fields to 1e-6 of the sums of magnitudes (measured: ≤ 7e-9).
    #[test]
    fn interpolation_and_spreading_are_adjoint() {
        let grid = test_grid();
        for (seed, margin) in [(1, 0.0), (2, 0.25), (3, 0.0)] {
            let x = random_markers(&grid, 300, seed, margin);
            let mut st = Stencils::new();
            st.update(&grid, &x).expect("markers inside");
            let u = random_field(&grid, 10 * seed);
            let force: Vec<[f64; 3]> = offsets(900, 99 + seed).chunks(3).map(|c| [c[0] - 0.5, c[1] - 0.5, c[2] - 0.5]).collect();
            let mut ju = vec![[0.0; 3]; x.len()];
            interpolate(&st, [&u[0], &u[1], &u[2]], &mut ju);
            let lhs: f64 = ju.iter().zip(&force).map(|(a, b)| a[0] * b[0] + a[1] * b[1] + a[2] * b[2]).sum();
            let mut sf = [vec![0.0; u[0].len()], vec![0.0; u[1].len()], vec![0.0; u[2].len()]];
            let [s0, s1, s2] = &mut sf;
            spread(&st, &force, [s0.as_mut_slice(), s1, s2]);
            let h3 = grid.h.powi(3);
            let rhs: f64 = (0..3).map(|a| u[a].iter().zip(&sf[a]).map(|(p, q)| p * q).sum::<f64>()).sum::<f64>() * h3;
            assert!((lhs - rhs).abs() <= 1e-13 * lhs.abs().max(1.0), "⟨Ju,F⟩ = {lhs}, ⟨u,SF⟩ = {rhs}");
            // f32 fields (the AVX2 kernels sum in f32 lanes): each value of J u and of S F is
            // off by at most ~12 f32 roundings (2⁻²⁴ each) of the magnitudes it sums (see
            // `simd_kernels_match_the_portable_ones`), so both sides agree to 12 · 2⁻²⁴ < 1e-6
            // of Σ_x |u||S F| h³ + Σ_l |J u||F|.
            let u32s: [Vec<f32>; 3] = [0, 1, 2].map(|a| u[a].iter().map(|&v| v as f32).collect());
            interpolate(&st, [&u32s[0], &u32s[1], &u32s[2]], &mut ju);
            let lhs: f64 = ju.iter().zip(&force).map(|(a, b)| a[0] * b[0] + a[1] * b[1] + a[2] * b[2]).sum();
            let mut sf32 = [0, 1, 2].map(|a| vec![0.0f32; u[a].len()]);
            let [s0, s1, s2] = &mut sf32;
            spread(&st, &force, [s0.as_mut_slice(), s1, s2]);
            let dot = |abs: bool| (0..3).map(|a| u32s[a].iter().zip(&sf32[a]).map(|(&p, &q)| if abs { (p as f64 * q as f64).abs() } else { p as f64 * q as f64 }).sum::<f64>()).sum::<f64>() * h3;
            let scale = dot(true) + ju.iter().zip(&force).map(|(a, b)| (0..3).map(|c| (a[c] * b[c]).abs()).sum::<f64>()).sum::<f64>();
            let rhs = dot(false);
            assert!((lhs - rhs).abs() <= 1e-6 * scale, "f32: ⟨Ju,F⟩ = {lhs}, ⟨u,SF⟩ = {rhs}, scale {scale}");
        }
    }

    /// Spreading conserves total force, Σ_x (S F)(x) h³ = Σ_l F_l (partition of unity), and
    /// torque about any point c, Σ_x (x − c) × (S F)(x) h³ = Σ_l (X_l − c) × F_l. The torque
    /// identity holds because component b of S F sits on its own b-face lattice and, on every
    /// lattice, Σ_x w(x, X) x_a = X_a exactly (the zero first moment Σ_j (r−j) δ(r−j) = 0, with
    /// partition of unity). Markers ≥ 2.5 h inside the box so no sample is dropped. Tolerance
    /// 1e-12 relative to Σ|F|·|X−c| (round-off of ~10⁵-term sums).
    #[test]
    fn spreading_conserves_force_and_torque() {
        let grid = test_grid();
        let x = random_markers(&grid, 200, 5, 2.6 * grid.h);
        let force: Vec<[f64; 3]> = offsets(600, 77).chunks(3).map(|c| [c[0] - 0.5, 2.0 * c[1] - 1.0, c[2]]).collect();
        let mut st = Stencils::new();
        st.update(&grid, &x).unwrap();
        let mut sf = [vec![0.0f64; grid.len(Loc::Face(0))], vec![0.0; grid.len(Loc::Face(1))], vec![0.0; grid.len(Loc::Face(2))]];
        let [s0, s1, s2] = &mut sf;
        spread(&st, &force, [s0.as_mut_slice(), s1, s2]);
        let h3 = grid.h.powi(3);
        let c = [0.31, 0.47, -0.2];
        let mut total = [0.0; 3];
        let mut torque = [0.0; 3];
        for a in 0..3 {
            let d = grid.dims(Loc::Face(a));
            for k in 0..d[2] {
                for j in 0..d[1] {
                    for i in 0..d[0] {
                        let v = sf[a][Grid::index(d, i, j, k)] * h3;
                        let p = grid.position(Loc::Face(a), i, j, k);
                        let r = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
                        total[a] += v;
                        // (r × e_a v): torque contribution of a force v along axis a.
                        let (b, cc) = ((a + 1) % 3, (a + 2) % 3);
                        torque[b] += r[cc] * v;
                        torque[cc] -= r[b] * v;
                    }
                }
            }
        }
        let mut want_f = [0.0; 3];
        let mut want_t = [0.0; 3];
        let mut scale = 0.0;
        for (p, f) in x.iter().zip(&force) {
            let r = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
            for a in 0..3 {
                want_f[a] += f[a];
            }
            want_t[0] += r[1] * f[2] - r[2] * f[1];
            want_t[1] += r[2] * f[0] - r[0] * f[2];
            want_t[2] += r[0] * f[1] - r[1] * f[0];
            scale += (f[0].abs() + f[1].abs() + f[2].abs()) * (1.0 + r[0].abs() + r[1].abs() + r[2].abs());
        }
        for a in 0..3 {
            assert!((total[a] - want_f[a]).abs() < 1e-12 * scale, "force {a}: {} vs {}", total[a], want_f[a]);
            assert!((torque[a] - want_t[a]).abs() < 1e-12 * scale, "torque {a}: {} vs {}", torque[a], want_t[a]);
        }
    }

    /// Interpolation reproduces linear fields exactly on each face lattice (partition of unity
    /// plus zero first moment), at f64 round-off (1e-12 for values of O(10)).
    #[test]
    fn interpolation_is_exact_for_linear_fields() {
        let grid = test_grid();
        let x = random_markers(&grid, 100, 9, 2.6 * grid.h);
        let mut st = Stencils::new();
        st.update(&grid, &x).unwrap();
        let lin = |a: usize, p: [f64; 3]| 1.0 + (a as f64 + 1.0) * p[0] - 2.0 * p[1] + 0.5 * p[2];
        let u: Vec<Vec<f64>> = (0..3)
            .map(|a| {
                let d = grid.dims(Loc::Face(a));
                let mut v = vec![0.0; grid.len(Loc::Face(a))];
                for k in 0..d[2] {
                    for j in 0..d[1] {
                        for i in 0..d[0] {
                            v[Grid::index(d, i, j, k)] = lin(a, grid.position(Loc::Face(a), i, j, k));
                        }
                    }
                }
                v
            })
            .collect();
        let mut out = vec![[0.0; 3]; x.len()];
        interpolate(&st, [&u[0], &u[1], &u[2]], &mut out);
        for (p, o) in x.iter().zip(&out) {
            for a in 0..3 {
                assert!((o[a] - lin(a, *p)).abs() < 1e-12, "component {a} at {p:?}: {} vs {}", o[a], lin(a, *p));
            }
        }
    }

    /// The AVX2 + FMA kernels (`ib::simd`, used when the CPU has them) give the portable
    /// kernels' answer to round-off, for f64 and f32 fields, with markers over the whole box
    /// (interior supports take the vector path, clipped ones the scalar path in both). Each
    /// value is a sum of 125 products of O(1) terms, so f64 agrees to 1e-14 of the largest
    /// value; f32 fields, which the vector kernels sum in f32 lanes, to a few f32 roundings
    /// (bounds derived below).
    #[test]
    fn simd_kernels_match_the_portable_ones() {
        if !fma_available() {
            eprintln!("this CPU has no AVX2 + FMA: the portable kernels are the only ones in use");
            return;
        }
        let grid = test_grid();
        let x = random_markers(&grid, 400, 21, 0.0);
        let force: Vec<[f64; 3]> = offsets(1200, 8).chunks(3).map(|c| [c[0] - 0.5, c[1], -c[2]]).collect();
        let mut st = Stencils::new();
        st.update(&grid, &x).unwrap();
        let u = random_field(&grid, 31);
        let u32s: Vec<Vec<f32>> = u.iter().map(|v| v.iter().map(|&x| x as f32).collect()).collect();
        let (mut fast, mut slow) = (vec![[0.0; 3]; x.len()], vec![[0.0; 3]; x.len()]);
        interpolate(&st, [&u[0], &u[1], &u[2]], &mut fast);
        interpolate_portable(&st, [&u[0], &u[1], &u[2]], &mut slow);
        let (mut fast32, mut slow32) = (vec![[0.0; 3]; x.len()], vec![[0.0; 3]; x.len()]);
        interpolate(&st, [&u32s[0], &u32s[1], &u32s[2]], &mut fast32);
        interpolate_portable(&st, [&u32s[0], &u32s[1], &u32s[2]], &mut slow32);
        // f32 fields sum in f32 lanes (`simd::interp_rows_f32x8`): the weights w_y, w_z are
        // rounded to f32 (2 roundings) and each value passes 10 f32 sums (5 along y, 5 along
        // z), each off by at most 2⁻²⁴ of Σ|w||u| ≤ (Σ|w|)³ max|u| ≤ 1.1 here (|u| ≤ 1):
        // 12 · 2⁻²⁴ · 1.1 = 7.9e-7. (Measured: 4.1e-8.)
        const F32_LANES_TOL: f64 = 7.9e-7;
        let (mut differ, mut differ32) = (0, 0);
        for l in 0..x.len() {
            for a in 0..3 {
                assert!((fast[l][a] - slow[l][a]).abs() <= 1e-14, "marker {l} component {a}: {} vs {}", fast[l][a], slow[l][a]);
                let d32 = (fast32[l][a] - slow32[l][a]).abs();
                assert!(d32 <= F32_LANES_TOL, "f32 marker {l} component {a}: {} vs {}", fast32[l][a], slow32[l][a]);
                differ += (fast[l][a] != slow[l][a]) as usize;
                differ32 += (d32 > 1e-12) as usize;
            }
        }
        // The vector path did run: fused sums in another order differ in the last bits.
        assert!(differ > 0, "the AVX2 interpolation gave bitwise the portable answer everywhere");
        // And the f32 lanes did: f64 sums agree to 1e-14, f32 ones do not.
        assert!(differ32 > 0, "the f32 interpolation agreed with the f64 sums to 1e-12 everywhere");
        fn spread_both<T: Real>(st: &Stencils, grid: &Grid, force: &[[f64; 3]]) -> [[Vec<T>; 3]; 2] {
            let z = || [0, 1, 2].map(|a| vec![T::ZERO; grid.len(Loc::Face(a))]);
            let (mut f, mut p) = (z(), z());
            let [a, b, c] = &mut f;
            spread_slabs(st, force, [a.as_mut_slice(), b, c]);
            let [a, b, c] = &mut p;
            spread_slabs_portable(st, force, [a.as_mut_slice(), b, c]);
            [f, p]
        }
        let [f, p] = spread_both::<f64>(&st, &grid, &force);
        let max = p.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(max > 0.0);
        for a in 0..3 {
            for (x, y) in f[a].iter().zip(&p[a]) {
                assert!((x - y).abs() <= 1e-14 * max, "f64 spreading: {x} vs {y}");
            }
        }
        let [f, p] = spread_both::<f32>(&st, &grid, &force);
        for a in 0..3 {
            for (x, y) in f[a].iter().zip(&p[a]) {
                // Interior supports spread in f32 lanes (`simd::spread_support_f32x8`): each
                // term F·w_z·w_y·w_x takes four f32 roundings (F·w_z, w_y, w_x, w_y·w_x) the
                // f64 path does not, ≤ 4 · 2⁻²⁴ of its size, and each sum's rounding may then
                // fall the other way (≤ 1 ulp): 4 ε₃₂ of the largest value. (Measured: 1.2 ε₃₂.)
                assert!(((x - y).abs() as f64) <= 4.0 * f32::EPSILON as f64 * max, "f32 spreading: {x} vs {y}");
            }
        }
    }

    /// The three spreadings agree to round-off (1e-13 of the largest value: sums of ≤ 500
    /// terms in different orders), slab and plane-gather spreading are bitwise identical on 1
    /// and 3 threads (their summation order is fixed by the marker numbering). Markers fill the
    /// whole box, so every chunk boundary and the clipped sides are exercised. f32 fields agree with f64 to f32
    /// precision.
    #[test]
    fn spreading_variants_agree_and_are_thread_count_independent() {
        let grid = test_grid();
        let x = random_markers(&grid, 500, 12, 0.0);
        let force: Vec<[f64; 3]> = offsets(1500, 3).chunks(3).map(|c| [c[0], c[1] - 0.5, -c[2]]).collect();
        let mut st = Stencils::new();
        st.update(&grid, &x).unwrap();
        let run = |threads: usize, method: u8| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let mut sf = [vec![0.0f64; grid.len(Loc::Face(0))], vec![0.0; grid.len(Loc::Face(1))], vec![0.0; grid.len(Loc::Face(2))]];
                let [s0, s1, s2] = &mut sf;
                let f = [s0.as_mut_slice(), s1, s2];
                match method {
                    0 => spread_slabs(&st, &force, f),
                    1 => spread_plane_gather(&st, &force, f),
                    _ => spread_thread_buffers(&st, &force, f, &mut Vec::new()),
                }
                sf
            })
        };
        let g1 = run(1, 0);
        assert_eq!(g1, run(3, 0), "slab spreading must not depend on the thread count");
        let p1 = run(1, 1);
        assert_eq!(p1, run(3, 1), "plane-gather spreading must not depend on the thread count");
        let b3 = run(3, 2);
        let max = g1.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(max > 0.0);
        for a in 0..3 {
            for ((p, q), r) in g1[a].iter().zip(&b3[a]).zip(&p1[a]) {
                assert!((p - q).abs() <= 1e-13 * max && (p - r).abs() <= 1e-13 * max, "{p} vs {q} vs {r}");
            }
        }
        let mut f32s = [vec![0.0f32; grid.len(Loc::Face(0))], vec![0.0; grid.len(Loc::Face(1))], vec![0.0; grid.len(Loc::Face(2))]];
        let [s0, s1, s2] = &mut f32s;
        spread(&st, &force, [s0.as_mut_slice(), s1, s2]);
        for a in 0..3 {
            for (p, q) in g1[a].iter().zip(&f32s[a]) {
                // f32 keeps ~7 digits; each value is a sum of a few dozen terms.
                assert!((p - *q as f64).abs() <= 1e-5 * max, "{p} vs {q}");
            }
        }
    }

    /// Markers that are not finite or lie outside the box are refused with their index.
    #[test]
    fn bad_markers_are_named() {
        let grid = test_grid();
        let mut st = Stencils::new();
        let e = st.update(&grid, &[[0.0, 0.5, 0.0], [f64::NAN, 0.5, 0.0]]).unwrap_err();
        assert!(matches!(e, BadMarker::NonFinite { point: 1, .. }), "{e:?}");
        let e = st.update(&grid, &[[0.0, 0.5, 0.0], [0.0, 0.5, 0.5]]).unwrap_err();
        assert!(matches!(e, BadMarker::OutsideGrid { point: 1, .. }), "{e:?}");
    }
}
