//! Recorder throughput: CAN-frame-sized messages into a zstd-chunked MCAP file.
//!
//! Run: `CARGO_TARGET_DIR=... cargo bench -p hitchbench-record --bench recorder`
//!
//! - `serialise/*`: one `/can/rx` JSON payload, hand-written writer vs serde_json of an
//!   equivalent struct (the comparison that justifies the hand-written writer).
//! - `writer/*`: [`RecordingWriter`] alone on a file (serialisation, MCAP, zstd, file).
//! - `recorder/*`: the whole path the service uses: caller -> bounded queue -> writer thread ->
//!   serialisation -> MCAP -> zstd -> file, including `finish()`. Target: >= 10^6 messages/s.

use std::fs::File;
use std::hint::black_box;
use std::io::BufWriter;

use base64::Engine as _;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use hitchbench_record::json::{json_string, write_can_frame};
use hitchbench_record::{
    CanDirection, CanFrameRecord, Record, Recorder, RecorderOptions, RecordingWriter, RunInfo,
    WriterOptions,
};
use serde::Serialize;

/// The allocator of the `hitchbench` binary (src/main.rs): the queue hands payloads from the
/// caller's thread to the writer's, where glibc malloc's arena lock made both wait.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

const N: u64 = 200_000;

/// ISOBUS-like traffic: a handful of PGNs with changing payloads.
fn frame(i: u64) -> CanFrameRecord {
    let ids = [0x0CFE_48F0u32, 0x0CFE_49F0, 0x18FE_F1F0, 0x0CFD_0A8C];
    let c = (i as u32).to_le_bytes();
    let id = ids.get((i % 4) as usize).copied().unwrap_or(0);
    CanFrameRecord::new(id, true, &[c[0], c[1], 0x40, 0xE2, c[2], 0x00, 0xFA, 0x15])
        .unwrap_or_else(|| unreachable!())
        .with_kernel_timestamp_ns(1_765_553_400_000_000_000 + i * 1_000)
}

#[derive(Serialize)]
struct CanFrameSerde<'a> {
    id: u32,
    extended: bool,
    rtr: bool,
    error: bool,
    dlc: u8,
    data: String,
    interface: &'a str,
    kernel_timestamp_ns: Option<u64>,
}

fn serialise(c: &mut Criterion) {
    let mut g = c.benchmark_group("serialise");
    g.throughput(Throughput::Elements(1));
    let f = frame(12345);
    let iface = json_string("vcan0");
    let mut out = Vec::with_capacity(256);
    g.bench_function("can_frame_handwritten", |b| {
        b.iter(|| {
            out.clear();
            write_can_frame(&mut out, black_box(&f), &iface);
            black_box(out.len())
        })
    });
    g.bench_function("can_frame_serde_json", |b| {
        b.iter(|| {
            out.clear();
            let s = CanFrameSerde {
                id: f.id,
                extended: f.extended,
                rtr: f.rtr,
                error: f.error,
                dlc: f.dlc(),
                data: base64::engine::general_purpose::STANDARD.encode(f.data()),
                interface: "vcan0",
                kernel_timestamp_ns: f.kernel_timestamp_ns,
            };
            serde_json::to_writer(&mut out, black_box(&s)).unwrap_or_default();
            black_box(out.len())
        })
    });
    g.finish();
}

fn writer_alone(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("tempdir: {e}"));
    let mut g = c.benchmark_group("writer");
    g.sample_size(10);
    g.throughput(Throughput::Elements(N));
    {
        g.bench_function("can_frames_zstd", |b| {
            b.iter(|| {
                let path = dir.path().join("w.mcap");
                let file = BufWriter::with_capacity(1 << 20, File::create(&path).unwrap());
                let opts = WriterOptions::default();
                let mut w = RecordingWriter::new(file, &path, &opts, &RunInfo::default()).unwrap();
                let iface = w.add_can_interface("vcan0");
                for i in 0..N {
                    w.write_can(CanDirection::Rx, iface, i * 1_000, &frame(i))
                        .unwrap();
                }
                black_box(w.finish(0).unwrap().1.bytes)
            })
        });
    }
    g.finish();
}

fn recorder_end_to_end(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("tempdir: {e}"));
    let mut g = c.benchmark_group("recorder");
    g.sample_size(10);
    g.throughput(Throughput::Elements(N));
    {
        g.bench_function("can_frames_record_blocking", |b| {
            b.iter(|| {
                let path = dir.path().join("r.mcap");
                // The same file every iteration (a recorder refuses to replace one unasked).
                let opts = RecorderOptions {
                    overwrite: true,
                    ..RecorderOptions::default()
                };
                let rec = Recorder::create(&path, &opts, &RunInfo::default()).unwrap();
                let iface = rec.add_can_interface("vcan0").unwrap();
                for i in 0..N {
                    rec.record_blocking(Record::Can {
                        direction: CanDirection::Rx,
                        interface: iface,
                        log_time_ns: i * 1_000,
                        frame: frame(i),
                    });
                }
                let stats = rec.finish().unwrap();
                assert_eq!(stats.dropped_records, 0);
                black_box(stats.bytes)
            })
        });
    }
    // The real-time path: try_record with a queue deep enough for the burst; any drop fails
    // the bench rather than flattering it.
    g.bench_function("can_frames_try_record", |b| {
        b.iter(|| {
            let path = dir.path().join("t.mcap");
            let opts = RecorderOptions {
                queue_capacity: N as usize,
                overwrite: true,
                ..RecorderOptions::default()
            };
            let rec = Recorder::create(&path, &opts, &RunInfo::default()).unwrap();
            let iface = rec.add_can_interface("vcan0").unwrap();
            for i in 0..N {
                rec.try_record_can(CanDirection::Rx, iface, i * 1_000, frame(i));
            }
            let stats = rec.finish().unwrap();
            assert_eq!(stats.dropped_records, 0);
            black_box(stats.bytes)
        })
    });
    g.finish();
}

/// CPU time (user + system) of the whole process, from `/proc/self/stat` (fields 14 and 15, in
/// USER_HZ = 100 ticks per second on Linux). It includes threads that have exited, such as the
/// recorder's writer thread after `finish()`.
fn process_cpu_time() -> std::time::Duration {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after_comm = stat.rsplit_once(')').map_or("", |(_, rest)| rest);
    let fields: Vec<&str> = after_comm.split_whitespace().collect();
    // After the command name: field 3 (state) is index 0, so utime (14) is 11 and stime (15) 12.
    let ticks: u64 = [11usize, 12]
        .iter()
        .filter_map(|i| fields.get(*i).and_then(|f| f.parse::<u64>().ok()))
        .sum();
    std::time::Duration::from_millis(ticks * 10)
}

/// CPU time of the calling thread (first field of `/proc/thread-self/schedstat`, ns).
fn thread_cpu_time() -> std::time::Duration {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").unwrap_or_default();
    let ns = s
        .split_whitespace()
        .next()
        .and_then(|f| f.parse::<u64>().ok())
        .unwrap_or(0);
    std::time::Duration::from_nanos(ns)
}

/// The end-to-end recorder measured in CPU time rather than wall time: on a shared machine
/// (other builds running) wall time mostly measures the scheduler; CPU time measures what the
/// recorder costs. `thrpt` is then messages per CPU-second over both threads.
fn recorder_cpu(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("tempdir: {e}"));
    let mut g = c.benchmark_group("recorder_cpu");
    g.sample_size(10);
    g.throughput(Throughput::Elements(N * 5));
    let mut caller_cpu = std::time::Duration::ZERO;
    let mut process_cpu = std::time::Duration::ZERO;
    let mut messages = 0u64;
    g.bench_function("can_frames_try_record_process_cpu", |b| {
        b.iter_custom(|iters| {
            let mut total = std::time::Duration::ZERO;
            for _ in 0..iters {
                let path = dir.path().join("c.mcap");
                let opts = RecorderOptions {
                    queue_capacity: (N * 5) as usize,
                    overwrite: true,
                    ..RecorderOptions::default()
                };
                let t0 = process_cpu_time();
                let c0 = thread_cpu_time();
                let rec = Recorder::create(&path, &opts, &RunInfo::default()).unwrap();
                let iface = rec.add_can_interface("vcan0").unwrap();
                for i in 0..N * 5 {
                    rec.try_record_can(CanDirection::Rx, iface, i * 1_000, frame(i));
                }
                let stats = rec.finish().unwrap();
                let dt = process_cpu_time().saturating_sub(t0);
                total += dt;
                process_cpu += dt;
                caller_cpu += thread_cpu_time().saturating_sub(c0);
                messages += N * 5;
                assert_eq!(stats.dropped_records, 0);
            }
            total
        })
    });
    g.finish();
    if messages > 0 {
        let per = |d: std::time::Duration| d.as_secs_f64() * 1e9 / messages as f64;
        let caller_ns = per(caller_cpu);
        let writer_ns = (per(process_cpu) - caller_ns).max(0.0);
        println!(
            "recorder_cpu: caller {caller_ns:.0} ns/msg, writer thread {writer_ns:.0} ns/msg \
             (process ticks are 10 ms: +-{:.0} ns/msg); with the writer on its own core the \
             sustainable rate is {:.2} M msgs/s",
            per(std::time::Duration::from_millis(10)) * 2.0,
            1e3 / writer_ns.max(1.0)
        );
    }
}

criterion_group!(
    benches,
    serialise,
    writer_alone,
    recorder_end_to_end,
    recorder_cpu
);
criterion_main!(benches);
