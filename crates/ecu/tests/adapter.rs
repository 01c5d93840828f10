//! The bus adapter: frames in, frames out, in real time and lockstep, sans-IO and on the
//! in-memory bus. Input frames are the byte examples of isobus.md (checked there with cantools)
//! and the command frame is checked byte for byte against the layout of PGN 65090.

use hitchbench_can::bus::MemoryBus;
use hitchbench_can::{Bus, BusEvent, Frame, MappedCodec, SignalMap};
use hitchbench_ecu::adapter::{self, AdapterError};
use hitchbench_ecu::{
    ClockMode, ControlMode, ControllerState, DraftSetpoint, EcuConfig, EcuNode, ExitReason,
    HitchRequest, OperatorSettings,
};

/// isobus.md: Rear Hitch Status, position 40 %, in work, lower link force 24 %, draft 25 000 N,
/// exit code 63, from 0xF0 at priority 3.
const HITCH_STATUS_40: [u8; 8] = [0x64, 0x40, 0x9B, 0xC4, 0x86, 0x3F, 0x00, 0x00];
const HITCH_STATUS_ID: u32 = 0x0CFE_45F0;
/// isobus.md: WBSD 2.5 m/s, 123.456 m, 250 min, forward.
const WBSD_2_5: [u8; 8] = [0xC4, 0x09, 0x40, 0xE2, 0x01, 0x00, 0xFA, 0x15];
const WBSD_ID: u32 = 0x0CFE_48F0;
/// GBSD (layout of isobus.md): 2.25 m/s = 2250 = 0x08CA, distance n/a, byte 7 reserved,
/// direction forward (8.1 = 01) with the reserved bits as ones.
const GBSD_2_25: [u8; 8] = [0xCA, 0x08, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFD];
const GBSD_ID: u32 = 0x0CFE_49F0;
/// PGN 65090 at priority 3 from the map's ECU source address 0x80.
const COMMAND_ID: u32 = 0x0CFE_4280;

fn config(mode: ControlMode, sp: f64, slip_limit: Option<f64>) -> EcuConfig {
    EcuConfig {
        params: Default::default(),
        operator: OperatorSettings {
            mode,
            position_setpoint: sp,
            draft_setpoint: DraftSetpoint::Fixed { draft_n: 30_000.0 },
            mix: 0.5,
            slip_limit,
            request: HitchRequest::Work,
        },
    }
}

fn frame(id: u32, data: [u8; 8]) -> Frame {
    Frame::from_parts(id, data)
}

fn rear_command_percent(f: &Frame) -> f64 {
    f64::from(f.data8()[1]) * 0.4
}

fn tick(codec: &MappedCodec, seq: u32, time_s: f64) -> Frame {
    let m = codec.message("HbLockstepTick").expect("tick message");
    codec
        .encode_message(
            m,
            &[
                ("lockstep_tick", f64::from(seq)),
                ("lockstep_time_s", time_s),
            ],
        )
        .unwrap()
}

#[test]
fn decodes_reference_frames_and_commands_in_the_isobus_layout() {
    let mut node = EcuNode::new(
        config(ControlMode::Position, 0.4, Some(0.15)),
        MappedCodec::isobus(),
        ClockMode::RealTime,
    )
    .unwrap();
    for (id, data) in [
        (HITCH_STATUS_ID, HITCH_STATUS_40),
        (WBSD_ID, WBSD_2_5),
        (GBSD_ID, GBSD_2_25),
    ] {
        assert_eq!(node.on_frame(&frame(id, data), 0.0).unwrap(), None);
    }
    assert_eq!(node.next_timer_s(), Some(0.0));
    let cmd = node.on_timer(0.0).unwrap().expect("command due at t = 0");
    let out = node.last_outputs().unwrap();
    assert_eq!(out.state, ControllerState::InWork);
    assert_eq!(out.hitch_position_command, Some(0.4));
    let d = out.diagnostics;
    assert!((d.draft_filtered_n.unwrap() - 25_000.0).abs() < 1e-9);
    assert!((d.slip.unwrap() - 0.1).abs() < 1e-12, "(2.5 - 2.25) / 2.5");
    // SPN 1875 byte 2 at 0.4 %/bit: 40 % -> 100 = 0x64; the front hitch command and both PTO
    // set points are not available (all ones).
    assert_eq!(cmd.id(), COMMAND_ID);
    assert!(cmd.is_extended());
    assert_eq!(
        cmd.data(),
        &[0xFF, 0x64, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF]
    );
}

#[test]
fn real_time_sends_at_the_command_period_and_holds_when_frames_stop() {
    let cfg = config(ControlMode::Position, 0.4, None);
    let p = cfg.params;
    let mut node = EcuNode::new(cfg, MappedCodec::isobus(), ClockMode::RealTime).unwrap();
    let mut sends = Vec::new();
    let mut first_hold = None;
    let mut next_status = 0.0;
    let last_status = 1.0;
    while let Some(t) = node.next_timer_s() {
        if t > 2.0 + 1e-6 {
            break;
        }
        // Status frames every 100 ms up to t = 1 s, just before the timer.
        while next_status <= t && next_status <= last_status + 1e-9 {
            node.on_frame(&frame(HITCH_STATUS_ID, HITCH_STATUS_40), next_status)
                .unwrap();
            next_status += p.input_period_s;
        }
        if let Some(f) = node.on_timer(t).unwrap() {
            assert_eq!(f.id(), COMMAND_ID);
            sends.push(t);
        }
        let out = node.last_outputs().unwrap();
        if out.state == ControllerState::HoldStale && first_hold.is_none() {
            first_hold = Some(t);
            assert_eq!(out.exit_reason, ExitReason::InputTimeout);
            assert!(out.missing_inputs.hitch_position);
        }
    }
    // One command every command_period_s.
    assert_eq!(sends.len(), 21, "{sends:?}");
    for w in sends.windows(2) {
        assert!((w[1] - w[0] - p.command_period_s).abs() < 1e-9, "{w:?}");
    }
    // Hold once the last frame (t = 1.0 s) is older than stale_after_periods * input_period_s.
    let timeout = p.stale_after_periods * p.input_period_s;
    let hold = first_hold.expect("held");
    assert!(
        hold > last_status + timeout && hold <= last_status + timeout + p.control_period_s + 1e-9,
        "{hold}"
    );
    // Steps at control_period_s.
    let steps = node.stats().steps;
    assert!((200..=202).contains(&steps), "{steps}");
}

#[test]
fn lockstep_steps_once_per_tick_answers_each_and_judges_staleness_in_virtual_time() {
    let codec = MappedCodec::isobus();
    let cfg = config(ControlMode::Position, 0.4, None);
    let p = cfg.params;
    let mut node = EcuNode::new(cfg, codec.clone(), ClockMode::Lockstep).unwrap();
    assert_eq!(node.next_timer_s(), None);
    let dt = 0.01;
    let mut commands = Vec::new();
    let mut first_hold = None;
    for k in 0..400_u32 {
        let t = f64::from(k) * dt;
        if k == 50 {
            let mut op = *node.operator();
            op.position_setpoint = 0.8;
            node.set_operator(op);
        }
        // Status every 10 ticks (100 ms virtual) until tick 300.
        if k % 10 == 0 && k <= 300 {
            assert_eq!(
                node.on_frame(&frame(HITCH_STATUS_ID, HITCH_STATUS_40), 1e6)
                    .unwrap(),
                None,
                "no answer to a status frame"
            );
        }
        // The wall-clock time handed in is irrelevant in lockstep.
        let answer = node
            .on_frame(&tick(&codec, k, t), 1e6 + f64::from(k))
            .unwrap();
        let f = answer.expect("one command per tick");
        assert_eq!(f.id(), COMMAND_ID);
        commands.push(rear_command_percent(&f) / 100.0);
        let out = node.last_outputs().unwrap();
        if out.state == ControllerState::HoldStale && first_hold.is_none() {
            first_hold = Some(k);
        }
        assert_eq!(node.on_timer(1e6).unwrap(), None, "no timers in lockstep");
    }
    let s = node.stats();
    assert_eq!((s.ticks, s.steps, s.commands_sent), (400, 400, 400));
    assert_eq!(s.ticks_skipped, 0);
    // Set-point step 0.4 -> 0.8 at tick 50: the command rises lift_rate_per_s * dt per tick
    // (0.005), quantised to 0.4 % steps on the bus, and reaches 0.8 after 80 ticks.
    for (k, c) in commands.iter().enumerate().skip(50).take(100) {
        let expected = (0.4 + p.lift_rate_per_s * dt * (k - 49) as f64).min(0.8);
        assert!(
            (c - expected).abs() <= 0.002 + 1e-12,
            "tick {k}: {c} vs {expected}"
        );
    }
    // Last status at tick 300 (t = 3.0 s): stale once older than 0.3 s of virtual time.
    assert_eq!(first_hold, Some(331));
}

#[test]
fn auto_mode_switches_to_lockstep_on_the_first_tick() {
    let codec = MappedCodec::isobus();
    let mut node = EcuNode::new(
        config(ControlMode::Position, 0.4, None),
        codec.clone(),
        ClockMode::Auto,
    )
    .unwrap();
    node.on_frame(&frame(HITCH_STATUS_ID, HITCH_STATUS_40), 0.0)
        .unwrap();
    assert!(node.on_timer(0.0).unwrap().is_some());
    assert!(!node.is_lockstep());
    assert_eq!(
        node.lockstep_time_s(),
        None,
        "no simulated time in real time"
    );
    let f = node.on_frame(&tick(&codec, 7, 12.5), 0.05).unwrap();
    assert!(f.is_some());
    assert!(node.is_lockstep());
    // The tick's simulated time (what the bench records the ECU's state at), not the 0.05 s
    // of wall time handed in.
    assert_eq!(node.lockstep_time_s(), Some(12.5));
    assert_eq!(node.next_timer_s(), None);
    // The frame received before the switch counts as fresh at the tick.
    assert_eq!(node.last_outputs().unwrap().state, ControllerState::InWork);
    // Sequence numbers: a gap is counted, the 32-bit wrap is not.
    node.on_frame(&tick(&codec, 9, 12.51), 0.0).unwrap();
    assert_eq!(node.stats().ticks_skipped, 1);
    node.on_frame(&tick(&codec, u32::MAX, 12.52), 0.0).unwrap();
    node.on_frame(&tick(&codec, 0, 12.53), 0.0).unwrap();
    assert_eq!(
        node.stats().ticks_skipped,
        2,
        "9 -> MAX is a gap, MAX -> 0 is not"
    );
    // In pure real-time mode a tick is just ignored.
    let mut rt = EcuNode::new(
        config(ControlMode::Position, 0.4, None),
        codec.clone(),
        ClockMode::RealTime,
    )
    .unwrap();
    assert_eq!(rt.on_frame(&tick(&codec, 0, 0.0), 0.0).unwrap(), None);
    assert!(!rt.is_lockstep());
    assert_eq!(rt.lockstep_time_s(), None);
}

#[test]
fn own_and_unmapped_frames_are_ignored() {
    let mut node = EcuNode::new(
        config(ControlMode::Position, 0.4, None),
        MappedCodec::isobus(),
        ClockMode::RealTime,
    )
    .unwrap();
    node.on_frame(
        &frame(COMMAND_ID, [0xFF, 0x10, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF]),
        0.0,
    )
    .unwrap();
    node.on_frame(&frame(0x18EA_FF00, [0; 8]), 0.0).unwrap();
    node.on_frame(&Frame::standard(0x123, &[1, 2]).unwrap(), 0.0)
        .unwrap();
    assert_eq!(node.stats().frames_ignored, 3);
    assert_eq!(node.stats().frames_decoded, 0);
    // No hitch position ever: the command is sent as "not available".
    let f = node.on_timer(0.0).unwrap().unwrap();
    assert_eq!(f.data(), &[0xFF; 8]);
    assert_eq!(
        node.last_outputs().unwrap().state,
        ControllerState::HoldStale
    );
}

#[test]
fn receive_filters_cover_the_input_messages() {
    let node = EcuNode::new(
        config(ControlMode::Draft, 0.4, Some(0.15)),
        MappedCodec::isobus(),
        ClockMode::Auto,
    )
    .unwrap();
    let filters = node.receive_filters();
    let passes = |id: u32| filters.iter().any(|f| f.matches(id));
    // Any source and priority.
    assert!(passes(HITCH_STATUS_ID) && passes(0x18FE_4501));
    assert!(passes(WBSD_ID) && passes(GBSD_ID));
    assert!(!passes(COMMAND_ID), "not its own command");
    // EEC1 (PGN 61444) carries the engine speed, an (optional) input of the engine-droop term.
    assert!(passes(0x0CF0_0400), "EEC1");
    assert!(
        !passes(0x18FE_F100),
        "not CCVS (PGN 65265), which the ECU does not use"
    );
}

#[test]
fn maps_without_the_command_or_with_it_the_wrong_way_are_refused() {
    let db = hitchbench_can::Database::isobus();
    let mut map = SignalMap::isobus();
    map.signals.retain(|s| s.name != "hitch_position_command");
    let codec = MappedCodec::new(db.clone(), &map, "test map").unwrap();
    let e = EcuNode::new(EcuConfig::default(), codec, ClockMode::Auto).unwrap_err();
    assert!(matches!(e, AdapterError::MissingSignal { .. }));
    assert!(
        e.to_string()
            .starts_with("signal map has no `hitch_position_command` signal"),
        "{e}"
    );

    let mut map = SignalMap::isobus();
    for m in &mut map.messages {
        if m.message == "RearHitchStatus" {
            m.direction = hitchbench_can::Direction::EcuToPlant;
            // The map refuses an ECU message that is not sent from the ECU's address.
            m.source_address = Some(map.ecu_address);
        }
    }
    let codec = MappedCodec::new(db, &map, "test map").unwrap();
    let e = EcuNode::new(EcuConfig::default(), codec, ClockMode::Auto).unwrap_err();
    assert!(
        e.to_string()
            .contains("`hitch_position` is carried by message RearHitchStatus"),
        "{e}"
    );
}

/// The async driver on the in-memory bus, in tokio's paused (virtual) time.
#[tokio::test(flavor = "current_thread", start_paused = true)]
async fn driver_answers_on_the_memory_bus_and_stops_on_shutdown() {
    let bus = MemoryBus::new();
    let plant = bus.node("plant");
    let ecu_bus = bus.node("ecu");
    let mut node = EcuNode::new(
        config(ControlMode::Position, 0.5, None),
        MappedCodec::isobus(),
        ClockMode::Auto,
    )
    .unwrap();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let ecu = tokio::spawn(async move {
        let summary = adapter::run(&ecu_bus, &mut node, async {
            let _ = stop_rx.await;
        })
        .await;
        (summary, node)
    });
    let start = tokio::time::Instant::now();
    let mut received = Vec::new();
    let mut next_status = start;
    while start.elapsed() < std::time::Duration::from_secs(2) {
        tokio::select! {
            () = tokio::time::sleep_until(next_status) => {
                plant.send(&frame(HITCH_STATUS_ID, HITCH_STATUS_40)).await.unwrap();
                next_status += std::time::Duration::from_millis(100);
            }
            ev = plant.recv() => {
                if let Ok(BusEvent::Frame { frame, .. }) = ev {
                    received.push((start.elapsed().as_secs_f64(), frame));
                }
            }
        }
    }
    stop_tx.send(()).unwrap();
    let (summary, node) = ecu.await.unwrap();
    let summary = summary.unwrap();
    assert!(received.iter().all(|(_, f)| f.id() == COMMAND_ID));
    // 2 s at 100 ms: 20 commands (+1 for the one at t = 0).
    assert!((20..=21).contains(&received.len()), "{}", received.len());
    // Position 40 % measured, set-point 50 %: the command ramps at 0.5/s and ends at 50 %.
    let (_, last) = received.last().unwrap();
    assert!((rear_command_percent(last) - 50.0).abs() < 1e-9);
    assert_eq!(node.last_outputs().unwrap().state, ControllerState::InWork);
    assert_eq!(summary.node.commands_sent as usize, received.len());
}

mod robustness {
    use super::*;
    use proptest::prelude::*;

    static CODEC: std::sync::LazyLock<MappedCodec> = std::sync::LazyLock::new(MappedCodec::isobus);

    proptest! {
        /// Arbitrary frames (ids, lengths, data) interleaved with timers never panic and never
        /// produce a command outside 0..=100 % (or n/a).
        #[test]
        fn arbitrary_frames_never_panic(
            mode in prop::sample::select(vec![ClockMode::RealTime, ClockMode::Lockstep, ClockMode::Auto]),
            frames in prop::collection::vec(
                (prop::sample::select(vec![HITCH_STATUS_ID, WBSD_ID, GBSD_ID, 0x0CFF_11F0, COMMAND_ID, 0x1234_5678]),
                 any::<u32>(), 0_usize..=8, any::<[u8; 8]>(), any::<bool>()), 1..100),
        ) {
            let mut node = EcuNode::new(
                config(ControlMode::Draft, 0.3, Some(0.15)),
                CODEC.clone(),
                mode,
            ).unwrap();
            let mut t = 0.0;
            for (id, noise, len, data, random_id) in frames {
                let id = if random_id { noise } else { id };
                let f = Frame::extended(id, data.get(..len).unwrap_or(&[])).unwrap();
                t += 0.003;
                let mut out = vec![node.on_frame(&f, t).unwrap()];
                if let Some(due) = node.next_timer_s() {
                    out.push(node.on_timer(due.max(t)).unwrap());
                }
                for cmd in out.into_iter().flatten() {
                    let b = cmd.data8()[1];
                    prop_assert!(b <= 250 || b == 0xFF, "command byte {:#x}", b);
                }
            }
        }
    }
}

/// An operator input on the claimed driver (what `hitchbench ecu --operator-stdin` feeds):
/// `ready` comes once the address is claimed (before the first command frame), settings apply
/// to the node, and the run ends cleanly when the input ends.
#[tokio::test(flavor = "current_thread", start_paused = true)]
async fn operator_input_applies_settings_and_its_end_stops_the_ecu() {
    struct Input {
        rx: tokio::sync::mpsc::UnboundedReceiver<OperatorSettings>,
        ready: std::rc::Rc<std::cell::Cell<Option<(u8, tokio::time::Instant)>>>,
    }
    impl adapter::OperatorInput for Input {
        async fn next(&mut self) -> Option<OperatorSettings> {
            self.rx.recv().await
        }
        fn ready(&mut self, address: u8) {
            self.ready.set(Some((address, tokio::time::Instant::now())));
        }
    }
    let bus = MemoryBus::new();
    let plant = bus.node("plant");
    let ecu_bus = bus.node("ecu");
    let mut node = EcuNode::new(
        config(ControlMode::Position, 0.5, None),
        MappedCodec::isobus(),
        ClockMode::RealTime,
    )
    .unwrap();
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    let ready = std::rc::Rc::new(std::cell::Cell::new(None));
    let mut input = Input {
        rx,
        ready: ready.clone(),
    };
    let local = tokio::task::LocalSet::new();
    let ecu = local.spawn_local(async move {
        let s = adapter::run_claimed_with_input(&ecu_bus, &mut node, &mut input, async {
            std::future::pending::<()>().await
        })
        .await;
        (s, node)
    });
    let changed = OperatorSettings {
        mode: ControlMode::Draft,
        position_setpoint: 0.2,
        draft_setpoint: DraftSetpoint::Learned,
        mix: 0.25,
        slip_limit: Some(0.2),
        request: HitchRequest::Transport,
    };
    let (first_command, summary, node) = local
        .run_until(async move {
            let start = tokio::time::Instant::now();
            let mut first_command = None;
            while start.elapsed() < std::time::Duration::from_secs(1) {
                tokio::select! {
                    () = tokio::time::sleep(std::time::Duration::from_millis(100)) => {
                        plant.send(&frame(HITCH_STATUS_ID, HITCH_STATUS_40)).await.unwrap();
                    }
                    ev = plant.recv() => {
                        if let Ok(BusEvent::Frame { frame, .. }) = ev
                            && frame.id() == COMMAND_ID
                        {
                            first_command.get_or_insert_with(tokio::time::Instant::now);
                        }
                    }
                }
            }
            tx.send(changed).unwrap();
            tokio::time::sleep(std::time::Duration::from_millis(50)).await;
            drop(tx);
            let (summary, node) = ecu.await.unwrap();
            (first_command, summary, node)
        })
        .await;
    let summary = summary.expect("a clean stop when the input ends");
    let (address, ready_at) = ready.get().expect("ready was called");
    assert_eq!(address, 0x80);
    let first_command = first_command.expect("the ECU sent commands");
    assert!(ready_at <= first_command);
    assert_eq!(*node.operator(), changed);
    assert!(summary.node.commands_sent > 0);
}
