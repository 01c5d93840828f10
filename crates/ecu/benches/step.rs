//! Cost of one controller step and of one lockstep exchange (decode, step, encode).
//! `cargo bench -p hitchbench-ecu --bench step`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use hitchbench_can::{Frame, MappedCodec};
use hitchbench_ecu::{
    ClockMode, ControlMode, ControllerInputs, DraftSetpoint, EcuConfig, EcuNode, EcuParams,
    HitchController, HitchRequest, Measurement, OperatorSettings,
};

fn operator() -> OperatorSettings {
    OperatorSettings {
        mode: ControlMode::Mixed,
        position_setpoint: 0.3,
        draft_setpoint: DraftSetpoint::Learned,
        mix: 0.7,
        slip_limit: Some(0.15),
        request: HitchRequest::Work,
    }
}

fn controller_step(c: &mut Criterion) {
    let mut ctl = HitchController::new(EcuParams::default());
    let mut k = 0_u32;
    c.bench_function("controller_step", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            let wobble = f64::from(k % 200) / 200.0;
            let inputs = ControllerInputs {
                hitch_position: Measurement::aged(0.3 + 0.1 * wobble, 0.02),
                draft_n: Measurement::aged(30_000.0 + 8_000.0 * wobble, 0.05),
                wheel_speed_mps: Measurement::fresh(2.2),
                ground_speed_mps: Measurement::fresh(2.2 * (0.95 - 0.15 * wobble)),
                engine_speed_rpm: Measurement::missing(),
                wheel_distance_m: Measurement::missing(),
                operator: operator(),
            };
            black_box(ctl.step(black_box(&inputs), 0.01))
        })
    });
}

fn lockstep_exchange(c: &mut Criterion) {
    let codec = MappedCodec::isobus();
    let config = EcuConfig {
        params: EcuParams::default(),
        operator: operator(),
    };
    let mut node = EcuNode::new(config, codec.clone(), ClockMode::Lockstep).expect("node");
    // isobus.md example Rear Hitch Status: 40 %, 25 kN.
    let status = Frame::from_parts(
        0x0CFE_45F0,
        [0x64, 0x40, 0x9B, 0xC4, 0x86, 0x3F, 0x00, 0x00],
    );
    let tick_msg = codec.message("HbLockstepTick").expect("tick");
    let mut k = 0_u32;
    c.bench_function("lockstep_exchange_status_tick_command", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            let tick = codec
                .encode_message(
                    tick_msg,
                    &[
                        ("lockstep_tick", f64::from(k)),
                        ("lockstep_time_s", f64::from(k % 1_000_000) * 0.01),
                    ],
                )
                .expect("tick");
            node.on_frame(&status, 0.0).expect("status");
            black_box(node.on_frame(black_box(&tick), 0.0).expect("tick"))
        })
    });
}

criterion_group!(benches, controller_step, lockstep_exchange);
criterion_main!(benches);
