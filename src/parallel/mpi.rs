//! [`Comm`] over MPI (the `mpi` feature): the job's world communicator.

use super::Comm;
use mpi::collective::SystemOperation;
use mpi::request::WaitGuard;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;

const UP: i32 = 1;
const DOWN: i32 = 2;

/// The world communicator of an MPI job. MPI is initialised by [`World::init`] and finalised
/// when the value is dropped; one per process.
pub struct World {
    comm: SimpleCommunicator,
    sent: std::cell::Cell<(u64, u64)>,
    /// The send buffer of the reductions (MPI reduces from one buffer into another).
    scratch: std::cell::RefCell<Vec<f64>>,
    // Dropped last: finalises MPI.
    _universe: mpi::environment::Universe,
}

impl World {
    /// Initialises MPI; `None` when it was initialised already in this process.
    pub fn init() -> Option<World> {
        let universe = mpi::initialize()?;
        Some(World { comm: universe.world(), sent: Default::default(), scratch: Default::default(), _universe: universe })
    }
}

impl World {
    fn count(&self, messages: u64, values: usize) {
        let (m, b) = self.sent.get();
        self.sent.set((m + messages, b + 8 * values as u64));
    }
}

impl Comm for World {
    fn rank(&self) -> usize {
        self.comm.rank() as usize
    }

    fn size(&self) -> usize {
        self.comm.size() as usize
    }

    fn sum(&self, x: &mut [f64]) {
        self.count(1, x.len());
        let mut send = self.scratch.borrow_mut();
        send.clear();
        send.extend_from_slice(x);
        self.comm.all_reduce_into(&send[..], x, SystemOperation::sum());
    }

    fn exchange(&self, to_lower: &[f64], to_upper: &[f64], from_lower: &mut [f64], from_upper: &mut [f64]) {
        let (r, n) = (self.comm.rank(), self.comm.size());
        mpi::request::scope(|scope| {
            let mut guards = Vec::with_capacity(4);
            if r > 0 {
                self.count(1, to_lower.len());
                let lower = self.comm.process_at_rank(r - 1);
                guards.push(WaitGuard::from(lower.immediate_receive_into_with_tag(scope, &mut from_lower[..], UP)));
                guards.push(WaitGuard::from(lower.immediate_send_with_tag(scope, to_lower, DOWN)));
            }
            if r + 1 < n {
                self.count(1, to_upper.len());
                let upper = self.comm.process_at_rank(r + 1);
                guards.push(WaitGuard::from(upper.immediate_receive_into_with_tag(scope, &mut from_upper[..], DOWN)));
                guards.push(WaitGuard::from(upper.immediate_send_with_tag(scope, to_upper, UP)));
            }
            drop(guards);
        });
    }

    fn broadcast(&self, x: &mut [f64]) {
        if self.comm.rank() == 0 {
            self.count(1, x.len());
        }
        self.comm.process_at_rank(0).broadcast_into(x);
    }

    fn traffic(&self) -> (u64, u64) {
        self.sent.get()
    }

    fn abort(&self, message: &str) -> ! {
        eprintln!("error on rank {} of {}: {message}", self.comm.rank(), self.comm.size());
        self.comm.abort(1)
    }
}
