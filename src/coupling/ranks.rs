//! The coupling of an N-rank run: the circulation on rank 0, every rank stepping its part.
//!
//! The one coupling loop ([`super::scheme::drive`]) runs on rank 0 with a [`Leader`] as its
//! domain. Every call the loop makes of its domain — step with these pressures, save, restore —
//! the leader broadcasts to the other ranks before making it on its own part; the other ranks
//! sit in [`follow`] and make the same call on theirs. A step's port flows are the sum over
//! ranks of each part's flows, added in rank order (the same bits on every run with the same
//! ranks; a one-process run sums the same terms in another order, so the two agree to
//! round-off). A rank whose part fails says so in the same reduction, and the leader's step
//! fails with an error naming the rank, so the loop's own rollback or stop applies to all of
//! them; at the end the leader broadcasts a stop.
//!
//! Snapshots stay where they are taken: a save gives every rank a numbered copy of its part,
//! and a restore names the number.

use super::scheme::Domain;
use crate::error::Error;
use crate::parallel::Comm;
use lpn::PortInfo;
use std::collections::HashMap;

const STEP: f64 = 1.0;
const SAVE: f64 = 2.0;
const RESTORE: f64 = 3.0;
const STOP: f64 = 4.0;

/// Rank 0's domain in an N-rank run (module doc). `D::Fail` must carry a coupling error
/// (`From<Error>`), which the 3D side's does.
pub struct Leader<'c, D: Domain> {
    comm: &'c dyn Comm,
    part: D,
    ports: Vec<PortInfo>,
    command: Vec<f64>,
    /// This rank's flows and failure flag, and the ranks' rows of them (reused every step).
    mine: Vec<f64>,
    gathered: Vec<f64>,
    next_id: u64,
}

/// A numbered snapshot: this rank's copy; the other ranks keep theirs under the number.
pub struct Snapshot<S> {
    id: u64,
    local: S,
}

impl<'c, D: Domain> Leader<'c, D> {
    pub fn new(comm: &'c dyn Comm, part: D) -> Leader<'c, D> {
        let ports = part.ports().to_vec();
        let n = ports.len();
        Leader { comm, part, ports, command: vec![0.0; 4 + n], mine: vec![0.0; n + 1], gathered: Vec::new(), next_id: 0 }
    }

    pub fn part(&self) -> &D {
        &self.part
    }

    /// Tells the other ranks that the run is over (they return from [`follow`]).
    pub fn stop(&mut self) {
        self.command.fill(0.0);
        self.command[0] = STOP;
        self.comm.broadcast(&mut self.command);
    }

    fn send(&mut self, op: f64, a: f64, b: f64, p: &[f64]) {
        self.command[0] = op;
        self.command[1] = a;
        self.command[2] = b;
        self.command[3] = 0.0;
        self.command[4..].fill(0.0);
        self.command[4..4 + p.len()].copy_from_slice(p);
        self.comm.broadcast(&mut self.command);
    }
}

/// Each rank's flows and failure flag placed in its row of a size × (ports + 1) table of zeros,
/// summed over ranks; returns the rows' flows added in rank order, or the first failed rank.
/// `mine` carries this rank's flows and one more entry, set here to the failure flag.
fn gather_flows(comm: &dyn Comm, mine: &mut [f64], failed: bool, table: &mut Vec<f64>, flows: &mut [f64]) -> Result<(), usize> {
    let w = mine.len();
    mine[w - 1] = if failed { 1.0 } else { 0.0 };
    crate::parallel::gather_rows(comm, mine, table);
    let mine = &mine[..w - 1];
    if let Some(r) = (0..comm.size()).find(|r| table[r * w + w - 1] != 0.0) {
        return Err(r);
    }
    flows.fill(0.0);
    for r in 0..comm.size() {
        for (f, v) in flows.iter_mut().zip(&table[r * w..r * w + mine.len()]) {
            *f += v;
        }
    }
    Ok(())
}

impl<D: Domain> Domain for Leader<'_, D> {
    type State = Snapshot<D::State>;
    type Report = D::Report;
    type Fail = D::Fail;

    fn ports(&self) -> &[PortInfo] {
        &self.ports
    }

    fn step(&mut self, t_ns: i64, dt_ns: i64, pressures: &[f64], flows: &mut [f64]) -> Result<D::Report, D::Fail> {
        self.send(STEP, t_ns as f64, dt_ns as f64, pressures);
        let n = flows.len();
        let result = self.part.step(t_ns, dt_ns, pressures, &mut self.mine[..n]);
        match gather_flows(self.comm, &mut self.mine, result.is_err(), &mut self.gathered, flows) {
            Ok(()) => result,
            Err(0) => result,
            Err(r) => Err(Error::Coupling(format!("rank {r} of {} failed its step at t = {:.6} s", self.comm.size(), t_ns as f64 * 1e-9)).into()),
        }
    }

    fn save(&mut self) -> Self::State {
        let id = self.next_id;
        self.next_id += 1;
        self.send(SAVE, id as f64, 0.0, &[]);
        Snapshot { id, local: self.part.save() }
    }

    fn save_into(&mut self, state: &mut Self::State) -> Result<(), D::Fail> {
        self.send(SAVE, state.id as f64, 0.0, &[]);
        self.part.save_into(&mut state.local)
    }

    fn restore(&mut self, state: &Self::State) -> Result<(), D::Fail> {
        self.send(RESTORE, state.id as f64, 0.0, &[]);
        self.part.restore(&state.local)
    }
}

/// A rank other than 0: makes the leader's calls on `part` until the leader stops (module doc).
/// A failed step is reported to the leader and the rank goes on following (the leader rolls
/// back or stops); an error here is one this rank cannot go on from (a restore of a snapshot it
/// never took, which would be a bug), and the caller should abort the job with it.
pub fn follow<D: Domain>(comm: &dyn Comm, part: &mut D) -> Result<(), Error> {
    let n = part.ports().len();
    let mut command = vec![0.0; 4 + n];
    let mut table = Vec::new();
    let mut mine = vec![0.0; n + 1];
    let mut flows = vec![0.0; n];
    let mut saved: HashMap<u64, D::State> = HashMap::new();
    loop {
        comm.broadcast(&mut command);
        match command[0] {
            STEP => {
                let ok = part.step(command[1] as i64, command[2] as i64, &command[4..4 + n], &mut mine[..n]).is_ok();
                let _ = gather_flows(comm, &mut mine, !ok, &mut table, &mut flows);
            }
            SAVE => {
                let id = command[1] as u64;
                match saved.get_mut(&id) {
                    Some(s) => part.save_into(s).map_err(|_| Error::Coupling(format!("rank {}: saving snapshot {id} failed", comm.rank())))?,
                    None => {
                        let s = part.save();
                        saved.insert(id, s);
                    }
                }
            }
            RESTORE => {
                let id = command[1] as u64;
                let s = saved.get(&id).ok_or_else(|| Error::Coupling(format!("rank {}: the leader restores snapshot {id}, which this rank never took", comm.rank())))?;
                part.restore(s).map_err(|_| Error::Coupling(format!("rank {}: restoring snapshot {id} failed", comm.rank())))?;
            }
            STOP => return Ok(()),
            op => return Err(Error::Coupling(format!("rank {}: unknown command {op} from the leader", comm.rank()))),
        }
    }
}

/// An N-rank coupled run against the same run in one process (`cusp bench slabs
/// --circulation`): `tubes` tubes in parallel ([`super::stand_in::TubeBundle`]), tube k on rank
/// k mod N, coupled to the circulation `load()` gives (on rank 0) for `steps` steps of `dt_ns`
/// with `scheme`. Returns on rank 0 (None elsewhere) the largest relative difference of the
/// pressures and flows over all steps, and the final pressures.
pub fn check(comm: &dyn Comm, load: &dyn Fn() -> crate::error::Result<Box<dyn lpn::Circulation>>, tubes: usize, scheme: super::scheme::Scheme, steps: u64, dt_ns: i64) -> crate::error::Result<Option<(f64, Vec<f64>)>> {
    use super::scheme::{run, Schedule};
    use super::stand_in::{TubeBundle, TubeStandIn};
    let tube = |k: usize| TubeStandIn::new("lv", "aorta", 1.0 * tubes as f64, 10.0 * tubes as f64 * (1.0 + 0.1 * k as f64)).with_valve(5.0 * tubes as f64, 1e5);
    let mine: Vec<TubeStandIn> = (0..tubes).filter(|k| k % comm.size() == comm.rank()).map(tube).collect();
    let mut part = TubeBundle::new("lv", "aorta", mine);
    let schedule = Schedule { t0_ns: 0, dt_ns, steps };
    if comm.rank() != 0 {
        follow(comm, &mut part)?;
        return Ok(None);
    }
    let mut trace = Vec::new();
    let mut circ = load()?;
    let mut leader = Leader::new(comm, part);
    let got = run(circ.as_mut(), &mut leader, scheme, schedule, |s| {
        trace.push([s.pressures[0], s.pressures[1], s.flows[0], s.flows[1]]);
        Ok(())
    });
    leader.stop();
    let got = got?;
    let mut one = TubeBundle::new("lv", "aorta", (0..tubes).map(tube).collect());
    let mut circ = load()?;
    let mut reference = Vec::new();
    run(circ.as_mut(), &mut one, scheme, schedule, |s| {
        reference.push([s.pressures[0], s.pressures[1], s.flows[0], s.flows[1]]);
        Ok(())
    })?;
    // per quantity: the largest difference over the run relative to its largest magnitude
    let mut diff = 0.0f64;
    for c in 0..4 {
        let scale = reference.iter().fold(0.0f64, |m, r| m.max(r[c].abs()));
        let d = reference.iter().zip(&trace).fold(0.0f64, |m, (r, t)| m.max((r[c] - t[c]).abs()));
        diff = diff.max(if scale > 0.0 { d / scale } else { d });
    }
    if reference.len() != trace.len() {
        return Err(Error::Coupling(format!("{} steps on the ranks against {} in one process", trace.len(), reference.len())));
    }
    Ok(Some((diff, got.pressures)))
}
