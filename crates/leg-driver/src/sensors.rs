//! Sensors beside the motors, read by the loop without waiting: the load cell (its reader
//! thread publishes the latest force) and, in simulation, the simulator's ground truth, which
//! the simulated motors publish the same way. The loop never feeds the truth to control or
//! estimation; it only reaches the log.

use std::sync::Arc;

use crate::latest::Latest;
use crate::supervisor::LoadCellInput;

/// The simulator's ground truth at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    /// True vertical GRF, N.
    pub grf: f64,
    /// True horizontal GRF, N.
    pub grf_x: f64,
    /// Base height above ground, m.
    pub z: f64,
    /// 1 in contact, 0 not (NaN when unknown).
    pub contact: f64,
}

impl Truth {
    /// No truth (a robot run): all NaN.
    pub const NONE: Truth = Truth {
        grf: f64::NAN,
        grf_x: f64::NAN,
        z: f64::NAN,
        contact: f64::NAN,
    };
}

/// The sensors of a run.
#[derive(Debug, Clone, Default)]
pub struct Sensors {
    /// Latest load-cell force, N (slot 0), stamped on the loop's clock; `None` without one.
    pub loadcell: Option<Arc<Latest<2>>>,
    /// Simulator ground truth `[grf, grf_x, z, contact]`; `None` on the robot.
    pub truth: Option<Arc<Latest<4>>>,
}

impl Sensors {
    /// No sensors.
    pub fn none() -> Self {
        Self::default()
    }

    /// The load cell as of `now` (ns on the loop's clock): force (NaN before the first
    /// reading) and age, s (infinite before the first reading); `None` without a load cell.
    pub fn loadcell(&self, now: u64) -> Option<LoadCellInput> {
        self.loadcell.as_ref().map(|l| match l.read() {
            Some((v, stamp)) => LoadCellInput {
                grf: v[0],
                age: now.saturating_sub(stamp) as f64 * 1e-9,
            },
            None => LoadCellInput {
                grf: f64::NAN,
                age: f64::INFINITY,
            },
        })
    }

    /// The latest ground truth ([`Truth::NONE`] without a simulator).
    pub fn truth(&self) -> Truth {
        match self.truth.as_ref().and_then(|t| t.read()) {
            Some((v, _)) => Truth {
                grf: v[0],
                grf_x: v[1],
                z: v[2],
                contact: v[3],
            },
            None => Truth::NONE,
        }
    }
}
