//! Drives 1 km of ploughing at 100 Hz through `Plant::step` with a fixed hitch and prints the
//! wall time and the real-time factor. Target: under 0.2 s (over 2500x real time).
//!
//! Run: `cargo run --release -p hitchbench-plant --example km_bench [-- --undulating]
//! [--fixed-point]` (`--undulating`: bench-configs/fields/undulating.toml, 10 m x 0.10 m sine,
//! repeated to 1 km: every step then solves a new pose, no memoised plough force applies;
//! `--fixed-point`: the reference coupling instead of Newton; `--command`: the hitch held by a
//! position command through the lift (the tractor's servo and the electro-hydraulic lift's
//! substeps) instead of a measured position; `--first-order`: the first-order actuator instead
//! of the electro-hydraulic lift; `--static`: the static solve, `[dynamics] model = "static"`,
//! instead of pitch and bounce (`--dynamic`, "rigid_body", the default); the shipped drive is
//! the engine with a CVT (its
//! dynamic vehicle motion, the wheel speed an outcome, starting from rest); `--engine` keeps
//! it, `--prescribed`: `drive = "prescribed_wheel_speed"`, the paper's mode; `--oil-compliance`:
//! with `--dynamic`, the oil as a static compliance, `actuator.hydraulic.implement_on_oil =
//! false`, instead of the implement on the oil column, the default). Also prints the
//! mean coupling passes and Newton iterations per step, and the per-step wall time's median,
//! 99th percentile and maximum.

use hitchbench_plant::config::{Coupling, PlantConfig};
use hitchbench_plant::field::FieldProfile;
use hitchbench_plant::plant::{HitchInput, OperatingHitch, Plant, PlantInputs};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut cfg = PlantConfig::from_toml_str(
        include_str!("../../../bench-configs/default.toml"),
        "default.toml",
    )?;
    if std::env::args().any(|a| a == "--fixed-point") {
        cfg.solver.coupling = Coupling::FixedPoint;
    }
    if std::env::args().any(|a| a == "--first-order") {
        cfg.actuator.model = hitchbench_plant::hitch_actuator::ActuatorModel::FirstOrder;
    }
    if std::env::args().any(|a| a == "--oil-compliance") {
        cfg.actuator.hydraulic.implement_on_oil = false;
    }
    if std::env::args().any(|a| a == "--dynamic") {
        cfg.dynamics.model = hitchbench_plant::config::DynamicsModel::RigidBody;
    }
    if std::env::args().any(|a| a == "--static") {
        cfg.dynamics.model = hitchbench_plant::config::DynamicsModel::Static;
    }
    if std::env::args().any(|a| a == "--engine") {
        cfg.driveline.drive = hitchbench_plant::driveline::Drive::Engine;
    }
    if std::env::args().any(|a| a == "--prescribed") {
        cfg.driveline.drive = hitchbench_plant::driveline::Drive::PrescribedWheelSpeed;
    }
    let command = std::env::args().any(|a| a == "--command");
    let undulating = std::env::args().any(|a| a == "--undulating");
    let field = if undulating {
        let text = include_str!("../../../bench-configs/fields/undulating.toml")
            .replace("length_m = 200.0", "length_m = 2000.0");
        FieldProfile::from_toml_str(&text, "undulating.toml", std::path::Path::new("."))?
    } else {
        FieldProfile::uniform(cfg.soil, 0.0, 2000.0)
    };
    let dynamic = cfg.dynamics.model == hitchbench_plant::config::DynamicsModel::RigidBody;
    let on_oil = dynamic && cfg.actuator.hydraulic.implement_on_oil;
    let mut plant = Plant::new(cfg, field)?;
    let op = plant.steady_state(OperatingHitch::MeanDepth(0.25), 7.0 / 3.6)?;
    let inputs = PlantInputs {
        hitch: if command {
            HitchInput::Command(op.hitch_position_fraction)
        } else {
            HitchInput::Measured(op.hitch_position_fraction)
        },
        wheel_angular_speed_rad_s: op.wheel_speed_mps / plant.rolling_radius_m(),
    };
    let dt_s = 0.01;
    let start = Instant::now();
    let mut steps: u64 = 0;
    let mut not_converged: u64 = 0;
    let (mut passes, mut newton): (u64, u64) = (0, 0);
    let mut last = *plant.last_outputs();
    let mut step_ns: Vec<u64> = Vec::with_capacity(60_000);
    while last.distance_m < 1000.0 && steps < 10_000_000 {
        let t0 = Instant::now();
        last = plant.step(&inputs, dt_s);
        step_ns.push(t0.elapsed().as_nanos() as u64);
        not_converged += u64::from(last.flags.solver_not_converged);
        let st = plant.last_solve_stats();
        passes += u64::from(st.coupling_iterations);
        newton += u64::from(st.newton_iterations);
        steps += 1;
    }
    let wall_s = start.elapsed().as_secs_f64();
    let sim_s = steps as f64 * dt_s;
    println!(
        "1 km at 100 Hz ({}): {steps} steps, simulated {sim_s:.1} s, wall {wall_s:.4} s, \
         {:.0}x real time, {:.3} us/step, {not_converged} not converged; \
         {:.2} passes, {:.2} Newton iterations per step; \
         final draft {:.1} kN, slip {:.3}, mean depth {:.3} m",
        if undulating { "undulating" } else { "uniform" },
        sim_s / wall_s,
        wall_s / steps as f64 * 1e6,
        passes as f64 / steps as f64,
        newton as f64 / steps as f64,
        last.draft_n / 1e3,
        last.slip,
        last.mean_depth_m
    );
    step_ns.sort_unstable();
    let pct = |q: f64| step_ns[((step_ns.len() - 1) as f64 * q).round() as usize] as f64 / 1e3;
    println!(
        "per step ({}, {}, {}): median {:.3} us, p99 {:.3} us, max {:.1} us",
        if command {
            "position command"
        } else {
            "measured position"
        },
        if std::env::args().any(|a| a == "--first-order") {
            "first-order actuator"
        } else {
            "electro-hydraulic lift"
        },
        match (dynamic, on_oil) {
            (true, true) => "pitch and bounce, implement on the oil",
            (true, false) => "pitch and bounce, oil compliance",
            (false, _) => "static",
        },
        pct(0.5),
        pct(0.99),
        pct(1.0)
    );
    Ok(())
}
