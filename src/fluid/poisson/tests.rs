//! Unit tests of the pressure solver: each fast kernel against its cell-by-cell or
//! table-driven reference, bit for bit, the lazy z against the materialised one, and a
//! benchmark of the sweep against the row length.

use super::operator::TB;
use super::*;
use crate::cpu::avx2_available;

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
