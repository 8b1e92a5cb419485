//! Spreadings kept only for comparison with the product's slab spreading
//! ([`spread_slabs`](super::interp::spread_slabs)), built for the tests and benchmarks
//! (`ib::bench`; BENCHMARKS.md, immersed boundary):
//!
//! - [`spread_plane_gather`]: one task per output z-plane gathering from five buckets (each
//!   marker visited five times); bitwise independent of the thread count.
//! - [`spread_thread_buffers`]: one full-size accumulation buffer per thread, summed afterwards;
//!   depends on the thread count at round-off.
//! - [`spread_slabs_by_component`]: the slab spreading before its passes became one task list
//!   over all three components.

use super::interp::{Scatter, Stencils, SLAB};
use crate::fluid::Real;
use crate::grid::Loc;
use rayon::prelude::*;

/// Spreading by plane gather: one task per z-plane of each component, gathering the markers
/// whose support contains it from five buckets (each marker is visited five times). Race-free
/// and bitwise independent of the number of threads; kept for comparison (`ib::bench`).
pub(super) fn spread_plane_gather<T: Real>(st: &Stencils, force: &[[f64; 3]], f: [&mut [T]; 3]) {
    assert!(st.sorted || st.is_empty(), "spreading needs stencils from Stencils::update (these came from update_weights)");
    let Some(grid) = st.grid() else { return };
    let inv_h3 = 1.0 / (grid.h * grid.h * grid.h);
    for (a, fa) in f.into_iter().enumerate() {
        let d = grid.dims(Loc::Face(a));
        let plane = d[0] * d[1];
        let (order, start) = st.buckets(a);
        fa.par_chunks_mut(plane).enumerate().for_each(|(k, out)| {
            // Markers whose support [base_z, base_z + 4] contains k: buckets base_z + 4 = k..k+4.
            let b_lo = start[k] as usize;
            let b_hi = start[(k + 5).min(start.len() - 1)] as usize;
            for &l in &order[b_lo..b_hi] {
                let l = l as usize;
                let s = &st.marker(l).stencil(a);
                let mk = k as i64 - s.base[2];
                if !(0..5).contains(&mk) {
                    continue;
                }
                let fz = force[l][a] * inv_h3 * s.w[2][mk as usize];
                if s.interior(d) {
                    let o0 = s.base[0] as usize + d[0] * s.base[1] as usize;
                    let wx = s.w[0];
                    for (mj, wyj) in s.w[1].iter().enumerate() {
                        let fzy = fz * wyj;
                        let o = o0 + mj * d[0];
                        let row = &mut out[o..o + 5];
                        for (v, w) in row.iter_mut().zip(wx) {
                            *v = T::from_f64(v.to_f64() + fzy * w);
                        }
                    }
                    continue;
                }
                let r = s.clip(d);
                for mj in r[1].0..r[1].1 {
                    let j = (s.base[1] + mj as i64) as usize;
                    let fzy = fz * s.w[1][mj];
                    let row = (s.base[0] + (d[0] * j) as i64) as isize;
                    for mi in r[0].0..r[0].1 {
                        let v = &mut out[(row + mi as isize) as usize];
                        *v = T::from_f64(v.to_f64() + fzy * s.w[0][mi]);
                    }
                }
            }
        });
    }
}

/// The alternative parallel spreading: each rayon task spreads a contiguous range of markers
/// into its own full-size buffer (caller-owned `buffers`, resized on first use), and the
/// buffers are then summed into `f` in parallel over grid samples. ADDS to `f`. The result
/// depends (at round-off) on the number of tasks.
pub(super) fn spread_thread_buffers<T: Real>(st: &Stencils, force: &[[f64; 3]], f: [&mut [T]; 3], buffers: &mut Vec<Vec<f64>>) {
    let Some(grid) = st.grid() else { return };
    let inv_h3 = 1.0 / (grid.h * grid.h * grid.h);
    let tasks = rayon::current_num_threads().max(1);
    if buffers.len() != tasks {
        buffers.resize_with(tasks, Vec::new);
    }
    let n = st.len();
    for (a, fa) in f.into_iter().enumerate() {
        let d = grid.dims(Loc::Face(a));
        let len = d[0] * d[1] * d[2];
        buffers.par_iter_mut().enumerate().for_each(|(t, buf)| {
            buf.clear();
            buf.resize(len, 0.0);
            let (l0, l1) = (n * t / tasks, n * (t + 1) / tasks);
            for l in l0..l1 {
                let s = &st.marker(l).stencil(a);
                let r = s.clip(d);
                let fa_l = force[l][a] * inv_h3;
                for mk in r[2].0..r[2].1 {
                    let k = (s.base[2] + mk as i64) as usize;
                    let fz = fa_l * s.w[2][mk];
                    for mj in r[1].0..r[1].1 {
                        let j = (s.base[1] + mj as i64) as usize;
                        let fzy = fz * s.w[1][mj];
                        let row = (s.base[0] + (d[0] * (j + d[1] * k)) as i64) as isize;
                        for mi in r[0].0..r[0].1 {
                            buf[(row + mi as isize) as usize] += fzy * s.w[0][mi];
                        }
                    }
                }
            }
        });
        let bufs = &*buffers;
        fa.par_chunks_mut(4096).enumerate().for_each(|(c, out)| {
            let off = c * 4096;
            for (i, v) in out.iter_mut().enumerate() {
                let mut sum = v.to_f64();
                for b in bufs {
                    sum += b[off + i];
                }
                *v = T::from_f64(sum);
            }
        });
    }
}

/// The slab spreading before the joint task list, component by component (three parallel
/// loops per pass): the baseline of `ib::bench::spreading_tasks_joint_vs_by_component`.
pub(super) fn spread_slabs_by_component<T: Real>(st: &Stencils, force: &[[f64; 3]], f: [&mut [T]; 3], fma: bool) {
    let Some(job) = Scatter::new(st, force) else { return };
    let dims = job.dims;
    let scatter = |a: usize, out: &mut [T], p0: usize, markers: &[u32]| job.scatter(a, out, p0, markers, fma);
    // Component by component (0 and 1 share their z buckets, the cell-centred z weights;
    // scattering both marker by marker in one pass was 1.3× slower in the aorta scene, and
    // both in one task the same as this: BENCHMARKS.md, immersed boundary).
    for (a, fa) in f.into_iter().enumerate() {
        let d = dims[a];
        let plane = d[0] * d[1];
        let (order, start) = st.buckets(a);
        // Index into `order` of the first marker with first support plane ≥ z.
        let first = |z: i64| start[(z + 4).clamp(0, start.len() as i64 - 1) as usize] as usize;
        let chunk = 2 * SLAB * plane;
        // Pass 1: chunks at planes 2cW; markers with first plane in [2cW, 2cW + 2W − 4)
        // (chunk 0 also takes first planes < 0).
        fa.par_chunks_mut(chunk).enumerate().for_each(|(c, out)| {
            let p0 = 2 * SLAB * c;
            let lo = if c == 0 { -4 } else { p0 as i64 };
            let hi = (p0 + 2 * SLAB - 4) as i64;
            scatter(a, out, p0, &order[first(lo)..first(hi)]);
        });
        // Pass 2: chunks at planes 2cW + W; first plane in [2cW + 2W − 4, 2cW + 2W).
        let split = (SLAB * plane).min(fa.len());
        let (_, rest) = fa.split_at_mut(split);
        rest.par_chunks_mut(chunk).enumerate().for_each(|(c, out)| {
            let p0 = 2 * SLAB * c + SLAB;
            let lo = (p0 + SLAB - 4) as i64;
            let hi = (p0 + SLAB) as i64;
            scatter(a, out, p0, &order[first(lo)..first(hi)]);
        });
    }
}
