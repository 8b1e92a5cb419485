//! # AVX2 + FMA builds of the interior interpolation and spreading kernels
//!
//! The portable kernels in `interp` sum one 5 × 5 × 5 support row by row; the compiler keeps
//! their accumulators on the stack and checks bounds per row. These are the same sums written
//! with 4-lane f64 vectors: each row of five samples along x is one 4-lane load plus one scalar,
//!
//! ```text
//! interpolation  acc_k(i) = Σ_j wy_j u(i, j, k)        (4 + 1 lanes, one chain of five per plane k)
//!                col(i)   = Σ_k wz_k acc_k(i)
//!                J u      = Σ_i wx_i col(i)             (one horizontal sum per component)
//! spreading      f(i, j, k) += (F wz_k wy_j) wx_i       (one 4-lane load–FMA–store plus one scalar)
//! ```
//!
//! Both are called only for a support wholly inside the array (one bounds check for all 125
//! samples, done here; the pointer offsets are then `wrapping_add`, which the dev and test
//! profiles do not re-check per sample as they do `add`), and only when the CPU has AVX2 and FMA
//! ([`crate::cpu::fma_available`]). For f64 fields every sum is in f64 and the results differ
//! from the portable kernels by round-off (fused multiply–adds, another summation order). For
//! f32 fields the interior kernels work in 8 f32 lanes, a row of five samples per load:
//!
//! ```text
//! interpolation  acc_k = Σ_j wy_j row(j, k)   col = Σ_k wz_k acc_k   (f32 lanes; lanes 5–7 dropped)
//!                J u   = Σ_i wx_i col(i)                            (f64)
//! spreading      row(j, k) += (F wz_k) (wy_j wx_0..4, 0, 0, 0)       (f32; lanes 5–7 add ±0)
//! ```
//!
//! a few f32 roundings of each value (weights rounded to f32, f32 partial sums), which the f32
//! field has anyway, for 1.4× (interpolation) and 1.6× (spreading) the speed of widening every
//! sample to f64; a support whose 8-lane rows would leave the array (interpolation) or its grid
//! row (spreading) takes the f64 form. Test `simd_kernels_match_the_portable_ones` bounds the
//! difference for both.

#![cfg(target_arch = "x86_64")]

use crate::fluid::Real;
use std::arch::x86_64::*;

/// Offset of the last sample of the support, plus one, past `o0`.
#[inline(always)]
fn support_end(o0: usize, sx: usize, sxy: usize) -> usize {
    o0 + 4 * sxy + 4 * sx + 5
}

/// Loads and stores of four consecutive samples as f64 lanes.
trait Lanes: Copy {
    unsafe fn load4(p: *const Self) -> __m256d;
    unsafe fn load1(p: *const Self) -> f64;
    unsafe fn store4(p: *mut Self, v: __m256d);
    unsafe fn store1(p: *mut Self, v: f64);
}

impl Lanes for f64 {
    #[inline(always)]
    unsafe fn load4(p: *const f64) -> __m256d {
        unsafe { _mm256_loadu_pd(p) }
    }
    #[inline(always)]
    unsafe fn load1(p: *const f64) -> f64 {
        unsafe { *p }
    }
    #[inline(always)]
    unsafe fn store4(p: *mut f64, v: __m256d) {
        unsafe { _mm256_storeu_pd(p, v) }
    }
    #[inline(always)]
    unsafe fn store1(p: *mut f64, v: f64) {
        unsafe { *p = v }
    }
}

impl Lanes for f32 {
    #[inline(always)]
    unsafe fn load4(p: *const f32) -> __m256d {
        unsafe { _mm256_cvtps_pd(_mm_loadu_ps(p)) }
    }
    #[inline(always)]
    unsafe fn load1(p: *const f32) -> f64 {
        unsafe { *p as f64 }
    }
    #[inline(always)]
    unsafe fn store4(p: *mut f32, v: __m256d) {
        unsafe { _mm_storeu_ps(p, _mm256_cvtpd_ps(v)) }
    }
    #[inline(always)]
    unsafe fn store1(p: *mut f32, v: f64) {
        unsafe { *p = v as f32 }
    }
}

#[inline(always)]
fn hsum(v: __m256d) -> f64 {
    // SAFETY: plain lane arithmetic on a value; the caller's target features include AVX.
    unsafe {
        let lo = _mm256_castpd256_pd128(v);
        let hi = _mm256_extractf128_pd(v, 1);
        let s = _mm_add_pd(lo, hi);
        _mm_cvtsd_f64(_mm_add_sd(s, _mm_unpackhi_pd(s, s)))
    }
}

/// (J u)(X) for one component of a marker whose whole support is inside `u`: the sum of
/// w_x(i) w_y(j) w_z(k) u(o0 + i + j sx + k sxy) over i, j, k < 5, for f64 or f32 fields
/// (`None` for any other storage type, which this crate does not have).
///
/// # Safety
/// The CPU must have AVX2 and FMA.
#[inline(always)]
pub unsafe fn interp_interior<T: Real>(u: &[T], o0: usize, sx: usize, sxy: usize, w: [&[f64; 5]; 3]) -> Option<f64> {
    // SAFETY: the caller's promise is passed on.
    if let Some(v) = T::as_f64_slice(u) {
        return Some(unsafe { interp_rows(v, o0, sx, sxy, w) });
    }
    T::as_f32_slice(u).map(|v| unsafe {
        if support_end(o0, sx, sxy) + 3 <= v.len() {
            interp_rows_f32x8(v, o0, sx, sxy, w)
        } else {
            interp_rows(v, o0, sx, sxy, w)
        }
    })
}

/// Adds F·w_z(k)·w_y(j)·w_x(i) to out(o0 + i + j sx + k sxy) for i, j, k < 5 (F = `fl`): a
/// marker's whole support, for f32 fields, in f32 lanes ([`spread_support_f32x8`]); false, and
/// nothing added, for f64 fields (which take [`spread_plane`] plane by plane).
///
/// # Safety
/// The CPU must have AVX2 and FMA. The eight samples i = 0..8 of every row of the support
/// must lie in the same grid row (the first sample's x index + 8 ≤ the row length): the three
/// past the support are rewritten with their own value, so they must belong to the caller.
#[inline(always)]
pub unsafe fn spread_support<T: Real>(out: &mut [T], o0: usize, sx: usize, sxy: usize, w: [&[f64; 5]; 3], fl: f64) -> bool {
    // SAFETY: the caller's promise is passed on.
    T::as_f32_slice_mut(out).map(|v| unsafe { spread_support_f32x8(v, o0, sx, sxy, w, fl) }).is_some()
}

/// Adds fz·w_y(j)·w_x(i) to out(o0 + i + j sx) for i, j < 5: one z-plane of a marker's
/// spreading, the whole plane of the support inside `out`, for f64 or f32 fields (false, and
/// nothing added, for any other storage type).
///
/// # Safety
/// The CPU must have AVX2 and FMA.
#[inline(always)]
pub unsafe fn spread_plane<T: Real>(out: &mut [T], o0: usize, sx: usize, wx: &[f64; 5], wy: &[f64; 5], fz: f64) -> bool {
    // SAFETY: the caller's promise is passed on.
    if let Some(v) = T::as_f64_slice_mut(out) {
        unsafe { spread_plane_rows(v, o0, sx, wx, wy, fz) };
        return true;
    }
    if let Some(v) = T::as_f32_slice_mut(out) {
        unsafe { spread_plane_rows(v, o0, sx, wx, wy, fz) };
        return true;
    }
    false
}

// Index loops on purpose, not iterator adapters: the test profile (many codegen units) left
// `Skip::next` as a call in these loops.
#[allow(clippy::needless_range_loop)]
#[target_feature(enable = "avx2,fma")]
unsafe fn interp_rows<L: Lanes>(u: &[L], o0: usize, sx: usize, sxy: usize, w: [&[f64; 5]; 3]) -> f64 {
    assert!(support_end(o0, sx, sxy) <= u.len(), "interpolation support outside the field");
    let [wx, wy, wz] = w;
    // SAFETY: every sample read lies in [o0, support_end) ⊂ u (asserted above).
    unsafe {
        let p = u.as_ptr().wrapping_add(o0);
        let mut col4 = _mm256_setzero_pd();
        let mut col1 = 0.0f64;
        for mk in 0..5 {
            let wzk = wz[mk];
            let pk = p.wrapping_add(mk * sxy);
            let mut acc4 = _mm256_mul_pd(_mm256_set1_pd(wy[0]), L::load4(pk));
            let mut acc1 = wy[0] * L::load1(pk.wrapping_add(4));
            for mj in 1..5 {
                let wyj = wy[mj];
                let pr = pk.wrapping_add(mj * sx);
                acc4 = _mm256_fmadd_pd(_mm256_set1_pd(wyj), L::load4(pr), acc4);
                acc1 = wyj.mul_add(L::load1(pr.wrapping_add(4)), acc1);
            }
            col4 = _mm256_fmadd_pd(_mm256_set1_pd(wzk), acc4, col4);
            col1 = wzk.mul_add(acc1, col1);
        }
        let wx4 = _mm256_loadu_pd(wx.as_ptr());
        wx[4].mul_add(col1, hsum(_mm256_mul_pd(wx4, col4)))
    }
}

#[allow(clippy::needless_range_loop)]
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn spread_plane_rows<L: Lanes>(out: &mut [L], o0: usize, sx: usize, wx: &[f64; 5], wy: &[f64; 5], fz: f64) {
    assert!(o0 + 4 * sx + 5 <= out.len(), "spreading support outside the field");
    // SAFETY: every sample written lies in [o0, o0 + 4 sx + 5) ⊂ out (asserted above).
    unsafe {
        let p = out.as_mut_ptr().wrapping_add(o0);
        let wx4 = _mm256_loadu_pd(wx.as_ptr());
        for mj in 0..5 {
            let pr = p.wrapping_add(mj * sx);
            let fzy = fz * wy[mj];
            L::store4(pr, _mm256_fmadd_pd(_mm256_set1_pd(fzy), wx4, L::load4(pr)));
            L::store1(pr.wrapping_add(4), fzy.mul_add(wx[4], L::load1(pr.wrapping_add(4))));
        }
    }
}

/// Five f32 weights in lanes 0–4 of an 8-lane vector, lanes 5–7 zero.
#[inline(always)]
unsafe fn weights8(w: &[f64; 5]) -> __m256 {
    // SAFETY: plain lane arithmetic; the caller's target features include AVX.
    unsafe {
        let lo = _mm256_cvtpd_ps(_mm256_loadu_pd(w.as_ptr()));
        _mm256_insertf128_ps(_mm256_castps128_ps256(lo), _mm_set_ss(w[4] as f32), 1)
    }
}

/// [`interp_rows`] for f32 fields in f32 lanes: each row of five samples is one 8-lane load
/// (lanes 5–7, the next samples of the array, are carried along and dropped), the sums along
/// y and z are f32 multiply–adds, the last one along x is in f64. 25 loads and 30 fused
/// multiply–adds per component instead of 50 loads with conversions and 55 multiply–adds.
/// The weights are rounded to f32 and every partial sum is an f32, so the result differs
/// from the f64 sums by a few f32 roundings of the support's |w|·|u| (test
/// `simd_kernels_match_the_portable_ones`), the precision the f32 field already has.
#[allow(clippy::needless_range_loop)]
#[target_feature(enable = "avx2,fma")]
unsafe fn interp_rows_f32x8(u: &[f32], o0: usize, sx: usize, sxy: usize, w: [&[f64; 5]; 3]) -> f64 {
    assert!(support_end(o0, sx, sxy) + 3 <= u.len(), "interpolation support outside the field");
    let [wx, wy, wz] = w;
    // SAFETY: every sample read lies in [o0, support_end + 3) ⊂ u (asserted above).
    unsafe {
        let p = u.as_ptr().wrapping_add(o0);
        let by = [0, 1, 2, 3, 4].map(|j| _mm256_set1_ps(wy[j] as f32));
        let mut col = _mm256_setzero_ps();
        for mk in 0..5 {
            let pk = p.wrapping_add(mk * sxy);
            let mut acc = _mm256_mul_ps(by[0], _mm256_loadu_ps(pk));
            for mj in 1..5 {
                acc = _mm256_fmadd_ps(by[mj], _mm256_loadu_ps(pk.wrapping_add(mj * sx)), acc);
            }
            col = _mm256_fmadd_ps(_mm256_set1_ps(wz[mk] as f32), acc, col);
        }
        let c4 = _mm256_cvtps_pd(_mm256_castps256_ps128(col));
        let c1 = _mm_cvtss_f32(_mm256_extractf128_ps(col, 1)) as f64;
        wx[4].mul_add(c1, hsum(_mm256_mul_pd(_mm256_loadu_pd(wx.as_ptr()), c4)))
    }
}

/// A marker's whole support spread into an f32 field in f32 lanes: the 5 × 5 tensor
/// t_j = w_y(j) (w_x(0..5), 0, 0, 0) is formed once (f32), then every row of every plane is
/// one 8-lane load, a fused multiply–add by F·w_z(k) and a store. Lanes 5–7 add F·w_z·0 = ±0,
/// which leaves a finite value's bits unchanged (a −0 may become +0); they must be the
/// caller's samples (see [`spread_support`]). The product F·w_z·w_y·w_x is rounded three
/// times more than in the f64 path, a few f32 ulps of each term (test
/// `simd_kernels_match_the_portable_ones`).
#[allow(clippy::needless_range_loop)]
#[target_feature(enable = "avx2,fma")]
unsafe fn spread_support_f32x8(out: &mut [f32], o0: usize, sx: usize, sxy: usize, w: [&[f64; 5]; 3], fl: f64) {
    assert!(support_end(o0, sx, sxy) + 3 <= out.len(), "spreading support outside the field");
    let [wx, wy, wz] = w;
    // SAFETY: every sample written lies in [o0, support_end + 3) ⊂ out (asserted above).
    unsafe {
        let p = out.as_mut_ptr().wrapping_add(o0);
        let x8 = weights8(wx);
        let t = [0, 1, 2, 3, 4].map(|j| _mm256_mul_ps(_mm256_set1_ps(wy[j] as f32), x8));
        for mk in 0..5 {
            let fz = _mm256_set1_ps((fl * wz[mk]) as f32);
            let pk = p.wrapping_add(mk * sxy);
            for mj in 0..5 {
                let pr = pk.wrapping_add(mj * sx);
                _mm256_storeu_ps(pr, _mm256_fmadd_ps(fz, t[mj], _mm256_loadu_ps(pr)));
            }
        }
    }
}

/// The 5-point kernel's weights ([`ib5_weights`]) at four offsets at once: the first sample
/// index of each support and the five weights, lane by lane. The same IEEE operations in the
/// same order as the scalar function (floor instead of its truncate-and-correct, which gives
/// the same integer for every finite offset; no FMA), so the weights are bitwise equal to it:
/// test `vector_weights_are_bitwise_the_scalar_ones`.
///
/// # Safety
/// The CPU must have AVX2.
///
/// [`ib5_weights`]: super::kernel::ib5_weights
#[target_feature(enable = "avx2")]
#[inline]
pub unsafe fn ib5_weights4(s: __m256d) -> ([i64; 4], [__m256d; 5]) {
    use super::kernel::K5 as K;
    let set = |v: f64| _mm256_set1_pd(v);
    let (add, sub, mul) = (_mm256_add_pd, _mm256_sub_pd, _mm256_mul_pd);
    let f = _mm256_floor_pd(add(s, set(0.5)));
    let t = sub(s, f);
    // φ(t), as `kernel::phi0` writes it.
    let r2 = mul(t, t);
    let r4 = mul(r2, r2);
    let r6 = mul(r4, r2);
    let mut disc = set(3123.0 - 6840.0 * K + 3600.0 * K * K);
    disc = sub(disc, mul(set(12440.0), r2));
    disc = add(disc, mul(set(25680.0 * K), r2));
    disc = sub(disc, mul(set(12600.0 * K * K), r2));
    disc = add(disc, mul(set(8080.0), r4));
    disc = sub(disc, mul(set(8400.0 * K), r4));
    disc = sub(disc, mul(set(1400.0), r6));
    let root = _mm256_sqrt_pd(_mm256_max_pd(disc, _mm256_setzero_pd()));
    let phi = mul(add(sub(set(136.0 - 40.0 * K), mul(set(40.0), r2)), mul(set(std::f64::consts::SQRT_2), root)), set(1.0 / 280.0));
    let t2 = mul(t, t);
    let t3 = mul(t2, t);
    let (i12, i6) = (set(1.0 / 12.0), set(1.0 / 6.0));
    let outer_even = mul(add(add(add(set(-2.0), mul(set(2.0), phi)), set(2.0 * K)), mul(set(2.0), t2)), i12);
    let outer_odd = mul(sub(sub(t, mul(set(3.0 * K), t)), t3), i12);
    let inner_even = mul(sub(sub(sub(set(4.0), mul(set(4.0), phi)), set(K)), t2), i6);
    let inner_odd = mul(add(add(mul(set(-4.0), t), mul(set(3.0 * K), t)), t3), i6);
    let mut fl = [0.0f64; 4];
    // SAFETY: `fl` has room for four lanes.
    unsafe { _mm256_storeu_pd(fl.as_mut_ptr(), f) };
    (
        fl.map(|v| v as i64 - 2),
        [add(outer_even, outer_odd), add(inner_even, inner_odd), phi, sub(inner_even, inner_odd), sub(outer_even, outer_odd)],
    )
}
