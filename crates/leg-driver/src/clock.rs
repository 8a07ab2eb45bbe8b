//! The loop's time source: the monotonic clock on the robot, or a logical clock that advances
//! one control period per tick for simulation (`leg-driver run --sim --fast`).
//!
//! Time is in nanoseconds on the monotonic clock's base ([`crate::rt::now_ns`]). A real clock
//! sleeps to each tick's absolute deadline and skips ticks the loop fell behind on; a logical
//! clock never sleeps: tick `k` is at `t0 + k * period` whatever the wall time, the loop waits
//! for the motors' replies instead of the clock, and the time is published to the simulated
//! sensors so their stamps are on the same time line. Neither allocates after construction.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use crate::rt::{now_ns, sleep_until_ns};

/// How long a logically clocked loop waits for each expected reply: the simulated motors
/// answer as soon as the plant has stepped, so this only bounds a silent motor's cost.
pub const LOGICAL_REPLY_WAIT: Duration = Duration::from_millis(20);

/// The time source of a loop.
#[derive(Debug, Clone)]
pub enum Clock {
    /// The monotonic clock: ticks at absolute deadlines, late ticks skipped.
    Real,
    /// Logical time (ns), advanced by the loop one period per tick and shared with the
    /// simulated motors and sensors, which stamp with it.
    Logical(Arc<AtomicU64>),
}

/// When a tick runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TickTime {
    /// The tick's time, ns (monotonic base).
    pub now: u64,
    /// How late the loop woke after the tick's deadline, ns; `None` on a logical clock.
    pub period_error: Option<i64>,
}

impl Clock {
    /// A logical clock starting at the monotonic clock's present time.
    pub fn logical() -> Self {
        Clock::Logical(Arc::new(AtomicU64::new(now_ns())))
    }

    /// The real clock when `logical` is false, else a fresh logical clock (the CLI's `--fast`).
    pub fn new(logical: bool) -> Self {
        if logical {
            Self::logical()
        } else {
            Clock::Real
        }
    }

    /// Whether time is logical (simulation as fast as the plant steps).
    pub fn is_logical(&self) -> bool {
        matches!(self, Clock::Logical(_))
    }

    /// The shared logical time (ns) for the simulated motors' stamps; `None` on the real clock.
    pub fn shared(&self) -> Option<Arc<AtomicU64>> {
        match self {
            Clock::Real => None,
            Clock::Logical(t) => Some(t.clone()),
        }
    }

    /// Set the loop's time zero: the monotonic time now, ns (published on a logical clock).
    pub fn start(&self) -> u64 {
        let t0 = now_ns();
        if let Clock::Logical(t) = self {
            t.store(t0, Ordering::Release);
        }
        t0
    }

    /// Begin the tick whose deadline is `deadline` (ns): the real clock sleeps until it and
    /// measures the lateness; the logical clock publishes it as the present time.
    pub fn begin_tick(&self, deadline: u64) -> TickTime {
        match self {
            Clock::Real => {
                sleep_until_ns(deadline);
                let wake = now_ns();
                TickTime {
                    now: now_ns(),
                    period_error: Some(wake as i64 - deadline as i64),
                }
            }
            Clock::Logical(t) => {
                t.store(deadline, Ordering::Release);
                TickTime {
                    now: deadline,
                    period_error: None,
                }
            }
        }
    }

    /// Pace a loop that is not the control loop (bring-up read-back): sleep until `deadline`
    /// (ns) on the real clock, return at once on a logical one.
    pub fn pace(&self, deadline: u64) {
        if let Clock::Real = self {
            sleep_until_ns(deadline);
        }
    }

    /// How long to wait for each reply the hardware expects this tick: zero on the real clock
    /// (the replies of the last tick's commands are read as they are), [`LOGICAL_REPLY_WAIT`]
    /// on a logical one (the simulated motors answer when they have stepped).
    pub fn reply_wait(&self) -> Duration {
        match self {
            Clock::Real => Duration::ZERO,
            Clock::Logical(_) => LOGICAL_REPLY_WAIT,
        }
    }

    /// Where the tick's compute time starts, ns: on the real clock the wake-up `woke` (reading
    /// the replies is part of the tick), on a logical one the present (waiting for the
    /// simulated motors is not compute).
    pub fn compute_start(&self, woke: u64) -> u64 {
        match self {
            Clock::Real => woke,
            Clock::Logical(_) => now_ns(),
        }
    }

    /// Whether a tick finishing at `end` (ns) missed its deadline `deadline + period_ns`; never
    /// on a logical clock.
    pub fn missed(&self, end: u64, deadline: u64, period_ns: u64) -> bool {
        matches!(self, Clock::Real) && end > deadline + period_ns
    }

    /// Ticks to skip before the tick due at `next` (ns): a real loop more than a period behind
    /// skips the ticks it missed instead of bursting; a logical loop is never behind.
    pub fn ticks_behind(&self, next: u64, period_ns: u64) -> u64 {
        match self {
            Clock::Real => {
                let now = now_ns();
                if now > next + period_ns {
                    (now - next) / period_ns
                } else {
                    0
                }
            }
            Clock::Logical(_) => 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_logical_clock_publishes_each_tick_and_never_falls_behind() {
        let c = Clock::logical();
        let shared = c.shared().unwrap();
        let t0 = c.start();
        assert_eq!(shared.load(Ordering::Acquire), t0);
        let t = c.begin_tick(t0 + 5_000_000);
        assert_eq!(t.now, t0 + 5_000_000);
        assert_eq!(t.period_error, None);
        assert_eq!(shared.load(Ordering::Acquire), t0 + 5_000_000);
        assert_eq!(c.ticks_behind(0, 1_000_000), 0);
        assert!(!c.missed(u64::MAX, 0, 1));
        assert_eq!(c.reply_wait(), LOGICAL_REPLY_WAIT);
    }

    #[test]
    fn the_real_clock_sleeps_to_the_deadline_and_counts_missed_ticks() {
        let c = Clock::Real;
        assert!(c.shared().is_none());
        let t0 = c.start();
        let t = c.begin_tick(t0 + 2_000_000);
        assert!(t.now >= t0 + 2_000_000);
        assert!(t.period_error.unwrap() >= 0);
        // A deadline long past: the loop is behind by about that many periods.
        assert!(c.ticks_behind(t0.saturating_sub(10_000_000), 1_000_000) >= 9);
        assert!(c.missed(t0 + 3_000_001, t0, 3_000_000));
        assert_eq!(c.reply_wait(), Duration::ZERO);
    }
}
