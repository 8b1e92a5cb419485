//! The circulation's life around a 3D run: a child circulation that dies while starting is
//! reported at once in its own words; a circulation that cannot roll back says so and is
//! refused where rollback is needed; a 3D run's recording replays alone (its model's tables
//! attached), with a per-step diff; the recording's schemas say what each message holds; a
//! recording killed with SIGKILL keeps every exchange the run had finished.

use cusp::coupling::recorder::{read_recording, Recorder, RecorderOptions};
use cusp::coupling::remote::{Loopback, Remote};
use cusp::coupling::scheme::{run, Implicit, Schedule, Scheme, TubeStandIn};
use cusp::coupling::Server;
use lpn::protocol::{ErrorCode, Reply, Request};
use lpn::{Circulation, LpnError, Model, PortInfo, Snapshot};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn models() -> PathBuf {
    root().join("lpn/models")
}

fn cusp() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cusp"))
}

/// The tube scene at its coarsest, for a few steps, without plots.
fn tube_run(extra: &[&str], out: &Path) -> Command {
    let mut c = cusp();
    c.args(["run", "scenes/valve-in-tube.toml", "--rung", "coarsest", "--set", "output.plots=false", "-o"]).arg(out).args(extra).current_dir(root());
    c
}

// --------------------------------------------------------------------------------------------
// A child circulation that dies during start-up.

/// `cusp run` starts `cusp lpn serve MODEL`; a model with an error ends that child at once. The
/// run must fail within 2 s of the child's exit (not after the 30 s hello timeout), naming the
/// child's exit and its own error, and must not suggest starting `cusp lpn serve`. The 2 s are
/// counted from the end of the assembly build (the child starts after it); they cover the
/// child's start (tens of ms), one `hello` try (250 ms) and the 100 ms pause between tries.
/// The model is an svZeroD file, which only the child reads; a cusp model with the same error
/// is refused before anything is built, when its periods are checked against the scene's.
#[cfg(feature = "bus")]
#[test]
fn a_child_circulation_that_fails_to_load_is_reported_within_2_s_in_its_own_words() {
    let d = lpn::scratch::ScratchDir::new("lifecycle-bad-model");
    let early = d.join("bad_model.toml");
    std::fs::write(&early, "name = \"bad\"\nnot_a_model_key = 1\n").unwrap();
    let out = tube_run(&["--beats", "0.0001", "--quiet", "--set", &format!("circulation.model={}", early.display())], &d.join("early")).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("not_a_model_key") && !stderr.contains("assembly built"), "a broken cusp model was not refused up front: {stderr}");
    let bad = d.join("bad_model.json");
    std::fs::write(&bad, "{\"simulation_parameters\": {}, \"not_a_model_key\": 1}\n").unwrap();
    let t0 = Instant::now();
    let out = tube_run(&["--beats", "0.0001", "--quiet", "--set", &format!("circulation.model={}", bad.display())], &d.join("out")).output().unwrap();
    let wall = t0.elapsed().as_secs_f64();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the run succeeded with a broken model: {stderr}");
    let built: f64 = stderr.split("assembly built in ").nth(1).and_then(|s| s.split(' ').next()).and_then(|s| s.parse().ok()).unwrap_or_else(|| panic!("no assembly time in: {stderr}"));
    assert!(wall - built < 2.0, "took {wall:.2} s ({built:.1} s of it building the assembly): {stderr}");
    assert!(stderr.contains("the circulation process `cusp lpn serve") && stderr.contains("exited (exit status: 1) before it answered"), "{stderr}");
    // The child's own message: passed through as it printed it, and quoted in the run's error.
    let error = stderr.split("error: coupling: the circulation process").nth(1).unwrap_or_else(|| panic!("{stderr}"));
    assert!(error.contains("not_a_model_key") && stderr.matches("not_a_model_key").count() >= 2, "the child's error is not quoted: {stderr}");
    assert!(!stderr.contains("is `cusp lpn serve` running"), "suggests starting a server the user never started: {stderr}");
    assert_eq!(stderr.matches("exited (exit status: 1)").count(), 1, "the exit is reported more than once: {stderr}");
}

// --------------------------------------------------------------------------------------------
// Rollback honesty.

/// A native model that cannot roll back, standing for any circulation without state support.
struct NoState(Model);

impl Circulation for NoState {
    fn name(&self) -> &str {
        "no_state"
    }
    fn ports(&self) -> &[PortInfo] {
        self.0.ports()
    }
    fn initialize(&mut self, t0_ns: i64) -> Result<Vec<f64>, LpnError> {
        self.0.initialize(t0_ns)
    }
    fn advance(&mut self, t_ns: i64, dt_ns: i64, flows: &[f64]) -> Result<Vec<f64>, LpnError> {
        self.0.advance(t_ns, dt_ns, flows)
    }
    fn save(&self) -> Snapshot {
        Snapshot { model: String::new(), t_ns: 0, step: 0, values: Vec::new() }
    }
    fn restore(&mut self, _s: &Snapshot) -> Result<(), LpnError> {
        // What the dishonest circulations did: claim success, roll nothing back.
        Ok(())
    }
    fn can_roll_back(&self) -> Result<(), LpnError> {
        Err(lpn::protocol::ProtocolError::NoRollback { model: "no_state".into(), reason: "it keeps no copy of its state".into() }.into())
    }
}

fn no_state() -> NoState {
    NoState(Model::from_file(&models().join("default_circulation.toml")).unwrap())
}

fn tube() -> TubeStandIn {
    TubeStandIn::new("lv", "aorta", 1.0, 10.0).with_valve(5.0, 1e5)
}

/// Behind the protocol, a circulation that cannot roll back announces `can_roll_back: false`,
/// answers `save` and `restore` with `unsupported` errors that name it and the reason (not
/// `saved`/`restored`), and implicit coupling through it is refused before the first step.
#[test]
fn a_circulation_that_cannot_roll_back_says_so_and_implicit_coupling_refuses_it() {
    let mut server = Server::new(Box::new(no_state()));
    match server.announce() {
        Reply::Announce { can_roll_back, .. } => assert!(!can_roll_back),
        other => panic!("{other:?}"),
    }
    server.handle(Request::Initialize { t0_ns: 0 });
    for req in [Request::Save {}, Request::Restore { snapshot: Snapshot { model: "no_state".into(), t_ns: 0, step: 0, values: vec![] } }] {
        match server.handle(req).0 {
            Reply::Error(e) => {
                assert_eq!(e.code, ErrorCode::Unsupported);
                assert!(e.message.contains("`no_state` cannot save and restore its state: it keeps no copy"), "{}", e.message);
            }
            other => panic!("a circulation without state answered {other:?}"),
        }
    }
    // The solver side learns it from the announcement, before relying on it.
    let mut remote = Remote::hello(Loopback::new(Box::new(no_state())), "test").unwrap();
    let e = remote.can_roll_back().unwrap_err().to_string();
    assert!(e.contains("can_roll_back: false"), "{e}");
    let sched = Schedule { t0_ns: 0, dt_ns: 100_000, steps: 5 };
    let mut steps = 0;
    let e = run(&mut remote, &mut tube(), Scheme::Implicit(Implicit::default()), sched, |_| {
        steps += 1;
        Ok(())
    })
    .unwrap_err()
    .to_string();
    assert_eq!(steps, 0, "implicit coupling took steps it could not roll back");
    assert!(e.contains("implicit coupling rolls the circulation back") && e.contains("`no_state` cannot save and restore") && e.contains("explicit"), "{e}");
    // Explicit coupling needs no rollback and runs.
    run(&mut remote, &mut tube(), Scheme::Explicit, sched, |_| Ok(())).unwrap();
    // A recorder keeps the refusal as the circulation's answer and does not fake a restore.
    let path = lpn::scratch::ScratchDir::new("lifecycle-no-state").file("no_state.mcap");
    let mut rec = Recorder::create(&path, no_state(), RecorderOptions::default()).unwrap();
    rec.initialize(0).unwrap();
    let snap = rec.save();
    let e = rec.restore(&snap).unwrap_err().to_string();
    assert!(e.contains("cannot save and restore"), "{e}");
    rec.finish().unwrap();
    let r = read_recording(&path).unwrap();
    let kinds: Vec<(&str, &str)> = r.exchanges().map(|(q, p)| (q.message.kind(), p.message.kind())).collect();
    assert_eq!(kinds, [("initialize", "pressures"), ("save", "error"), ("restore", "error")]);
}

/// Package `lpn/models/<name>.toml` as an FMI 2.0 co-simulation FMU, or None (with a reason)
/// when the FMU binary is not built (`cargo build -p fmu`).
fn package_fmu(name: &str, dir: &Path) -> Option<PathBuf> {
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_cusp"));
    let so = exe.parent().unwrap().join("libcusp_fmu.so");
    if !so.exists() {
        if std::env::var_os("CI").is_some() {
            panic!("CI is set but {} is missing: run `cargo build -p fmu` first", so.display());
        }
        eprintln!("SKIP: {} missing; run `cargo build -p fmu` to test an FMU without state support", so.display());
        return None;
    }
    let st = cusp().arg("fmu").arg(models().join(format!("{name}.toml"))).arg("-o").arg(dir).args(["--fmi", "2", "--kind", "cs", "--binary"]).arg(&so).stdout(Stdio::null()).status().unwrap();
    assert!(st.success(), "cusp fmu failed");
    std::fs::read_dir(dir).unwrap().filter_map(|e| e.ok().map(|e| e.path())).find(|p| p.extension().is_some_and(|x| x == "fmu"))
}

/// The same FMU with `canGetAndSetFMUstate="false"` in its modelDescription.xml (the binary
/// still exports the state functions: the flag is what an importer must honour).
fn without_state_support(fmu: &Path, out: &Path) -> PathBuf {
    use std::io::Write;
    let unpacked = out.join("unpacked");
    zip::ZipArchive::new(std::fs::File::open(fmu).unwrap()).unwrap().extract(&unpacked).unwrap();
    let xml_path = unpacked.join("modelDescription.xml");
    let xml = std::fs::read_to_string(&xml_path).unwrap();
    assert!(xml.contains("canGetAndSetFMUstate=\"true\""));
    std::fs::write(&xml_path, xml.replace("canGetAndSetFMUstate=\"true\"", "canGetAndSetFMUstate=\"false\"")).unwrap();
    let path = out.join("default_circulation_stateless.fmu");
    let mut w = zip::ZipWriter::new(std::fs::File::create(&path).unwrap());
    let mut stack = vec![unpacked.clone()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let name = p.strip_prefix(&unpacked).unwrap().to_string_lossy().replace('\\', "/");
                w.start_file(name, zip::write::SimpleFileOptions::default()).unwrap();
                w.write_all(&std::fs::read(&p).unwrap()).unwrap();
            }
        }
    }
    w.finish().unwrap();
    path
}

/// An FMU that declares no state support: the importer says it cannot roll back (naming the
/// flag), `restore` is that error instead of a claimed rollback, and a 3D run with implicit
/// coupling refuses it before its first step, giving the reason; explicit coupling runs (with
/// no checkpoints, which it says).
#[test]
fn an_fmu_without_state_support_is_refused_where_rollback_is_needed() {
    let d = lpn::scratch::ScratchDir::new("lifecycle-fmu-stateless");
    let Some(fmu) = package_fmu("default_circulation", &d) else { return };
    let stateless = without_state_support(&fmu, &d);
    let mut c = cusp::coupling::load_circulation(&stateless).unwrap();
    let e = c.can_roll_back().unwrap_err().to_string();
    assert!(e.contains("canGetAndSetFMUstate=\"true\""), "{e}");
    c.initialize(0).unwrap();
    let snap = c.save();
    c.advance(0, 100_000, &[1.0, 1.0]).unwrap();
    let e = c.restore(&snap).unwrap_err().to_string();
    assert!(e.contains("cannot save and restore its state"), "{e}");
    let model = format!("circulation.model={}", stateless.display());
    let out = tube_run(&["--beats", "0.0001", "--quiet", "--in-process", "--set", &model, "--set", "circulation.coupling=implicit"], &d.join("implicit")).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "implicit coupling ran with an FMU that cannot roll back: {stderr}");
    assert!(stderr.contains("implicit coupling rolls the circulation back") && stderr.contains("canGetAndSetFMUstate"), "{stderr}");
    assert!(!d.join("implicit/pressures_flows.csv").exists(), "the refused run wrote outputs");
    let out = tube_run(&["--beats", "0.0001", "--quiet", "--in-process", "--set", &model], &d.join("explicit")).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("no checkpoints in this run") && !d.join("explicit/checkpoint.bin").exists(), "{stderr}");
}

// --------------------------------------------------------------------------------------------
// Replaying a 3D run's own recording, alone; the per-step diff.

fn read_diff(path: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let head: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    (head, lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect())
}

/// A 3D run records its model and the LV pressure table the model reads; `cusp replay` of that
/// file alone, from a folder where no model is at hand, reproduces every pressure bitwise, and
/// `--diff` writes one row per step with zero differences. Against another model the summary
/// names the time of the largest difference, which is the time of the CSV row with the largest
/// |dp|.
#[test]
fn a_3d_runs_recording_replays_alone_bitwise_and_diffs_per_step() {
    let d = lpn::scratch::ScratchDir::new("lifecycle-replay");
    let out = tube_run(&["--beats", "0.0002", "--quiet", "--in-process"], &d.join("run")).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let mcap = d.join("run/exchanges.mcap");
    let rec = read_recording(&mcap).unwrap();
    let names: Vec<&str> = rec.attachments.iter().map(|(n, _)| n.as_str()).collect();
    assert!(names.contains(&"model/default_circulation.toml") && names.contains(&"model/lv_pressure.csv"), "{names:?}");
    let steps = rec.requests.iter().filter(|q| q.message.kind() == "step").count();
    let diff = d.join("same.csv");
    let r = cusp().arg("replay").arg(&mcap).args(["--exact", "--diff"]).arg(&diff).current_dir(&*d).output().unwrap();
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(r.status.success(), "{stdout}{}", String::from_utf8_lossy(&r.stderr));
    assert!(stdout.contains("no difference"), "{stdout}");
    let (head, rows) = read_diff(&diff);
    assert_eq!(head, ["step", "t_s", "p_lv_recorded", "p_lv_replayed", "dp_lv", "p_aorta_recorded", "p_aorta_replayed", "dp_aorta"]);
    assert_eq!(rows.len(), steps + 1, "initialize and one row per step");
    assert!(rows.iter().all(|r| r[2].to_bits() == r[3].to_bits() && r[4] == 0.0 && r[5].to_bits() == r[6].to_bits() && r[7] == 0.0));
    // Another model (the same network with the table read from systole first) differs.
    let other = d.join("other.csv");
    let r = cusp().arg("replay").arg(&mcap).arg("--model").arg(models().join("default_circulation_systole_first.toml")).arg("--diff").arg(&other).output().unwrap();
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(r.status.success(), "{stdout}{}", String::from_utf8_lossy(&r.stderr));
    let (_, rows) = read_diff(&other);
    let worst = rows.iter().max_by(|a, b| a[4].abs().max(a[7].abs()).total_cmp(&b[4].abs().max(b[7].abs()))).unwrap();
    assert!(worst[4] != 0.0 || worst[7] != 0.0, "the other model gave the same pressures");
    let line = stdout.lines().find(|l| l.starts_with("largest difference")).unwrap_or_else(|| panic!("{stdout}"));
    assert!(line.ends_with(&format!("step {}, t = {} s", worst[0], worst[1])), "{line} (worst row {worst:?})");
}

/// A recording that stores a model but not the table it reads (as recordings made before the
/// tables were attached): the error names the recording and the missing file, and no temporary
/// path.
#[test]
fn a_stored_model_missing_its_table_names_the_recording_and_the_file() {
    let d = lpn::scratch::ScratchDir::new("lifecycle-missing-table");
    let path = d.join("model_only.mcap");
    let opts = RecorderOptions::default().attach_file("model", &models().join("default_circulation.toml")).unwrap();
    let mut rec = Recorder::create(&path, Model::from_file(&models().join("default_circulation.toml")).unwrap(), opts).unwrap();
    run(&mut rec, &mut tube(), Scheme::Explicit, Schedule { t0_ns: 0, dt_ns: 100_000, steps: 10 }, |_| Ok(())).unwrap();
    rec.finish().unwrap();
    let r = cusp().arg("replay").arg(&path).output().unwrap();
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success());
    assert!(stderr.contains(&path.display().to_string()) && stderr.contains("`lv_pressure.csv`") && stderr.contains("--model"), "{stderr}");
    assert!(!stderr.contains("cusp-replay"), "names a temporary path: {stderr}");
    // `--diff` is one pass.
    let r = cusp().arg("replay").arg(&path).args(["--model"]).arg(models().join("default_circulation.toml")).args(["--passes", "2", "--diff", "x.csv"]).current_dir(&*d).output().unwrap();
    assert!(!r.status.success() && String::from_utf8_lossy(&r.stderr).contains("--diff writes one row per step of one pass"));
}

// --------------------------------------------------------------------------------------------
// The recording's schemas.

/// Enough of JSON Schema 2020-12 for the recording's schemas: type, const, enum, required,
/// properties, additionalProperties, items, minimum, oneOf (exactly one) and local $ref.
fn valid(schema: &serde_json::Value, root: &serde_json::Value, v: &serde_json::Value) -> bool {
    use serde_json::Value;
    let Some(s) = schema.as_object() else { return true };
    if let Some(r) = s.get("$ref").and_then(Value::as_str) {
        let def = r.strip_prefix("#/$defs/").and_then(|n| root["$defs"].get(n)).unwrap_or_else(|| panic!("unresolved {r}"));
        return valid(def, root, v);
    }
    let is = |t: &str| match t {
        "object" => v.is_object(),
        "array" => v.is_array(),
        "string" => v.is_string(),
        "integer" => v.is_i64() || v.is_u64(),
        "number" => v.is_number(),
        "boolean" => v.is_boolean(),
        "null" => v.is_null(),
        other => panic!("type {other}"),
    };
    match s.get("type") {
        Some(Value::String(t)) if !is(t) => return false,
        Some(Value::Array(ts)) if !ts.iter().any(|t| is(t.as_str().unwrap())) => return false,
        _ => {}
    }
    if s.get("const").is_some_and(|c| c != v) || s.get("enum").and_then(Value::as_array).is_some_and(|e| !e.contains(v)) {
        return false;
    }
    if let (Some(m), Some(x)) = (s.get("minimum").and_then(Value::as_f64), v.as_f64()) {
        if x < m {
            return false;
        }
    }
    if let (Some(items), Some(a)) = (s.get("items"), v.as_array()) {
        if !a.iter().all(|x| valid(items, root, x)) {
            return false;
        }
    }
    if let Some(o) = v.as_object() {
        let props = s.get("properties").and_then(Value::as_object);
        if s.get("required").and_then(Value::as_array).is_some_and(|r| r.iter().any(|k| !o.contains_key(k.as_str().unwrap()))) {
            return false;
        }
        for (k, x) in o {
            let ok = match props.and_then(|p| p.get(k)) {
                Some(ps) => valid(ps, root, x),
                None => match s.get("additionalProperties") {
                    Some(Value::Bool(false)) => false,
                    Some(a @ Value::Object(_)) => valid(a, root, x),
                    _ => true,
                },
            };
            if !ok {
                return false;
            }
        }
    }
    if let Some(branches) = s.get("oneOf").and_then(Value::as_array) {
        return branches.iter().filter(|b| valid(b, root, v)).count() == 1;
    }
    true
}

/// Every message a run records validates against the schema stored with its channel, through
/// exactly one branch; messages missing a required field, with a field of another type, or
/// with a field no type has, do not (as the decoder refuses them).
#[test]
fn the_recorded_schemas_state_each_messages_fields() {
    let req: serde_json::Value = serde_json::from_str(lpn::protocol::REQUEST_SCHEMA).unwrap();
    let rep: serde_json::Value = serde_json::from_str(lpn::protocol::REPLY_SCHEMA).unwrap();
    let path = lpn::scratch::ScratchDir::new("lifecycle-schemas").file("all_kinds.mcap");
    let mut rec = Recorder::create(&path, Model::from_file(&models().join("default_circulation.toml")).unwrap(), RecorderOptions::default()).unwrap();
    run(&mut rec, &mut tube(), Scheme::Implicit(Implicit::default()), Schedule { t0_ns: 0, dt_ns: 100_000, steps: 5 }, |_| Ok(())).unwrap();
    let _ = rec.advance(1, 100_000, &[0.0, 0.0]); // refused (wrong time): an error reply
    rec.finish().unwrap();
    let r = read_recording(&path).unwrap();
    let mut kinds = std::collections::BTreeSet::new();
    for (q, p) in r.exchanges() {
        let (qj, pj) = (serde_json::to_value(&q.message).unwrap(), serde_json::to_value(&p.message).unwrap());
        assert!(valid(&req, &req, &qj), "request does not validate: {qj}");
        assert!(valid(&rep, &rep, &pj), "reply does not validate: {pj}");
        kinds.insert(q.message.kind());
        kinds.insert(p.message.kind());
    }
    assert!(["initialize", "step", "save", "restore", "pressures", "saved", "restored", "error"].iter().all(|k| kinds.contains(k)), "{kinds:?}");
    let ok_req = [r#"{"type":"hello","protocol":"cusp-cosim/1","client":"x"}"#, r#"{"type":"save"}"#, r#"{"type":"shutdown","reason":"done"}"#];
    let ok_rep = [
        r#"{"type":"announce","protocol":"cusp-cosim/1","model":"rcr","ports":[{"name":"aorta","kind":"outlet"}],"step":0,"t_ns":null,"can_roll_back":true}"#,
        r#"{"type":"bye"}"#,
        r#"{"type":"error","code":"unsupported","message":"m"}"#,
    ];
    let bad_req = [
        r#"{"type":"step","step":1}"#,
        r#"{"type":"step","step":1,"t_ns":0,"dt_ns":1,"flows":{"lv":1.0},"extra":1}"#,
        r#"{"type":"step","step":1,"t_ns":0.5,"dt_ns":1,"flows":{}}"#,
        r#"{"type":"save","snapshot":{}}"#,
        r#"{"type":"restore","snapshot":{"model":"m","t_ns":0,"step":0}}"#,
        r#"{"type":"warp"}"#,
    ];
    let bad_rep = [r#"{"type":"pressures","step":1}"#, r#"{"type":"bye","step":1}"#, r#"{"type":"error","code":"oops","message":"m"}"#, r#"{"type":"announce","protocol":"p","model":"m","ports":[{"name":"a"}],"step":0,"t_ns":null}"#];
    for (schema, good, bad) in [(&req, &ok_req[..], &bad_req[..]), (&rep, &ok_rep[..], &bad_rep[..])] {
        for m in good {
            assert!(valid(schema, schema, &serde_json::from_str(m).unwrap()), "{m} should validate");
        }
        for m in bad {
            assert!(!valid(schema, schema, &serde_json::from_str(m).unwrap()), "{m} should not validate");
        }
    }
    // What the schemas refuse, the decoder refuses.
    assert!(lpn::protocol::decode_request(bad_req[0].as_bytes()).is_err() && lpn::protocol::decode_reply(bad_rep[3].as_bytes()).is_err());
}

// --------------------------------------------------------------------------------------------
// Crash safety.

/// SIGKILL a 3D run while it records: the file, read back without its footer, holds every step
/// up to at least the last one the run reported finished (its progress line is printed after the
/// step's exchange returned), in order — the documented bound (docs/protocol.md §6) is that
/// only the exchange in progress is lost. Python's `mcap` stream reader reads the same count
/// when the test venv is there.
#[cfg(unix)]
#[test]
fn a_killed_run_keeps_every_finished_exchange_in_its_recording() {
    use std::io::Read;
    let d = lpn::scratch::ScratchDir::new("lifecycle-kill");
    let mut child = tube_run(&["--beats", "1", "--in-process", "--checkpoint-every", "0"], &d.join("run")).stderr(Stdio::piped()).stdout(Stdio::null()).spawn().unwrap();
    let mut err = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<Vec<u8>>();
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while let Ok(n) = err.read(&mut buf) {
            if n == 0 || tx.send(buf[..n].to_vec()).is_err() {
                break;
            }
        }
    });
    let mut text = Vec::new();
    let progress = |t: &[u8]| String::from_utf8_lossy(t).matches("% t = ").count();
    let t0 = Instant::now();
    // Two progress lines (one a second) so that the run is well into its steps.
    while progress(&text) < 2 {
        assert!(t0.elapsed() < Duration::from_secs(120), "no progress: {}", String::from_utf8_lossy(&text));
        assert!(child.try_wait().unwrap().is_none(), "the run ended early: {}", String::from_utf8_lossy(&text));
        if let Ok(b) = rx.recv_timeout(Duration::from_millis(100)) {
            text.extend(b);
        }
    }
    // SAFETY: signalling our own child by its pid.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGKILL) };
    let _ = child.wait();
    while let Ok(b) = rx.recv_timeout(Duration::from_millis(500)) {
        text.extend(b);
    }
    let text = String::from_utf8_lossy(&text).into_owned();
    // The last "step N" the run printed.
    let reported: u64 = text.rsplit("  step ").next().and_then(|s| s.split(|c: char| c == '/' || c.is_whitespace()).next()).and_then(|s| s.parse().ok()).unwrap_or_else(|| panic!("{text}"));
    let mcap = d.join("run/exchanges.mcap");
    let r = read_recording(&mcap).unwrap();
    assert!(!r.complete, "a killed run cannot have written the footer");
    let steps: Vec<u64> = r.replies.iter().filter_map(|p| if let Reply::Pressures { step, .. } = p.message { Some(step) } else { None }).collect();
    assert!(steps.iter().enumerate().all(|(i, s)| *s == i as u64), "exchanges out of order or missing");
    let last = *steps.last().unwrap();
    assert!(last >= reported, "the run reported step {reported} done but the recording ends at step {last}");
    eprintln!("killed after step {reported} (reported); the recording holds steps 0..={last}");
    if let Some(py) = std::env::var_os("CUSP_PYTHON") {
        let script = "import sys\nfrom mcap.stream_reader import StreamReader\nfrom mcap.records import Channel, Message\ntopics = {}\nn = 0\ntry:\n    for r in StreamReader(open(sys.argv[1], 'rb')).records:\n        if isinstance(r, Channel):\n            topics[r.id] = r.topic\n        elif isinstance(r, Message) and topics.get(r.channel_id) == '/cusp/from_circulation':\n            n += 1\nexcept Exception:\n    pass\nprint(n)\n";
        let o = Command::new(py).args(["-c", script]).arg(&mcap).output().unwrap();
        let n: usize = String::from_utf8_lossy(&o.stdout).trim().parse().unwrap_or_else(|_| panic!("python: {}", String::from_utf8_lossy(&o.stderr)));
        assert_eq!(n, r.replies.len(), "Python's mcap reader reads another number of replies");
    }
}
