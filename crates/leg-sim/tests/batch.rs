//! Many legs in one rapier world ([`leg_sim::PlantBatch`], the dataset runner's batches) give
//! the rows that one plant per run gives, bit for bit, for any batch size and thread count.

use std::sync::atomic::AtomicBool;

use leg_model::Robot;
use leg_sim::run::run_into;
use leg_sim::{
    Plant, PlantBatch, PlantConfig, RunData, SimOptions, plan_dataset, run_seed,
    simulate_planned_batched, trajectory_set,
};

/// The dataset run by run, each on a `Plant` of its own (the reference).
fn one_plant_per_run(robot: &Robot, set: &str, samples: usize, seed: u64) -> RunData {
    let trajectories = trajectory_set(robot, set, samples, seed).unwrap();
    let plan = plan_dataset(&trajectories, robot.control_period, samples).unwrap();
    let mut out = RunData::default();
    for p in &plan {
        run_into(
            robot,
            &trajectories[p.run],
            run_seed(seed, p.run),
            p.run,
            p.row0,
            p.rows,
            &SimOptions::default(),
            &mut out,
        )
        .unwrap();
    }
    out
}

fn batched(
    robot: &Robot,
    set: &str,
    samples: usize,
    seed: u64,
    legs: usize,
    threads: usize,
) -> RunData {
    let trajectories = trajectory_set(robot, set, samples, seed).unwrap();
    let plan = plan_dataset(&trajectories, robot.control_period, samples).unwrap();
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(|| {
            simulate_planned_batched(
                robot,
                &trajectories,
                &plan,
                seed,
                &SimOptions::default(),
                legs,
                &AtomicBool::new(false),
                |_| {},
            )
        })
        .unwrap()
}

#[test]
fn a_set_stop_flag_ends_the_dataset_with_stopped() {
    let robot = Robot::seed();
    let trajectories = trajectory_set(&robot, "random", 60_000, 1).unwrap();
    let plan = plan_dataset(&trajectories, robot.control_period, 60_000).unwrap();
    let stop = AtomicBool::new(false);
    let finished = std::sync::atomic::AtomicUsize::new(0);
    let r = simulate_planned_batched(
        &robot,
        &trajectories,
        &plan,
        1,
        &SimOptions::default(),
        2,
        &stop,
        |rows| {
            // Stop as soon as the first run is in.
            finished.fetch_add(rows, std::sync::atomic::Ordering::Relaxed);
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
        },
    );
    assert!(matches!(r, Err(leg_sim::SimError::Stopped)), "{r:?}");
    let rows = finished.load(std::sync::atomic::Ordering::Relaxed);
    assert!(
        rows > 0 && rows < 60_000,
        "stopped early: {rows} rows finished"
    );
}

#[test]
fn batched_datasets_are_the_per_run_datasets_bit_for_bit() {
    let mut effects_robot = Robot::seed();
    // The fourth DoF (backlash rotor), friction and every sensing effect on the way.
    effects_robot.effects.knee_backlash = 0.01;
    effects_robot.effects.knee_coulomb = 0.2;
    effects_robot.effects.state_delay = 0.002;
    effects_robot.effects.encoder_noise = 1e-4;
    effects_robot.effects.grf_noise = 0.3;
    effects_robot.effects.sensor_lag = 0.003;
    for (robot, set) in [(Robot::seed(), "random"), (effects_robot, "cubic")] {
        let samples = 45_000;
        let want = one_plant_per_run(&robot, set, samples, 5);
        let runs = want.columns[11].last().copied().unwrap_or(0.0) as usize + 1;
        assert!(
            runs >= 4,
            "{set}: several runs, so that slots are refilled: {runs}"
        );
        assert_eq!(want.len(), samples);
        for (legs, threads) in [(1, 1), (3, 2), (16, 1)] {
            let got = batched(&robot, set, samples, 5, legs, threads);
            assert!(
                got == want,
                "{set}: {legs} legs per world on {threads} threads differ"
            );
        }
    }
}

#[test]
fn a_batch_slot_is_a_plant_and_slots_can_be_refilled() {
    let robot = Robot::seed();
    let mut batch = PlantBatch::new(&robot, PlantConfig::default(), 3).unwrap();
    let heights = [0.2, 0.25, 0.3];
    let mut plants: Vec<Plant> = heights
        .iter()
        .map(|h| Plant::new(&robot, *h).unwrap())
        .collect();
    for (s, h) in heights.iter().enumerate() {
        assert_eq!(batch.insert(s, *h).unwrap(), plants[s].state());
    }
    let hold = |s: leg_sim::PlantState, q0: [f64; 2], k: usize| {
        let w = (k as f64 * 0.004).sin();
        [0, 1].map(|j| 60.0 * (q0[j] + 0.15 * w - s.q[j]) - 2.0 * s.dq[j])
    };
    let mut q0: Vec<[f64; 2]> = plants.iter().map(|p| p.state().q).collect();
    for k in 0..1500 {
        if k == 700 {
            // A new leg in the middle slot, as the dataset runner refills a finished one.
            plants[1] = Plant::new(&robot, 0.22).unwrap();
            batch.insert(1, 0.22).unwrap();
            q0[1] = plants[1].state().q;
        }
        for s in 0..3 {
            let tau = hold(plants[s].state(), q0[s], k);
            plants[s].step(tau);
            batch.set_torque(s, tau);
        }
        batch.step();
        for (s, p) in plants.iter().enumerate() {
            assert_eq!(batch.state(s), Some(p.state()), "slot {s}, tick {k}");
        }
    }
    batch.remove(0);
    assert_eq!(batch.state(0), None);
    assert!(batch.insert(3, 0.2).is_err(), "slot out of range");
}
