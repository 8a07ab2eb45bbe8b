//! The supervisor: what the loop may do this tick, decided from what the hardware read, as a
//! pure function ([`step`]) of the previous [`SupervisorState`] and this tick's [`Inputs`]
//! (property-tested below).
//!
//! It owns the mode machine
//!
//! ```text
//! Unconfigured -> Inactive -> Homing -> Running -> Damping -> Off
//! ```
//!
//! - **Unconfigured**: built, nothing talks to the hardware. A loop run from here switches
//!   straight to Off (the motors were never enabled).
//! - **Inactive**: the hardware answered the enable request and the pose read back is within
//!   the joint limits (`Driver::start`); the motors hold no torque yet.
//! - **Homing**: soft start (gains ramped from zero at the pose read back), the move to the
//!   trajectory's first pose, settling; the first loop tick enters it.
//! - **Running**: following the trajectory, for the run's ticks.
//! - **Damping**: the safe stop, for the grace time: velocity damping only. Entered from Homing
//!   or Running by a latching fault (the fault bits latch and never clear), a stop request,
//!   or the end of the run.
//! - **Off**: the motors are sent Disable; after [`OFF_REPEATS`] such ticks the loop ends.
//!
//! Each tick it checks the watchdogs (a motor that left commands unanswered for more than the
//! timeout), the joint limits and NaN on the measured state (a run of NaN ticks latches), and
//! the load cell's age. The output guard's verdict, known only once the commands were encoded,
//! comes back through [`after_write`].

use crate::config::StaleAction;
use crate::control::{Limits, check_state};
use crate::record::{Mode, fault};

/// Ticks in Off (each sending Disable) before the loop ends.
pub const OFF_REPEATS: u32 = 3;

/// Why the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExitReason {
    /// The trajectory finished.
    Finished,
    /// A stop was requested (signal or flag).
    Stopped,
    /// A latched fault (the bits that latched).
    Fault(u32),
    /// The loop panicked; it was caught at the loop's boundary and the motors were stopped
    /// safely (damping, then Disable).
    Panic,
}

/// The supervisor's fixed settings, in ticks of the control period where they are times.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupervisorConfig {
    /// Joint position, velocity and torque limits.
    pub limits: Limits,
    /// Ticks a motor may leave a command unanswered before its timeout fault (at least 1).
    pub timeout_ticks: u64,
    /// Ticks of damping before Off.
    pub grace_ticks: u64,
    /// Consecutive NaN ticks that latch [`fault::NAN_INPUT`] (at least 1).
    pub nan_ticks: u32,
    /// Largest load-cell age, s.
    pub loadcell_stale: f64,
    /// What a stale (or NaN) load cell does.
    pub on_stale: StaleAction,
    /// Ticks before the trajectory starts (soft start, homing, settling): Homing lasts this long.
    pub lead_ticks: u64,
    /// Ticks on the trajectory: Running lasts this long.
    pub run_ticks: u64,
}

/// What the supervisor carries from tick to tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SupervisorState {
    /// The mode.
    pub mode: Mode,
    /// Tick at which Damping was entered.
    pub damping_since: u64,
    /// Consecutive ticks with NaN in the measured state.
    pub nan_run: u32,
    /// Latched fault bits (never cleared).
    pub latched: u32,
    /// Why the loop ends, once decided (the first reason wins).
    pub exit: Option<ExitReason>,
    /// Ticks spent in Off.
    pub off_ticks: u32,
}

impl SupervisorState {
    /// A supervisor in `mode` with nothing latched.
    pub const fn new(mode: Mode) -> Self {
        Self {
            mode,
            damping_since: 0,
            nan_run: 0,
            latched: 0,
            exit: None,
            off_ticks: 0,
        }
    }

    /// Enter Damping from Homing or Running at `tick`, recording `reason` if none yet.
    fn damp(&mut self, tick: u64, reason: ExitReason) {
        if matches!(self.mode, Mode::Homing | Mode::Running) {
            self.mode = Mode::Damping;
            self.damping_since = tick;
            if self.exit.is_none() {
                self.exit = Some(reason);
            }
        }
    }
}

/// The load cell as read this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoadCellInput {
    /// Force, N (NaN when there is none yet).
    pub grf: f64,
    /// Age of the reading, s (infinite when there is none yet).
    pub age: f64,
}

/// What the supervisor sees of one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inputs {
    /// The tick (0 = first loop tick).
    pub tick: u64,
    /// Joint angles, rad.
    pub q: [f64; 2],
    /// Joint rates, rad/s.
    pub dq: [f64; 2],
    /// Fault bits the hardware read reported (bus, frames, motor faults).
    pub read_faults: u32,
    /// Consecutive ticks each motor has left a command unanswered.
    pub silent_ticks: [u64; 2],
    /// The load cell, when one is configured.
    pub loadcell: Option<LoadCellInput>,
    /// A stop was requested (signal, stop input, flag).
    pub stop: bool,
}

/// The supervisor's decision for one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Decision {
    /// The state after this tick's transitions: its `mode` is what the controller runs.
    pub state: SupervisorState,
    /// This tick's fault bits so far (the read's, watchdogs, limits, load cell, stop).
    pub faults: u32,
    /// Whether the measured state may be used by a controller (no NaN in it).
    pub state_ok: bool,
    /// The loop has ended (Off for [`OFF_REPEATS`] ticks).
    pub done: bool,
}

/// One supervisor tick: from the previous state and this tick's inputs to this tick's mode and
/// fault bits. Pure; does not allocate.
///
/// Invariants (tested): latched bits never clear and a latched fault is never in Homing or
/// Running; modes only move forward along the machine; Damping lasts at most the grace time;
/// the loop ends [`OFF_REPEATS`] ticks after Off.
pub fn step(cfg: &SupervisorConfig, prev: SupervisorState, input: &Inputs) -> Decision {
    let mut s = prev;
    let tick = input.tick;
    match s.mode {
        // The first loop tick after a successful start.
        Mode::Inactive => s.mode = Mode::Homing,
        // Never activated: nothing to stop but the motors' power.
        Mode::Unconfigured => {
            s.mode = Mode::Off;
            s.exit.get_or_insert(ExitReason::Stopped);
        }
        _ => {}
    }
    let mut faults = input.read_faults;
    for (i, bit) in [fault::HIP_TIMEOUT, fault::KNEE_TIMEOUT]
        .into_iter()
        .enumerate()
    {
        if input.silent_ticks[i] > cfg.timeout_ticks {
            faults |= bit;
        }
    }
    let mut state_faults = check_state(input.q, input.dq, &cfg.limits);
    if matches!(s.mode, Mode::Damping | Mode::Off) {
        // The safe stop holds no position: under damping alone the leg folds onto its stops,
        // so reaching a joint limit then is expected, not a fault (it latches during homing
        // and running).
        state_faults &= !fault::POSITION_LIMIT;
    }
    faults |= state_faults;
    if faults & fault::NAN_INPUT != 0 {
        s.nan_run = s.nan_run.saturating_add(1);
    } else {
        s.nan_run = 0;
    }
    if let Some(lc) = input.loadcell
        && (lc.age > cfg.loadcell_stale || lc.grf.is_nan())
    {
        match cfg.on_stale {
            StaleAction::Ignore => {}
            StaleAction::Flag => faults |= fault::LOADCELL_STALE,
            StaleAction::Damp => {
                faults |= fault::LOADCELL_STALE;
                s.latched |= fault::LOADCELL_STALE;
            }
        }
    }
    if input.stop {
        faults |= fault::STOP_REQUESTED;
        s.damp(tick, ExitReason::Stopped);
    }
    let latch = faults & fault::LATCHING;
    let nan_limit = s.nan_run >= cfg.nan_ticks.max(1);
    if latch != 0 || nan_limit || s.latched != 0 {
        s.latched |= latch;
        if nan_limit {
            s.latched |= fault::NAN_INPUT;
        }
        let bits = s.latched;
        s.damp(tick, ExitReason::Fault(bits));
    }
    // Transitions by time.
    if s.mode == Mode::Homing && tick >= cfg.lead_ticks {
        s.mode = Mode::Running;
    }
    if s.mode == Mode::Running && tick >= cfg.lead_ticks + cfg.run_ticks {
        s.damp(tick, ExitReason::Finished);
    }
    if s.mode == Mode::Damping && tick >= s.damping_since + cfg.grace_ticks {
        s.mode = Mode::Off;
    }
    let mut done = false;
    if s.mode == Mode::Off {
        s.off_ticks = s.off_ticks.saturating_add(1);
        done = s.off_ticks >= OFF_REPEATS;
    }
    Decision {
        state: s,
        faults,
        state_ok: faults & fault::NAN_INPUT == 0,
        done,
    }
}

/// After the hardware write: a frame the output guard had to limit
/// ([`fault::OUTPUT_LIMIT`] in `write_faults`) latches and starts the safe stop at `tick`.
pub fn after_write(prev: SupervisorState, tick: u64, write_faults: u32) -> SupervisorState {
    let mut s = prev;
    if write_faults & fault::OUTPUT_LIMIT != 0 {
        s.latched |= fault::OUTPUT_LIMIT;
        let bits = s.latched;
        s.damp(tick, ExitReason::Fault(bits));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use proptest::prelude::*;

    fn cfg(on_stale: StaleAction) -> SupervisorConfig {
        let c = Config::builtin_sim().unwrap();
        let tr = c.file.transmission;
        SupervisorConfig {
            limits: Limits::new(&c.file.limits, [&c.hip_ranges, &c.knee_ranges], &tr),
            timeout_ticks: 5,
            grace_ticks: 20,
            nan_ticks: 3,
            loadcell_stale: 0.05,
            on_stale,
            lead_ticks: 30,
            run_ticks: 50,
        }
    }

    fn calm(tick: u64) -> Inputs {
        Inputs {
            tick,
            q: [0.3, -0.8],
            dq: [0.0; 2],
            read_faults: 0,
            silent_ticks: [0; 2],
            loadcell: Some(LoadCellInput {
                grf: 10.0,
                age: 0.0,
            }),
            stop: false,
        }
    }

    fn order(m: Mode) -> u8 {
        match m {
            Mode::Unconfigured => 0,
            Mode::Inactive => 1,
            Mode::Homing => 2,
            Mode::Running => 3,
            Mode::Damping => 4,
            Mode::Off => 5,
        }
    }

    #[test]
    fn a_calm_run_homes_runs_damps_and_ends() {
        let c = cfg(StaleAction::Flag);
        let mut s = SupervisorState::new(Mode::Inactive);
        let mut modes = Vec::new();
        let mut end = None;
        for tick in 0..200 {
            let d = step(&c, s, &calm(tick));
            assert_eq!(d.faults, 0, "tick {tick}");
            s = d.state;
            modes.push(s.mode);
            if d.done {
                end = Some(tick);
                break;
            }
        }
        assert_eq!(modes[0], Mode::Homing);
        assert_eq!(modes[30], Mode::Running);
        assert_eq!(modes[80], Mode::Damping);
        assert_eq!(modes[100], Mode::Off);
        assert_eq!(end, Some(102));
        assert_eq!(s.exit, Some(ExitReason::Finished));
    }

    #[test]
    fn a_silent_motor_latches_its_timeout_and_damps() {
        let c = cfg(StaleAction::Flag);
        let s = SupervisorState::new(Mode::Running);
        let quiet = Inputs {
            silent_ticks: [0, 5],
            ..calm(40)
        };
        assert_eq!(step(&c, s, &quiet).state.mode, Mode::Running);
        let d = step(
            &c,
            s,
            &Inputs {
                silent_ticks: [0, 6],
                ..calm(40)
            },
        );
        assert_eq!(d.faults, fault::KNEE_TIMEOUT);
        assert_eq!(d.state.mode, Mode::Damping);
        assert_eq!(d.state.exit, Some(ExitReason::Fault(fault::KNEE_TIMEOUT)));
    }

    #[test]
    fn nan_latches_after_its_run_and_a_stale_load_cell_follows_its_action() {
        let c = cfg(StaleAction::Flag);
        let mut s = SupervisorState::new(Mode::Running);
        let nan = Inputs {
            q: [f64::NAN, 0.0],
            ..calm(40)
        };
        for k in 0..3 {
            let d = step(&c, s, &nan);
            assert!(!d.state_ok);
            s = d.state;
            assert_eq!(s.mode == Mode::Damping, k == 2, "NaN tick {k}");
        }
        assert_eq!(s.latched, fault::NAN_INPUT);
        let stale = Inputs {
            loadcell: Some(LoadCellInput {
                grf: 1.0,
                age: 0.06,
            }),
            ..calm(40)
        };
        let running = SupervisorState::new(Mode::Running);
        let d = step(&c, running, &stale);
        assert_eq!(
            (d.faults, d.state.mode),
            (fault::LOADCELL_STALE, Mode::Running)
        );
        let d = step(&cfg(StaleAction::Damp), running, &stale);
        assert_eq!(d.state.mode, Mode::Damping);
        let d = step(&cfg(StaleAction::Ignore), running, &stale);
        assert_eq!(d.faults, 0);
    }

    #[test]
    fn the_output_guard_latches_after_the_write() {
        let s = after_write(SupervisorState::new(Mode::Homing), 7, fault::OUTPUT_LIMIT);
        assert_eq!(s.mode, Mode::Damping);
        assert_eq!(s.damping_since, 7);
        assert_eq!(s.latched, fault::OUTPUT_LIMIT);
        let calm = after_write(SupervisorState::new(Mode::Homing), 7, fault::TORQUE_CLIPPED);
        assert_eq!(calm.mode, Mode::Homing);
    }

    #[test]
    fn damping_forgives_the_joint_stops_but_no_other_state_limit() {
        // Under damping alone the leg folds onto its stops: a position past its limit is no
        // fault there, a velocity past its limit still is; in Running both are.
        let c = cfg(StaleAction::Flag);
        let at_stop = Inputs {
            q: [3.1, -0.8],
            ..calm(40)
        };
        let too_fast = Inputs {
            dq: [40.0, 0.0],
            ..calm(40)
        };
        let damping = SupervisorState {
            damping_since: 35,
            ..SupervisorState::new(Mode::Damping)
        };
        assert_eq!(step(&c, damping, &at_stop).faults, 0);
        assert_eq!(step(&c, damping, &too_fast).faults, fault::VELOCITY_LIMIT);
        let running = SupervisorState::new(Mode::Running);
        assert_eq!(step(&c, running, &at_stop).faults, fault::POSITION_LIMIT);
        assert_eq!(step(&c, running, &too_fast).faults, fault::VELOCITY_LIMIT);
    }

    #[test]
    fn the_load_cell_is_stale_only_past_its_age_and_every_stop_is_reported() {
        let running = SupervisorState::new(Mode::Running);
        let aged = |age| Inputs {
            loadcell: Some(LoadCellInput { grf: 1.0, age }),
            ..calm(40)
        };
        for action in [StaleAction::Flag, StaleAction::Damp] {
            let c = cfg(action);
            // `loadcell_stale` = 0.05 s: a reading exactly that old is still fresh.
            assert_eq!(step(&c, running, &aged(0.05)).faults, 0, "{action:?}");
            let d = step(&c, running, &aged(0.051));
            assert_eq!(d.faults, fault::LOADCELL_STALE, "{action:?}");
        }
        let stop = Inputs {
            stop: true,
            ..calm(40)
        };
        let d = step(&cfg(StaleAction::Flag), running, &stop);
        assert_eq!(d.faults, fault::STOP_REQUESTED);
        assert_eq!(
            (d.state.mode, d.state.exit),
            (Mode::Damping, Some(ExitReason::Stopped))
        );
    }

    #[test]
    fn a_loop_never_started_switches_off() {
        let c = cfg(StaleAction::Flag);
        let d = step(&c, SupervisorState::new(Mode::Unconfigured), &calm(0));
        assert_eq!(d.state.mode, Mode::Off);
        assert_eq!(d.state.exit, Some(ExitReason::Stopped));
    }

    fn any_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            8 => -3.0..3.0f64,
            1 => Just(f64::NAN),
            1 => -100.0..100.0f64,
        ]
    }

    fn any_input() -> impl Strategy<Value = (Inputs, bool)> {
        (
            prop::array::uniform2(any_f64()),
            prop::array::uniform2(any_f64()),
            prop_oneof![6 => Just(0u32), 1 => any::<u32>().prop_map(|b| b & ((1 << 19) - 1))],
            prop::array::uniform2(prop_oneof![6 => Just(0u64), 1 => 0..10u64]),
            prop_oneof![4 => Just(0.0), 1 => 0.0..0.2f64],
            prop::bool::weighted(0.02),
            prop::bool::weighted(0.01),
        )
            .prop_map(|(q, dq, read_faults, silent_ticks, age, stop, guard)| {
                (
                    Inputs {
                        tick: 0,
                        q,
                        dq,
                        read_faults,
                        silent_ticks,
                        loadcell: Some(LoadCellInput { grf: 1.0, age }),
                        stop,
                    },
                    guard,
                )
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2_000))]
        /// Over random input sequences (faults, NaN, limits, stale load cell, stop requests,
        /// output-guard verdicts): modes only move forward, latched bits never clear, no tick
        /// with a latched fault or a stop is in Homing or Running, Damping ends within the
        /// grace time, and the loop ends `OFF_REPEATS` ticks into Off.
        #[test]
        fn the_mode_machine_only_moves_towards_off(
            seq in prop::collection::vec(any_input(), 1..300),
            damp_on_stale in any::<bool>(),
        ) {
            let c = cfg(if damp_on_stale { StaleAction::Damp } else { StaleAction::Flag });
            let mut s = SupervisorState::new(Mode::Inactive);
            let mut stopped = false;
            for (tick, (input, guard)) in seq.iter().enumerate() {
                let tick = tick as u64;
                let input = Inputs { tick, ..*input };
                let d = step(&c, s, &input);
                prop_assert!(order(d.state.mode) >= order(s.mode));
                prop_assert_eq!(d.state.latched & s.latched, s.latched);
                prop_assert_eq!(d.state_ok, d.faults & fault::NAN_INPUT == 0);
                stopped |= input.stop;
                if d.state.latched != 0 || stopped || d.faults & fault::LATCHING != 0 {
                    prop_assert!(!matches!(d.state.mode, Mode::Homing | Mode::Running));
                    prop_assert!(d.state.exit.is_some());
                }
                if d.state.mode == Mode::Damping {
                    prop_assert!(tick < d.state.damping_since + c.grace_ticks);
                }
                prop_assert_eq!(d.done, d.state.mode == Mode::Off && d.state.off_ticks >= OFF_REPEATS);
                let w = if *guard { fault::OUTPUT_LIMIT } else { 0 };
                let next = after_write(d.state, tick, w);
                prop_assert!(order(next.mode) >= order(d.state.mode));
                if w != 0 {
                    prop_assert!(!matches!(next.mode, Mode::Homing | Mode::Running));
                    prop_assert!(next.latched & fault::OUTPUT_LIMIT != 0);
                }
                s = next;
                if d.done {
                    break;
                }
            }
        }
    }
}
