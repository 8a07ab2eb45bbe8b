//! `leg-driver emulate --can IFACE`: the simulated motors answering on a real CAN interface
//! (a `vcan` or a real bus), so the whole loop runs over real sockets before motors are
//! connected: `leg-driver run --config C` with `can.interface = IFACE` in another terminal.
//!
//! The simulated motors ([`crate::sim`]) run as in `run --sim`, behind the in-process mock bus;
//! a bridge on the calling thread forwards every frame addressed to one of the configured
//! motors from the socket to them, and their replies back to the socket. The plant starts at
//! the trajectory's first height (`trajectory.h0`) and runs in real time, one step per command
//! pair. No load cell is emulated (the driver logs its GRF as NaN, or flags it when one is
//! configured).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use crate::app::AppError;
use crate::can::mock::mock_pair;
use crate::can::socket::SocketBus;
use crate::can::{CanBus, CanError};
use crate::config::Config;
use crate::sim::{LegSimPlant, SimMotorsSetup, SimShared, spawn_sim_motors};

/// What an emulator session did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EmulateStats {
    /// Frames from the bus handed to the simulated motors.
    pub to_motors: u64,
    /// Replies of the simulated motors sent to the bus.
    pub to_bus: u64,
    /// Frames on the bus not addressed to the configured motors (ignored).
    pub ignored: u64,
    /// Plant steps taken.
    pub steps: u64,
}

/// Run the simulated motors of `cfg` on CAN interface `interface` until `stop` is set (or a
/// stop signal arrives).
pub fn emulate(cfg: &Config, interface: &str, stop: &AtomicBool) -> Result<EmulateStats, AppError> {
    let socket = SocketBus::open(interface).map_err(|source| AppError::Can {
        interface: interface.to_string(),
        source,
    })?;
    emulate_on(cfg, socket, interface, stop)
}

/// As [`emulate`] on any bus (`interface` names it in errors); the tests use a mock bus.
pub fn emulate_on<B: CanBus>(
    cfg: &Config,
    mut socket: B,
    interface: &str,
    stop: &AtomicBool,
) -> Result<EmulateStats, AppError> {
    let kind = cfg.file.motors.protocol;
    let protocols = [kind.build(cfg.hip_ranges), kind.build(cfg.knee_ranges)];
    let ids = [cfg.file.motors.hip.id, cfg.file.motors.knee.id];
    let plant = LegSimPlant::new(&cfg.robot, cfg.file.trajectory.h0.get(), cfg.file.sim.seed)
        .map_err(|e| AppError::Sim(e.to_string()))?;
    let (mut host, motors, _control) = mock_pair(256, cfg.file.sim.seed.wrapping_add(17));
    host.bind_current_thread();
    let shared = Arc::new(SimShared::default());
    let setup = SimMotorsSetup {
        bus: motors,
        protocols: [kind.build(cfg.hip_ranges), kind.build(cfg.knee_ranges)],
        ids,
        transmission: cfg.file.transmission,
        plant: Box::new(plant),
        period: cfg.period,
        logical_clock: None,
        realtime_priority: None,
        motor_torque: [0.0; 2],
    };
    let thread =
        spawn_sim_motors(setup, shared.clone()).map_err(|e| AppError::Sim(e.to_string()))?;
    let mut st = EmulateStats::default();
    let mut result = Ok(());
    while !stop.load(Ordering::Relaxed) && !crate::signals::stop_requested() {
        match socket.recv_timeout(Duration::from_micros(200)) {
            Ok(Some(f)) => {
                let ours = (0..2).any(|i| protocols[i].command_target(&f) == Some(ids[i]));
                if ours {
                    if host.send(&f).is_ok() {
                        st.to_motors += 1;
                    }
                } else {
                    st.ignored += 1;
                }
            }
            Ok(None) | Err(CanError::ErrorFrame { .. } | CanError::Unsupported) => {}
            // Bus-off: the motors cannot answer until the controller restarts.
            Err(CanError::BusOff) => std::thread::sleep(Duration::from_millis(1)),
            Err(e) => {
                result = Err(AppError::Can {
                    interface: interface.to_string(),
                    source: e,
                });
                break;
            }
        }
        while let Ok(Some(reply)) = host.recv_timeout(Duration::ZERO) {
            if socket.send(&reply).is_ok() {
                st.to_bus += 1;
            }
        }
    }
    shared.stop.store(true, Ordering::Relaxed);
    let _ = thread.join();
    st.steps = shared.steps.load(Ordering::Relaxed);
    result.map(|()| st)
}
