//! Bench binary: the embedded default run (1 km, virtual lockstep, emulated ECU, recording to a
//! temporary MCAP) timed end to end in this process, several times; prints min / median / max
//! wall time and the real-time factor. `cargo bench -p hitchbench-service --bench lockstep`.
use hitchbench_service::clock::RtOptions;
use hitchbench_service::run::{ClockMode, RunOptions};
use hitchbench_service::{Overrides, RunConfig};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

fn main() {
    let runs: usize = std::env::var("HITCHBENCH_BENCH_RUNS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    let dir = tempfile::tempdir().expect("temp dir");
    let mut cfg = RunConfig::embedded_default().expect("embedded default");
    cfg.apply(&Overrides {
        distance_m: Some(1000.0),
        ..Default::default()
    })
    .expect("overrides");
    let mut walls = Vec::new();
    let mut last = None;
    for i in 0..runs {
        let opts = RunOptions {
            clock: ClockMode::Lockstep,
            iface: None,
            allow_tx: false,
            out: Some(dir.path().join(format!("bench-{i}.mcap"))),
            overwrite: false,
            record_inline: false,
            record_decoded: true,
            scores: None,
            rt: RtOptions::default(),
            version: "bench".into(),
            git_revision: "bench".into(),
            stop: Arc::new(AtomicBool::new(false)),
            progress: None,
            hooks: Default::default(),
            ecu_process: None,
            live: None,
        };
        let t = std::time::Instant::now();
        let r = hitchbench_service::run(&cfg, &opts).expect("run");
        walls.push(t.elapsed().as_secs_f64());
        last = Some(r);
    }
    walls.sort_by(f64::total_cmp);
    let r = last.expect("at least one run");
    let s = &r.summary;
    println!(
        "lockstep 1 km in process: {} runs, wall min {:.3} s, median {:.3} s, max {:.3} s; {} steps ({:.2} us/step), sim {:.1} s, {} messages recorded, dropped {}",
        runs,
        walls.first().copied().unwrap_or(0.0),
        walls.get(walls.len() / 2).copied().unwrap_or(0.0),
        walls.last().copied().unwrap_or(0.0),
        s.steps,
        walls.first().copied().unwrap_or(0.0) / s.steps.max(1) as f64 * 1e6,
        s.sim_time_s,
        s.recorded_messages,
        s.dropped_records
    );
}
