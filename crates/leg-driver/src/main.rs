//! `leg-driver`: the robot-side binary (see the crate description).

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};
use leg_driver::app::{RunOptions, execute, prepare};
use leg_driver::driver::ExitReason;
use leg_driver::export::export_csv;
use leg_driver::record::Mode;

/// Exit status of `run` when the run ended but its log is incomplete: records were dropped
/// (the log queue was full) or the log could not be written (e.g. a full disk).
const EXIT_LOG_INCOMPLETE: u8 = 3;

#[derive(Parser)]
#[command(
    name = "leg-driver",
    version,
    propagate_version = true,
    about = "CAN motor driver and 1 kHz PD loop with the GRF estimator inside, for the 2-DoF leg (or its simulator)",
    after_help = "Exit status: 0 success; 1 error (bad configuration, failed start, a run stopped \
on a fault, a damaged or gapped log refused by export); 2 bad command line; 3 `run` ended but \
its log is incomplete (records dropped, or the log could not be written, e.g. a full disk)."
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Home, then follow a hip-height trajectory at 1 kHz; print loop statistics at exit.
    Run(RunOptions),
    /// Bring a robot up: bus check, encoders read back with zero torque against the joint
    /// limits, optional set-zero, then a soft start into homing and a safe stop.
    Bringup(leg_driver::app::BringupOptions),
    /// Export a driver log to the project's measured-log CSV format.
    Export {
        /// The MCAP log.
        log: PathBuf,
        /// Output CSV file.
        #[arg(long)]
        csv: PathBuf,
        /// Include homing and stopping ticks (t since the loop started).
        #[arg(long)]
        all: bool,
        /// Replace an existing output file.
        #[arg(long)]
        overwrite: bool,
        /// Export the intact records of a damaged or gapped log and list each gap (without it
        /// such a log is refused).
        #[arg(long)]
        salvage: bool,
    },
    /// Measure this machine's timer latency at the loop's period and real-time settings, with no
    /// loop work (a cyclictest-style baseline for `run`'s deadline misses).
    Latency {
        /// Driver configuration (period and real-time priority); the built-in simulator
        /// configuration when absent.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Seconds to measure.
        #[arg(long, default_value_t = 10.0)]
        duration: f64,
        /// Do not request SCHED_FIFO and mlockall.
        #[arg(long)]
        no_realtime: bool,
    },
    /// Answer on a real CAN interface as the configured motors would, with the simulator behind
    /// them, until Ctrl-C: run `leg-driver run --config C` (with `can.interface` set to the
    /// same interface) against it, over real sockets, before connecting motors.
    Emulate {
        /// The CAN interface (e.g. `vcan0`: `ip link add dev vcan0 type vcan; ip link set vcan0 up`).
        #[arg(long)]
        can: String,
        /// Driver configuration (motors, ids, robot); the built-in simulator configuration
        /// when absent.
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Check a configuration file and print what it resolves to.
    Check {
        /// Driver configuration.
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

/// A run whose log is incomplete (exit status [`EXIT_LOG_INCOMPLETE`]).
#[derive(Debug)]
struct LogIncomplete(String);

impl std::fmt::Display for LogIncomplete {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for LogIncomplete {}

fn main() -> std::process::ExitCode {
    let result = run();
    if let Err(e) = &result
        && let Some(li) = e.downcast_ref::<LogIncomplete>()
    {
        eprintln!("leg-driver: error: {li}");
        return std::process::ExitCode::from(EXIT_LOG_INCOMPLETE);
    }
    grf_infer::report::exit_code("leg-driver", result)
}

fn run() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Run(opts) => {
            leg_driver::signals::install();
            let prepared = prepare(&opts, Some(&leg_observers::boxed))?;
            // Restores the terminal and removes the socket when the run ends.
            let stop_inputs =
                leg_driver::stopinput::StopInputs::start(opts.stop_socket.as_deref(), true)?;
            if stop_inputs.key_active() {
                let _ = writeln!(
                    std::io::stderr(),
                    "leg-driver: any key stops the run safely"
                );
            }
            // After a SIGHUP the terminal may be gone: output that cannot be written is dropped
            // rather than turned into a panic after the motors have stopped.
            let outcome = execute(prepared, &mut |n| {
                let _ = writeln!(std::io::stderr(), "leg-driver: {n}");
            })?;
            drop(stop_inputs);
            let mut out = std::io::stdout().lock();
            let _ = writeln!(out, "{}", outcome.stats.report());
            if let Some(rt) = &outcome.realtime {
                let _ = writeln!(
                    out,
                    "real time: SCHED_FIFO {}, memory locked {}",
                    if rt.fifo { "yes" } else { "no" },
                    if rt.mlocked { "yes" } else { "no" }
                );
            }
            let mut incomplete = None;
            if let Some(report) = &outcome.log {
                let path = opts
                    .log
                    .as_ref()
                    .map(|p| p.display().to_string())
                    .unwrap_or_default();
                let line = report.describe(&path);
                let _ = writeln!(out, "{line}");
                if !report.is_complete() {
                    incomplete = Some(line);
                }
            }
            if let Some(sig) = leg_driver::signals::last_signal() {
                let _ = writeln!(out, "stopped by {sig}");
            }
            let mode = outcome.stats.final_mode.map(Mode::name).unwrap_or("-");
            let _ = writeln!(out, "final mode: {mode}");
            let _ = out.flush();
            let also = if incomplete.is_some() {
                "; the log is incomplete too"
            } else {
                ""
            };
            match outcome.exit {
                ExitReason::Fault(bits) => anyhow::bail!(
                    "stopped on a fault: {}{also}",
                    leg_driver::record::fault::describe(bits)
                ),
                ExitReason::Panic => {
                    anyhow::bail!("the loop panicked; the motors were stopped safely{also}")
                }
                _ => {}
            }
            if let Some(line) = incomplete {
                return Err(LogIncomplete(format!("the log is incomplete: {line}")).into());
            }
            Ok(())
        }
        Cmd::Bringup(o) => {
            leg_driver::signals::install();
            // The terminal key stops only when stdin is not needed for the confirmation.
            let _stop =
                leg_driver::stopinput::StopInputs::start(o.stop_socket.as_deref(), !o.set_zero)?;
            let stats = leg_driver::app::bringup(
                &o,
                &mut |l| {
                    let _ = writeln!(std::io::stdout(), "{l}");
                },
                &mut |q| {
                    let _ = write!(std::io::stderr(), "leg-driver: {q}: ");
                    let mut line = String::new();
                    std::io::stdin().read_line(&mut line).is_ok() && line.trim() == "zero"
                },
            )?;
            let mode = stats.final_mode.map(Mode::name).unwrap_or("-");
            let _ = writeln!(std::io::stdout(), "final mode: {mode}");
            match stats.exit {
                Some(ExitReason::Fault(bits)) => anyhow::bail!(
                    "stopped on a fault: {}",
                    leg_driver::record::fault::describe(bits)
                ),
                Some(ExitReason::Panic) => {
                    anyhow::bail!("the loop panicked; the motors were stopped safely")
                }
                _ => Ok(()),
            }
        }
        Cmd::Export {
            log,
            csv,
            all,
            overwrite,
            salvage,
        } => {
            let s = export_csv(&log, &csv, all, overwrite, salvage)
                .with_context(|| format!("exporting {}", log.display()))?;
            for g in &s.gaps {
                println!("gap: {g}");
            }
            println!(
                "exported {} rows to {} ({} columns: {}){}",
                s.rows,
                csv.display(),
                s.columns.len(),
                s.columns.join(","),
                if s.complete {
                    ""
                } else {
                    "; the log was cut short (killed run): rows up to its last complete chunk"
                }
            );
            if !s.left_out.is_empty() {
                println!("left out (no value on any row): {}", s.left_out.join(","));
            }
            if !s.gaps.is_empty() {
                println!(
                    "salvaged: {} gap(s) listed above; {} row(s) next to gaps left out",
                    s.gaps.len(),
                    s.rows_left_out
                );
            } else if s.rows_left_out > 0 {
                println!(
                    "{} row(s) left out next to {} stretch(es) of ticks the real-time loop skipped (deadline misses)",
                    s.rows_left_out, s.skipped
                );
            }
            if s.nonfinite_required {
                eprintln!(
                    "leg-driver: warning: a required column holds NaN (no load cell?): strict readers will refuse the file"
                );
            }
            Ok(())
        }
        Cmd::Latency {
            config,
            duration,
            no_realtime,
        } => {
            if !(duration.is_finite() && duration > 0.0) {
                anyhow::bail!("--duration must be a positive number of seconds, got {duration}");
            }
            let c = match config {
                Some(p) => leg_driver::config::Config::load(&p)?,
                None => leg_driver::config::Config::builtin_sim()?,
            };
            let priority = (!no_realtime).then_some(c.file.realtime.priority);
            let r = leg_driver::latency::measure(c.period, duration, priority)
                .context("starting the latency thread")?;
            if let Some(rt) = r.realtime.as_ref().filter(|rt| !rt.warning.is_empty()) {
                eprintln!("leg-driver: {}", rt.warning);
            }
            println!("{}", r.report());
            Ok(())
        }
        Cmd::Emulate { can, config } => {
            leg_driver::signals::install();
            let c = match config {
                Some(p) => leg_driver::config::Config::load(&p)?,
                None => leg_driver::config::Config::builtin_sim()?,
            };
            eprintln!(
                "leg-driver: emulating motors hip (id {}) and knee (id {}) on {can} ({}); Ctrl-C stops",
                c.file.motors.hip.id,
                c.file.motors.knee.id,
                c.file.motors.protocol.name()
            );
            let stop = std::sync::atomic::AtomicBool::new(false);
            let s = leg_driver::emulate::emulate(&c, &can, &stop)?;
            println!(
                "emulated: {} frames to the motors, {} replies to the bus, {} other frames ignored, {} plant steps",
                s.to_motors, s.to_bus, s.ignored, s.steps
            );
            Ok(())
        }
        Cmd::Check { config } => {
            let c = match config {
                Some(p) => leg_driver::config::Config::load(&p)?,
                None => leg_driver::config::Config::builtin_sim()?,
            };
            println!(
                "config {}: robot {}, motors hip id {} / knee id {}, period {} s, PD kp {} kd {}",
                c.source,
                c.robot.name,
                c.file.motors.hip.id,
                c.file.motors.knee.id,
                c.period,
                c.pd.kp,
                c.pd.kd
            );
            Ok(())
        }
    }
}
