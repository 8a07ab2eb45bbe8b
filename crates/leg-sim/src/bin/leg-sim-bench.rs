//! Generate the paper's stage-1 dataset size (1,303,309 samples of the sine grid) and print the
//! simulation speed in samples per second.
//!
//! `leg-sim-bench [--samples N] [--iterations K] [--threads T] [--trajectory NAME] [--legs L]`

use std::time::Instant;

use anyhow::{Context, Result, bail};
use leg_model::Robot;
use std::sync::atomic::AtomicBool;

use leg_sim::{
    BATCH_LEGS, PlantConfig, SimOptions, plan_dataset, simulate_planned_batched, trajectory_set,
};

fn main() -> Result<()> {
    let mut samples = 1_303_309usize;
    let mut iterations = PlantConfig::default().solver_iterations;
    let mut threads = 0usize;
    let mut set = String::from("sine-grid");
    let mut legs = BATCH_LEGS;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = |name: &str| args.next().with_context(|| format!("{name} needs a value"));
        match a.as_str() {
            "--samples" => samples = value("--samples")?.parse()?,
            "--iterations" => iterations = value("--iterations")?.parse()?,
            "--threads" => threads = value("--threads")?.parse()?,
            "--trajectory" => set = value("--trajectory")?,
            "--legs" => legs = value("--legs")?.parse()?,
            "-h" | "--help" => {
                println!(
                    "leg-sim-bench [--samples N (1303309)] [--iterations K ({iterations})] \
                     [--threads T (all)] [--trajectory sine-grid|random|cubic|mix] \
                     [--legs L ({BATCH_LEGS})]\n\
                     Simulates N samples with rayon across runs, L legs per rapier world, and \
                     prints samples per second."
                );
                return Ok(());
            }
            other => bail!("unknown argument `{other}` (see --help)"),
        }
    }
    let robot = Robot::seed();
    let trajectories = trajectory_set(&robot, &set, samples, 1)?;
    let options = SimOptions {
        plant: PlantConfig {
            solver_iterations: iterations,
            ..Default::default()
        },
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    let start = Instant::now();
    let plan = plan_dataset(&trajectories, robot.control_period, samples)?;
    let stop = AtomicBool::new(false);
    let data = pool.install(|| {
        simulate_planned_batched(
            &robot,
            &trajectories,
            &plan,
            1,
            &options,
            legs,
            &stop,
            |_| {},
        )
    })?;
    let secs = start.elapsed().as_secs_f64();
    println!(
        "{} samples ({} runs, {set}, {iterations} solver iterations, {} threads, {legs} legs per world) in {secs:.3} s: {:.0} samples/s",
        data.len(),
        data.columns[11].last().map_or(0, |r| *r as usize + 1),
        pool.current_num_threads(),
        data.len() as f64 / secs
    );
    Ok(())
}
