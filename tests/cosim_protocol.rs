//! Co-simulation: the protocol, the recorder, replay and the coupling schemes,
//! without a network. Transports are swapped under one `&mut dyn Circulation`; the loopback
//! transport runs the full encode → serve → decode path of docs/protocol.md in process.

use cusp::coupling::recorder::{read_recording, Recorder, RecorderOptions};
use cusp::coupling::remote::{Loopback, Remote};
use cusp::coupling::replay::{replay, ReplayOptions};
use cusp::coupling::scheme::{run, Implicit, Relaxation, Schedule, Scheme, TubeStandIn};
use cusp::coupling::serve::Server;
use lpn::protocol::{decode_reply, encode, ErrorCode, PortValues, Reply, Request, PROTOCOL_VERSION};
use lpn::{Circulation, Model};
use std::path::{Path, PathBuf};

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("lpn/models")
}

fn model(name: &str) -> Model {
    Model::from_file(&models().join(format!("{name}.toml"))).unwrap()
}

fn tmp(name: &str) -> lpn::scratch::ScratchFile {
    lpn::scratch::ScratchDir::new("cosim").file(name)
}

/// The 3D stand-in: tube with a valve between the ventricle table and the aorta.
fn tube() -> TubeStandIn {
    // L = 1 g/cm⁴ (ρ·ℓ/A for a 5 cm, 5 cm² segment), R = 10 dyn·s/cm⁵, open valve 5, closed 1e5.
    TubeStandIn::new("lv", "aorta", 1.0, 10.0).with_valve(5.0, 1e5)
}

/// Outlet-only stand-in: a tube from a fixed 120 mmHg source into the `aorta` port. The
/// source is a constant "inlet" the domain holds itself, so the circulation has one port.
struct Outflow {
    ports: Vec<lpn::PortInfo>,
    l: f64,
    r: f64,
    p_in: f64,
    q: f64,
}

impl Outflow {
    fn new(l: f64, r: f64) -> Outflow {
        Outflow { ports: vec![lpn::PortInfo { name: "aorta".into(), kind: lpn::PortKind::Outlet }], l, r, p_in: 120.0 * lpn::units::MMHG, q: 0.0 }
    }
}

impl cusp::coupling::Domain for Outflow {
    type State = f64;
    type Report = ();
    type Fail = cusp::Error;
    fn ports(&self) -> &[lpn::PortInfo] {
        &self.ports
    }
    fn step(&mut self, _t: i64, dt_ns: i64, p: &[f64], flows: &mut [f64]) -> cusp::error::Result<()> {
        let dt = dt_ns as f64 * 1e-9;
        self.q = (self.q + dt / self.l * (self.p_in - p[0])) / (1.0 + dt * self.r / self.l);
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

fn run_pressures(circ: &mut dyn Circulation, scheme: Scheme, steps: u64) -> Vec<Vec<f64>> {
    let mut out = Vec::new();
    let mut d = tube();
    run(circ, &mut d, scheme, Schedule { t0_ns: 0, dt_ns: 1_000_000, steps }, |s| {
        out.push(s.pressures.to_vec());
        Ok(())
    })
    .unwrap();
    out
}

// Swapping the transport needs no change on the solver side, and the protocol path
// gives bitwise the same pressures as the model in process.
#[test]
fn loopback_transport_matches_in_process_bitwise() {
    let mut native = model("default_circulation");
    let mut remote = Remote::hello(Loopback::new(Box::new(model("default_circulation"))), "test").unwrap();
    let a = run_pressures(&mut native, Scheme::Explicit, 900);
    let b = run_pressures(&mut remote, Scheme::Explicit, 900);
    assert_eq!(a.len(), 900);
    for (x, y) in a.iter().zip(&b) {
        for (u, v) in x.iter().zip(y) {
            assert_eq!(u.to_bits(), v.to_bits());
        }
    }
    // The run moved: the valve opened and the aortic pressure changed from its start value.
    assert!(a.iter().any(|p| (p[1] - a[0][1]).abs() > lpn::units::MMHG), "aortic pressure never moved");
}

fn step(step: u64, t_ns: i64, flows: &[(&str, f64)]) -> Vec<u8> {
    encode(&Request::Step { step, t_ns, dt_ns: 1000, flows: PortValues(flows.iter().map(|(n, v)| (n.to_string(), *v)).collect()) })
}

fn error_code(server: &mut Server, bytes: &[u8]) -> (ErrorCode, String) {
    match server.handle_bytes(bytes).0 {
        Reply::Error(e) => (e.code, e.message),
        other => panic!("expected an error reply, got {other:?}"),
    }
}

// Malformed messages, a wrong step number, an unknown port: clear errors, and the
// circulation keeps serving with its state untouched.
#[test]
fn server_refuses_bad_requests_clearly_and_keeps_its_state() {
    let mut s = Server::new(Box::new(model("rcr")));
    let (c, m) = error_code(&mut s, &step(1, 0, &[("aorta", 1.0)]));
    assert_eq!(c, ErrorCode::NotInitialized, "{m}");
    let (c, m) = error_code(&mut s, b"{\"type\":\"hello\",\"protocol\":\"cusp-cosim/0\",\"client\":\"x\"}");
    assert_eq!(c, ErrorCode::ProtocolMismatch, "{m}");
    assert!(matches!(s.handle(Request::Initialize { t0_ns: 0 }).0, Reply::Pressures { step: 0, .. }));
    for (bytes, code, needle) in [
        (b"\x00\x01garbage".to_vec(), ErrorCode::Malformed, "malformed request"),
        (b"{\"type\":\"step\",\"step\":1}".to_vec(), ErrorCode::Malformed, "missing field"),
        (step(3, 0, &[("aorta", 1.0)]), ErrorCode::WrongStep, "expects step 1"),
        (step(1, 5, &[("aorta", 1.0)]), ErrorCode::WrongTime, "at t = 0 ns"),
        (step(1, 0, &[("aorat", 1.0)]), ErrorCode::UnknownPort, "`aorat`; the model's ports are: aorta"),
        (step(1, 0, &[]), ErrorCode::MissingPort, "`aorta` is missing"),
        (encode(&Request::Step { step: 1, t_ns: 0, dt_ns: 0, flows: PortValues(vec![("aorta".into(), 1.0)]) }), ErrorCode::BadValue, "dt_ns"),
    ] {
        let (c, m) = error_code(&mut s, &bytes);
        assert_eq!(c, code, "{m}");
        assert!(m.contains(needle), "{m:?} should contain {needle:?}");
        assert_eq!(s.position(), Some((0, 0)), "a refused request changed the position");
    }
    // After all that, step 1 is still accepted and gives the same pressure as a fresh model.
    let r = s.handle_bytes(&step(1, 0, &[("aorta", 93.3)])).0;
    let mut fresh = model("rcr");
    fresh.initialize(0).unwrap();
    let want = fresh.advance(0, 1000, &[93.3]).unwrap();
    match r {
        Reply::Pressures { step: 1, t_ns: 1000, pressures, .. } => assert_eq!(pressures.get("aorta").unwrap().to_bits(), want[0].to_bits()),
        other => panic!("{other:?}"),
    }
    // The wire form of an error reply names the expected step.
    let bytes = encode(&s.handle_bytes(&step(9, 1000, &[("aorta", 1.0)])).0);
    let text = String::from_utf8(bytes.clone()).unwrap();
    assert!(text.contains("\"code\":\"wrong_step\"") && text.contains("\"expected_step\":2"), "{text}");
    assert!(matches!(decode_reply(&bytes).unwrap(), Reply::Error(_)));
}

// The solver side reports a refused step as an error naming the step.
#[test]
fn remote_surfaces_error_replies() {
    let mut r = Remote::hello(Loopback::new(Box::new(model("rcr"))), "test").unwrap();
    assert_eq!(r.name(), "rcr");
    let e = r.advance(0, 1000, &[1.0]).unwrap_err().to_string();
    assert!(e.contains("before `initialize`"), "{e}");
    r.initialize(0).unwrap();
    let e = r.advance(0, 1000, &[f64::NAN]).unwrap_err().to_string();
    assert!(e.contains("flows.aorta") && e.contains("finite"), "{e}");
    assert_eq!(PROTOCOL_VERSION, "cusp-cosim/1");
}

// The recording holds exactly one request and one reply per step, in order, with
// log time = simulated time; replaying it against the same model is bitwise identical and
// against another model reports a nonzero difference.
#[test]
fn record_then_replay_bitwise_and_against_another_model() {
    let path = tmp("record_replay.mcap");
    let opts = RecorderOptions::default().attach_file("model", &models().join("rcr.toml")).unwrap();
    let mut rec = Recorder::create(&path, model("rcr"), opts).unwrap();
    let mut d = Outflow::new(1.0, 10.0);
    let steps = 2000;
    run(&mut rec, &mut d, Scheme::Explicit, Schedule { t0_ns: 0, dt_ns: 500_000, steps }, |_| Ok(())).unwrap();
    let (_, stats) = rec.finish().unwrap();
    assert_eq!(stats.messages, 2 * (steps + 1));
    let r = read_recording(&path).unwrap();
    assert!(r.complete && r.stopped_early.is_none());
    assert_eq!(r.requests.len() as u64, steps + 1);
    assert_eq!(r.replies.len() as u64, steps + 1);
    for (k, (q, p)) in r.exchanges().enumerate() {
        let k = k as u64;
        match (&q.message, &p.message) {
            (Request::Initialize { t0_ns: 0 }, Reply::Pressures { step: 0, .. }) if k == 0 => {}
            (Request::Step { step, t_ns, .. }, Reply::Pressures { step: s2, t_ns: t2, .. }) => {
                assert_eq!((*step, *s2), (k, k));
                assert_eq!(q.log_time as i64, *t_ns);
                assert_eq!(p.log_time as i64, *t2);
                assert_eq!(*t2, k as i64 * 500_000);
            }
            other => panic!("exchange {k}: {other:?}"),
        }
        assert_eq!((q.sequence as u64, p.sequence as u64), (k, k));
    }
    assert_eq!(r.metadata.get("model").map(String::as_str), Some("rcr"));
    assert!(r.attachment("model").is_some());

    let same = replay(&r, &mut model("rcr"), &ReplayOptions::default(), |_, _| Ok(())).unwrap();
    assert!(same.identical(), "{same}");
    assert_eq!(same.ports[0].compared, steps + 1);
    assert_eq!(same.ports[0].max_abs, 0.0);
    let other = replay(&r, &mut model("windkessel4"), &ReplayOptions::default(), |_, _| Ok(())).unwrap();
    assert!(!other.identical());
    assert!(other.ports[0].max_abs > 0.0 && other.ports[0].rms > 0.0 && other.ports[0].rms <= other.ports[0].max_abs, "{other}");
    // A window: only steps ending in [0.5 s, 0.6 s] are compared.
    let w = replay(&r, &mut model("rcr"), &ReplayOptions { start_ns: Some(500_000_000), stop_ns: Some(600_000_000), ..Default::default() }, |_, _| Ok(())).unwrap();
    assert_eq!(w.ports[0].compared, 201);
    assert!(w.identical());
}

// A writer that dies leaves a file whose every exchange up to the crash is readable.
#[test]
fn crashed_recording_is_readable_up_to_the_crash() {
    let path = tmp("crash.mcap");
    let mut rec = Recorder::create(&path, model("rcr"), RecorderOptions::default()).unwrap();
    rec.initialize(0).unwrap();
    for k in 0..300 {
        rec.advance(k * 1000, 1000, &[50.0]).unwrap();
    }
    // Simulate a crash: the process dies without finishing (no summary, no footer).
    std::mem::forget(rec);
    let r = read_recording(&path).unwrap();
    assert!(!r.complete);
    assert_eq!(r.requests.len(), 301);
    assert_eq!(r.replies.len(), 301);
    assert!(matches!(r.replies[300].message, Reply::Pressures { step: 300, .. }));
    // Also a file cut in the middle (a torn write): everything before the cut is read, in order.
    let bytes = std::fs::read(&path).unwrap();
    let cut = tmp("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let r = read_recording(&cut).unwrap();
    assert!(r.stopped_early.is_some());
    assert!(r.replies.len() >= 100, "only {} replies before the cut", r.replies.len());
    for (k, p) in r.replies.iter().enumerate() {
        assert!(matches!(p.message, Reply::Pressures { step, .. } if step == k as u64));
    }
}

// Checkpoints: a crashed recording is continued from its first `keep` exchanges — those after
// the checkpoint are dropped, the fresh circulation's initialize is not recorded again, the
// restore is — and the continued file replays bitwise; a recording shorter than the checkpoint
// says is refused, naming both counts.
#[test]
fn a_crashed_recording_is_continued_from_the_checkpoint() {
    let path = tmp("resume.mcap");
    let mut rec = Recorder::create(&path, model("rcr"), RecorderOptions::default()).unwrap();
    rec.initialize(0).unwrap();
    for k in 0..20 {
        rec.advance(k * 1000, 1000, &[50.0 + k as f64]).unwrap();
    }
    let snap = rec.save(); // the checkpoint after step 20: exchange 22
    for k in 20..25 {
        rec.advance(k * 1000, 1000, &[-7.0]).unwrap(); // the interrupted run's tail
    }
    rec.flush().unwrap();
    std::mem::forget(rec);
    let err = Recorder::resume(&path, model("rcr"), RecorderOptions::default(), 99).err().unwrap().to_string();
    assert!(err.contains("holds 27 complete exchanges, the checkpoint was taken after 99"), "{err}");
    let mut rec = Recorder::resume(&path, model("rcr"), RecorderOptions::default(), 22).unwrap();
    rec.initialize(0).unwrap();
    rec.restore(&snap).unwrap();
    for k in 20..30 {
        rec.advance(k * 1000, 1000, &[50.0 + k as f64]).unwrap();
    }
    rec.finish().unwrap();
    let r = read_recording(&path).unwrap();
    assert!(r.complete && r.metadata.get("resumed_at_exchange").map(String::as_str) == Some("22"));
    let kinds: Vec<&str> = r.requests.iter().map(|q| q.message.kind()).collect();
    assert_eq!(kinds.len(), 1 + 20 + 1 + 1 + 10);
    assert_eq!((kinds[0], kinds[21], kinds[22]), ("initialize", "save", "restore"));
    assert!(r.requests.iter().all(|q| !matches!(&q.message, Request::Step { flows, .. } if flows.get("aorta") == Some(-7.0))), "the tail after the checkpoint survived");
    // The same steps uninterrupted, replayed against the continued file: identical pressures.
    let mut fresh = model("rcr");
    let rep = replay(&r, &mut fresh, &ReplayOptions::default(), |_, _| Ok(())).unwrap();
    assert!(rep.identical() && rep.steps == 30, "{rep:?}");
}

/// Spectral radius of the explicit scheme's amplification matrix for `Outflow` against the
/// RCR of rcr.toml, whose capacitor lpn integrates with BDF2 (lpn/src/network.rs). State
/// (Q_n, P_c,n, P_c,n−1); the proximal resistance R_p acts on the lagged flow. ρ(M) is
/// estimated as ‖M^k‖^{1/k} with k = 4096 (relative error ~ ln(k·cond)/k < 0.5 %).
fn explicit_spectral_radius(dt: f64, l: f64, r: f64) -> f64 {
    let (r_p, c, r_d) = (83.6698, 1.67055e-3, 1287.646);
    let a = 1.0 / (1.0 + dt * r / l);
    let b = dt / l * a;
    let g = c / dt;
    let beta = 1.0 / (1.5 * g + 1.0 / r_d);
    // Q' = (a − b R_p) Q − b P_c;  P_c' = β (g (2 P_c − ½ P_c,prev) + Q');  P_c,prev' = P_c.
    let q_row = [a - b * r_p, -b, 0.0];
    let m = [
        q_row,
        [beta * q_row[0], beta * (2.0 * g + q_row[1]), -0.5 * beta * g],
        [0.0, 1.0, 0.0],
    ];
    let mul = |x: &[[f64; 3]; 3], y: &[[f64; 3]; 3]| {
        let mut z = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                z[i][j] = (0..3).map(|k| x[i][k] * y[k][j]).sum();
            }
        }
        z
    };
    let (mut p, mut log_scale) = (m, 0.0f64);
    for _ in 0..12 {
        p = mul(&p, &p);
        let n = p.iter().flatten().fold(0.0f64, |acc, v| acc.max(v.abs()));
        log_scale = 2.0 * log_scale + n.ln();
        p.iter_mut().flatten().for_each(|v| *v /= n);
    }
    (log_scale / 4096.0).exp()
}

fn grows(scheme: Scheme, dt_ns: i64, l: f64, r: f64) -> bool {
    let mut circ = model("rcr");
    let mut d = Outflow::new(l, r);
    let mut qs = Vec::new();
    let res = run(&mut circ, &mut d, scheme, Schedule { t0_ns: 0, dt_ns, steps: 400 }, |s| {
        qs.push(s.flows[0]);
        Ok(())
    });
    match res {
        Err(_) => true,
        // Growing oscillation: the late step-to-step change dwarfs the early one.
        Ok(_) => {
            let osc = |w: &[f64]| w.windows(2).map(|p| (p[1] - p[0]).abs()).fold(0.0, f64::max);
            osc(&qs[350..]) > 10.0 * osc(&qs[..50]).max(1e-300)
        }
    }
}

// Where explicit coupling stops being stable. The observed limit of the explicit
// scheme matches the exact linear analysis (bisection on ρ(M) = 1), and the implicit scheme
// stays stable well beyond it.
#[test]
fn explicit_stability_limit_matches_analysis_and_implicit_is_stable_beyond() {
    let (l, r) = (1.0, 10.0);
    let (mut lo, mut hi) = (1e-5, 1.0);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if explicit_spectral_radius(mid, l, r) < 1.0 {
            lo = mid
        } else {
            hi = mid
        }
    }
    let dt_crit = lo;
    // For the record (BENCHMARKS.md, co-simulation): the 1-D estimate 2L/(R_p − R) ignores the lagged
    // capacitor response and is only indicative.
    eprintln!("explicit limit: dt_crit = {dt_crit:.6e} s (1-D estimate {:.6e} s)", 2.0 * l / (83.6698 - r));
    let ns = |s: f64| (s * 1e9).round() as i64;
    // ±5 % around the limit: |ρ − 1| ≈ 0.05 gives growth/decay by e^{±20} over 400 steps, so
    // the classification cannot be marginal.
    assert!(!grows(Scheme::Explicit, ns(0.95 * dt_crit), l, r), "explicit unstable below the limit");
    assert!(grows(Scheme::Explicit, ns(1.05 * dt_crit), l, r), "explicit stable above the limit");
    let implicit = Scheme::Implicit(Implicit { relaxation: Relaxation::Aitken { initial: 0.5, max: 1.0 }, ..Default::default() });
    assert!(!grows(implicit, ns(1.05 * dt_crit), l, r));
    assert!(!grows(implicit, ns(3.0 * dt_crit), l, r));
}

// The implicit scheme converges to the monolithic solution: with the tube + RCR the
// converged partitioned step equals solving the coupled backward-Euler system directly.
#[test]
fn implicit_scheme_converges_to_the_monolithic_step() {
    let (l, r, dt) = (1.0, 10.0, 1e-3);
    let (r_p, c, r_d) = (83.6698, 1.67055e-3, 1287.646);
    let mut circ = model("rcr");
    let mut d = Outflow::new(l, r);
    let mut got = Vec::new();
    let opts = Implicit { tol_abs: 1e-9, tol_rel: 0.0, max_iterations: 100, relaxation: Relaxation::Aitken { initial: 0.5, max: 1.0 } };
    let sum = run(&mut circ, &mut d, Scheme::Implicit(opts), Schedule { t0_ns: 0, dt_ns: 1_000_000, steps: 50 }, |s| {
        got.push(s.flows[0]);
        Ok(())
    })
    .unwrap();
    assert!(sum.max_iterations > 1);
    // Monolithic: P_c' = A + β Q' (BE on step 1, BDF2 after), Q' (1 + dt(R+R_p)/L + dt β/L)
    // = Q + dt/L (P_in − A).
    let p_in = 120.0 * lpn::units::MMHG;
    let g = c / dt;
    let (mut q, mut pc, mut pc_prev) = (0.0, 94.0 * lpn::units::MMHG, f64::NAN);
    for (k, got_q) in got.iter().enumerate() {
        let (beta, hist) = if k == 0 { (1.0 / (g + 1.0 / r_d), g * pc) } else { (1.0 / (1.5 * g + 1.0 / r_d), g * (2.0 * pc - 0.5 * pc_prev)) };
        let a_part = beta * hist;
        q = (q + dt / l * (p_in - a_part)) / (1.0 + dt * (r + r_p) / l + dt / l * beta);
        pc_prev = pc;
        pc = a_part + beta * q;
        let g_ = *got_q;
        // Tolerance 1e-9 dyn/cm² on the pressure residual → ~dt/L·1e-9 on Q; allow 1e-8 relative
        // for the model's own arithmetic (its Newton solve and ramp handling).
        assert!((g_ - q).abs() <= 1e-8 * q.abs().max(1.0), "step {}: {g_} vs {q}", k + 1);
    }
}

// Golden recording. recordings/rcr_explicit.mcap was made by this test with
// `CUSP_REGENERATE=1 cargo test --test cosim_protocol golden`; replaying it against the shipped
// rcr.toml must reproduce every recorded pressure bitwise (a change in lpn's numbers, the
// protocol's float encoding or the recorder's layout fails here).
#[test]
fn golden_recording_replays_bitwise() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("recordings/rcr_explicit.mcap");
    if std::env::var_os("CUSP_REGENERATE").is_some() {
        let opts = RecorderOptions { flush_every: 100_000, ..Default::default() }.attach_file("model", &models().join("rcr.toml")).unwrap();
        let mut rec = Recorder::create(&path, model("rcr"), opts).unwrap();
        run(&mut rec, &mut Outflow::new(1.0, 10.0), Scheme::Explicit, Schedule { t0_ns: 0, dt_ns: 1_000_000, steps: 800 }, |_| Ok(())).unwrap();
        rec.finish().unwrap();
    }
    let r = read_recording(&path).expect("recordings/rcr_explicit.mcap missing; regenerate (see recordings/README.md)");
    assert_eq!(r.replies.len(), 801);
    let rep = replay(&r, &mut model("rcr"), &ReplayOptions::default(), |_, _| Ok(())).unwrap();
    assert!(rep.identical(), "{rep}");
}

/// Package `lpn/models/<name>.toml` as an FMI 2.0 co-simulation FMU with `cusp fmu`, or None
/// (with a printed reason) when the FMU binary has not been built (`cargo build -p fmu`).
/// The packaged FMU, in a scratch folder that lives as long as the first value.
fn package_fmu(name: &str) -> Option<(lpn::scratch::ScratchFile, PathBuf)> {
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_cusp"));
    let so = exe.parent().unwrap().join("libcusp_fmu.so");
    if !so.exists() {
        if std::env::var_os("CI").is_some() {
            panic!("CI is set but {} is missing: run `cargo build -p fmu` first", so.display());
        }
        eprintln!("SKIP: {} missing; run `cargo build -p fmu` to test the FMU transport", so.display());
        return None;
    }
    let out = tmp(&format!("fmu-{name}"));
    let st = std::process::Command::new(&exe)
        .args(["fmu"])
        .arg(models().join(format!("{name}.toml")))
        .arg("-o")
        .arg(&out)
        .args(["--fmi", "2", "--kind", "cs", "--binary"])
        .arg(&so)
        .stdout(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(st.success(), "cusp fmu failed");
    let fmu = std::fs::read_dir(&out).unwrap().filter_map(|e| e.ok().map(|e| e.path())).find(|p| p.extension().is_some_and(|x| x == "fmu"))?;
    Some((out, fmu))
}

// The RCR as an FMU loaded in process gives bitwise the native model's pressures under
// the same solver code, explicit and implicit (the latter exercises FMU state get/set rollback).
#[test]
fn fmu_circulation_matches_native_bitwise() {
    let Some((_dir, fmu)) = package_fmu("rcr") else { return };
    let mut f = cusp::coupling::load_circulation(&fmu).unwrap();
    assert_eq!(f.ports().len(), 1);
    assert_eq!(f.ports()[0].name, "aorta");
    for scheme in [Scheme::Explicit, Scheme::Implicit(Implicit::default())] {
        let mut native = model("rcr");
        let mut a = Vec::new();
        run(&mut native, &mut Outflow::new(1.0, 10.0), scheme, Schedule { t0_ns: 0, dt_ns: 1_000_000, steps: 300 }, |s| {
            a.push(s.pressures[0]);
            Ok(())
        })
        .unwrap();
        let mut i = 0;
        run(f.as_mut(), &mut Outflow::new(1.0, 10.0), scheme, Schedule { t0_ns: 0, dt_ns: 1_000_000, steps: 300 }, |s| {
            assert_eq!(s.pressures[0].to_bits(), a[i].to_bits(), "{scheme:?} step {}", s.step);
            i += 1;
            Ok(())
        })
        .unwrap();
    }
}
