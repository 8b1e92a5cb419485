//! # Checkpoints: stop a 3D run and resume it bitwise
//!
//! A run at Δx = 0.1 cm takes hours. `cusp run` writes `<out>/checkpoint.bin` every
//! `--checkpoint-every` seconds of wall time (default 600) and once more when the run ends, and
//! `cusp run … --resume` continues from it: after a crash, a killed job or a batch job's time
//! limit, or to add beats to a finished run (`--resume --beats 2`). The resumed run writes exactly
//! what the uninterrupted run would have written (tests/scene_fsi.rs checks this byte for byte
//! on the CSV tables and by replay on the recording).
//!
//! ## What a checkpoint holds
//! - the 3D state (velocity, advection history, pressure and pⁿ⁻¹, patch pressures, time, step
//!   count, previous Δt, marker positions: `IbSystem::encode_state`);
//! - the circulation's [`Snapshot`] (restored over the same transport: in process, or a fresh
//!   `cusp lpn serve` over Zenoh) and the pressures and flows of the last exchange;
//! - the run's books ([`Books`]): beat volumes, the history behind the summary and plots, the
//!   slice integrals, maxima, timings, coupling tries, and how many exchanges the recording held;
//! - how many bytes each CSV table had, so rows written after the checkpoint are dropped;
//! - the simulated time (Δt varies, `scene::dt_policy`), the time-step policy's state, and the
//!   in-memory snapshot the policy would roll back to when it is older than the checkpoint, so
//!   a resumed run rolls back exactly where the uninterrupted run would.
//!
//! Floats are stored as their bits ([`crate::persist`]); the file ends with an FNV-1a checksum
//! and is written to a temporary name and renamed, so a crash while writing leaves the previous
//! checkpoint intact.
//!
//! ## What must match
//! A checkpoint resumes only the run it was taken from: the same scene name, precision, grid,
//! starting Δt (integer ns) and time-step policy settings, period, marker count, coupling scheme, circulation model and ports, output
//! spacing (`every`, `metrics_every`), and a fingerprint of the structures, the IB and fluid
//! parameters and the initial marker positions. Any difference is an error that names the
//! field and both values. The number of beats, VTK times, plots and the checkpoint interval may
//! change.

use crate::error::{Error, Result};
use crate::ib::IbTimes;
use crate::metrics::{BeatAccumulator, SliceImage, SliceIntegrals, SliceSeries};
use crate::persist::{fnv1a, Dec, Enc, FNV_OFFSET};
use crate::scene::dt_policy::DtPolicy;
use lpn::Snapshot;
use std::path::Path;

/// The checkpoint's file name in the output directory.
pub const FILE: &str = "checkpoint.bin";
const MAGIC: &[u8; 8] = b"CUSPCKPT";
/// 2: Δt varies within a run (`scene::dt_policy`): a checkpoint carries the simulated time, the
/// policy's state and the snapshot a rollback would return to. Version 1 (one Δt per run) is
/// refused with the reason: its run cannot be continued under the policy bit for bit.
const VERSION: u64 = 2;

/// What identifies the run a checkpoint belongs to (module doc, "What must match").
#[derive(Debug, Clone, PartialEq)]
pub struct Identity {
    pub scene: String,
    pub precision: String,
    pub grid: String,
    pub dt_ns: i64,
    pub period_ns: i64,
    pub markers: u64,
    pub coupling: String,
    pub model: String,
    pub ports: String,
    pub every: u64,
    pub metrics_every: u64,
    /// The time-step policy's settings (`scene::dt_policy::PolicySettings::describe`).
    pub policy: String,
    /// FNV-1a of the force model, the IB and fluid parameters, the penalties and the initial
    /// marker positions.
    pub fingerprint: u64,
}

impl Identity {
    fn encode(&self, e: &mut Enc) {
        for s in [&self.scene, &self.precision, &self.grid] {
            e.str(s);
        }
        e.i64(self.dt_ns);
        e.i64(self.period_ns);
        e.u64(self.markers);
        for s in [&self.coupling, &self.model, &self.ports] {
            e.str(s);
        }
        e.u64(self.every);
        e.u64(self.metrics_every);
        e.str(&self.policy);
        e.u64(self.fingerprint);
    }

    fn decode(d: &mut Dec) -> std::result::Result<Identity, String> {
        Ok(Identity {
            scene: d.str("scene")?,
            precision: d.str("precision")?,
            grid: d.str("grid")?,
            dt_ns: d.i64("dt")?,
            period_ns: d.i64("period")?,
            markers: d.u64("markers")?,
            coupling: d.str("coupling")?,
            model: d.str("circulation model")?,
            ports: d.str("ports")?,
            every: d.u64("every")?,
            metrics_every: d.u64("metrics_every")?,
            policy: d.str("time-step policy")?,
            fingerprint: d.u64("fingerprint")?,
        })
    }

    /// Ok if `self` (from the file) is `this` run; otherwise an error naming the first field
    /// that differs, with both values.
    pub fn check(&self, this: &Identity, path: &Path) -> Result<()> {
        let ns = |v: i64| format!("{:.6e} s ({v} ns)", v as f64 * 1e-9);
        let fields: [(&str, String, String); 12] = [
            ("scene", self.scene.clone(), this.scene.clone()),
            ("precision", self.precision.clone(), this.precision.clone()),
            ("grid", self.grid.clone(), this.grid.clone()),
            // The Δt the run started with (it varies later; what it varies by is the policy's).
            ("time step", ns(self.dt_ns), ns(this.dt_ns)),
            ("period", ns(self.period_ns), ns(this.period_ns)),
            ("marker count", self.markers.to_string(), this.markers.to_string()),
            ("coupling", self.coupling.clone(), this.coupling.clone()),
            ("circulation model", self.model.clone(), this.model.clone()),
            ("circulation ports", self.ports.clone(), this.ports.clone()),
            ("CSV row spacing (output.every)", self.every.to_string(), this.every.to_string()),
            ("slice spacing (output.metrics_every)", self.metrics_every.to_string(), this.metrics_every.to_string()),
            ("time-step policy", self.policy.clone(), this.policy.clone()),
        ];
        for (what, theirs, ours) in fields {
            if theirs != ours {
                return Err(Error::Usage(format!("{} is not a checkpoint of this run: its {what} is {theirs}, this run's is {ours}", path.display())));
            }
        }
        if self.fingerprint != this.fingerprint {
            return Err(Error::Usage(format!(
                "{} is not a checkpoint of this run: the structures, the IB or fluid parameters or the initial marker positions differ (fingerprint {:016x}, this run {:016x}); resume with the scene file and `--set` options the run started with",
                path.display(),
                self.fingerprint,
                this.fingerprint
            )));
        }
        Ok(())
    }
}

/// The pressure solves of a run, summed step by step (every implicit-coupling try counts).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PressureTally {
    pub seconds: f64,
    pub iterations: u64,
    pub max_iterations: usize,
    /// max|∇·u|·Δt (dimensionless).
    pub max_divergence: f64,
}

impl PressureTally {
    pub fn add(&mut self, rep: &crate::ib::IbStepReport) {
        self.seconds += rep.fluid.times.poisson;
        self.iterations += rep.fluid.poisson.iterations as u64;
        self.max_iterations = self.max_iterations.max(rep.fluid.poisson.iterations);
        // StepReport::max_divergence is max|∇·u| in 1/s; times Δt it is the relative volume a
        // cell gains or loses in the step.
        self.max_divergence = self.max_divergence.max(rep.fluid.max_divergence * rep.fluid.dt);
    }
}

/// Everything a 3D run accumulates for its summary, tables and plots.
#[derive(Debug, Clone, PartialEq)]
pub struct Books {
    /// ∫Q dt per beat of the inlet flow, fed every step.
    pub beats: BeatAccumulator,
    /// Per CSV row: (t, p_lv, p_ao, q_in, q_out, probe_lv, probe_ao, q_ring).
    pub hist: Vec<[f64; 8]>,
    /// Raw slice integrals per slice.
    pub series: Vec<SliceSeries>,
    pub max_u: f64,
    /// The last step's largest speed and CG iterations (for the run's end-of-run row).
    pub last_step: (f64, usize),
    /// Largest inlet flow at a CSV row, and when (ns).
    pub peak_flow: (f64, i64),
    /// The velocity slice at that time (for the plot).
    pub peak_image: Option<SliceImage>,
    /// Largest target excursion so far per structure with targets, and its local point.
    pub excursions: Vec<(f64, usize)>,
    /// 3D steps taken (implicit coupling: every try) and the most tries in one step.
    pub tries: u64,
    pub max_tries: usize,
    pub times: IbTimes,
    pub pressure: PressureTally,
    /// Calls made to the circulation (each one exchange of a recording).
    pub exchanges: u64,
    /// Wall and stepping seconds of the run's earlier segments.
    pub wall_seconds: f64,
    pub loop_seconds: f64,
    /// Segments before this one (0: not resumed).
    pub resumed: u64,
}

impl Books {
    pub fn new(beats: BeatAccumulator, slices: &[String], structures_with_targets: usize) -> Books {
        Books {
            beats,
            hist: Vec::new(),
            series: slices.iter().map(|s| SliceSeries::new(s)).collect(),
            max_u: 0.0,
            last_step: (0.0, 0),
            peak_flow: (f64::NEG_INFINITY, 0),
            peak_image: None,
            excursions: vec![(0.0, 0); structures_with_targets],
            tries: 0,
            max_tries: 1,
            times: IbTimes::default(),
            pressure: PressureTally::default(),
            exchanges: 0,
            wall_seconds: 0.0,
            loop_seconds: 0.0,
            resumed: 0,
        }
    }

    fn encode(&self, e: &mut Enc) {
        self.beats.encode(e);
        e.u64(self.hist.len() as u64);
        for r in &self.hist {
            r.iter().for_each(|v| e.f64(*v));
        }
        e.u64(self.series.len() as u64);
        for s in &self.series {
            e.str(&s.name);
            e.u64(s.records.len() as u64);
            for r in &s.records {
                e.i64(r.t_ns);
                for v in [r.area, r.flow, r.normal_sq, r.tangential_sq, r.reverse_area] {
                    e.f64(v);
                }
            }
        }
        e.f64(self.max_u);
        e.f64(self.last_step.0);
        e.u64(self.last_step.1 as u64);
        e.f64(self.peak_flow.0);
        e.i64(self.peak_flow.1);
        e.bool(self.peak_image.is_some());
        if let Some(im) = &self.peak_image {
            e.u64(im.nx as u64);
            e.u64(im.ny as u64);
            e.f64s(&im.values);
            e.f64s(&im.extent);
        }
        e.u64(self.excursions.len() as u64);
        for &(x, p) in &self.excursions {
            e.f64(x);
            e.u64(p as u64);
        }
        e.u64(self.tries);
        e.u64(self.max_tries as u64);
        let t = &self.times;
        e.f64s(&[t.stencils, t.interpolate, t.forces, t.spread, t.fluid, t.update]);
        let p = &self.pressure;
        e.f64(p.seconds);
        e.u64(p.iterations);
        e.u64(p.max_iterations as u64);
        e.f64(p.max_divergence);
        e.u64(self.exchanges);
        e.f64(self.wall_seconds);
        e.f64(self.loop_seconds);
        e.u64(self.resumed);
    }

    fn decode(d: &mut Dec) -> std::result::Result<Books, String> {
        let beats = BeatAccumulator::decode(d)?;
        let n = d.len("history rows", 64)?;
        let mut hist = Vec::with_capacity(n);
        for _ in 0..n {
            let mut r = [0.0; 8];
            for v in r.iter_mut() {
                *v = d.f64("history row")?;
            }
            hist.push(r);
        }
        let ns = d.len("slices", 16)?;
        let mut series = Vec::with_capacity(ns);
        for _ in 0..ns {
            let name = d.str("slice name")?;
            let nr = d.len("slice records", 48)?;
            let mut records = Vec::with_capacity(nr);
            for _ in 0..nr {
                let t_ns = d.i64("slice time")?;
                let v = [d.f64("slice area")?, d.f64("slice flow")?, d.f64("slice normal")?, d.f64("slice tangential")?, d.f64("slice reverse area")?];
                records.push(SliceIntegrals { t_ns, area: v[0], flow: v[1], normal_sq: v[2], tangential_sq: v[3], reverse_area: v[4] });
            }
            series.push(SliceSeries { name, records });
        }
        let max_u = d.f64("max |u|")?;
        let last_step = (d.f64("last step's max |u|")?, d.u64("last step's CG iterations")? as usize);
        let peak_flow = (d.f64("peak flow")?, d.i64("peak flow time")?);
        let peak_image = if d.bool("peak image present")? {
            let (nx, ny) = (d.u64("image nx")? as usize, d.u64("image ny")? as usize);
            let values = d.f64s("image values")?;
            let ext = d.f64s("image extent")?;
            let extent: [f64; 4] = ext[..].try_into().map_err(|_| format!("image extent has {} values, expected 4", ext.len()))?;
            if values.len() != nx * ny {
                return Err(format!("image of {nx}×{ny} holds {} values", values.len()));
            }
            Some(SliceImage { nx, ny, values, extent })
        } else {
            None
        };
        let ne = d.len("excursions", 16)?;
        let mut excursions = Vec::with_capacity(ne);
        for _ in 0..ne {
            excursions.push((d.f64("excursion")?, d.u64("excursion point")? as usize));
        }
        let tries = d.u64("coupling tries")?;
        let max_tries = d.u64("most tries")? as usize;
        let t = d.f64s("phase times")?;
        let [stencils, interpolate, forces, spread, fluid, update] = t[..] else {
            return Err(format!("{} phase times, expected 6", t.len()));
        };
        let times = IbTimes { stencils, interpolate, forces, spread, fluid, update };
        let pressure = PressureTally { seconds: d.f64("pressure seconds")?, iterations: d.u64("CG iterations")?, max_iterations: d.u64("most CG iterations")? as usize, max_divergence: d.f64("max divergence")? };
        Ok(Books {
            beats,
            hist,
            series,
            max_u,
            last_step,
            peak_flow,
            peak_image,
            excursions,
            tries,
            max_tries,
            times,
            pressure,
            exchanges: d.u64("exchanges")?,
            wall_seconds: d.f64("wall seconds")?,
            loop_seconds: d.f64("loop seconds")?,
            resumed: d.u64("segments")?,
        })
    }
}

/// A run stopped after `step` steps (module doc); also the in-memory snapshot a rollback of
/// the time-step policy returns to (`scene::dt_policy`), the same description of a run's state.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    pub identity: Identity,
    pub step: u64,
    /// Simulated time after `step` steps (ns): Δt varies, so it is not step · Δt.
    pub t_ns: i64,
    /// `IbSystem::encode_state` of the 3D state after `step` steps.
    pub state: Vec<u8>,
    /// The circulation's snapshot; empty (no model name, no values) for the state at t = 0,
    /// which a rollback reaches by initialising the circulation again (a snapshot there would
    /// be one more exchange in every run's recording).
    pub circulation: Snapshot,
    /// The pressures for the next step and the flows of the last one, in circulation port order.
    pub pressures: Vec<f64>,
    pub flows: Vec<f64>,
    pub books: Books,
    /// The time-step policy's state after `step` steps.
    pub policy: DtPolicy,
    /// Lengths of `pressures_flows.csv` and `slice_integrals.csv` (0: not written).
    pub csv_bytes: u64,
    pub slice_csv_bytes: u64,
    /// The snapshot the policy would roll back to, when it is older than this state (a
    /// checkpoint file only; a snapshot has none): a resumed run then rolls back where the
    /// uninterrupted one would.
    pub rollback: Option<Box<Checkpoint>>,
}

impl Checkpoint {
    /// Everything of a state but its identity and its 3D state.
    fn encode_fields(&self, e: &mut Enc) {
        e.u64(self.step);
        e.i64(self.t_ns);
        e.bytes(&self.circulation.to_bytes());
        e.f64s(&self.pressures);
        e.f64s(&self.flows);
        e.u64(self.csv_bytes);
        e.u64(self.slice_csv_bytes);
        self.books.encode(e);
        self.policy.encode(e);
    }

    fn decode_fields(d: &mut Dec, identity: Identity) -> std::result::Result<Checkpoint, String> {
        let step = d.u64("step")?;
        let t_ns = d.i64("simulated time")?;
        let circulation = Snapshot::from_bytes(&d.bytes("circulation snapshot")?).map_err(|e| e.to_string())?;
        let pressures = d.f64s("pressures")?;
        let flows = d.f64s("flows")?;
        let csv_bytes = d.u64("CSV length")?;
        let slice_csv_bytes = d.u64("slice CSV length")?;
        let books = Books::decode(d)?;
        let policy = DtPolicy::decode(d)?;
        Ok(Checkpoint { identity, step, t_ns, state: Vec::new(), circulation, pressures, flows, books, policy, csv_bytes, slice_csv_bytes, rollback: None })
    }

    /// Everything before the 3D state, with the state's length: the state itself follows in the
    /// file, then [`Self::encode_tail`], then the checksum of all (so the state is never copied
    /// into a second buffer).
    fn encode_head(&self) -> Vec<u8> {
        let mut e = Enc::default();
        e.buf.extend_from_slice(MAGIC);
        e.u64(VERSION);
        self.identity.encode(&mut e);
        self.encode_fields(&mut e);
        e.u64(self.state.len() as u64);
        e.buf
    }

    /// The rollback snapshot after the state: present flag, its fields and its 3D state.
    fn encode_tail(&self) -> Vec<u8> {
        let mut e = Enc::default();
        e.bool(self.rollback.is_some());
        if let Some(r) = &self.rollback {
            r.encode_fields(&mut e);
            e.bytes(&r.state);
        }
        e.buf
    }

    /// The whole file as one buffer, written field by field on its own (not through
    /// [`Self::encode_head`]): the reference the streamed [`Self::write`] is checked against.
    #[cfg(test)]
    fn encode(&self) -> Vec<u8> {
        let mut e = Enc::default();
        e.buf.extend_from_slice(MAGIC);
        e.u64(VERSION);
        self.identity.encode(&mut e);
        self.encode_fields(&mut e);
        e.bytes(&self.state);
        e.bool(self.rollback.is_some());
        if let Some(r) = &self.rollback {
            r.encode_fields(&mut e);
            e.bytes(&r.state);
        }
        let sum = fnv1a(FNV_OFFSET, &e.buf);
        e.u64(sum);
        e.buf
    }

    fn decode(bytes: &[u8]) -> std::result::Result<Checkpoint, String> {
        if bytes.len() < MAGIC.len() + 16 || &bytes[..MAGIC.len()] != MAGIC {
            return Err("not a cusp checkpoint (no CUSPCKPT header)".into());
        }
        let (body, tail) = bytes.split_at(bytes.len() - 8);
        let stored = u64::from_le_bytes(tail.try_into().expect("8 bytes"));
        let mut d = Dec::new(&body[MAGIC.len()..]);
        let version = d.u64("version")?;
        if version == 1 {
            return Err(format!(
                "checkpoint format version 1, written when a run kept one Δt from start to end: it holds neither the simulated time nor the time-step policy's state, so this cusp (format version {VERSION}, Δt varying within a run) cannot continue it bit for bit; start the run again without --resume, or finish it with the cusp that wrote it"
            ));
        }
        if version != VERSION {
            return Err(format!("checkpoint format version {version}; this cusp reads version {VERSION}"));
        }
        if fnv1a(FNV_OFFSET, body) != stored {
            return Err("checksum mismatch: the file is damaged or was cut short".into());
        }
        let identity = Identity::decode(&mut d)?;
        let mut ck = Checkpoint::decode_fields(&mut d, identity.clone())?;
        ck.state = d.bytes("3D state")?;
        if d.bool("rollback snapshot present")? {
            let mut r = Checkpoint::decode_fields(&mut d, identity)?;
            r.state = d.bytes("rollback snapshot's 3D state")?;
            ck.rollback = Some(Box::new(r));
        }
        if d.remaining() != 0 {
            return Err(format!("{} unexpected bytes after the rollback snapshot", d.remaining()));
        }
        Ok(ck)
    }

    /// Write to `path` atomically (a temporary file, synced, then renamed).
    pub fn write(&self, path: &Path) -> Result<()> {
        use std::io::Write as _;
        let tmp = path.with_extension("bin.tmp");
        let head = self.encode_head();
        let tail = self.encode_tail();
        let sum = fnv1a(fnv1a(fnv1a(FNV_OFFSET, &head), &self.state), &tail);
        let mut f = std::fs::File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
        f.write_all(&head)
            .and_then(|_| f.write_all(&self.state))
            .and_then(|_| f.write_all(&tail))
            .and_then(|_| f.write_all(&sum.to_le_bytes()))
            .and_then(|_| f.sync_all())
            .map_err(|e| Error::io(&tmp, e))?;
        std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
    }

    pub fn read(path: &Path) -> Result<Checkpoint> {
        let bytes = std::fs::read(path).map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => Error::Usage(format!("--resume: no checkpoint at {} (a run writes one every --checkpoint-every seconds and at its end)", path.display())),
            _ => Error::io(path, e),
        })?;
        Checkpoint::decode(&bytes).map_err(|m| Error::Output(format!("checkpoint {}: {m}", path.display())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Checkpoint {
        let mut beats = BeatAccumulator::new(800_000_000).unwrap();
        beats.push(0, 1.0).unwrap();
        beats.push(10, -2.0).unwrap();
        let mut books = Books::new(beats, &["S1 annulus".into()], 2);
        books.hist.push([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, f64::NAN]);
        books.series[0].records.push(SliceIntegrals { t_ns: 10, area: 1.5, flow: -0.25, normal_sq: 3.0, tangential_sq: 0.5, reverse_area: 0.125 });
        books.peak_image = Some(SliceImage { nx: 2, ny: 1, values: vec![0.5, -0.5], extent: [0.0, 1.0, 0.0, 2.0] });
        books.excursions[1] = (1e-3, 17);
        books.last_step = (250.0, 4);
        (books.tries, books.max_tries, books.exchanges, books.resumed) = (9, 3, 12, 1);
        books.times.fluid = 0.75;
        books.pressure = PressureTally { seconds: 0.5, iterations: 40, max_iterations: 6, max_divergence: 1e-9 };
        let identity = Identity {
            scene: "aorta-tricuspid".into(),
            precision: "f64".into(),
            grid: "8×8×8".into(),
            dt_ns: 18_380,
            period_ns: 800_000_000,
            markers: 3,
            coupling: "explicit".into(),
            model: "rcr".into(),
            ports: "lv,aorta".into(),
            every: 10,
            metrics_every: 50,
            policy: "Bound safety 0.5 floor 1148 ns".into(),
            fingerprint: 0xfeed,
        };
        let circulation = Snapshot { model: "rcr".into(), t_ns: 10, step: 1, values: vec![0.1, 0.2] };
        let mut policy = DtPolicy::new(18_380, 3.7e-5, vec![[0.5, 0.25, -0.125]]);
        policy.dt_ns = 9_190;
        let back = Checkpoint { identity: identity.clone(), step: 5, t_ns: 91_900, state: vec![9, 8], circulation: circulation.clone(), pressures: vec![1.0], flows: vec![2.0], books: books.clone(), policy: policy.clone(), csv_bytes: 50, slice_csv_bytes: 0, rollback: None };
        Checkpoint { identity, step: 7, t_ns: 110_280, state: vec![1, 2, 3], circulation, pressures: vec![1e5, 9e4], flows: vec![-3.0, 3.0], books, policy, csv_bytes: 99, slice_csv_bytes: 0, rollback: Some(Box::new(back)) }
    }

    #[test]
    fn a_checkpoint_reads_back_bitwise_and_damage_is_an_error() {
        let c = sample();
        let bytes = c.encode();
        let back = Checkpoint::decode(&bytes).unwrap();
        // NaN ≠ NaN: compare the NaN-carrying row by bits, the rest by value.
        assert_eq!(back.books.hist[0].map(f64::to_bits), c.books.hist[0].map(f64::to_bits));
        let strip = |mut k: Checkpoint| {
            k.books.hist.clear();
            if let Some(r) = k.rollback.as_mut() {
                r.books.hist.clear();
            }
            k
        };
        assert_eq!(strip(back), strip(c.clone()));
        // One flipped bit anywhere, a cut, or a foreign file: refused with a reason.
        for at in [9, bytes.len() / 2, bytes.len() - 9] {
            let mut bad = bytes.clone();
            bad[at] ^= 0x10;
            let e = Checkpoint::decode(&bad).unwrap_err();
            assert!(e.contains("checksum") || e.contains("version"), "byte {at}: {e}");
        }
        assert!(Checkpoint::decode(&bytes[..bytes.len() - 100]).unwrap_err().contains("checksum"));
        assert!(Checkpoint::decode(b"PK\x03\x04 not a checkpoint at all").unwrap_err().contains("CUSPCKPT"));
        // A version-1 file (one Δt per run) is refused with why, not misread.
        let mut v1 = bytes.clone();
        v1[MAGIC.len()..MAGIC.len() + 8].copy_from_slice(&1u64.to_le_bytes());
        let e = Checkpoint::decode(&v1).unwrap_err();
        assert!(e.contains("version 1") && e.contains("time-step policy") && e.contains("without --resume"), "{e}");
        // The file is written in pieces (head, state, checksum) without a second copy of the
        // state: byte for byte the one-buffer encoding, and it reads back.
        let dir = std::env::temp_dir().join(format!("cusp-ck-stream-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("checkpoint.bin");
        c.write(&path).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), bytes);
        assert_eq!(Checkpoint::read(&path).unwrap().state, c.state);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_checkpoint_of_another_run_names_the_field_that_differs() {
        let c = sample().identity;
        let p = Path::new("out/x/checkpoint.bin");
        c.check(&c.clone(), p).unwrap();
        let e = c.check(&Identity { dt_ns: 9_190, ..c.clone() }, p).unwrap_err().to_string();
        assert!(e.contains("its time step is 1.838000e-5 s (18380 ns), this run's is 9.190000e-6 s (9190 ns)"), "{e}");
        let e = c.check(&Identity { policy: "Power safety 0.5".into(), ..c.clone() }, p).unwrap_err().to_string();
        assert!(e.contains("its time-step policy is Bound safety 0.5 floor 1148 ns, this run's is Power safety 0.5"), "{e}");
        let e = c.check(&Identity { grid: "16×16×16".into(), ..c.clone() }, p).unwrap_err().to_string();
        assert!(e.contains("its grid is 8×8×8, this run's is 16×16×16"), "{e}");
        let e = c.check(&Identity { fingerprint: 1, ..c.clone() }, p).unwrap_err().to_string();
        assert!(e.contains("structures") && e.contains("--set"), "{e}");
    }
}
