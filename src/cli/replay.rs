//! `cusp replay`: drive a circulation with the flows of a recording and report how its
//! pressures differ from the recorded ones (per port, max and RMS).
//!
//! ```text
//! cusp replay run.mcap                           # against the model stored in the recording
//! cusp replay run.mcap --model lpn/models/windkessel4.toml
//! cusp replay run.mcap --model rcr.fmu --start 0.8 --stop 1.6
//! cusp replay run.mcap --remote --connect tcp/127.0.0.1:7447   # a circulation served elsewhere
//! cusp replay run.mcap --rate 1 --passes 0 --republish          # real time, forever, onto the bus
//! cusp replay run.mcap --model windkessel4.toml --diff diff.csv # per step: recorded, replayed, difference
//! ```
//!
//! Without `--model` the circulation is the one stored in the recording: a 3D run attaches its
//! model file and every table the model reads (`model/...`), and they are read from the
//! recording itself, so the file replays anywhere, alone.

use crate::coupling::recorder::{model_key, read_recording, Recording};
use crate::coupling::replay::{replay_with, DiffRow, ReplayOptions};
use crate::error::{Error, Result};
use lpn::{Circulation, LpnError};
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// The MCAP recording.
    pub file: PathBuf,
    /// Circulation to drive: .toml, .json (svZeroD) or .fmu. Default: the model stored in the recording.
    #[arg(long, conflicts_with = "remote")]
    pub model: Option<PathBuf>,
    /// Drive a circulation served over Zenoh (`cusp lpn serve`) instead.
    #[arg(long)]
    pub remote: bool,
    /// Compare from this simulated time on, s (earlier steps are still driven).
    #[arg(long)]
    pub start: Option<f64>,
    /// Stop at this simulated time, s.
    #[arg(long)]
    pub stop: Option<f64>,
    /// Pace: simulated seconds per wall-clock second (default: as fast as possible).
    #[arg(long)]
    pub rate: Option<f64>,
    /// Passes over the recording (each from `initialize`).
    #[arg(long, default_value_t = 1)]
    pub passes: u32,
    /// Publish every replayed exchange on <prefix>/tap/request and <prefix>/tap/reply.
    #[arg(long)]
    pub republish: bool,
    /// Key-expression prefix (for --remote and --republish).
    #[arg(long, default_value = lpn::protocol::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Zenoh endpoint(s) to listen on.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh endpoint(s) to connect to (default tcp/127.0.0.1:7447).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Exit with status 2 unless every pressure is bitwise identical to the recording.
    #[arg(long)]
    pub exact: bool,
    /// Write every compared step to this CSV: step, t_s, and per port the recorded and the
    /// replayed pressure and replayed − recorded (dyn/cm², written to read back bit-exactly).
    #[arg(long, value_name = "FILE")]
    pub diff: Option<PathBuf>,
}

fn seconds(name: &str, v: Option<f64>) -> Result<Option<i64>> {
    match v {
        None => Ok(None),
        Some(s) if s.is_finite() => Ok(Some(lpn::units::s_to_ns(s))),
        Some(s) => Err(Error::Usage(format!("--{name} {s}: must be a finite time in seconds"))),
    }
}

/// The circulation stored in the recording: its model entry (`model_file` in the metadata, else
/// the first `model/...` attachment) and the files that model reads, all from the attachments.
/// A TOML or svZeroD model is built from them in memory; an FMU goes through a private file
/// for the loader. Errors name the recording and the entry, never a temporary path.
fn stored_model(rec: &Recording, file: &Path) -> Result<Box<dyn Circulation>> {
    let entry = rec
        .metadata
        .get("model_file")
        .map(|m| format!("model/{m}"))
        .filter(|m| rec.attachments.iter().any(|(n, _)| n == m))
        .or_else(|| rec.attachment("model").map(|(n, _)| n.to_string()))
        .ok_or_else(|| Error::Usage(format!("{} stores no model (no `model/...` attachment); name one with --model or use --remote", file.display())))?;
    let bytes = rec.attachments.iter().find(|(n, _)| *n == entry).map(|(_, b)| b.as_slice()).unwrap_or_default();
    let rel = entry.trim_start_matches("model/");
    let origin = format!("{}: {entry}", file.display());
    let text = |b: &[u8], what: &str| String::from_utf8(b.to_vec()).map_err(|_| Error::Usage(format!("{}: the stored `{what}` is not UTF-8 text", file.display())));
    let composed = Path::new(rel).extension().is_some_and(|e| e == "toml")
        && std::str::from_utf8(bytes).ok().and_then(|t| t.parse::<toml::Table>().ok()).is_some_and(|t| t.get("circulation").is_some_and(toml::Value::is_table));
    if composed {
        return stored_composition(rec, file, rel);
    }
    match Path::new(rel).extension().and_then(|e| e.to_str()) {
        Some("toml") => {
            let base = Path::new(rel).parent().unwrap_or_else(|| Path::new(""));
            let load = |p: &Path| -> std::result::Result<String, LpnError> {
                let key = format!("model/{}", model_key(Path::new(""), p));
                let Some((_, b)) = rec.attachments.iter().find(|(n, _)| *n == key) else {
                    return Err(LpnError::ModelFile {
                        file: file.display().to_string(),
                        message: format!("the stored model `{rel}` reads `{}`, which the recording does not hold (no attachment `{key}`: recordings made before cusp stored a model's tables lack it); name the model with --model", model_key(Path::new(""), p)),
                    });
                };
                String::from_utf8(b.clone()).map_err(|_| LpnError::ModelFile { file: file.display().to_string(), message: format!("the stored `{key}` is not UTF-8 text") })
            };
            Ok(Box::new(lpn::Model::from_toml_with(&text(bytes, &entry)?, &origin, base, &load)?))
        }
        Some("json") => {
            let m = lpn::svzerod::Model::from_json(&text(bytes, &entry)?).map_err(|e| Error::Lpn(LpnError::SvZeroD(format!("{origin}: {e}"))))?;
            let name = Path::new(rel).file_stem().map_or_else(|| "svzerod".to_string(), |s| s.to_string_lossy().into_owned());
            let c = lpn::svzerod::SvZeroDCirculation::new(&name, m).map_err(|e| Error::Lpn(LpnError::SvZeroD(format!("{origin}: {e}"))))?;
            Ok(Box::new(c))
        }
        Some("fmu") => {
            // The FMU loader unpacks an archive on disk; the private copy is gone once it has.
            let scratch = std::env::temp_dir().join(format!("cusp-replay-{}.fmu", std::process::id()));
            std::fs::write(&scratch, bytes).map_err(|e| Error::io(&scratch, e))?;
            let c = crate::coupling::fmi::FmuCirculation::open(&scratch);
            let _ = std::fs::remove_file(&scratch);
            match c {
                Ok(c) => Ok(Box::new(c)),
                Err(e) => Err(Error::Coupling(e.to_string().replace(&scratch.display().to_string(), &origin))),
            }
        }
        _ => Err(Error::Usage(format!("{origin}: unknown model kind; a stored model is a .toml (lpn model), .json (svZeroD) or .fmu file; name one with --model"))),
    }
}

/// `cusp replay --diff`: one row per compared step.
struct DiffCsv {
    out: std::io::BufWriter<std::fs::File>,
    path: PathBuf,
}

impl DiffCsv {
    fn create(path: &Path, ports: &[lpn::PortInfo]) -> Result<DiffCsv> {
        let f = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
        let mut d = DiffCsv { out: std::io::BufWriter::new(f), path: path.to_path_buf() };
        let mut head = String::from("# cusp replay: per compared step, pressures in dyn/cm2 (dp = replayed - recorded)\nstep,t_s");
        for p in ports {
            head.push_str(&format!(",p_{0}_recorded,p_{0}_replayed,dp_{0}", p.name));
        }
        d.line(&head)?;
        Ok(d)
    }

    fn line(&mut self, s: &str) -> Result<()> {
        use std::io::Write;
        writeln!(self.out, "{s}").map_err(|e| Error::io(&self.path, e))
    }

    fn row(&mut self, r: &DiffRow) -> Result<()> {
        // `{}` is the shortest text that reads back to the same double.
        let mut s = format!("{},{}", r.step, lpn::units::ns_to_s(r.t_ns));
        for (a, b) in r.recorded.iter().zip(r.replayed) {
            s.push_str(&format!(",{a},{b},{}", b - a));
        }
        self.line(&s)
    }

    fn finish(mut self) -> Result<()> {
        use std::io::Write;
        self.out.flush().map_err(|e| Error::io(&self.path, e))
    }
}

pub fn main(args: Args) -> Result<()> {
    let rec = read_recording(&args.file)?;
    if let Some(why) = &rec.stopped_early {
        eprintln!("note: {} ends early ({why}); replaying the {} complete exchanges", args.file.display(), rec.replies.len());
    }
    if let Some(r) = args.rate {
        if !(r.is_finite() && r > 0.0) {
            return Err(Error::Usage(format!("--rate {r}: must be a positive number")));
        }
    }
    if args.passes == 0 && !(args.republish && args.rate.is_some()) {
        // Endless passes only make sense as a paced feed for subscribers; otherwise they would
        // spin with nothing to show.
        return Err(Error::Usage("--passes 0 (repeat forever) needs --republish and --rate: it is a paced feed onto the bus; give a number of passes ≥ 1 to compare".into()));
    }
    let (start_ns, stop_ns) = (seconds("start", args.start)?, seconds("stop", args.stop)?);
    let end_ns = rec
        .requests
        .iter()
        .filter_map(|q| match &q.message {
            lpn::protocol::Request::Step { t_ns, dt_ns, .. } => Some(t_ns + dt_ns),
            _ => None,
        })
        .max()
        .unwrap_or(0);
    if let (Some(a), Some(b)) = (start_ns, stop_ns) {
        if b <= a {
            return Err(Error::Usage(format!("--start {} s is not before --stop {} s: the window would hold no step", args.start.unwrap_or(0.0), args.stop.unwrap_or(0.0))));
        }
    }
    if let Some(a) = start_ns {
        if a > end_ns {
            return Err(Error::Usage(format!("--start {} s is after the recording's last exchange at {} s", args.start.unwrap_or(0.0), lpn::units::ns_to_s(end_ns))));
        }
    }
    let opts = ReplayOptions { start_ns, stop_ns, rate: args.rate, passes: if args.passes == 0 { u32::MAX } else { args.passes } };
    let mut circ: Box<dyn Circulation> = if args.remote {
        remote(&args)?
    } else if let Some(m) = &args.model {
        crate::coupling::load_circulation(m)?
    } else {
        stored_model(&rec, &args.file)?
    };
    if args.diff.is_some() && args.passes != 1 {
        return Err(Error::Usage(format!("--diff writes one row per step of one pass; drop --passes {} (or give --passes 1)", args.passes)));
    }
    let mut diff = args.diff.as_deref().map(|p| DiffCsv::create(p, circ.ports())).transpose()?;
    let mut on_row = |r: &DiffRow| diff.as_mut().map_or(Ok(()), |d| d.row(r));
    let report = if args.republish { with_tap(&args, &rec, circ.as_mut(), &opts, &mut on_row)? } else { replay_with(&rec, circ.as_mut(), &opts, |_, _| Ok(()), &mut on_row)? };
    if let Some(d) = diff {
        d.finish()?;
    }
    print!("{report}");
    if let Some(p) = &args.diff {
        println!("wrote {}", p.display());
    }
    if args.exact && !report.identical() {
        eprintln!("error: pressures differ from the recording (--exact)");
        std::process::exit(2);
    }
    Ok(())
}

/// A stored circulation composed per port (a scene's `[circulation]` with port tables): its
/// files, written under a private folder at the places their stored names give (a `..` in a
/// name is a folder up from the composition's own), are loaded as the composition names them.
fn stored_composition(rec: &Recording, file: &Path, rel: &str) -> Result<Box<dyn Circulation>> {
    let stored: Vec<(&str, &[u8])> = rec.attachments.iter().filter_map(|(n, b)| n.strip_prefix("model/").map(|k| (k, b.as_slice()))).collect();
    let ups = stored.iter().map(|(k, _)| k.split('/').take_while(|c| *c == "..").count()).max().unwrap_or(0);
    let scratch = std::env::temp_dir().join(format!("cusp-replay-{}-composed", std::process::id()));
    let mut base = scratch.clone();
    for i in 0..ups {
        base.push(format!("up{i}"));
    }
    let place = |key: &str| -> PathBuf {
        let mut p = base.clone();
        for c in key.split('/') {
            if c == ".." {
                p.pop();
            } else {
                p.push(c);
            }
        }
        p
    };
    let write = || -> Result<()> {
        for (k, b) in &stored {
            let p = place(k);
            if let Some(d) = p.parent() {
                std::fs::create_dir_all(d).map_err(|e| Error::io(d, e))?;
            }
            std::fs::write(&p, b).map_err(|e| Error::io(&p, e))?;
        }
        Ok(())
    };
    let peer = |_: ()| -> Result<()> {
        match crate::coupling::compose::circulation_table(&place(rel))? {
            Some(t) if t.has_peer() => Err(Error::Usage("the recorded run's circulation was (in part) a running peer, which a recording cannot hold; replay against a model with --model, or against the peer with --remote".into())),
            _ => Ok(()),
        }
    };
    let result = write().and_then(peer).and_then(|_| crate::coupling::load_circulation(&place(rel)));
    let _ = std::fs::remove_dir_all(&scratch);
    result.map_err(|e| Error::Coupling(format!("{}: the stored circulation `{rel}`: {}", file.display(), e.to_string().replace(&base.display().to_string(), "<recording>"))))
}

#[cfg(feature = "bus")]
fn remote(args: &Args) -> Result<Box<dyn Circulation>> {
    use crate::coupling::bus::{connect, BusOptions};
    let opts = BusOptions::client(&args.prefix, args.listen.clone(), args.connect.clone());
    let r = connect(&opts, "cusp replay", std::time::Duration::from_secs(30), std::time::Duration::from_secs(10)).map_err(Error::from)?;
    Ok(Box::new(r))
}

#[cfg(feature = "bus")]
fn with_tap(args: &Args, rec: &Recording, circ: &mut dyn Circulation, opts: &ReplayOptions, on_row: &mut dyn FnMut(&DiffRow) -> Result<()>) -> Result<crate::coupling::replay::ReplayReport> {
    use crate::coupling::bus::{BusOptions, Tap};
    let tap = Tap::open(&BusOptions::server(&args.prefix, args.listen.clone(), args.connect.clone())).map_err(Error::from)?;
    replay_with(rec, circ, opts, |q, r| tap.publish(q, r).map_err(Error::from), on_row)
}

#[cfg(not(feature = "bus"))]
fn remote(_args: &Args) -> Result<Box<dyn Circulation>> {
    Err(Error::Usage("--remote needs the `bus` feature (Zenoh)".into()))
}

#[cfg(not(feature = "bus"))]
fn with_tap(_args: &Args, _rec: &Recording, _circ: &mut dyn Circulation, _opts: &ReplayOptions, _on_row: &mut dyn FnMut(&DiffRow) -> Result<()>) -> Result<crate::coupling::replay::ReplayReport> {
    Err(Error::Usage("--republish needs the `bus` feature (Zenoh)".into()))
}
