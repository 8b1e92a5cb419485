//! Co-simulation over Zenoh: two real processes in lockstep, recorded to MCAP and
//! read back by cusp and by Python's `mcap`; a Python peer written from docs/protocol.md;
//! killing either side. Every session stays on tcp/127.0.0.1 with a fresh port per test.
#![cfg(feature = "bus")]

use cusp::coupling::bus::{connect, BusOptions};
use cusp::coupling::recorder::{read_recording, Recorder, RecorderOptions};
use cusp::coupling::scheme::{run, Schedule, Scheme, TubeStandIn};
use cusp::coupling::Domain;
use lpn::protocol::{Reply, Request};
use lpn::{Circulation, Model};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn model_path(name: &str) -> PathBuf {
    root().join(format!("lpn/models/{name}.toml"))
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn tmp(name: &str) -> lpn::scratch::ScratchFile {
    lpn::scratch::ScratchDir::new("cosim-bus").file(name)
}

fn prefix(test: &str) -> String {
    format!("cusp_test/{}/{test}", std::process::id())
}

struct Served {
    child: Child,
    opts: BusOptions,
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `cusp lpn serve <model>` on a fresh loopback port.
fn serve(model: &Path, test: &str) -> Served {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let p = prefix(test);
    let child = Command::new(env!("CARGO_BIN_EXE_cusp"))
        .args(["lpn", "serve"])
        .arg(model)
        .args(["--listen", &ep, "--prefix", &p, "--quiet"])
        .stdin(Stdio::null())
        .spawn()
        .expect("spawn cusp lpn serve");
    Served { child, opts: BusOptions::client(&p, vec![], vec![ep]) }
}

fn wait_exit(child: &mut Child, within: Duration) -> Option<std::process::ExitStatus> {
    let t0 = Instant::now();
    while t0.elapsed() < within {
        if let Ok(Some(s)) = child.try_wait() {
            return Some(s);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

fn python() -> Option<PathBuf> {
    let p = std::env::var_os("CUSP_PYTHON").map(PathBuf::from).or_else(|| {
        let v = root().join("target/venv/bin/python");
        v.exists().then_some(v)
    });
    if p.is_none() {
        if std::env::var_os("CI").is_some() {
            panic!("CI is set but no Python test peer: set CUSP_PYTHON or run scripts/test");
        }
        eprintln!("SKIP: no Python (set CUSP_PYTHON or run scripts/test to create target/venv)");
    }
    p
}

fn tube() -> TubeStandIn {
    TubeStandIn::new("lv", "aorta", 1.0, 10.0).with_valve(5.0, 1e5)
}

const DT_NS: i64 = 100_000; // 0.1 ms

// Two real processes coupled for 10 000 steps; the MCAP holds exactly one request and
// one reply per step, in order, reads the same in cusp and in Python's `mcap`, and the remote
// circulation gives bitwise the pressures of the same model in process.
#[test]
fn two_processes_10000_steps_recorded_and_read_by_cusp_and_python() {
    let steps = 10_000u64;
    let mut served = serve(&model_path("default_circulation"), "tenk");
    let remote = connect(&served.opts, "cosim_bus test", Duration::from_secs(20), Duration::from_secs(10)).expect("connect");
    assert_eq!(remote.name(), "default_circulation");
    let path = tmp("tenk.mcap");
    let opts = RecorderOptions::default().attach_file("model", &model_path("default_circulation")).unwrap();
    let mut rec = Recorder::create(&path, remote, opts).unwrap();
    let mut remote_p = Vec::with_capacity(steps as usize);
    run(&mut rec, &mut tube(), Scheme::Explicit, Schedule { t0_ns: 0, dt_ns: DT_NS, steps }, |s| {
        remote_p.push(s.pressures.to_vec());
        Ok(())
    })
    .unwrap();
    let (mut remote, _) = rec.finish().unwrap();
    remote.shutdown("test done").unwrap();
    let status = wait_exit(&mut served.child, Duration::from_secs(5)).expect("serve did not exit after shutdown");
    assert!(status.success(), "serve exited with {status}");

    // Same model in process, same solver code: bitwise identical.
    let mut native = Model::from_file(&model_path("default_circulation")).unwrap();
    let mut i = 0;
    run(&mut native, &mut tube(), Scheme::Explicit, Schedule { t0_ns: 0, dt_ns: DT_NS, steps }, |s| {
        for (a, b) in s.pressures.iter().zip(&remote_p[i]) {
            assert_eq!(a.to_bits(), b.to_bits(), "step {}", s.step);
        }
        i += 1;
        Ok(())
    })
    .unwrap();

    let r = read_recording(&path).unwrap();
    assert!(r.complete);
    assert_eq!(r.requests.len() as u64, steps + 1);
    assert_eq!(r.replies.len() as u64, steps + 1);
    for (k, (q, p)) in r.exchanges().enumerate() {
        let k = k as u64;
        match (&q.message, &p.message) {
            (Request::Initialize { .. }, Reply::Pressures { step: 0, .. }) => assert_eq!(k, 0),
            (Request::Step { step, .. }, Reply::Pressures { step: s, pressures, .. }) => {
                assert_eq!((*step, *s), (k, k));
                assert_eq!(pressures.get("aorta").unwrap().to_bits(), remote_p[k as usize - 1][1].to_bits());
            }
            other => panic!("exchange {k}: {other:?}"),
        }
    }

    let Some(py) = python() else { return };
    let out = Command::new(py).arg(root().join("tests/python/read_mcap.py")).arg(&path).output().unwrap();
    assert!(out.status.success(), "read_mcap.py: {}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let reqs = v["requests"].as_array().unwrap();
    let reps = v["replies"].as_array().unwrap();
    assert_eq!(reqs.len() as u64, steps + 1);
    assert_eq!(reps.len() as u64, steps + 1);
    assert_eq!(v["encodings"], serde_json::json!(["json"]));
    assert_eq!(v["schemas"]["cusp.Request"], "jsonschema");
    assert_eq!(v["metadata"]["cusp"]["model"], "default_circulation");
    assert_eq!(v["attachments"], serde_json::json!(["model/default_circulation.toml"]));
    for (k, ((q, p), ours)) in reqs.iter().zip(reps).zip(r.exchanges()).enumerate() {
        assert_eq!(q[1].as_u64().unwrap(), k as u64);
        assert_eq!(p[1].as_u64().unwrap(), k as u64);
        assert_eq!(q[2].as_u64().unwrap(), ours.0.log_time);
        assert_eq!(p[2].as_u64().unwrap(), ours.1.log_time);
        let Reply::Pressures { pressures, .. } = &ours.1.message else { unreachable!() };
        let py_p = &v["pressures"][k];
        for (name, val) in &pressures.0 {
            assert_eq!(py_p[name].as_f64().unwrap().to_bits(), val.to_bits(), "exchange {k} port {name}");
        }
    }
}

// Swapping the circulation (native RCR, the RCR as an FMU, a 4-element Windkessel)
// needs no change on the solver side: one function couples them all.
#[test]
fn swapping_the_served_circulation_needs_no_solver_change() {
    fn couple(model: &Path, test: &str) -> Vec<f64> {
        let mut served = serve(model, test);
        let mut remote = connect(&served.opts, "swap", Duration::from_secs(20), Duration::from_secs(10)).unwrap();
        let mut out = Vec::new();
        let mut d = OutletOnly::default();
        run(&mut remote, &mut d, Scheme::Explicit, Schedule { t0_ns: 0, dt_ns: 1_000_000, steps: 500 }, |s| {
            out.push(s.pressures[0]);
            Ok(())
        })
        .unwrap();
        remote.shutdown("done").unwrap();
        let _ = wait_exit(&mut served.child, Duration::from_secs(5));
        out
    }
    let rcr = couple(&model_path("rcr"), "swap_rcr");
    let wk4 = couple(&model_path("windkessel4"), "swap_wk4");
    assert_eq!(rcr.len(), 500);
    assert!(rcr.iter().zip(&wk4).any(|(a, b)| a != b), "the 4-element Windkessel gave the RCR's pressures");
    let mut native = Model::from_file(&model_path("rcr")).unwrap();
    let mut d = OutletOnly::default();
    let mut i = 0;
    run(&mut native, &mut d, Scheme::Explicit, Schedule { t0_ns: 0, dt_ns: 1_000_000, steps: 500 }, |s| {
        assert_eq!(s.pressures[0].to_bits(), rcr[i].to_bits());
        i += 1;
        Ok(())
    })
    .unwrap();
}

/// A one-port 3D stand-in: a tube from a fixed 120 mmHg source into `aorta`.
struct OutletOnly {
    ports: Vec<lpn::PortInfo>,
    q: f64,
}

impl Default for OutletOnly {
    fn default() -> Self {
        OutletOnly { ports: vec![lpn::PortInfo { name: "aorta".into(), kind: lpn::PortKind::Outlet }], q: 0.0 }
    }
}

impl Domain for OutletOnly {
    type State = f64;
    type Report = ();
    type Fail = cusp::Error;
    fn ports(&self) -> &[lpn::PortInfo] {
        &self.ports
    }
    fn step(&mut self, _t: i64, dt_ns: i64, p: &[f64], flows: &mut [f64]) -> cusp::error::Result<()> {
        let (l, r, dt) = (1.0, 10.0, dt_ns as f64 * 1e-9);
        self.q = (self.q + dt / l * (120.0 * lpn::units::MMHG - p[0])) / (1.0 + dt * r / l);
        flows[0] = self.q;
        Ok(())
    }
    fn save(&mut self) -> f64 {
        self.q
    }
    fn restore(&mut self, s: &f64) -> cusp::error::Result<()> {
        self.q = *s;
        Ok(())
    }
}

// Kill the circulation mid-run: the solver side stops with a clear error within 2 s
// and the MCAP holds every exchange before the kill.
#[test]
fn killing_the_circulation_stops_the_solver_within_2_s_and_keeps_the_recording() {
    let mut served = serve(&model_path("default_circulation"), "kill_circ");
    let remote = connect(&served.opts, "kill", Duration::from_secs(20), Duration::from_secs(10)).unwrap();
    let path = tmp("kill_circ.mcap");
    let mut rec = Recorder::create(&path, remote, RecorderOptions::default()).unwrap();
    let mut killed_at: Option<Instant> = None;
    let kill_after = 1500u64;
    let res = run(&mut rec, &mut tube(), Scheme::Explicit, Schedule { t0_ns: 0, dt_ns: DT_NS, steps: 1_000_000 }, |s| {
        if s.step == kill_after {
            served.child.kill().unwrap();
            killed_at = Some(Instant::now());
        }
        Ok(())
    });
    let err = res.expect_err("the run went on after the circulation was killed").to_string();
    let waited = killed_at.expect("never reached the kill step").elapsed();
    assert!(waited < Duration::from_secs(2), "took {waited:?} to notice: {err}");
    assert!(err.contains("went away") || err.contains("no reply"), "unclear error: {err}");
    drop(rec); // finishes the file
    let r = read_recording(&path).unwrap();
    let ok: Vec<u64> = r.replies.iter().filter_map(|p| if let Reply::Pressures { step, .. } = p.message { Some(step) } else { None }).collect();
    assert!(ok.len() as u64 > kill_after, "only {} replies recorded", ok.len());
    assert!(ok.iter().enumerate().all(|(i, s)| *s == i as u64), "replies out of order or missing");
    eprintln!("noticed the kill after {waited:?}: {err}");
}

// Kill the solver side: the circulation notices and exits cleanly.
#[test]
fn killing_the_solver_makes_the_circulation_exit_cleanly() {
    // Make a short recording to drive a solver-side process (`cusp replay --remote`, paced).
    let path = tmp("for_solver.mcap");
    let mut rec = Recorder::create(&path, Model::from_file(&model_path("rcr")).unwrap(), RecorderOptions::default()).unwrap();
    run(&mut rec, &mut OutletOnly::default(), Scheme::Explicit, Schedule { t0_ns: 0, dt_ns: 1_000_000, steps: 5000 }, |_| Ok(())).unwrap();
    rec.finish().unwrap();
    let mut served = serve(&model_path("rcr"), "kill_solver");
    let mut solver = Command::new(env!("CARGO_BIN_EXE_cusp"))
        .arg("replay")
        .arg(&path)
        .args(["--remote", "--rate", "0.5", "--prefix", &served.opts.prefix, "--connect", &served.opts.connect[0]])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    // Let it couple for a while, then kill it.
    std::thread::sleep(Duration::from_millis(1500));
    assert!(served.child.try_wait().unwrap().is_none(), "the circulation exited before the solver was killed");
    solver.kill().unwrap();
    let _ = solver.wait();
    let status = wait_exit(&mut served.child, Duration::from_secs(5)).expect("the circulation did not notice the solver's death");
    assert!(status.success(), "the circulation exited with {status}");
}

// `cusp run` ties the circulation it starts to itself by pid (no idle timeout a starved run
// could outlast): a peer whose parent ends before any solver connected exits, and says why.
#[test]
fn a_peer_tied_to_a_parent_pid_exits_when_the_parent_ends() {
    let mut parent = Command::new("sleep").arg("30").spawn().expect("spawn sleep");
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let mut peer = Command::new(env!("CARGO_BIN_EXE_cusp"))
        .args(["lpn", "serve"])
        .arg(model_path("rcr"))
        .args(["--listen", &ep, "--prefix", &prefix("parent_pid"), "--parent-pid", &parent.id().to_string(), "--quiet"])
        .stdin(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn cusp lpn serve");
    // Alive while the parent is (well past the 50 ms poll).
    std::thread::sleep(Duration::from_millis(1500));
    assert!(peer.try_wait().unwrap().is_none(), "the peer exited while its parent was alive");
    parent.kill().unwrap();
    let _ = parent.wait();
    let status = wait_exit(&mut peer, Duration::from_secs(5)).expect("the peer outlived its parent by 5 s");
    assert!(!status.success(), "a peer whose parent ended before the run finished is an error exit");
    let mut err = String::new();
    std::io::Read::read_to_string(peer.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(err.contains(&format!("parent process {} ended", parent.id())) && err.contains("after 0 steps"), "{err}");
}

// A peer written in Python with eclipse-zenoh, following docs/protocol.md, couples
// with the solver side (which starts connecting before the peer is up), refuses a bad port, and
// computes what its documented model computes.
#[test]
fn python_peer_couples_with_the_solver_side() {
    let Some(py) = python() else { return };
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let p = prefix("python");
    let mut child = Command::new(py).arg(root().join("tests/python/peer.py")).args(["--listen", &ep, "--prefix", &p]).stdout(Stdio::null()).spawn().unwrap();
    let opts = BusOptions::client(&p, vec![], vec![ep]);
    let mut remote = connect(&opts, "python test", Duration::from_secs(30), Duration::from_secs(10)).expect("connect to the Python peer");
    assert_eq!(remote.name(), "python_rcr");
    let mut d = OutletOnly::default();
    let mut got = Vec::new();
    run(&mut remote, &mut d, Scheme::Explicit, Schedule { t0_ns: 0, dt_ns: 1_000_000, steps: 1000 }, |s| {
        got.push((s.flows[0], s.pressures[0]));
        Ok(())
    })
    .unwrap();
    // The peer's documented model: backward Euler RCR, P = P_c + R_p Q (same operations).
    let (r_p, c, r_d) = (83.6698, 1.67055e-3, 1287.646);
    let mut pc = 94.0 * 1333.22368;
    for (k, (q, p)) in got.iter().enumerate() {
        let a = c / 1e-3;
        pc = (a * pc + q) / (a + 1.0 / r_d);
        // Same IEEE operations in the same order on both sides: identical to the last bit.
        assert_eq!((pc + r_p * q).to_bits(), p.to_bits(), "step {}", k + 1);
    }
    // An unknown port is refused with a clear error (the peer follows §4.4).
    let e = remote.advance(1_000_000_000, 1_000_000, &[f64::INFINITY]).unwrap_err().to_string();
    assert!(e.contains("finite"), "{e}");
    remote.shutdown("done").unwrap();
    let st = wait_exit(&mut child, Duration::from_secs(5)).expect("python peer did not exit");
    assert!(st.success());
}

fn percentiles(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(|a, b| a.total_cmp(b));
    (v[v.len() / 2], v[(v.len() * 99) / 100])
}

fn time_steps(circ: &mut dyn Circulation, steps: u64) -> Vec<f64> {
    let mut d = OutletOnly::default();
    circ.initialize(0).unwrap();
    let (mut p, mut q) = (vec![0.0], vec![0.0]);
    let mut out = Vec::with_capacity(steps as usize);
    for k in 0..steps as i64 {
        d.step(k * DT_NS, DT_NS, &p, &mut q).unwrap();
        let t = Instant::now();
        p = circ.advance(k * DT_NS, DT_NS, &q).unwrap();
        out.push(t.elapsed().as_secs_f64() * 1e6);
    }
    out
}

// Benchmark (BENCHMARKS.md, co-simulation): per-step round trip over Zenoh against in process, and the
// MCAP cost per step. Run with
//   cargo test --test cosim_bus bench_round_trip -- --ignored --nocapture
#[test]
#[ignore = "benchmark: cargo test --test cosim_bus bench_round_trip -- --ignored --nocapture"]
fn bench_round_trip() {
    let steps = 20_000;
    let dir = lpn::scratch::ScratchDir::new("cosim-bench");
    let mut native = Model::from_file(&model_path("rcr")).unwrap();
    let (n_med, n_p99) = percentiles(time_steps(&mut native, steps));
    let mut rec = Recorder::create(dir.join("bench_native.mcap"), Model::from_file(&model_path("rcr")).unwrap(), RecorderOptions::default()).unwrap();
    let (r_med, r_p99) = percentiles(time_steps(&mut rec, steps));
    rec.finish().unwrap();
    let mut rec = Recorder::create(dir.join("bench_native64.mcap"), Model::from_file(&model_path("rcr")).unwrap(), RecorderOptions { flush_every: 64, ..Default::default() }).unwrap();
    let (r64_med, r64_p99) = percentiles(time_steps(&mut rec, steps));
    let (_, st) = rec.finish().unwrap();
    let mut rec = Recorder::create(dir.join("bench_lz4.mcap"), Model::from_file(&model_path("rcr")).unwrap(), RecorderOptions { compression: Some(mcap::Compression::Zstd), ..Default::default() }).unwrap();
    let (lz_med, lz_p99) = percentiles(time_steps(&mut rec, steps));
    let (_, st_lz) = rec.finish().unwrap();
    let mut rec = Recorder::create(dir.join("bench_none.mcap"), Model::from_file(&model_path("rcr")).unwrap(), RecorderOptions { compression: None, ..Default::default() }).unwrap();
    let (nc_med, nc_p99) = percentiles(time_steps(&mut rec, steps));
    let (_, st_nc) = rec.finish().unwrap();
    let mut loopback = cusp::coupling::Remote::hello(cusp::coupling::Loopback::new(Box::new(Model::from_file(&model_path("rcr")).unwrap())), "bench").unwrap();
    let (l_med, l_p99) = percentiles(time_steps(&mut loopback, steps));
    let mut served = serve(&model_path("rcr"), "bench");
    let mut remote = connect(&served.opts, "bench", Duration::from_secs(20), Duration::from_secs(10)).unwrap();
    let (z_med, z_p99) = percentiles(time_steps(&mut remote, steps));
    let mut rec = Recorder::create(dir.join("bench_remote.mcap"), remote, RecorderOptions::default()).unwrap();
    let (zr_med, zr_p99) = percentiles(time_steps(&mut rec, steps));
    let (mut remote, _) = rec.finish().unwrap();
    remote.shutdown("bench done").unwrap();
    let _ = wait_exit(&mut served.child, Duration::from_secs(5));
    println!("per-step time, µs, {steps} steps of the RCR model (median / p99):");
    println!("  in process                      {n_med:8.2} / {n_p99:8.2}");
    println!("  in process + MCAP (flush 1, lz4) {r_med:8.2} / {r_p99:8.2}");
    println!("  in process + MCAP (flush 64,lz4) {r64_med:8.2} / {r64_p99:8.2}   ({} bytes for {} messages)", st.bytes, st.messages);
    println!("  in process + MCAP (flush 1, zstd){lz_med:8.2} / {lz_p99:8.2}   ({} bytes)", st_lz.bytes);
    println!("  in process + MCAP (flush 1, raw) {nc_med:8.2} / {nc_p99:8.2}   ({} bytes)", st_nc.bytes);
    println!("  loopback protocol (JSON)        {l_med:8.2} / {l_p99:8.2}");
    println!("  zenoh, two processes            {z_med:8.2} / {z_p99:8.2}");
    println!("  zenoh + MCAP (flush 1, lz4)     {zr_med:8.2} / {zr_p99:8.2}");
}
