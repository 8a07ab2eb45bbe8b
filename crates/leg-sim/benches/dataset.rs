//! Benchmark (harness = false): simulation speed in samples per second, single runs and the
//! parallel dataset. `cargo bench -p leg-sim` prints the figures; the full paper-size dataset
//! (1,303,309 samples) runs with `LEG_SIM_BENCH_FULL=1` or through the `leg-sim-bench` binary.

use std::time::Instant;

use leg_model::Robot;
use leg_sim::{PlantConfig, SimOptions, simulate_dataset_with, trajectory_set};

fn measure(samples: usize, iterations: usize) {
    let robot = Robot::seed();
    let trajectories = trajectory_set(&robot, "sine-grid", samples, 1).expect("trajectories");
    let options = SimOptions {
        plant: PlantConfig {
            solver_iterations: iterations,
            ..Default::default()
        },
    };
    let start = Instant::now();
    let data = simulate_dataset_with(&robot, &trajectories, 1, samples, &options, |_| {})
        .expect("simulation");
    let secs = start.elapsed().as_secs_f64();
    println!(
        "dataset {samples} samples, {iterations} solver iterations, {} threads: {secs:.3} s, {:.0} samples/s",
        rayon::current_num_threads(),
        data.len() as f64 / secs
    );
}

fn main() {
    let full = std::env::var_os("LEG_SIM_BENCH_FULL").is_some();
    let samples = if full { 1_303_309 } else { 200_000 };
    for iterations in [2, 4] {
        measure(samples, iterations);
    }
}
