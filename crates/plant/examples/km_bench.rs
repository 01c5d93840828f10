//! Drives 1 km of ploughing at 100 Hz through `Plant::step` with a fixed hitch and prints the
//! wall time and the real-time factor. Target: under 0.2 s (over 2500x real time).
//!
//! Run: `cargo run --release -p hitchbench-plant --example km_bench [-- --undulating]
//! [--fixed-point]` (`--undulating`: bench-configs/fields/undulating.toml, 10 m x 0.10 m sine,
//! repeated to 1 km: every step then solves a new pose, no memoised plough force applies;
//! `--fixed-point`: the reference coupling instead of Newton). Also prints the mean coupling
//! passes and Newton iterations per step.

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
    let undulating = std::env::args().any(|a| a == "--undulating");
    let field = if undulating {
        let text = include_str!("../../../bench-configs/fields/undulating.toml")
            .replace("length_m = 200.0", "length_m = 2000.0");
        FieldProfile::from_toml_str(&text, "undulating.toml", std::path::Path::new("."))?
    } else {
        FieldProfile::uniform(cfg.soil, 0.0, 2000.0)
    };
    let mut plant = Plant::new(cfg, field)?;
    let op = plant.steady_state(OperatingHitch::MeanDepth(0.25), 7.0 / 3.6)?;
    let inputs = PlantInputs {
        hitch: HitchInput::Measured(op.hitch_position_fraction),
        wheel_angular_speed_rad_s: op.wheel_speed_mps / plant.rolling_radius_m(),
    };
    let dt_s = 0.01;
    let start = Instant::now();
    let mut steps: u64 = 0;
    let mut not_converged: u64 = 0;
    let (mut passes, mut newton): (u64, u64) = (0, 0);
    let mut last = *plant.last_outputs();
    while last.distance_m < 1000.0 && steps < 10_000_000 {
        last = plant.step(&inputs, dt_s);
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
    Ok(())
}
