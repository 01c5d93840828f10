//! Encode + decode throughput of the ISOBUS messages (target >= 5 M frames/s per core).
//! Each iteration encodes one frame of every plant->ECU message from fixed values and decodes
//! it again (all signals); criterion reports elements (frames) per second.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use hitchbench_can::codec::SignalValue;
use hitchbench_can::{Database, MappedCodec};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let db = Database::isobus();
    let msgs: Vec<_> = db.messages().to_vec();
    // Values within range and off the missing ranges: snap to raw 1/3 of the valid raw span.
    let vals: Vec<Vec<Option<f64>>> = msgs
        .iter()
        .map(|m| {
            m.signals
                .iter()
                .map(|s| Some((s.raw_limits().1 / 3.0).round() * s.factor + s.offset))
                .collect()
        })
        .collect();
    let mut g = c.benchmark_group("isobus");
    g.throughput(Throughput::Elements(msgs.len() as u64));
    g.bench_function("encode+decode, all signals, per frame", |b| {
        let mut out = [SignalValue::Absent; 16];
        b.iter(|| {
            let mut acc = 0.0;
            for (m, v) in msgs.iter().zip(&vals) {
                let f = m
                    .encode(black_box(v), None)
                    .unwrap_or_else(|_| unreachable!());
                let mm = db
                    .message_for(black_box(&f))
                    .unwrap_or_else(|| unreachable!());
                mm.decode_into(&f, &mut out);
                acc += out[0].value().unwrap_or(0.0);
            }
            black_box(acc)
        })
    });
    let codec = MappedCodec::isobus();
    let frames = codec
        .encode_outgoing(hitchbench_can::Direction::PlantToEcu, &|n: &str| {
            if n.starts_with("lockstep") {
                Some(1.0)
            } else {
                Some(0.5)
            }
        })
        .unwrap_or_default();
    g.throughput(Throughput::Elements(frames.len() as u64));
    g.bench_function("mapped decode (SI, bench names), per frame", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for f in &frames {
                codec.decode_incoming_with(black_box(f), |_, v| acc += v.unwrap_or(0.0));
            }
            black_box(acc)
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
