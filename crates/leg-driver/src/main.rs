//! `leg-driver`: the robot-side binary (see the crate description).

use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};
use leg_driver::app::{RunOptions, execute, prepare};
use leg_driver::driver::ExitReason;
use leg_driver::export::export_csv;

#[derive(Parser)]
#[command(
    name = "leg-driver",
    version,
    propagate_version = true,
    about = "CAN motor driver and 1 kHz PD loop with the GRF estimator inside, for the 2-DoF leg (or its simulator)"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Home, then follow a hip-height trajectory at 1 kHz; print loop statistics at exit.
    Run(RunOptions),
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
    /// Check a configuration file and print what it resolves to.
    Check {
        /// Driver configuration.
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

fn main() -> std::process::ExitCode {
    grf_infer::report::exit_code("leg-driver", run())
}

fn run() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Run(opts) => {
            leg_driver::signals::install();
            let prepared = prepare(&opts, Some(&leg_observers::boxed))?;
            let outcome = execute(prepared, &mut |n| eprintln!("leg-driver: {n}"))?;
            println!("{}", outcome.stats.report());
            if let Some(rt) = &outcome.realtime {
                println!(
                    "real time: SCHED_FIFO {}, memory locked {}",
                    if rt.fifo { "yes" } else { "no" },
                    if rt.mlocked { "yes" } else { "no" }
                );
            }
            if let Some(n) = outcome.written {
                let path = opts
                    .log
                    .as_ref()
                    .map(|p| p.display().to_string())
                    .unwrap_or_default();
                println!("log: {n} tick records written to {path}");
            }
            if let ExitReason::Fault(bits) = outcome.exit {
                anyhow::bail!(
                    "stopped on a fault: {}",
                    leg_driver::record::fault::describe(bits)
                );
            }
            Ok(())
        }
        Cmd::Export {
            log,
            csv,
            all,
            overwrite,
        } => {
            let s = export_csv(&log, &csv, all, overwrite)
                .with_context(|| format!("exporting {}", log.display()))?;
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
