//! Encode + decode throughput per CPU-second of the measuring thread
//! (`CLOCK_THREAD_CPUTIME_ID`), i.e. per core, independent of how loaded the machine is.
//! The criterion bench `codec` gives the wall-clock figure. Prints frames/s.

use hitchbench_can::Database;
use hitchbench_can::codec::SignalValue;
use std::hint::black_box;

fn thread_cpu_s() -> f64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into a live timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

fn main() {
    let db = Database::isobus();
    let msgs = db.messages();
    let vals: Vec<Vec<Option<f64>>> = msgs
        .iter()
        .map(|m| {
            m.signals
                .iter()
                .map(|s| Some((s.raw_limits().1 / 3.0).round() * s.factor + s.offset))
                .collect()
        })
        .collect();
    let mut out = [SignalValue::Absent; 16];
    let mut run = |rounds: usize| {
        let mut acc = 0.0;
        for _ in 0..rounds {
            for (m, v) in msgs.iter().zip(&vals) {
                let Ok(f) = m.encode(black_box(v), None) else {
                    continue;
                };
                if let Some(mm) = db.message_for(black_box(&f)) {
                    mm.decode_into(&f, &mut out);
                    acc += out[0].value().unwrap_or(0.0);
                }
            }
        }
        black_box(acc);
    };
    run(100_000); // warm-up
    let rounds = 2_000_000;
    let t0 = thread_cpu_s();
    run(rounds);
    let cpu = thread_cpu_s() - t0;
    let frames = (rounds * msgs.len()) as f64;
    println!(
        "codec_cpu: {} ISOBUS messages, {frames:.0} frames encoded+decoded in {cpu:.3} CPU-s: {:.2} M frames/s per core ({:.0} ns/frame)",
        msgs.len(),
        frames / cpu / 1e6,
        cpu / frames * 1e9
    );
}
