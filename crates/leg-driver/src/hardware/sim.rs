//! The simulator backend in the loop's own thread: [`SimBus`] is a [`CanBus`] whose far end is
//! the simulated motors ([`crate::sim::SimMotors`]), driven synchronously: every frame the host
//! sends is acted on before `send` returns (a command pair steps the plant), so the replies are
//! waiting when the hardware reads. With [`crate::hardware::can::CanHardware`] over it, a run
//! is the same bytes, the same motor firmware and the same plant as `leg-driver run --sim`
//! (whose simulated motors run on their own thread), without a second thread: a logically
//! clocked run then depends on nothing but its inputs.
//!
//! The mock bus's fault injection still applies between the two ends.

use std::sync::Arc;
use std::time::Duration;

use crate::can::mock::MockBus;
use crate::can::{BusState, CanBus, CanError, CanFrame};
use crate::sim::{SimMotors, SimMotorsSetup, SimShared};

/// A bus to simulated motors acting in the caller's thread.
pub struct SimBus {
    host: MockBus,
    motors: SimMotors,
}

impl SimBus {
    /// The bus from `host`, one end of a [`crate::can::mock::mock_pair`], to the simulated
    /// motors of `setup`, whose `bus` is the pair's other end (as for
    /// [`crate::sim::spawn_sim_motors`]); the motors publish to `shared`.
    pub fn connect(host: MockBus, setup: SimMotorsSetup, shared: Arc<SimShared>) -> Self {
        host.bind_current_thread();
        setup.bus.bind_current_thread();
        Self {
            host,
            motors: SimMotors::new(setup, shared),
        }
    }
}

impl CanBus for SimBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        self.host.send(frame)?;
        self.motors.pump();
        Ok(())
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<CanFrame>, CanError> {
        // Delayed frames (fault injection) become due with time: act on them first.
        self.motors.pump();
        match self.host.recv_timeout(Duration::ZERO)? {
            Some(f) => Ok(Some(f)),
            None if timeout.is_zero() => Ok(None),
            None => {
                // Nothing else can answer while this thread waits: wait once, for delays.
                std::thread::sleep(timeout.min(Duration::from_millis(1)));
                self.motors.pump();
                self.host.recv_timeout(Duration::ZERO)
            }
        }
    }

    fn state(&self) -> BusState {
        self.host.state()
    }
}
