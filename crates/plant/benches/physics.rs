//! Physics-block micro-benchmarks: McKyes warm/cold, slip inversion, field sampling.
//! Run: `cargo bench -p hitchbench-plant --bench physics -- --quick`.

use criterion::{Criterion, criterion_group, criterion_main};
use hitchbench_plant::field::FieldProfile;
use hitchbench_plant::plough::{BodyGeometry, mckyes_body_force, mckyes_body_force_warm};
use hitchbench_plant::soil::Soil;
use hitchbench_plant::tire::{BrixiusConstants, TractionBasis, invert_slip};
use std::hint::black_box;
use std::path::Path;

fn plough(c: &mut Criterion) {
    let soil = Soil::loam();
    let body = BodyGeometry::mouldboard_default();
    let v = 7.0 / 3.6;
    c.bench_function("mckyes_cold", |b| {
        b.iter(|| {
            mckyes_body_force(
                black_box(&soil),
                black_box(&body),
                black_box(0.25),
                black_box(v),
            )
        })
    });
    let beta = mckyes_body_force(&soil, &body, 0.25, v).failure_angle_rad;
    // Warm start from the previous step's beta at a slightly different depth (a 100 Hz step).
    c.bench_function("mckyes_warm", |b| {
        b.iter(|| {
            mckyes_body_force_warm(
                black_box(&soil),
                black_box(&body),
                black_box(0.2505),
                black_box(v),
                black_box(beta),
            )
        })
    });
    c.bench_function("mckyes_warm_5_bodies", |b| {
        b.iter(|| {
            let mut h = 0.0;
            for i in 0..5 {
                let d = 0.24 + 0.005 * i as f64;
                h += mckyes_body_force_warm(black_box(&soil), &body, black_box(d), v, beta)
                    .horizontal_n;
            }
            h
        })
    });
}

fn tire(c: &mut Criterion) {
    let k = BrixiusConstants::default();
    c.bench_function("invert_slip_net", |b| {
        b.iter(|| {
            invert_slip(
                black_box(&k),
                black_box(32.0),
                black_box(0.42),
                TractionBasis::Net,
            )
        })
    });
    c.bench_function("invert_slip_gross", |b| {
        b.iter(|| {
            invert_slip(
                black_box(&k),
                black_box(32.0),
                black_box(0.42),
                TractionBasis::Gross,
            )
        })
    });
}

fn field(c: &mut Criterion) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../bench-configs/fields");
    for name in [
        "dry-to-wet.toml",
        "wet-to-dry-undulating.toml",
        "patchy-clay.toml",
    ] {
        let f = FieldProfile::from_path(&dir.join(name)).expect("shipped field file");
        let len = f.length_m();
        let mut d = 0.0;
        // Sequential sampling as the plant does it: +2 cm per step (7 km/h at 100 Hz).
        c.bench_function(&format!("field_sample_sequential/{name}"), |b| {
            b.iter(|| {
                d += 0.0194;
                if d > len {
                    d = 0.0;
                }
                f.sample(black_box(d))
            })
        });
    }
}

/// Reference: one libm exp and one tan, to read the figures above against this machine's
/// speed (and its load: the shared build machine runs other jobs).
fn reference(c: &mut Criterion) {
    c.bench_function("reference_exp", |b| b.iter(|| black_box(-0.75f64).exp()));
    c.bench_function("reference_tan", |b| b.iter(|| black_box(0.7f64).tan()));
}

criterion_group!(benches, plough, tire, field, reference);
criterion_main!(benches);
