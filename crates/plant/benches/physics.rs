//! Physics-block micro-benchmarks: McKyes warm/cold, slip inversion, field sampling.
//! Run: `cargo bench -p hitchbench-plant --bench physics -- --quick`.
//!
//! Measured in *thread CPU time* (Linux `CLOCK_THREAD_CPUTIME_ID`), not wall time: the shared
//! build machine runs other jobs, and CPU time leaves out the time this thread waits for a core.
//! `reference_exp` / `reference_tan` give this machine's speed for one libm call.

use criterion::measurement::{Measurement, ValueFormatter};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use hitchbench_plant::field::FieldProfile;
use hitchbench_plant::plough::{BodyGeometry, mckyes_body_force, mckyes_body_force_warm};
use hitchbench_plant::soil::Soil;
use hitchbench_plant::tire::{BrixiusConstants, TractionBasis, invert_slip};
use std::hint::black_box;
use std::path::Path;

/// Thread CPU time [ns] as a criterion measurement.
struct ThreadCpuTime;

#[repr(C)]
struct Timespec {
    tv_sec: i64,
    tv_nsec: i64,
}

unsafe extern "C" {
    /// POSIX clock_gettime from the C library std already links.
    fn clock_gettime(clock_id: i32, tp: *mut Timespec) -> i32;
}

/// Linux CLOCK_THREAD_CPUTIME_ID.
const CLOCK_THREAD_CPUTIME_ID: i32 = 3;

fn thread_cpu_ns() -> u64 {
    let mut ts = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec with the C layout (64-bit Linux).
    let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed");
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

impl Measurement for ThreadCpuTime {
    type Intermediate = u64;
    type Value = u64;
    fn start(&self) -> u64 {
        thread_cpu_ns()
    }
    fn end(&self, i: u64) -> u64 {
        thread_cpu_ns().saturating_sub(i)
    }
    fn add(&self, a: &u64, b: &u64) -> u64 {
        a + b
    }
    fn zero(&self) -> u64 {
        0
    }
    fn to_f64(&self, v: &u64) -> f64 {
        *v as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        &NsFormatter
    }
}

struct NsFormatter;

impl ValueFormatter for NsFormatter {
    fn scale_values(&self, typical: f64, values: &mut [f64]) -> &'static str {
        let (div, unit) = if typical < 1e3 {
            (1.0, "ns (cpu)")
        } else if typical < 1e6 {
            (1e3, "us (cpu)")
        } else {
            (1e6, "ms (cpu)")
        };
        values.iter_mut().for_each(|v| *v /= div);
        unit
    }
    fn scale_throughputs(
        &self,
        _typical: f64,
        throughput: &Throughput,
        values: &mut [f64],
    ) -> &'static str {
        let n = match throughput {
            Throughput::Elements(n) | Throughput::Bytes(n) | Throughput::BytesDecimal(n) => {
                *n as f64
            }
            _ => 1.0,
        };
        values.iter_mut().for_each(|v| *v = n * 1e9 / *v);
        "elem/s (cpu)"
    }
    fn scale_for_machines(&self, _values: &mut [f64]) -> &'static str {
        "ns"
    }
}

type C = Criterion<ThreadCpuTime>;

fn plough(c: &mut C) {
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

fn tire(c: &mut C) {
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

fn field(c: &mut C) {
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
fn reference(c: &mut C) {
    c.bench_function("reference_exp", |b| b.iter(|| black_box(-0.75f64).exp()));
    c.bench_function("reference_tan", |b| b.iter(|| black_box(0.7f64).tan()));
}

criterion_group! {
    name = benches;
    config = Criterion::default().with_measurement(ThreadCpuTime);
    targets = plough, tire, field, reference
}
criterion_main!(benches);
