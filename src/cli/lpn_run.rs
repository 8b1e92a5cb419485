//! `cusp lpn run <model.json|model.toml> -o out.csv`.
//!
//! - An svZeroDSolver JSON model (`.json`) runs through `lpn::svzerod` exactly as
//!   `svzerodsolver model.json out.csv` would, and the CSV has svZeroD's columns
//!   (`name,time,flow_in,flow_out,pressure_in,pressure_out` or `name,time,y`, per the
//!   model's output options).
//! - A native cusp model (`.toml`, `lpn::model::Model`) is driven through its
//!   [`lpn::Circulation`] interface with zero port flows, or with the flows of a CSV
//!   (`--flows`, columns `time_s,<port>,…` in ml/s, interpolated linearly, held constant
//!   outside the table), at a fixed step `--dt` for `--duration` seconds. The CSV has
//!   `time_s`, then `flow:<port>` (ml/s) and `pressure:<port>` (dyn/cm²) per port, then the
//!   model's observables.

use crate::error::{Error, Result};
use lpn::svzerod::output::c_exp;
use lpn::units::{s_to_ns, NS_PER_S};
use lpn::Circulation;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// The model: svZeroD JSON (`.json`) or a cusp lpn model (`.toml`).
    pub model: PathBuf,
    /// Output CSV file.
    #[arg(short, long)]
    pub output: PathBuf,
    /// (TOML models) port flows over time: CSV `time_s,<port>,…` in ml/s. Default: all zero.
    #[arg(long)]
    pub flows: Option<PathBuf>,
    /// (TOML models) time step, s.
    #[arg(long, default_value_t = 1e-3, allow_negative_numbers = true)]
    pub dt: f64,
    /// (TOML models) simulated time, s.
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    pub duration: f64,
}

pub fn main(args: Args) -> Result<()> {
    let ext = args
        .model
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    match ext.as_str() {
        "json" => run_svzerod(&args),
        "toml" => run_native(&args),
        _ => Err(Error::Usage(format!(
            "{}: unknown model type; give an svZeroD model (.json) or a cusp lpn model (.toml)",
            args.model.display()
        ))),
    }
}

fn run_svzerod(args: &Args) -> Result<()> {
    if args.flows.is_some() {
        return Err(Error::Usage(
            "--flows applies to cusp TOML models; an svZeroD model takes its inflow from its own FLOW blocks".into(),
        ));
    }
    let t0 = std::time::Instant::now();
    let model = lpn::svzerod::Model::from_path(&args.model).map_err(lpn::LpnError::from)?;
    for w in &model.warnings {
        eprintln!("warning: {w}");
    }
    crate::interrupt::install();
    let mut last_note = std::time::Instant::now();
    let mut progress = |done: u64, total: u64| {
        if crate::interrupt::requested() {
            return false;
        }
        if last_note.elapsed().as_secs_f64() >= 2.0 {
            last_note = std::time::Instant::now();
            let rate = done as f64 / t0.elapsed().as_secs_f64();
            eprintln!("  time step {done} of {total}, {rate:.0} steps/s, about {:.0} s to go", (total - done) as f64 / rate);
        }
        true
    };
    let (run, table) = match model.run_with(&mut progress) {
        Ok(r) => r,
        Err(e @ lpn::svzerod::SvZeroDError::Interrupted { .. }) => {
            eprintln!("{}: {e}", args.model.display());
            std::process::exit(130);
        }
        Err(e) => return Err(lpn::LpnError::from(e).into()),
    };
    std::fs::write(&args.output, table.to_csv()).map_err(|e| Error::io(&args.output, e))?;
    eprintln!(
        "{}: {} unknowns, {} cycles of {} points, {:.2} Newton iterations per step; {} rows to {} in {:.1} ms",
        args.model.display(),
        model.size(),
        model.sim.cycles,
        model.sim.pts_per_cycle,
        run.avg_newton,
        table.rows.len(),
        args.output.display(),
        t0.elapsed().as_secs_f64() * 1e3
    );
    Ok(())
}

/// Port flows from a CSV, interpolated linearly in time.
struct FlowTable {
    t: Vec<f64>,
    /// Per port, the flow at each time.
    q: Vec<Vec<f64>>,
}

impl FlowTable {
    fn read(path: &Path, ports: &[String]) -> Result<FlowTable> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let bad = |m: String| Error::Usage(format!("{}: {m}", path.display()));
        let mut lines = text
            .lines()
            .filter(|l| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
        let header: Vec<String> = lines
            .next()
            .ok_or_else(|| bad("empty file".into()))?
            .split(',')
            .map(|s| s.trim().to_string())
            .collect();
        if header.first().map(String::as_str) != Some("time_s") {
            return Err(bad(format!(
                "the first column must be `time_s`, found `{}`",
                header.first().cloned().unwrap_or_default()
            )));
        }
        let mut cols = vec![];
        for p in ports {
            let c = header.iter().position(|h| h == p).ok_or_else(|| {
                bad(format!(
                    "no column for port `{p}`; the model's ports are: {}; the file has: {}",
                    ports.join(", "),
                    header.join(", ")
                ))
            })?;
            cols.push(c);
        }
        for h in header.iter().skip(1) {
            if !ports.contains(h) {
                return Err(bad(format!(
                    "column `{h}` is not a port; the model's ports are: {}",
                    ports.join(", ")
                )));
            }
        }
        let mut t = vec![];
        let mut q = vec![vec![]; ports.len()];
        for (i, line) in lines.enumerate() {
            let f: Vec<&str> = line.split(',').map(str::trim).collect();
            let num = |s: &str| -> Result<f64> {
                s.parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| bad(format!("row {}: `{s}` is not a finite number", i + 1)))
            };
            if f.len() != header.len() {
                return Err(bad(format!(
                    "row {}: {} fields, the header has {}",
                    i + 1,
                    f.len(),
                    header.len()
                )));
            }
            let ti = num(f[0])?;
            if t.last().is_some_and(|&l| ti <= l) {
                return Err(bad(format!("row {}: time {ti} s does not increase", i + 1)));
            }
            t.push(ti);
            for (k, &c) in cols.iter().enumerate() {
                q[k].push(num(f[c])?);
            }
        }
        if t.is_empty() {
            return Err(bad("no data rows".into()));
        }
        Ok(FlowTable { t, q })
    }

    fn at(&self, time: f64) -> Vec<f64> {
        let k = self.t.partition_point(|&x| x <= time);
        self.q
            .iter()
            .map(|q| {
                if k == 0 {
                    q[0]
                } else if k == self.t.len() {
                    q[q.len() - 1]
                } else {
                    let (t0, t1) = (self.t[k - 1], self.t[k]);
                    q[k - 1] + (q[k] - q[k - 1]) * (time - t0) / (t1 - t0)
                }
            })
            .collect()
    }
}

fn run_native(args: &Args) -> Result<()> {
    if !(args.dt > 0.0 && args.dt.is_finite())
        || !(args.duration > 0.0 && args.duration.is_finite())
    {
        return Err(Error::Usage(format!(
            "--dt ({}) and --duration ({}) must be positive",
            args.dt, args.duration
        )));
    }
    let mut model = lpn::model::Model::from_file(&args.model)?;
    let name = args.model.display().to_string();
    for w in crate::scene::consistency::step_against_features("--dt", args.dt, &name, &model.time_features()).map_err(Error::Usage)? {
        eprintln!("warning: {w}");
    }
    let ports: Vec<String> = model.ports().iter().map(|p| p.name.clone()).collect();
    let table = match &args.flows {
        Some(p) => Some(FlowTable::read(p, &ports)?),
        None => None,
    };
    let dt_ns = s_to_ns(args.dt);
    let steps = (args.duration * NS_PER_S as f64 / dt_ns as f64).round() as i64;
    let flows_at = |t_s: f64| {
        table
            .as_ref()
            .map_or_else(|| vec![0.0; ports.len()], |tb| tb.at(t_s))
    };
    let mut p = model.initialize(0)?;
    let obs_names: Vec<String> = model.observables().into_iter().map(|(n, _)| n).collect();
    let mut header = String::from("time_s");
    for name in &ports {
        header.push_str(&format!(",flow:{name},pressure:{name}"));
    }
    for n in &obs_names {
        header.push_str(&format!(",{n}"));
    }
    header.push('\n');
    let mut line = String::new();
    let fill_row = |line: &mut String, t_s: f64, q: &[f64], p: &[f64], obs: Vec<(String, f64)>| {
        line.clear();
        line.push_str(&c_exp(t_s));
        for (qi, pi) in q.iter().zip(p) {
            line.push_str(&format!(",{},{}", c_exp(*qi), c_exp(*pi)));
        }
        for (_, v) in obs {
            line.push_str(&format!(",{}", c_exp(v)));
        }
        line.push('\n');
    };
    fill_row(&mut line, 0.0, &flows_at(0.0), &p, model.observables());
    // The rows go to the file as they are made; refuse up front an output the disk cannot take.
    let bytes = line.len() as f64 * (steps as f64 + 1.0) + header.len() as f64;
    let dir = args.output.parent().unwrap_or(Path::new("."));
    if let Some(free) = crate::memory::disk_free(dir) {
        if bytes > free as f64 {
            return Err(Error::Usage(format!(
                "--duration {} s at --dt {} s is {steps} steps, a CSV of about {} ({} B a row), but {} is free for {}; raise --dt or shorten --duration",
                args.duration,
                args.dt,
                crate::memory::Bytes(bytes),
                line.len(),
                crate::memory::Bytes(free as f64),
                args.output.display()
            )));
        }
    }
    let file = std::fs::File::create(&args.output).map_err(|e| Error::io(&args.output, e))?;
    let mut out = std::io::BufWriter::new(file);
    let werr = |e| Error::io(&args.output, e);
    use std::io::Write as _;
    out.write_all(header.as_bytes()).and_then(|_| out.write_all(line.as_bytes())).map_err(werr)?;
    crate::interrupt::install();
    let t0 = std::time::Instant::now();
    let mut last_note = t0;
    let mut done = 0i64;
    for n in 0..steps {
        let t_ns = n * dt_ns;
        // Flows held over the step: the table's value at the step's midpoint.
        let q = flows_at((t_ns as f64 + 0.5 * dt_ns as f64) / NS_PER_S as f64);
        p = model.advance(t_ns, dt_ns, &q)?;
        fill_row(&mut line, (t_ns + dt_ns) as f64 / NS_PER_S as f64, &q, &p, model.observables());
        out.write_all(line.as_bytes()).map_err(werr)?;
        done = n + 1;
        if done % 4096 == 0 {
            if crate::interrupt::requested() {
                break;
            }
            if last_note.elapsed().as_secs_f64() >= 2.0 {
                last_note = std::time::Instant::now();
                let rate = done as f64 / t0.elapsed().as_secs_f64();
                eprintln!("  step {done} of {steps} (t = {} s), {:.0} steps/s, about {:.0} s to go", (t_ns + dt_ns) as f64 / NS_PER_S as f64, rate, (steps - done) as f64 / rate);
            }
        }
    }
    out.flush().map_err(werr)?;
    if done < steps {
        eprintln!(
            "{}: interrupted after {done} of {steps} steps (t = {} s); {} holds the rows up to there",
            args.model.display(),
            done as f64 * args.dt,
            args.output.display()
        );
        std::process::exit(130);
    }
    eprintln!(
        "{}: {steps} steps of {} s to {}",
        args.model.display(),
        args.dt,
        args.output.display()
    );
    Ok(())
}
