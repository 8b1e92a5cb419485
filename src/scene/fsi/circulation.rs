//! The circulation of a 3D run: in process, or a separate `cusp lpn serve` process over
//! Zenoh; every exchange recorded.

use super::{run_from, Assembly, FsiSummary, RunOptions, Transport};
use crate::error::{Error, Result};
use crate::fluid::Real;
use crate::scene::checkpoint::{self, Checkpoint};
use lpn::Circulation;
use std::path::Path;

/// Couple `a` to the circulation in `model` by `transport`, recording every exchange to
/// `<out>/exchanges.mcap` when `record` (and `out`) are set. `scene_file` is attached to the
/// recording.
pub fn run_coupled<T: Real>(a: &mut Assembly<T>, model: &Path, transport: Transport, record: bool, scene_file: Option<&Path>, opts: &RunOptions, out: Option<&Path>) -> Result<FsiSummary> {
    use crate::coupling::recorder::{Dyn, RecorderOptions};
    let scene_name = a.name.clone();
    let scheme_name = opts.coupling.name();
    let recorder_opts = move |transport: &str| -> Result<RecorderOptions> {
        // Every exchange flushed: a killed run loses none (docs/protocol.md §6), for ≈ 20 µs a
        // step against the milliseconds of a 3D step.
        let mut o = RecorderOptions::default();
        o.metadata.insert("scene".into(), scene_name.clone());
        o.metadata.insert("transport".into(), transport.into());
        o.metadata.insert("scheme".into(), scheme_name.into());
        o = o.attach_model(model)?;
        if let Some(s) = scene_file {
            o = o.attach_file("scene", s)?;
        }
        Ok(o)
    };
    let resume = match (opts.resume, out) {
        (false, _) => None,
        (true, Some(o)) => Some(Checkpoint::read(&o.join(checkpoint::FILE))?),
        (true, None) => return Err(Error::Usage("resuming a run needs its output directory (-o DIR)".into())),
    };
    match transport {
        Transport::InProcess => {
            let circ = crate::coupling::load_circulation(model)?;
            let opts = &fit_to_circulation(circ.as_ref(), opts)?;
            match (record, out) {
                (true, Some(o)) => {
                    std::fs::create_dir_all(o).map_err(|e| Error::io(o, e))?;
                    let path = o.join("exchanges.mcap");
                    let mut rec = recorder(&path, Dyn(circ), recorder_opts("in_process")?, resume.as_ref())?;
                    let mut s = run_from(a, &mut rec, opts, out, resume)?;
                    rec.finish()?;
                    s.files.push(path);
                    Ok(s)
                }
                _ => {
                    let mut circ = circ;
                    run_from(a, circ.as_mut(), opts, out, resume)
                }
            }
        }
        Transport::Zenoh => run_zenoh(a, model, record, opts, out, recorder_opts, resume),
    }
}

/// `opts` as far as `circ` can follow them: a circulation that cannot roll back refuses implicit
/// coupling and resuming (both restore it) with the reason, and runs without checkpoints (a
/// checkpoint is a snapshot to restore), which is said once on stderr.
fn fit_to_circulation(circ: &dyn Circulation, opts: &RunOptions) -> Result<RunOptions> {
    crate::coupling::scheme::check_scheme(circ, opts.coupling)?;
    let mut o = opts.clone();
    if let Err(e) = circ.can_roll_back() {
        let why = crate::coupling::scheme::no_rollback_text(&e);
        if o.resume {
            return Err(Error::Coupling(format!("resuming restores the circulation to the checkpoint's snapshot, but {why}")));
        }
        if o.checkpoint_every.take().is_some() {
            eprintln!("note: no checkpoints in this run: {why}");
        }
    }
    Ok(o)
}

/// A new recording, or the continuation of the one a checkpoint was taken in.
fn recorder<C: Circulation>(path: &Path, circ: C, ropts: crate::coupling::RecorderOptions, resume: Option<&Checkpoint>) -> Result<crate::coupling::Recorder<C>> {
    match resume {
        None => crate::coupling::Recorder::create(path, circ, ropts),
        Some(ck) => crate::coupling::Recorder::resume(path, circ, ropts, ck.books.exchanges),
    }
}

#[cfg(feature = "bus")]
fn run_zenoh<T: Real>(
    a: &mut Assembly<T>,
    model: &Path,
    record: bool,
    opts: &RunOptions,
    out: Option<&Path>,
    recorder_opts: impl Fn(&str) -> Result<crate::coupling::RecorderOptions>,
    resume: Option<Checkpoint>,
) -> Result<FsiSummary> {
    use crate::coupling::bus::{self, BusOptions};
    use std::time::Duration;
    // A free loopback port for the circulation to listen on.
    let port = std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).map_err(|e| Error::Coupling(format!("no free loopback port: {e}")))?.port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let prefix = format!("cusp/run{}", std::process::id());
    let exe = std::env::current_exe().map_err(|e| Error::Coupling(format!("cannot find the cusp executable to start the circulation: {e}")))?;
    // Tied to this process by pid, not by an idle timeout: a run starved of CPU (or one whose
    // first steps are slow) must not lose its circulation. The child also exits when this
    // side's liveliness token goes, and is killed below if it outlives the run.
    let parent = std::process::id().to_string();
    let mut cmd = std::process::Command::new(&exe);
    cmd.args(["lpn", "serve"]).arg(model).args(["--listen", &endpoint, "--prefix", &prefix, "--parent-pid", &parent, "--quiet"]).stdin(std::process::Stdio::null());
    // Watched while it starts: a model that fails to load ends the child at once, and that is
    // reported with its own words within the next `hello` try, not after the connect timeout.
    let mut child = bus::ServedChild::spawn(cmd, &format!("`cusp lpn serve {}`", model.display()))?;
    let result = (|| -> Result<FsiSummary> {
        let bo = BusOptions::client(&prefix, Vec::new(), vec![endpoint.clone()]);
        let remote = bus::connect_watching(&bo, "cusp run", Duration::from_secs(30), Duration::from_secs(30), &mut || child.check())?;
        eprintln!("circulation: separate process (pid {}) over {}", child.id(), remote.describe());
        let opts = &fit_to_circulation(&remote, opts)?;
        match (record, out) {
            (true, Some(o)) => {
                std::fs::create_dir_all(o).map_err(|e| Error::io(o, e))?;
                let path = o.join("exchanges.mcap");
                let mut rec = recorder(&path, remote, recorder_opts("zenoh")?, resume.as_ref())?;
                let r = run_from(a, &mut rec, opts, out, resume);
                let (mut remote, _) = rec.finish()?;
                let _ = remote.shutdown("run finished");
                let mut s = r?;
                s.files.push(path);
                Ok(s)
            }
            _ => {
                let mut remote = remote;
                let r = run_from(a, &mut remote, opts, out, resume);
                let _ = remote.shutdown("run finished");
                r
            }
        }
    })();
    // A circulation that died mid-run explains the error its absence caused.
    let result = result.map_err(|e| child.explain(e));
    // The server exits after `shutdown`; make sure it is gone either way.
    child.finish(Duration::from_secs(5));
    result
}

#[cfg(not(feature = "bus"))]
fn run_zenoh<T: Real>(
    _a: &mut Assembly<T>,
    _model: &Path,
    _record: bool,
    _opts: &RunOptions,
    _out: Option<&Path>,
    _recorder_opts: impl Fn(&str) -> Result<crate::coupling::RecorderOptions>,
    _resume: Option<Checkpoint>,
) -> Result<FsiSummary> {
    Err(Error::Usage("the circulation over Zenoh needs the `bus` feature; rebuild with default features or run with --in-process".into()))
}
