//! Guards attaching `cusp run` to a circulation the user runs (docs/protocol.md): the Python
//! peer of the tests on the aortic port of a short 3D run, started after the run (either side
//! may start first) and told `shutdown` at its end; a `cusp lpn serve` as the whole circulation of
//! a 3D and a 0D run, bitwise the run with the same model in process; a peer that is not there,
//! and bad endpoints, refused with what would be valid; the recording of an attached run refusing
//! to replay without a model. Every session on tcp/127.0.0.1 with a fresh port.
#![cfg(feature = "bus")]

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn models() -> PathBuf {
    root().join("lpn/models")
}

fn free_endpoint() -> String {
    format!("tcp/127.0.0.1:{}", std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port())
}

fn prefix(test: &str) -> String {
    format!("cusp_test/{}/{test}", std::process::id())
}

fn cusp() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cusp"))
}

/// A process killed when the test lets go of it.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Reaped {
    fn exits_within(&mut self, d: Duration) -> Option<std::process::ExitStatus> {
        let t0 = Instant::now();
        while t0.elapsed() < d {
            if let Ok(Some(s)) = self.0.try_wait() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

/// `cusp run` of the tube scene at Δx = 0.2 cm for ten-odd steps; the pressures_flows.csv as
/// (header, rows), or the run's stderr.
fn tube_command(out: &Path, args: &[String]) -> Command {
    let mut c = cusp();
    c.args(["run", "scenes/valve-in-tube.toml", "--rung", "coarsest", "--beats", "0.0001", "--quiet", "--set", "output.plots=false", "--set", "output.every=1", "-o"]).arg(out).args(args).current_dir(root());
    c
}

type Table = (Vec<String>, Vec<Vec<f64>>);

fn csv(path: &Path) -> Table {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let header = lines.next().unwrap().split(',').map(|s| s.trim().to_string()).collect();
    (header, lines.map(|l| l.split(',').map(|v| v.trim().parse().unwrap()).collect()).collect())
}

fn finish(c: Child, out: &Path, file: &str) -> Result<Table, String> {
    let o = c.wait_with_output().unwrap();
    if !o.status.success() {
        return Err(String::from_utf8_lossy(&o.stderr).into_owned());
    }
    Ok(csv(&out.join(file)))
}

fn strings(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

// The Python peer (an RCR written from docs/protocol.md alone) on the aortic port, cusp's LV
// table on the other: the run waits for the peer, which is started a moment after it, couples
// every step, and tells the peer `shutdown` at the end (it exits 0). The aortic pressure of every
// step agrees with cusp's own RCR on that port within 1e-6 relative: the peer steps the
// capacitor by backward Euler, cusp's block by its own scheme, and over these ~10 steps of
// ~1e-5 s that lag is about 1e-7 of the 1.25e5 dyn/cm² pressure (the FMU import test's bound and
// reason).
#[test]
fn the_python_peer_on_the_aortic_port_drives_a_3d_run() {
    let Some(py) = common::python_with("the_python_peer_on_the_aortic_port_drives_a_3d_run", "zenoh") else { return };
    let d = lpn::scratch::ScratchDir::new("attach-python");
    let lv = format!("circulation.model={}", models().join("lv_table.toml").display());
    let reference = finish(
        tube_command(&d.join("own"), &["--in-process".into(), "--set".into(), lv.clone(), "--set".into(), format!("circulation.port.aorta.model={}", models().join("rcr.toml").display())])
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
        &d.join("own"),
        "pressures_flows.csv",
    )
    .unwrap();
    let (ep, p) = (free_endpoint(), prefix("python3d"));
    // The run listens; the peer, started after it, connects.
    let run = tube_command(&d.join("peer"), &["--set".into(), lv, "--listen".into(), ep.clone(), "--prefix".into(), p.clone(), "--peer-port".into(), "aorta".into()])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let mut peer = Reaped(Command::new(py).arg(root().join("tests/python/peer.py")).args(["--connect", &ep, "--prefix", &p]).stdout(Stdio::null()).spawn().unwrap());
    let (h, rows) = finish(run, &d.join("peer"), "pressures_flows.csv").unwrap();
    assert_eq!(h, reference.0);
    assert_eq!(rows.len(), reference.1.len());
    assert!(rows.len() >= 5, "{} rows", rows.len());
    let col = h.iter().position(|c| c == "p_aorta_mmHg").unwrap_or_else(|| panic!("no aortic pressure column in {h:?}"));
    let worst = rows.iter().zip(&reference.1).map(|(a, b)| ((a[col] - b[col]) / b[col]).abs()).fold(0.0, f64::max);
    println!("Python peer on the aortic port: {} steps, max relative |ΔP_Ao| {worst:.2e}", rows.len());
    assert!(worst < 1e-6, "the peer's aortic pressure differs from cusp's RCR by {worst:e} relative");
    let st = peer.exits_within(Duration::from_secs(10)).expect("the peer did not exit after the run");
    assert!(st.success(), "the peer ended with {st}: it was not told `shutdown`");
    // The recording cannot hold a peer: replaying it alone says what to do instead.
    let o = cusp().arg("replay").arg(d.join("peer/exchanges.mcap")).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("running peer") && e.contains("--model") && e.contains("--remote"), "{e}");
}

fn lpn_serve(model: &Path, ep: &str, p: &str) -> Reaped {
    Reaped(cusp().args(["lpn", "serve"]).arg(model).args(["--listen", ep, "--prefix", p, "--quiet"]).stdin(Stdio::null()).spawn().unwrap())
}

// `cusp lpn serve` of the scene's own model, started by the user, as the whole circulation:
// the 3D run's every pressure and flow is bitwise the run with that model in process (floats
// cross the wire in their shortest round-trip form, docs/protocol.md §4).
#[test]
fn a_served_model_attached_as_the_whole_circulation_is_bitwise_the_in_process_run() {
    let d = lpn::scratch::ScratchDir::new("attach-whole");
    let model = models().join("default_circulation.toml");
    let reference = finish(tube_command(&d.join("own"), &strings(&["--in-process"])).stderr(Stdio::piped()).spawn().unwrap(), &d.join("own"), "pressures_flows.csv").unwrap();
    let (ep, p) = (free_endpoint(), prefix("whole3d"));
    let mut served = lpn_serve(&model, &ep, &p);
    let got = finish(tube_command(&d.join("peer"), &["--connect".into(), ep, "--prefix".into(), p]).stderr(Stdio::piped()).spawn().unwrap(), &d.join("peer"), "pressures_flows.csv").unwrap();
    assert_eq!(got.0, reference.0);
    assert_eq!(got.1.len(), reference.1.len());
    for (k, (a, b)) in got.1.iter().zip(&reference.1).enumerate() {
        assert_eq!(a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), b.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), "row {k}");
    }
    let st = served.exits_within(Duration::from_secs(10)).expect("the served model did not exit after the run");
    assert!(st.success(), "{st}");
}

// The 0D scene takes the same form: its circulation a running `cusp lpn serve`, bitwise the
// in-process run.
#[test]
fn the_zero_d_scene_attaches_to_a_served_model() {
    let d = lpn::scratch::ScratchDir::new("attach-0d");
    let run = |out: &Path, extra: &[String]| -> Table {
        let o = cusp().args(["run", "scenes/0d.toml", "--set", "time.max_beats=2", "--set", "time.min_beats=2", "-o"]).arg(out).args(extra).current_dir(root()).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let f = std::fs::read_dir(out).unwrap().map(|e| e.unwrap().path()).find(|p| p.extension().is_some_and(|e| e == "csv")).expect("a CSV");
        csv(&f)
    };
    let reference = run(&d.join("own"), &[]);
    let (ep, p) = (free_endpoint(), prefix("zero_d"));
    let _served = lpn_serve(&models().join("default_circulation.toml"), &ep, &p);
    let got = run(&d.join("peer"), &["--connect".into(), ep, "--prefix".into(), p]);
    assert_eq!(got.0, reference.0);
    assert_eq!(got.1.len(), reference.1.len());
    assert!(got.1.iter().zip(&reference.1).all(|(a, b)| a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())), "the attached 0D run differs from the in-process run");
}

// No peer at the endpoint: the run gives up after `--connect-timeout`, naming where it looked;
// endpoints and prefixes that cannot work are refused before anything starts, with what would be
// valid.
#[test]
fn a_missing_peer_and_bad_endpoints_are_clear_errors() {
    let d = lpn::scratch::ScratchDir::new("attach-errors");
    let (ep, p) = (free_endpoint(), prefix("nobody"));
    let t0 = Instant::now();
    let e = finish(tube_command(&d.join("none"), &["--connect".into(), ep.clone(), "--prefix".into(), p.clone(), "--connect-timeout".into(), "1".into()]).stderr(Stdio::piped()).spawn().unwrap(), &d.join("none"), "pressures_flows.csv").unwrap_err();
    assert!(t0.elapsed() < Duration::from_secs(20), "took {:?}", t0.elapsed());
    assert!(e.contains("circulation.peer") && e.contains(&ep) && e.contains(&p) && e.contains("hello"), "{e}");
    for (args, says) in [
        (strings(&["--connect", "udp/127.0.0.1:7447"]), "tcp/<host>:<port>"),
        (strings(&["--connect", "tcp/127.0.0.1"]), "no port"),
        (strings(&["--prefix", "cusp/*"]), "not allowed"),
        (strings(&["--connect-timeout", "0"]), "connect_timeout"),
        (strings(&["--peer-port", "aorta", "--connect", "tcp/127.0.0.1:1"]), "lv_table.toml"),
    ] {
        let t0 = Instant::now();
        let e = finish(tube_command(&d.join("bad"), &args).stderr(Stdio::piped()).spawn().unwrap(), &d.join("bad"), "pressures_flows.csv").unwrap_err();
        assert!(e.contains(says), "{args:?}: {e}");
        assert!(t0.elapsed() < Duration::from_secs(5), "{args:?} took {:?}", t0.elapsed());
    }
}
