//! `plant_step`: one warm-started full plant step (hitch held, ploughing at 25 cm, 7 km/h,
//! uniform loam, 100 Hz). Target: median <= 2 us.
//!
//! Run: `cargo bench -p hitchbench-plant --bench plant`

use criterion::{Criterion, criterion_group, criterion_main};
use hitchbench_plant::config::PlantConfig;
use hitchbench_plant::field::FieldProfile;
use hitchbench_plant::plant::{HitchInput, OperatingHitch, Plant, PlantInputs};
use std::hint::black_box;

fn ploughing_plant() -> (Plant, PlantInputs) {
    let cfg = PlantConfig::from_toml_str(
        include_str!("../../../bench-configs/default.toml"),
        "default.toml",
    )
    .expect("default config");
    let field = FieldProfile::uniform(cfg.soil, 0.0, 1.0e6);
    let mut plant = Plant::new(cfg, field).expect("plant");
    let op = plant
        .steady_state(OperatingHitch::MeanDepth(0.25), 7.0 / 3.6)
        .expect("operating point");
    let inputs = PlantInputs {
        hitch: HitchInput::Measured(op.hitch_position_fraction),
        wheel_angular_speed_rad_s: op.wheel_speed_mps / plant.rolling_radius_m(),
    };
    // Settle at the operating point.
    for _ in 0..200 {
        plant.step(&inputs, 0.01);
    }
    (plant, inputs)
}

fn plant_step(c: &mut Criterion) {
    let (mut plant, inputs) = ploughing_plant();
    c.bench_function("plant_step", |b| {
        b.iter(|| black_box(plant.step(black_box(&inputs), 0.01)))
    });
}

criterion_group!(benches, plant_step);
criterion_main!(benches);
