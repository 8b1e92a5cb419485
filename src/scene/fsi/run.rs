//! The 3D run: the assembly as the coupling's domain, and the observer of the coupling loop
//! that carries the time-step policy, the tables, snapshots, checkpoints and progress.

use super::{choose_dt_keeping_mode, fingerprint, fixed_dt_warning, out_err, Assembly, DtChoice, FsiSummary, RunOptions};
use crate::coupling::scheme::{Coupled, Coupler, Domain, Scheme, Stepped};
use crate::error::{Error, Result};
use crate::fluid::{f64_view, Real};
use crate::ib::IbSystem;
use crate::metrics::{pressure_at, BeatAccumulator};
use crate::output::CsvWriter;
use crate::scene::checkpoint::{self, Books, Checkpoint, Identity};
use crate::scene::dt_policy::{self, DtPolicy, Estimator, PolicySettings};
use lpn::units::MMHG;
use lpn::{Circulation, PortInfo};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Target excursions per structure: for each structure that has target points, its index and
/// the targets' (global point, position) — built once, evaluated every output row. The running
/// maxima live in the run's books (`Books::excursions`), so checkpoints carry them.
pub(super) struct Excursions {
    structures: Vec<usize>,
    /// Per entry of `structures`: (global point index, X_target).
    targets: Vec<Vec<(usize, [f64; 3])>>,
    /// Structures with fibres (links) and their links' global index ranges, for the shortest
    /// fibre relative to its rest length ([`Excursions::shortest`]).
    fibres: Vec<(usize, std::ops::Range<usize>)>,
}

/// The smallest L/R of `links` at `x`, the link (index into `links`) and how many are below
/// [`COLLAPSED`].
fn shortest_of(links: &[crate::structure::Link], x: &[[f64; 3]]) -> (f64, usize, usize) {
    let (mut m, mut at, mut n) = (f64::INFINITY, 0, 0);
    for (k, l) in links.iter().enumerate() {
        let (pa, pb) = (x[l.a as usize], x[l.b as usize]);
        let e = ((pa[0] - pb[0]).powi(2) + (pa[1] - pb[1]).powi(2) + (pa[2] - pb[2]).powi(2)).sqrt() / l.rest_length;
        if e < m {
            (m, at) = (e, k);
        }
        n += usize::from(e < COLLAPSED);
    }
    (m, at, n)
}

/// Fibres shorter than this fraction of their rest length count as collapsed (a leaflet's
/// rows lying on each other; docs/study.md).
pub const COLLAPSED: f64 = 0.3;

impl Excursions {
    fn new(model: &crate::structure::ForceModel) -> Excursions {
        let ns = model.names().len();
        let mut per: Vec<Vec<(usize, [f64; 3])>> = vec![Vec::new(); ns];
        for t in model.targets() {
            let p = t.point as usize;
            if let Some(s) = (0..ns).find(|&s| model.range(s).contains(&p)) {
                per[s].push((p, t.position));
            }
        }
        let structures: Vec<usize> = (0..ns).filter(|&s| !per[s].is_empty()).collect();
        let targets: Vec<Vec<(usize, [f64; 3])>> = structures.iter().map(|&s| std::mem::take(&mut per[s])).collect();
        // links are stored structure by structure (`ForceModel::new`)
        let links = model.links();
        let mut fibres = Vec::new();
        let mut at = 0;
        for s in 0..ns {
            let r = model.range(s);
            let start = at;
            while at < links.len() && r.contains(&(links[at].a as usize)) {
                at += 1;
            }
            if at > start {
                fibres.push((s, start..at));
            }
        }
        Excursions { structures, targets, fibres }
    }

    /// Per structure with fibres: the smallest L/R of its links now, the link (index within the
    /// structure) and how many are below [`COLLAPSED`].
    pub(super) fn shortest(&self, model: &crate::structure::ForceModel, x: &[[f64; 3]]) -> Vec<(usize, f64, usize, usize)> {
        self.fibres.iter().map(|(s, r)| {
            let (m, at, n) = shortest_of(&model.links()[r.clone()], x);
            (*s, m, at, n)
        }).collect()
    }

    /// Appends the current largest excursion per structure (cm) to `now`, updating the running
    /// maxima `worst` (per structure: the excursion and the structure-local point that had it).
    fn measure(&self, model: &crate::structure::ForceModel, x: &[[f64; 3]], worst: &mut [(f64, usize)], now: &mut Vec<f64>) {
        for (k, (&s, ts)) in self.structures.iter().zip(&self.targets).enumerate() {
            let off = model.range(s).start;
            let (mut e, mut at) = (0.0f64, 0usize);
            for &(p, xt) in ts {
                let d = ((x[p][0] - xt[0]).powi(2) + (x[p][1] - xt[1]).powi(2) + (x[p][2] - xt[2]).powi(2)).sqrt();
                if d > e {
                    (e, at) = (d, p - off);
                }
            }
            if e > worst[k].0 {
                worst[k] = (e, at);
            }
            now.push(e);
        }
        now.extend(self.fibres.iter().map(|(_, r)| shortest_of(&model.links()[r.clone()], x).0));
    }

    pub(super) fn summary(&self, model: &crate::structure::ForceModel, worst: &[(f64, usize)]) -> Vec<(String, f64, usize)> {
        self.structures.iter().zip(worst).map(|(&s, &(e, p))| (model.names()[s].clone(), e, p)).collect()
    }
}

/// The outputs written at CSV rows and slice times: the two tables and what the books keep of
/// them (the history behind the summary and plots, the slice series, the peak-flow image).
struct Rows {
    csv: Option<CsvWriter>,
    slice_csv: Option<CsvWriter>,
    excursions: Excursions,
    /// f64 views of the grid fields for probes and slices (copies only for f32 storage).
    ubuf: [Vec<f64>; 3],
    pbuf: Vec<f64>,
    i_lv: usize,
    i_ao: usize,
    plots: bool,
}

impl Rows {
    /// The row (`row`) and the slice integrals (`metrics`) of the state at `t1`, after a step
    /// whose largest speed was `step.0` and whose pressure solve took `step.1` CG iterations;
    /// `p` and `flows` are the last exchange's.
    #[allow(clippy::too_many_arguments)]
    fn emit<T: Real>(&mut self, a: &Assembly<T>, books: &mut Books, p: &[f64], flows: &[f64], step: (f64, usize), t1: i64, row: bool, metrics: bool) -> Result<()> {
        if !(row || metrics) {
            return Ok(());
        }
        let fl = a.ib.fluid();
        let g = *fl.grid();
        let u = &fl.velocity().c;
        let [b0, b1, b2] = &mut self.ubuf;
        let faces = [f64_view(&u[0], b0), f64_view(&u[1], b1), f64_view(&u[2], b2)];
        let (i_lv, i_ao) = (self.i_lv, self.i_ao);
        if row {
            let pv = f64_view(&fl.pressure().v, &mut self.pbuf);
            let mut probes = Vec::with_capacity(a.probes.len());
            for (_, x) in &a.probes {
                probes.push(pressure_at(&g, pv, *x)?);
            }
            let ring = match &a.valve_ring {
                Some(s) => s.integrate(&g, faces, t1)?.flow,
                None => f64::NAN,
            };
            let mut line = vec![t1 as f64 * 1e-9];
            line.extend(p.iter().map(|v| v / MMHG));
            line.extend(flows.iter().copied());
            line.extend(probes.iter().map(|v| v / MMHG));
            let grad = if probes.len() >= 2 { (probes[0] - probes[1]) / MMHG } else { f64::NAN };
            line.push(grad);
            line.push(ring);
            line.push(step.0);
            line.push(step.1 as f64);
            self.excursions.measure(a.ib.model(), a.ib.positions(), &mut books.excursions, &mut line);
            if let Some(c) = self.csv.as_mut() {
                c.row(&line)?;
            }
            let pl = probes.first().copied().unwrap_or(f64::NAN);
            let pa = probes.get(1).copied().unwrap_or(f64::NAN);
            books.hist.push([t1 as f64 * 1e-9, p[i_lv], p[i_ao], flows[i_lv], flows[i_ao], pl, pa, ring]);
            if flows[i_lv] > books.peak_flow.0 {
                books.peak_flow = (flows[i_lv], t1);
                if self.plots {
                    if let Some(s) = a.slices.get(1).or(a.slices.first()) {
                        books.peak_image = s.raster(&g, faces, 96).ok();
                    }
                }
            }
        }
        if metrics {
            let mut line = vec![t1 as f64 * 1e-9];
            for (s, ser) in a.slices.iter().zip(books.series.iter_mut()) {
                let r = s.integrate(&g, faces, t1)?;
                line.extend([r.flow, r.area, r.normal_sq, r.tangential_sq, r.reverse_area]);
                if let Some(gc) = s.greater_curvature {
                    let j = s.jet(&g, faces, gc, t1)?;
                    line.extend([j.forward_flow, j.moment[0], j.moment[1], j.swirl_1_s]);
                }
                ser.push(r);
            }
            if let Some(c) = self.slice_csv.as_mut() {
                c.row(&line)?;
            }
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<()> {
        for c in [self.csv.as_mut(), self.slice_csv.as_mut()].into_iter().flatten() {
            c.flush()?;
        }
        Ok(())
    }

    /// Cut the tables back to these lengths (a rollback: rows after its snapshot go).
    fn rewind(&mut self, csv_bytes: u64, slice_csv_bytes: u64) -> Result<()> {
        for (c, keep) in [(self.csv.as_mut(), csv_bytes), (self.slice_csv.as_mut(), slice_csv_bytes)] {
            if let Some(c) = c {
                c.rewind(keep)?;
            }
        }
        Ok(())
    }
}

/// The fluid (`<stem>_fluid.vtk`) and the structures (`<stem>_structures.vtk`: every marker a
/// vertex, every link and spring a line with its tension, the last step's forces and marker
/// velocities, target and structure flags; `ib::vtk`), both legacy VTK, which ParaView opens
/// by the extension.
fn write_snapshot<T: Real>(a: &Assembly<T>, stem: &Path) -> Result<[PathBuf; 2]> {
    let name = stem.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    let (f, sf) = (stem.with_file_name(format!("{name}_fluid.vtk")), stem.with_file_name(format!("{name}_structures.vtk")));
    a.ib.fluid().write_vtk(&f)?;
    a.ib.write_vtk(&sf)?;
    Ok([f, sf])
}

/// A step that failed: by its instability detector (`ib::IbError::is_instability`, which the
/// time-step policy answers with a rollback) or otherwise (which stops the run).
pub enum Failed {
    Unstable(Box<crate::ib::IbError>),
    Other(Error),
}

impl Failed {
    /// The error a run stops with (an instability the time-step policy could not answer).
    fn into_error(self) -> Error {
        match self {
            Failed::Unstable(e) => (*e).into(),
            Failed::Other(e) => e,
        }
    }
}

impl From<crate::ib::IbError> for Failed {
    fn from(e: crate::ib::IbError) -> Failed {
        if e.is_instability() {
            Failed::Unstable(Box::new(e))
        } else {
            Failed::Other(e.into())
        }
    }
}
impl From<Error> for Failed {
    fn from(e: Error) -> Failed {
        Failed::Other(e)
    }
}

/// The instability that stopped a run. The state the failed step left — the velocity that
/// tripped the check, the markers — is written next to the outputs as `failure_fluid.vtk` /
/// `failure_structures.vtk`, and the error names them: where and how a run blew up can be
/// looked at, not just read.
fn dump_failure<T: Real>(a: &Assembly<T>, e: crate::ib::IbError, out: Option<&Path>) -> Error {
    let Some(o) = out else { return e.into() };
    let note = match write_snapshot(a, &o.join("failure")) {
        Ok([f, s]) => format!("; the state it left is in {} and {}", f.display(), s.display()),
        Err(w) => format!("; writing the state it left failed too: {w}"),
    };
    Error::from(e).noted(note)
}

/// `e` with what the time-step policy did before it gave up; `halving`: it stopped because
/// half of its Δt would fall below the floor (rather than because an estimate did).
fn with_policy_note(e: Error, policy: &DtPolicy, s: &PolicySettings, halving: bool) -> Error {
    if !matches!(e.root(), Error::Ib(_)) {
        return e;
    }
    let floor = s.floor_ns as f64 * 1e-9;
    let note = if s.estimator == Estimator::Fixed && policy.rollbacks.is_empty() && s.floor_ns >= policy.dt_ns {
        format!("the fixed time.dt is held (set time.dt_floor below it, e.g. {:.3e} s, to let the run halve Δt and retry)", floor / 16.0)
    } else {
        let at: Vec<String> = policy.rollbacks.iter().map(|r| format!("{:.6}", r.t)).collect();
        format!(
            "the time-step policy rolled back {} time(s){}{}",
            policy.rollbacks.len(),
            if at.is_empty() { String::new() } else { format!(" (at t = {} s)", at.join(", ")) },
            if halving { format!("; half of Δt = {:.3e} s is below the floor time.dt_floor = {floor:.3e} s", policy.dt_ns as f64 * 1e-9) } else { String::new() }
        )
    };
    e.noted(format!("; {note}"))
}

/// The rollback snapshot of a run with the files written before it, for a rollback to cut the
/// list back.
struct Rewind {
    ck: Checkpoint,
    files: usize,
}

/// Back to the state `ck` (`scene::dt_policy`): the 3D state, the circulation (restored, or
/// initialised again for t = 0), the pressures and flows, the books (but the counts of work
/// done: exchanges, tries, phase times, pressure solves), the tables cut back to their lengths.
#[allow(clippy::too_many_arguments)]
fn rewind<T: Real>(a: &mut Assembly<T>, circ: &mut dyn Circulation, ck: &Checkpoint, books: &mut Books, rows: &mut Rows, p: &mut Vec<f64>, flows: &mut Vec<f64>) -> Result<()> {
    // A state to decode into, dropped after: rollbacks are rare, and the memory is not held.
    let mut st = a.ib.save();
    IbSystem::decode_state(&mut st, &mut crate::persist::Dec::new(&ck.state)).map_err(|m| Error::Output(format!("the rollback snapshot at step {}: {m}", ck.step)))?;
    a.ib.restore(&st)?;
    if ck.circulation.model.is_empty() && ck.circulation.values.is_empty() {
        circ.initialize(0)?;
    } else {
        circ.restore(&ck.circulation)?;
    }
    let live = std::mem::replace(books, ck.books.clone());
    books.exchanges = live.exchanges + 1;
    (books.tries, books.max_tries, books.times, books.pressure) = (live.tries, live.max_tries, live.times, live.pressure);
    (books.wall_seconds, books.loop_seconds, books.resumed) = (live.wall_seconds, live.loop_seconds, live.resumed);
    rows.rewind(ck.csv_bytes, ck.slice_csv_bytes)?;
    p.clone_from(&ck.pressures);
    flows.clone_from(&ck.flows);
    Ok(())
}

/// The VTK times of `opts` not yet written at `t` (ns) with the policy's Δt `d` (ns) then, the
/// next one last.
fn vtk_after(opts: &RunOptions, t: i64, d: i64, fresh: bool) -> Vec<f64> {
    let mut v: Vec<f64> = opts.vtk_times.iter().copied().filter(|&tv| fresh || (t as f64 * 1e-9) < tv - 0.5 * d as f64 * 1e-9).collect();
    v.sort_by(|x, y| x.total_cmp(y));
    v.reverse();
    v
}

/// The 3D side of the coupling: the port pressures set on the fluid, one IB step
/// (`ib::IbSystem::step`), the port flows of u^{n+1}. Its state is the fluid's and the
/// markers' (`ib::IbState`); a step fails as [`Failed`].
impl<T: Real> Domain for Assembly<T> {
    type State = crate::ib::IbState<T>;
    type Report = crate::ib::IbStepReport;
    type Fail = Failed;
    fn ports(&self) -> &[PortInfo] {
        &self.ports
    }
    fn step(&mut self, _t_ns: i64, dt_ns: i64, pressures: &[f64], flows: &mut [f64]) -> std::result::Result<Self::Report, Failed> {
        for (i, &p) in pressures.iter().enumerate() {
            self.ib.try_set_port_pressure(i, p).map_err(Error::from)?;
        }
        let rep = self.ib.step(dt_ns as f64 * 1e-9)?;
        flows.copy_from_slice(&self.ib.fluid().port_flows());
        Ok(rep)
    }
    fn save(&mut self) -> Self::State {
        self.ib.save()
    }
    fn save_into(&mut self, state: &mut Self::State) -> std::result::Result<(), Failed> {
        Ok(self.ib.save_into(state)?)
    }
    fn restore(&mut self, state: &Self::State) -> std::result::Result<(), Failed> {
        Ok(self.ib.restore(state)?)
    }
}

/// What a 3D run does around the coupling's steps ([`crate::coupling::Control`]): the time-step
/// policy (Δt, re-estimates, rollback snapshots and rollbacks), the tables and slice metrics,
/// VTK snapshots, checkpoints and the progress line — and the books the summary is made from.
struct Run3d<'r> {
    opts: &'r RunOptions,
    settings: PolicySettings,
    identity: Identity,
    out: Option<&'r Path>,
    ck_path: Option<PathBuf>,
    rows: Rows,
    books: Books,
    policy: DtPolicy,
    /// The state a rollback returns to (`scene::dt_policy`).
    snapshot: Option<Rewind>,
    /// The files written so far (a rollback cuts the list back).
    files: Vec<PathBuf>,
    vtk_left: Vec<f64>,
    /// The final checkpoint was written before a shortened last step (see [`Run3d::next`]).
    final_written: bool,
    /// The step under way is the run's last.
    last: bool,
    step_ns: i64,
    max_steps: u64,
    t0_ns: i64,
    t_end_ns: i64,
    wall0: Instant,
    loop0: Instant,
    wall_before: f64,
    loop_before: f64,
    last_print: Instant,
    last_checkpoint: Instant,
}

impl Run3d<'_> {
    /// The run's state after `s` as a checkpoint (the one description of it, for a file and
    /// for a rollback): the circulation's snapshot taken (one exchange), except for a rollback
    /// snapshot at t = 0, which a rollback reaches by initialising again.
    fn take<T: Real>(&mut self, a: &mut Assembly<T>, circ: &mut dyn Circulation, s: &Coupled, for_file: bool) -> Result<Checkpoint> {
        let snap = if for_file || s.t_ns > 0 {
            let c = circ.save();
            self.books.exchanges += 1;
            if c.model.is_empty() && c.values.is_empty() {
                return Err(Error::Coupling(format!("the circulation gave no snapshot of its state after step {}", s.step)));
            }
            c
        } else {
            lpn::Snapshot { model: String::new(), t_ns: 0, step: 0, values: Vec::new() }
        };
        let st = a.ib.save();
        let mut e = crate::persist::Enc::default();
        IbSystem::encode_state(&st, &mut e);
        Ok(Checkpoint {
            identity: self.identity.clone(),
            step: s.step,
            t_ns: s.t_ns,
            state: e.buf,
            circulation: snap,
            pressures: s.pressures.clone(),
            flows: s.flows.clone(),
            books: self.books.clone(),
            policy: self.policy.clone(),
            csv_bytes: self.rows.csv.as_ref().map_or(0, CsvWriter::bytes),
            slice_csv_bytes: self.rows.slice_csv.as_ref().map_or(0, CsvWriter::bytes),
            rollback: None,
        })
    }

    /// Write a checkpoint of `s`: tables flushed, the recording made durable, the state taken,
    /// then the file replaced atomically; it carries the rollback snapshot when that is older.
    fn checkpoint<T: Real>(&mut self, a: &mut Assembly<T>, circ: &mut dyn Circulation, s: &Coupled) -> Result<()> {
        let Some(path) = self.ck_path.clone() else { return Ok(()) };
        self.rows.flush()?;
        circ.flush()?;
        let mut ck = self.take(a, circ, s, true)?;
        ck.books.wall_seconds = self.wall_before + self.wall0.elapsed().as_secs_f64();
        ck.books.loop_seconds = self.loop_before + self.loop0.elapsed().as_secs_f64();
        // The snapshot goes into the file by move and comes back after it: one copy of the 3D
        // state in memory is enough (`scene::budget` counts it once).
        let nested = self.snapshot.take_if(|r| r.ck.step != s.step);
        let files = nested.as_ref().map_or(0, |r| r.files);
        ck.rollback = nested.map(|r| Box::new(r.ck));
        let written = ck.write(&path);
        if let Some(r) = ck.rollback.take() {
            self.snapshot = Some(Rewind { ck: *r, files });
        }
        self.last_checkpoint = Instant::now();
        written
    }

    /// After the loop: the final checkpoint, unless it was written before a shortened last step.
    fn finish<T: Real>(&mut self, a: &mut Assembly<T>, circ: &mut dyn Circulation, s: &Coupled) -> Result<()> {
        if self.opts.checkpoint_every.is_some() {
            if !self.final_written {
                self.checkpoint(a, circ, s)?;
            }
            if let Some(f) = &self.ck_path {
                self.files.push(f.clone());
            }
        }
        Ok(())
    }

    /// The progress line on stderr, at most once a second and after the last step.
    fn progress(&mut self, s: &Coupled) {
        if !(self.opts.progress && (self.last_print.elapsed().as_secs_f64() > 1.0 || self.last)) {
            return;
        }
        self.last_print = Instant::now();
        let (t_ns, t_end_ns) = (s.t_ns, self.t_end_ns);
        let frac = t_ns as f64 / t_end_ns.max(1) as f64;
        let el = self.wall0.elapsed().as_secs_f64();
        // The ETA from this segment's rate (a resumed run started at t0).
        let seg = (t_ns - self.t0_ns) as f64 / (t_end_ns - self.t0_ns).max(1) as f64;
        let eta = if seg > 0.0 { el * (1.0 - seg) / seg } else { 0.0 };
        let w = 30usize;
        let done = ((frac * w as f64) as usize).min(w);
        let bar: String = "#".repeat(done) + &"-".repeat(w - done);
        let (p, q, i_lv, i_ao) = (&s.pressures, &s.flows, self.rows.i_lv, self.rows.i_ao);
        let mut e = std::io::stderr().lock();
        let _ = write!(
            e,
            "\r[{bar}] {:5.1}% t = {:.4} s / {:.4} s  step {}  Δt {:.3e} s  P_LV {:.1} P_Ao {:.1} mmHg  Q {:.1} ml/s  elapsed {:.0} s  ETA {:.0} s   ",
            100.0 * frac,
            t_ns as f64 * 1e-9,
            t_end_ns as f64 * 1e-9,
            s.step,
            self.step_ns as f64 * 1e-9,
            p[i_lv] / MMHG,
            p[i_ao] / MMHG,
            q[i_lv],
            el,
            eta
        );
        if self.last {
            let _ = writeln!(e);
        }
    }
}

impl<T: Real> crate::coupling::Control<Assembly<T>> for Run3d<'_> {
    fn next(&mut self, a: &mut Assembly<T>, circ: &mut dyn Circulation, s: &Coupled) -> std::result::Result<Option<i64>, Failed> {
        let (n, t_ns) = (s.step, s.t_ns);
        if n >= self.max_steps || t_ns >= self.t_end_ns {
            return Ok(None);
        }
        // The rollback snapshot every K steps.
        if n % self.settings.snapshot_every == 0 && self.snapshot.as_ref().is_none_or(|r| r.ck.step != n) {
            let w = Instant::now();
            // The old one goes first: at most one is held beside the copy being taken.
            drop(self.snapshot.take());
            let ck = self.take(a, circ, s, false)?;
            self.snapshot = Some(Rewind { ck, files: self.files.len() });
            self.policy.snapshots += 1;
            self.policy.snapshot_seconds += w.elapsed().as_secs_f64();
        }
        if let Some(change) = a.prescribed.as_mut() {
            change(t_ns, a.ib.model_mut())?;
        }
        if self.policy.reestimate_due(&self.settings, n) {
            if let Err(e) = self.policy.reestimate(&self.settings, &mut a.ib, n, t_ns) {
                return Err(with_policy_note(e, &self.policy, &self.settings, false).into());
            }
        }
        let step_ns = self.policy.step_ns(t_ns, self.t_end_ns);
        self.step_ns = step_ns;
        self.last = n + 1 >= self.max_steps || t_ns + step_ns >= self.t_end_ns;
        // A last step shortened to land on the end: the final checkpoint holds the state
        // before it, so a resume with more beats takes the full step an uninterrupted longer
        // run takes (and a resume of this run repeats the short one).
        if step_ns < self.policy.dt_ns && self.opts.checkpoint_every.is_some() {
            self.checkpoint(a, circ, s)?;
            self.final_written = true;
        }
        Ok(Some(step_ns))
    }

    fn tried(&mut self, rep: &crate::ib::IbStepReport) {
        self.books.times.add(&rep.times);
        self.books.pressure.add(rep);
    }

    fn exchanged(&mut self) {
        self.books.exchanges += 1;
    }

    fn accepted(&mut self, a: &mut Assembly<T>, circ: &mut dyn Circulation, s: &Coupled, st: &Stepped<crate::ib::IbStepReport>) -> std::result::Result<(), Failed> {
        let books = &mut self.books;
        books.tries += st.iterations as u64;
        if let Scheme::Implicit(_) = self.opts.coupling {
            books.max_tries = books.max_tries.max(st.iterations);
        }
        let rep = &st.report;
        books.max_u = books.max_u.max(rep.fluid.max_velocity);
        books.last_step = (rep.fluid.max_velocity, rep.fluid.poisson.iterations);
        let t1 = s.t_ns;
        books.beats.push(t1, s.flows[self.rows.i_lv]).map_err(Error::from)?;
        // Rows on their spacing only; the run's last state gets its rows after the loop, after
        // the final checkpoint (a resumed or extended run then continues the regular rows).
        let want_row = s.step % self.opts.every == 0;
        let want_metrics = !a.slices.is_empty() && s.step % self.opts.metrics_every == 0;
        let step = books.last_step;
        self.rows.emit(a, books, &s.pressures, &s.flows, step, t1, want_row, want_metrics)?;
        let dt_s = self.step_ns as f64 * 1e-9;
        if let (Some(o), Some(&tv)) = (self.out, self.vtk_left.last()) {
            if t1 as f64 * 1e-9 >= tv - 0.5 * dt_s {
                self.vtk_left.pop();
                let stem = o.join(format!("snapshot_t{:.4}", tv));
                self.files.extend(write_snapshot(a, &stem)?);
            }
        }
        self.policy.accepted(&self.settings);
        if let Some(every) = self.opts.checkpoint_every {
            if !self.last && self.last_checkpoint.elapsed().as_secs_f64() >= every {
                self.checkpoint(a, circ, s)?;
            }
        }
        self.progress(s);
        Ok(())
    }

    fn failed(&mut self, a: &mut Assembly<T>, circ: &mut dyn Circulation, s: &mut Coupled, step_ns: i64, e: Failed) -> std::result::Result<(), Failed> {
        let e = match e {
            Failed::Other(e) => return Err(Failed::Other(e)),
            Failed::Unstable(e) => e,
        };
        let why = dt_policy::short_reason(&e);
        let back = match self.snapshot.as_ref() {
            Some(r) => self.policy.rollback(&self.settings, &r.ck.policy, step_ns, s.t_ns, s.step + 1, r.ck.t_ns, r.ck.step, why.clone()).map(|new| (new, r)),
            None => None,
        };
        let Some((new, r)) = back else {
            let e = dump_failure(a, *e, self.out);
            return Err(with_policy_note(e, &self.policy, &self.settings, true).into());
        };
        eprintln!(
            "time step: instability at t = {:.6} s (step {}): {why}; back to t = {:.6} s (step {}), Δt {:.4e} → {:.4e} s (rollback {})",
            s.t_ns as f64 * 1e-9,
            s.step + 1,
            r.ck.t_ns as f64 * 1e-9,
            r.ck.step,
            step_ns as f64 * 1e-9,
            new as f64 * 1e-9,
            self.policy.rollbacks.len()
        );
        rewind(a, circ, &r.ck, &mut self.books, &mut self.rows, &mut s.pressures, &mut s.flows)?;
        self.files.truncate(r.files);
        (s.step, s.t_ns) = (r.ck.step, r.ck.t_ns);
        self.vtk_left = vtk_after(self.opts, s.t_ns, r.ck.policy.dt_ns, s.t_ns == 0);
        self.final_written = false;
        Ok(())
    }
}

/// Run the assembly coupled to `circ` (module doc); writes outputs under `out` if given.
pub fn run<T: Real>(a: &mut Assembly<T>, circ: &mut dyn Circulation, opts: &RunOptions, out: Option<&Path>) -> Result<FsiSummary> {
    run_from(a, circ, opts, out, None)
}

/// [`run`], continuing from `resume`, a checkpoint of this same run (`scene::checkpoint`): the
/// assembly must be freshly built and `circ` not yet initialised. Writes checkpoints to
/// `<out>/checkpoint.bin` when `opts.checkpoint_every` is set. Δt follows the time-step policy
/// (`scene::dt_policy`): re-estimated, rolled back and retried when the step's instability
/// detector fires, and shortened at the end so the run stops exactly at beats · period. The
/// steps are the coupling's ([`crate::coupling::drive`]); this run's [`Run3d`] observes them.
pub fn run_from<T: Real>(a: &mut Assembly<T>, circ: &mut dyn Circulation, opts: &RunOptions, out: Option<&Path>, resume: Option<Checkpoint>) -> Result<FsiSummary> {
    // A circulation started from an earlier run's state runs on that run's clock.
    let mut shifted;
    let circ: &mut dyn Circulation = match &opts.circulation_start {
        Some(start) => {
            shifted = crate::coupling::start::Shifted::new(circ, start)?;
            &mut shifted
        }
        None => circ,
    };
    let wall0 = Instant::now();
    let fingerprint = fingerprint(a);
    let mut mode = Vec::new();
    let chosen = choose_dt_keeping_mode(a, opts.dt, &mut mode)?;
    let (dt, dt_est, dt_cfl) = (chosen.dt, chosen.ib, chosen.cfl);
    if let Some(w) = fixed_dt_warning(opts.dt, dt_est) {
        eprintln!("{w}");
    }
    let setup_seconds = wall0.elapsed().as_secs_f64();
    let dt_ns = (dt * 1e9).round() as i64;
    if dt_ns < 1 {
        return Err(Error::Usage(format!("time step {dt:e} s is below 1 ns, the unit simulated time is counted in; give a larger time.dt")));
    }
    let (estimator, safety) = match opts.dt {
        DtChoice::Fixed(_) => (Estimator::Fixed, 1.0),
        DtChoice::Auto { safety, power: true, .. } => (Estimator::Power, safety),
        DtChoice::Auto { safety, power: false, .. } => (Estimator::Bound, safety),
    };
    let settings = PolicySettings::new(estimator, safety, dt_cfl, chosen.viscous, dt_ns, &opts.policy)?;
    let period_ns = (opts.period * 1e9).round() as i64;
    let t_end_ns = (opts.beats * opts.period * 1e9).round() as i64;
    let max_steps = opts.max_steps.unwrap_or(u64::MAX);
    let mut coupler = Coupler::new(circ, a, opts.coupling)?;
    let cports: Vec<PortInfo> = coupler.ports().to_vec();
    let i_lv = cports.iter().position(|p| p.kind == lpn::PortKind::Inlet).unwrap_or(0);
    let i_ao = cports.iter().position(|p| p.kind == lpn::PortKind::Outlet).unwrap_or(cports.len().saturating_sub(1));
    let identity = Identity {
        scene: a.name.clone(),
        precision: T::NAME.to_string(),
        grid: a.ib.fluid().grid().to_string(),
        dt_ns,
        period_ns,
        markers: a.ib.positions().len() as u64,
        coupling: opts.coupling.name().to_string(),
        model: match &opts.circulation_start {
            Some(start) => format!("{}, started from {}", circ.name(), start.describe()),
            None => circ.name().to_string(),
        },
        ports: cports.iter().map(|p| p.name.as_str()).collect::<Vec<_>>().join(","),
        every: opts.every,
        metrics_every: opts.metrics_every,
        policy: settings.describe(),
        fingerprint,
    };

    if let Some(o) = out {
        std::fs::create_dir_all(o).map_err(|e| out_err(o, e))?;
    }
    let mut cols: Vec<String> = vec!["t_s".into()];
    for p in &cports {
        cols.push(format!("p_{}_mmHg", p.name));
    }
    for p in &cports {
        cols.push(format!("q_{}_ml_s", p.name));
    }
    for (n, _) in &a.probes {
        cols.push(format!("{n}_mmHg"));
    }
    cols.push("gradient_mmHg".into());
    cols.push("q_valve_ring_ml_s".into());
    cols.push("max_u_cm_s".into());
    cols.push("cg_iterations".into());
    let excursions = Excursions::new(a.ib.model());
    for &st in &excursions.structures {
        cols.push(format!("excursion_{}_cm", a.ib.model().names()[st]));
    }
    for (st, _) in &excursions.fibres {
        cols.push(format!("shortest_fibre_{}", a.ib.model().names()[*st]));
    }
    let col_refs: Vec<&str> = cols.iter().map(String::as_str).collect();
    let mut slice_cols: Vec<String> = vec!["t_s".into()];
    for s in &a.slices {
        for q in ["flow_ml_s", "area_cm2", "normal_sq", "tangential_sq", "reverse_area_cm2"] {
            slice_cols.push(format!("{}:{q}", s.name.split(' ').next().unwrap_or("S")));
        }
        // The jet's side and the swirl where the vessel bends (metrics::slice::Jet).
        if s.greater_curvature.is_some() {
            for q in ["forward_flow_ml_s", "forward_moment_greater", "forward_moment_side", "swirl_1_s"] {
                slice_cols.push(format!("{}:{q}", s.name.split(' ').next().unwrap_or("S")));
            }
        }
    }
    let sc: Vec<&str> = slice_cols.iter().map(String::as_str).collect();
    let csv_path = out.map(|o| o.join("pressures_flows.csv"));
    let slice_path = out.filter(|_| !a.slices.is_empty()).map(|o| o.join("slice_integrals.csv"));
    let ck_path = out.map(|o| o.join(checkpoint::FILE));

    // `snapshot`: the state a rollback returns to (module doc of `scene::dt_policy`).
    let (mut state, books, policy, snapshot, csv, slice_csv) = match resume {
        None => {
            // A checkpoint left by an earlier run in this directory describes outputs that are
            // about to be overwritten: it must not be resumed into this run's tables.
            if let Some(f) = ck_path.as_ref().filter(|f| f.exists()) {
                std::fs::remove_file(f).map_err(|e| out_err(f, e))?;
            }
            let csv = csv_path.as_ref().map(|f| CsvWriter::create(f, &col_refs)).transpose()?;
            let slice_csv = slice_path.as_ref().map(|f| CsvWriter::create(f, &sc)).transpose()?;
            let p = circ.initialize(0)?;
            let names: Vec<String> = a.slices.iter().map(|s| s.name.clone()).collect();
            let mut books = Books::new(BeatAccumulator::new(period_ns)?, &names, excursions.structures.len());
            books.exchanges = 1;
            // The state at t = 0 opens the first beat (without it beat 1 never counts as complete).
            let q0 = a.ib.fluid().port_flows();
            let inlet = coupler.perm().get(i_lv).map_or(0.0, |&fi| q0[fi]);
            books.beats.push(0, inlet)?;
            let state = Coupled { step: 0, t_ns: 0, pressures: p, flows: vec![0.0; cports.len()] };
            (state, books, DtPolicy::new(dt_ns, dt_est, mode), None, csv, slice_csv)
        }
        Some(mut ck) => {
            let path = ck_path.clone().ok_or_else(|| Error::Usage("resuming a run needs its output directory".into()))?;
            ck.identity.check(&identity, &path)?;
            let at = |ck: &Checkpoint| format!("the checkpoint is at step {} (t = {:.6} s)", ck.step, ck.t_ns as f64 * 1e-9);
            if ck.step > max_steps {
                return Err(Error::Usage(format!("{}: {}, past this run's end at step {max_steps}; give --beats at least as large as the interrupted run's", path.display(), at(&ck))));
            }
            if ck.t_ns > t_end_ns {
                return Err(Error::Usage(format!("{}: {}, past this run's end at t = {:.6} s; give --beats at least as large as the interrupted run's", path.display(), at(&ck), t_end_ns as f64 * 1e-9)));
            }
            if ck.books.excursions.len() != excursions.structures.len() || ck.books.series.len() != a.slices.len() {
                return Err(Error::Output(format!("{}: its excursion or slice books do not fit this run", path.display())));
            }
            let mut st = a.ib.save();
            IbSystem::decode_state(&mut st, &mut crate::persist::Dec::new(&ck.state)).map_err(|m| Error::Output(format!("checkpoint {}: {m}", path.display())))?;
            a.ib.restore(&st)?;
            // A resumed recorder does not record this initialize; the restore it records.
            circ.initialize(0)?;
            circ.restore(&ck.circulation)?;
            // The snapshot a rollback returns to: the one the checkpoint carries, or the
            // checkpoint itself when it was taken at a snapshot.
            let back = match ck.rollback.take() {
                Some(r) => *r,
                None => ck.clone(),
            };
            let mut books = ck.books;
            books.exchanges += 1;
            books.resumed += 1;
            let csv = csv_path.as_ref().map(|f| CsvWriter::resume(f, &col_refs, ck.csv_bytes)).transpose()?;
            let slice_csv = slice_path.as_ref().map(|f| CsvWriter::resume(f, &sc, ck.slice_csv_bytes)).transpose()?;
            eprintln!("resumed from {} at step {} (t = {:.6} s)", path.display(), ck.step, ck.t_ns as f64 * 1e-9);
            let state = Coupled { step: ck.step, t_ns: ck.t_ns, pressures: ck.pressures, flows: ck.flows };
            (state, books, ck.policy, Some(Rewind { ck: back, files: 0 }), csv, slice_csv)
        }
    };
    let (n0, t0_ns) = (state.step, state.t_ns);
    let rows = Rows { csv, slice_csv, excursions, ubuf: Default::default(), pbuf: Vec::new(), i_lv, i_ao, plots: opts.plots };
    let mut ctl = Run3d {
        wall_before: books.wall_seconds,
        loop_before: books.loop_seconds,
        vtk_left: vtk_after(opts, t0_ns, policy.dt_ns, n0 == 0),
        opts,
        settings,
        identity,
        out,
        ck_path,
        rows,
        books,
        policy,
        snapshot,
        files: Vec::new(),
        final_written: false,
        last: false,
        step_ns: 0,
        max_steps,
        t0_ns,
        t_end_ns,
        wall0,
        loop0: Instant::now(),
        last_print: Instant::now(),
        last_checkpoint: Instant::now(),
    };
    crate::coupling::drive(circ, a, &mut coupler, &mut state, &mut ctl).map_err(Failed::into_error)?;
    ctl.finish(a, circ, &state)?;
    let Run3d { settings, mut rows, mut books, policy, mut files, wall_before, loop_before, loop0, .. } = ctl;
    let (n, t_ns) = (state.step, state.t_ns);
    let (p, flows_c) = (&state.pressures, &state.flows);
    let steps_total = n;
    let t_last = t_ns;
    let step = books.last_step;
    rows.emit(a, &mut books, &p, &flows_c, step, t_last, steps_total % opts.every != 0, !a.slices.is_empty() && steps_total % opts.metrics_every != 0)?;
    let loop_seconds = loop_before + loop0.elapsed().as_secs_f64();
    rows.flush()?;
    for c in [rows.csv.as_ref(), rows.slice_csv.as_ref()].into_iter().flatten() {
        files.push(c.path().to_path_buf());
    }
    let end = super::summary::RunEnd {
        chosen,
        settings,
        policy,
        books,
        excursions: rows.excursions,
        files,
        steps: n,
        t_last_ns: t_ns,
        wall_seconds: wall_before + wall0.elapsed().as_secs_f64(),
        loop_seconds,
        setup_seconds,
    };
    super::summary::summarize(a, opts, out, end)
}

// ---------------------------------------------------------------------------------------------
// The scene-file sections shared by the 3D kinds.
