//! The distributed building blocks under `mpirun` on loopback (the `mpi` feature): the
//! slab-decomposed Poisson solve gives the same iterations and the same solution bit for bit
//! on 1, 2, 3 and 4 ranks (reductions summed plane by plane in a fixed order,
//! `cusp::parallel`); markers owned by the slab holding them interpolate the one-process
//! velocities bit for bit, spread the one-process forces to round-off, conserve force and torque
//! across slab faces and migrate to their new owners; and a job one of whose ranks is killed
//! ends within seconds.
#![cfg(feature = "mpi")]

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// `cusp bench slabs` under mpirun: its arguments.
fn slabs(grid: &str) -> Vec<String> {
    [env!("CARGO_BIN_EXE_cusp"), "bench", "slabs", "--grid", grid].map(String::from).to_vec()
}

/// mpirun on loopback only, allowed to run as root (containers), ranks beyond the cores
/// allowed.
fn mpirun(n: usize) -> Command {
    let mut c = Command::new("mpirun");
    c.args(["-n", &n.to_string(), "--oversubscribe", "--mca", "btl", "self,tcp", "--mca", "btl_tcp_if_include", "lo", "--mca", "oob_tcp_if_include", "lo"]);
    c.env("OMPI_ALLOW_RUN_AS_ROOT", "1").env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1").env("RAYON_NUM_THREADS", "1");
    c
}

#[test]
fn the_slab_poisson_solve_is_the_same_bit_for_bit_on_any_number_of_ranks() {
    let mut lines: Vec<Vec<String>> = Vec::new();
    for n in [1, 2, 3, 4] {
        let out = mpirun(n).args(slabs("16,12,24")).output().expect("mpirun runs (the test command installs OpenMPI)");
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        assert!(out.status.success(), "{n} ranks: {}\n{}", text, String::from_utf8_lossy(&out.stderr));
        let mut solves = Vec::new();
        for name in ["cg", "multigrid-pcg"] {
            let line = text.lines().find(|l| l.starts_with(&format!("ranks {n} {name} "))).unwrap_or_else(|| panic!("no {name} line: {text}")).to_string();
            println!("{line}");
            let err: f64 = line.split("max_error ").nth(1).unwrap().split_whitespace().next().unwrap().parse().unwrap();
            // to ‖r‖ ≤ 1e-10‖b‖ on S (κ ≈ 4·24²/π² ≈ 230): error ≲ κ·1e-10·‖u‖ — 1e-7 is loose
            assert!(err < 1e-7, "{line}");
            let its: usize = line.split("iterations ").nth(1).unwrap().split_whitespace().next().unwrap().parse().unwrap();
            if name == "multigrid-pcg" {
                // the V-cycle: an order of magnitude fewer iterations than plain CG's 93
                assert!(its <= 15, "{line}");
            }
            solves.push(line.splitn(3, ' ').nth(2).unwrap().to_string());
        }
        lines.push(solves);
        // The immersed-boundary operators on the slabs against one process on the whole grid.
        let ib = text.lines().find(|l| l.starts_with("ib ")).unwrap_or_else(|| panic!("no ib line: {text}"));
        println!("{ib}");
        let field = |name: &str| -> f64 { ib.split(&format!("{name} ")).nth(1).unwrap().split_whitespace().next().unwrap().parse().unwrap() };
        // interpolation: the same weights and sums after the ghost fill, so the same bits
        assert_eq!(field("interp_mismatches"), 0.0, "{ib}");
        // spreading: a sample near a slab face is its rank's sum plus the neighbour's, one
        // reassociation of the one-process sum: a few ulps of the largest value (1e-14)
        assert!(field("spread_rel_diff") <= 1e-14, "{ib}");
        // the kernel's zeroth and first moments: force and torque conserved to round-off
        // (sums of ~2000·375 terms: 1e-13 of Σ|F| is some 500 ulps)
        assert!(field("force_rel_err") < 1e-13 && field("torque_rel_err") < 1e-13, "{ib}");
        // every marker owned once, by the rank holding its plane; with several ranks some moved
        assert_eq!(field("misplaced"), 0.0, "{ib}");
        assert!(n == 1 || field("migrated") > 0.0, "{ib}");
    }
    for k in 0..2 {
        assert!(lines.iter().all(|l| l[k] == lines[0][k]), "iterations, residual or solution differ across rank counts:\n{}", lines.iter().map(|l| l[k].clone()).collect::<Vec<_>>().join("\n"));
    }
}

/// The circulation on rank 0 coupled to a bundle of six tubes spread over the ranks, one beat
/// (8,000 steps of 0.1 ms) with the implicit scheme — every rank saves and restores its part at
/// every try — against the same run in one process.
#[test]
fn the_circulation_on_rank_0_couples_to_parts_on_every_rank() {
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/lpn/models/default_circulation.toml");
    for n in [1, 2, 4] {
        let out = mpirun(n).args(slabs("8,8,16")).args(["--markers", "0", "--circulation", model]).output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        assert!(out.status.success(), "{n} ranks: {text}\n{}", String::from_utf8_lossy(&out.stderr));
        let line = text.lines().find(|l| l.starts_with("coupling ")).unwrap_or_else(|| panic!("no coupling line: {text}"));
        println!("{n} ranks: {line}");
        let diff: f64 = line.split("rel_diff ").nth(1).unwrap().split_whitespace().next().unwrap().parse().unwrap();
        // The flows are the tubes' sums reassociated by rank (a few ulps a step); the implicit
        // fixed point stops at 1e-10 relative, so a difference that moves a stop by one try is
        // still below 1e-9 of each quantity's range.
        if n == 1 {
            assert_eq!(diff, 0.0, "{line}");
        } else {
            assert!(diff < 1e-9, "{line}");
        }
    }
}

#[test]
fn too_many_ranks_for_the_grid_is_a_clear_error() {
    let out = mpirun(3).args(slabs("4,4,2")).args(["--markers", "0"]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("2 planes along z cannot give each of 3 ranks") && err.contains("at most 2 ranks"), "{err}");
    // the marker check's own minimum is refused before anything runs
    let out = mpirun(3).args(slabs("4,4,2")).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("the marker check needs at least 8 cells per axis"), "{err}");
    // the slabs of the marker check need GHOSTS + 1 = 4 planes each
    let out = mpirun(3).args(slabs("8,8,10")).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("10 planes along z cannot give each of 3 ranks 4 plane(s)") && err.contains("at most 2 ranks"), "{err}");
}

#[test]
fn a_killed_rank_ends_the_job_within_seconds() {
    // A problem large enough to run for a while (thousands of iterations on 4 ranks).
    let mut child = mpirun(4).args(slabs("64,64,256")).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
    let t0 = Instant::now();
    // find a rank: a child process of mpirun running the example
    let rank = loop {
        let out = Command::new("pgrep").args(["-f", "bench slabs --grid 64,64,256"]).output().unwrap();
        let pids: Vec<u32> = String::from_utf8_lossy(&out.stdout).lines().filter_map(|l| l.trim().parse().ok()).filter(|&p| p != child.id()).collect();
        if pids.len() >= 4 {
            break pids[1];
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "the ranks did not start");
        std::thread::sleep(Duration::from_millis(100));
    };
    std::thread::sleep(Duration::from_millis(500));
    assert!(child.try_wait().unwrap().is_none(), "the job ended before a rank was killed");
    Command::new("kill").args(["-9", &rank.to_string()]).status().unwrap();
    let killed = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(killed.elapsed() < Duration::from_secs(10), "the job still runs 10 s after a rank was killed");
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut err = String::new();
    use std::io::Read;
    child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    println!("ended {:.2} s after the kill: {status}\n{err}", killed.elapsed().as_secs_f64());
    assert!(!status.success());
}
