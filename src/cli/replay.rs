//! `cusp replay`: drive a circulation with the flows of a recording and report how its
//! pressures differ from the recorded ones (per port, max and RMS).
//!
//! ```text
//! cusp replay run.mcap                           # against the model stored in the recording
//! cusp replay run.mcap --model lpn/models/windkessel4.toml
//! cusp replay run.mcap --model rcr.fmu --start 0.8 --stop 1.6
//! cusp replay run.mcap --remote --connect tcp/127.0.0.1:7447   # a circulation served elsewhere
//! cusp replay run.mcap --rate 1 --passes 0 --republish          # real time, forever, onto the bus
//! ```

use crate::coupling::recorder::read_recording;
use crate::coupling::replay::{replay, ReplayOptions};
use crate::error::{Error, Result};
use lpn::Circulation;
use std::path::PathBuf;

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
}

fn seconds(name: &str, v: Option<f64>) -> Result<Option<i64>> {
    match v {
        None => Ok(None),
        Some(s) if s.is_finite() => Ok(Some(lpn::units::s_to_ns(s))),
        Some(s) => Err(Error::Usage(format!("--{name} {s}: must be a finite time in seconds"))),
    }
}

/// Write the recording's stored model to a temporary folder and load it.
fn stored_model(rec: &crate::coupling::Recording, file: &std::path::Path) -> Result<Box<dyn Circulation>> {
    let (name, bytes) = rec.attachment("model").ok_or_else(|| {
        Error::Usage(format!("{} stores no model (no `model/...` attachment); name one with --model or use --remote", file.display()))
    })?;
    let dir = std::env::temp_dir().join(format!("cusp-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    for (n, b) in &rec.attachments {
        if let Some(rel) = n.strip_prefix("model/") {
            let p = dir.join(rel);
            std::fs::write(&p, b).map_err(|e| Error::io(&p, e))?;
        }
    }
    let path = dir.join(name.trim_start_matches("model/"));
    let _ = bytes;
    let c = crate::coupling::load_circulation(&path);
    if path.extension().and_then(|e| e.to_str()) != Some("fmu") {
        let _ = std::fs::remove_dir_all(&dir);
    }
    c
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
    let report = if args.republish { with_tap(&args, &rec, circ.as_mut(), &opts)? } else { replay(&rec, circ.as_mut(), &opts, |_, _| Ok(()))? };
    print!("{report}");
    if args.exact && !report.identical() {
        eprintln!("error: pressures differ from the recording (--exact)");
        std::process::exit(2);
    }
    Ok(())
}

#[cfg(feature = "bus")]
fn remote(args: &Args) -> Result<Box<dyn Circulation>> {
    use crate::coupling::bus::{connect, BusOptions};
    let opts = BusOptions::client(&args.prefix, args.listen.clone(), args.connect.clone());
    let r = connect(&opts, "cusp replay", std::time::Duration::from_secs(30), std::time::Duration::from_secs(10)).map_err(|e| Error::Coupling(e.to_string()))?;
    Ok(Box::new(r))
}

#[cfg(feature = "bus")]
fn with_tap(args: &Args, rec: &crate::coupling::Recording, circ: &mut dyn Circulation, opts: &ReplayOptions) -> Result<crate::coupling::replay::ReplayReport> {
    use crate::coupling::bus::{BusOptions, Tap};
    let tap = Tap::open(&BusOptions::server(&args.prefix, args.listen.clone(), args.connect.clone())).map_err(|e| Error::Coupling(e.to_string()))?;
    replay(rec, circ, opts, |q, r| tap.publish(q, r).map_err(|e| Error::Coupling(e.to_string())))
}

#[cfg(not(feature = "bus"))]
fn remote(_args: &Args) -> Result<Box<dyn Circulation>> {
    Err(Error::Usage("--remote needs the `bus` feature (Zenoh)".into()))
}

#[cfg(not(feature = "bus"))]
fn with_tap(_args: &Args, _rec: &crate::coupling::Recording, _circ: &mut dyn Circulation, _opts: &ReplayOptions) -> Result<crate::coupling::replay::ReplayReport> {
    Err(Error::Usage("--republish needs the `bus` feature (Zenoh)".into()))
}
