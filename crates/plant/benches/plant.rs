//! Plant-step benchmarks: one warm-started full plant step at 100 Hz, hitch held, ploughing at
//! 25 cm and 7 km/h from the default configuration.
//!
//! - `plant_step`: uniform loam, the static solve (the default). Target: median <= 2 us.
//! - `plant_step_dynamic`: the same with pitch and bounce (`[dynamics] model = "rigid_body"`).
//! - `plant_step_undulating` / `plant_step_undulating_dynamic`: the undulating field
//!   (bench-configs/fields/undulating.toml, 10 m x 0.10 m sine, repeated to 50 km): every step
//!   solves a new pose. Criterion reports the median; the per-step 99th percentile comes from
//!   `km_bench` (`--undulating [--dynamic]`), which times each step.
//! - `plant_step_undulating_command` / `plant_step_undulating_dynamic_command` /
//!   `plant_step_undulating_dynamic_command_compliance`: the undulating field with the hitch held
//!   by a position command through the electro-hydraulic lift (servo, valve, oil) instead of a
//!   measured position: static; pitch and bounce with the implement on the oil column (the
//!   default); pitch and bounce with the oil as a static compliance (`implement_on_oil = false`).
//! - `plant_step_fluctuating`: uniform loam with the seeded soil-force fluctuation (cv 0.12,
//!   correlation length 1 m, 50 km): every step a new force and pose, as on the undulating
//!   field.
//!
//! Run: `cargo bench -p hitchbench-plant --bench plant`

use criterion::{Criterion, criterion_group, criterion_main};
use hitchbench_plant::config::{DynamicsModel, PlantConfig};
use hitchbench_plant::field::{FieldProfile, Fluctuation};
use hitchbench_plant::plant::{HitchInput, OperatingHitch, Plant, PlantInputs};
use std::hint::black_box;

#[derive(Clone, Copy, PartialEq)]
enum Ground {
    Uniform,
    Undulating,
    Fluctuating,
}

/// How the hitch is held: a measured position, or a position command through the lift with
/// the implement on the oil column or with the oil as a static compliance.
#[derive(Clone, Copy, PartialEq)]
enum Hold {
    Measured,
    CommandOnOil,
    CommandCompliance,
}

fn ploughing_plant(ground: Ground, dynamics: DynamicsModel, hold: Hold) -> (Plant, PlantInputs) {
    let mut cfg = PlantConfig::from_toml_str(
        include_str!("../../../bench-configs/default.toml"),
        "default.toml",
    )
    .expect("default config");
    cfg.dynamics.model = dynamics;
    cfg.actuator.hydraulic.implement_on_oil = hold != Hold::CommandCompliance;
    let field = match ground {
        Ground::Undulating => {
            let text = include_str!("../../../bench-configs/fields/undulating.toml")
                .replace("length_m = 200.0", "length_m = 50000.0");
            FieldProfile::from_toml_str(&text, "undulating.toml", std::path::Path::new("."))
                .expect("undulating field")
        }
        Ground::Uniform => FieldProfile::uniform(cfg.soil, 0.0, 1.0e6),
        Ground::Fluctuating => FieldProfile::uniform(cfg.soil, 0.0, 5.0e4).with_fluctuation(Some(
            Fluctuation::new(1, 0.12, 1.0, 5.0e4).expect("fluctuation"),
        )),
    };
    let mut plant = Plant::new(cfg, field).expect("plant");
    let op = plant
        .steady_state(OperatingHitch::MeanDepth(0.25), 7.0 / 3.6)
        .expect("operating point");
    let inputs = PlantInputs {
        hitch: if hold == Hold::Measured {
            HitchInput::Measured(op.hitch_position_fraction)
        } else {
            HitchInput::Command(op.hitch_position_fraction)
        },
        wheel_angular_speed_rad_s: op.wheel_speed_mps / plant.rolling_radius_m(),
    };
    // Settle at the operating point.
    for _ in 0..200 {
        plant.step(&inputs, 0.01);
    }
    (plant, inputs)
}

fn bench(c: &mut Criterion, name: &str, ground: Ground, dynamics: DynamicsModel) {
    bench_held(c, name, ground, dynamics, Hold::Measured);
}

fn bench_held(c: &mut Criterion, name: &str, ground: Ground, dynamics: DynamicsModel, hold: Hold) {
    let (mut plant, inputs) = ploughing_plant(ground, dynamics, hold);
    c.bench_function(name, |b| {
        b.iter(|| black_box(plant.step(black_box(&inputs), 0.01)))
    });
}

fn plant_step(c: &mut Criterion) {
    bench(c, "plant_step", Ground::Uniform, DynamicsModel::Static);
    bench(
        c,
        "plant_step_dynamic",
        Ground::Uniform,
        DynamicsModel::RigidBody,
    );
    bench(
        c,
        "plant_step_undulating",
        Ground::Undulating,
        DynamicsModel::Static,
    );
    bench(
        c,
        "plant_step_undulating_dynamic",
        Ground::Undulating,
        DynamicsModel::RigidBody,
    );
    for (name, dynamics, hold) in [
        (
            "plant_step_undulating_command",
            DynamicsModel::Static,
            Hold::CommandOnOil,
        ),
        (
            "plant_step_undulating_dynamic_command",
            DynamicsModel::RigidBody,
            Hold::CommandOnOil,
        ),
        (
            "plant_step_undulating_dynamic_command_compliance",
            DynamicsModel::RigidBody,
            Hold::CommandCompliance,
        ),
    ] {
        bench_held(c, name, Ground::Undulating, dynamics, hold);
    }
    bench(
        c,
        "plant_step_fluctuating",
        Ground::Fluctuating,
        DynamicsModel::Static,
    );
}

criterion_group!(benches, plant_step);
criterion_main!(benches);
