//! The isobus.md worked examples (byte-exact, reserved bits included), the J1939 missing-value
//! rules, the signal map and the shipped files.

use hitchbench_can::codec::SignalValue;
use hitchbench_can::{Database, Direction, Frame, J1939Id, MappedCodec, Pgn, SignalMap};

fn values(db: &Database, msg: &str, vals: &[(&str, f64)]) -> Vec<Option<f64>> {
    let m = db.message(db.message_index(msg).unwrap()).unwrap();
    m.signals
        .iter()
        .map(|s| vals.iter().find(|(n, _)| *n == s.name).map(|(_, v)| *v))
        .collect()
}

#[test]
fn rear_hitch_status_example_reserved_bits_as_ones() {
    // isobus.md: 40 %, in work, lower link force 24 %, draft 25 000 N, exit code 63 ->
    // `64 40 9B C4 86 3F 00 00` with zero fill; with reserved bits 1: byte 2 bits 1-3 set
    // (0x40 | 0x07 = 0x47), byte 6 bits 7-8 set (0x3F | 0xC0), bytes 7-8 0xFF. Limit status 0.
    let db = Database::isobus();
    let m = db
        .message(db.message_index("RearHitchStatus").unwrap())
        .unwrap();
    let v = values(
        &db,
        "RearHitchStatus",
        &[
            ("RearHitchPosition", 40.0),
            ("RearHitchPositionLimitStatus", 0.0),
            ("RearHitchInWorkIndication", 1.0),
            ("RearNominalLowerLinkForce", 24.0),
            ("RearDraft", 25_000.0),
            ("RearHitchExitReasonCode", 63.0),
        ],
    );
    // Exit code 63 is "n/a" under the J1939 rule: encoding the number 63 is refused, the
    // missing value sends the n/a pattern 63.
    assert!(m.encode_data(&v).is_err());
    let mut v2 = v.clone();
    v2[5] = None;
    let data = m.encode_data(&v2).unwrap();
    assert_eq!(data, [0x64, 0x47, 0x9B, 0xC4, 0x86, 0xFF, 0xFF, 0xFF]);
    let frame = m.frame(data, None);
    assert_eq!(frame.id(), 0x0CFE_45F0);
    let dec: Vec<SignalValue> = m.decode(&frame).map(|(_, v)| v).collect();
    assert_eq!(dec[0], SignalValue::Value(40.0));
    assert_eq!(dec[1], SignalValue::Value(0.0));
    assert_eq!(dec[2], SignalValue::Value(1.0));
    assert!((dec[3].value().unwrap() - 24.0).abs() < 1e-9);
    assert_eq!(dec[4], SignalValue::Value(25_000.0));
    assert_eq!(dec[5], SignalValue::NotAvailable);
    // The zero-filled cantools bytes decode the same numbers.
    let z = Frame::extended(
        0x0CFE_45F0,
        &[0x64, 0x40, 0x9B, 0xC4, 0x86, 0x3F, 0x00, 0x00],
    )
    .unwrap();
    let dz: Vec<SignalValue> = m.decode(&z).map(|(_, v)| v).collect();
    assert_eq!(&dz[..], &dec[..]);
}

#[test]
fn wbsd_example_and_identifier() {
    // isobus.md: 2.5 m/s, 123.456 m, 250 min, forward, key not off, start -> C4 09 40 E2 01 00 FA 15.
    let db = Database::isobus();
    let m = db
        .message(db.message_index("WheelBasedSpeedDistance").unwrap())
        .unwrap();
    let v = values(
        &db,
        "WheelBasedSpeedDistance",
        &[
            ("WheelBasedMachineSpeed", 2.5),
            ("WheelBasedMachineDistance", 123.456),
            ("MaximumTimeOfTractorPower", 250.0),
            ("WheelBasedMachineDirection", 1.0),
            ("KeySwitchState", 1.0),
            ("StartStopState", 1.0),
            ("OperatorDirectionReversed", 0.0),
        ],
    );
    let f = m.encode(&v, None).unwrap();
    assert_eq!(f.id(), 0x0CFE_48F0);
    assert_eq!(f.data(), &[0xC4, 0x09, 0x40, 0xE2, 0x01, 0x00, 0xFA, 0x15]);
}

#[test]
fn j1939pg_matches_by_pgn_any_source_and_priority() {
    let db = Database::isobus();
    let data = [0xC4, 0x09, 0x40, 0xE2, 0x01, 0x00, 0xFA, 0x15];
    for raw in [0x0CFE_48F0u32, 0x18FE_4801, 0x00FE_4822] {
        let f = Frame::extended(raw, &data).unwrap();
        assert_eq!(
            db.message_for(&f).unwrap().name,
            "WheelBasedSpeedDistance",
            "{raw:08X}"
        );
    }
    assert!(
        db.message_for(&Frame::extended(0x0CFE_47F0, &data).unwrap())
            .is_none()
    );
    assert!(
        db.message_for(&Frame::standard(0x48, &data).unwrap())
            .is_none()
    );
}

#[test]
fn missing_ranges_decode_as_none() {
    let db = Database::isobus();
    let m = db
        .message(db.message_index("RearHitchStatus").unwrap())
        .unwrap();
    let decode = |d: [u8; 8]| -> Vec<SignalValue> {
        m.decode(&Frame::from_parts(0x0CFE_45F0, d))
            .map(|(_, v)| v)
            .collect()
    };
    // position 0xFB reserved, 0xFE error, 0xFF n/a; in-work 0b10 error, 0b11 n/a; draft 0xFB00.. missing.
    let d = decode([0xFB, 0b1000_0000, 0xFA, 0x00, 0xFB, 0x3E, 0xFF, 0xFF]);
    assert_eq!(d[0], SignalValue::Reserved);
    assert_eq!(d[2], SignalValue::Error);
    assert_eq!(d[3], SignalValue::Value(0.8 * 250.0 - 100.0));
    assert_eq!(d[4], SignalValue::Reserved);
    assert_eq!(d[5], SignalValue::Error);
    let d = decode([0xFE, 0xFF, 0xFF, 0x00, 0xFE, 0xFF, 0xFF, 0xFF]);
    assert_eq!(d[0], SignalValue::Error);
    assert_eq!(d[1], SignalValue::NotAvailable); // limit status 7
    assert_eq!(d[2], SignalValue::NotAvailable);
    assert_eq!(d[3], SignalValue::NotAvailable);
    assert_eq!(d[4], SignalValue::Error);
    let d = decode([0xFF, 0x00, 0x00, 0xFF, 0xFA, 0x00, 0x00, 0x00]);
    assert_eq!(d[0], SignalValue::NotAvailable);
    assert_eq!(d[4], SignalValue::Value(64255.0 * 10.0 - 320_000.0));
    // HbMissingRule none: EEC1 source address 0xFF and the lockstep counter stay numbers.
    let e = db.message(db.message_index("EEC1").unwrap()).unwrap();
    let d: Vec<_> = e
        .decode(&Frame::from_parts(0x0CF0_0400, [0xFF; 8]))
        .map(|(_, v)| v)
        .collect();
    assert_eq!(d[4], SignalValue::Value(255.0));
    assert_eq!(d[3], SignalValue::NotAvailable);
    let t = db
        .message(db.message_index("HbLockstepTick").unwrap())
        .unwrap();
    let d: Vec<_> = t
        .decode(&Frame::from_parts(0x0CFF_11F0, [0xFF; 8]))
        .map(|(_, v)| v)
        .collect();
    assert_eq!(d[0], SignalValue::Value(4_294_967_295.0));
    // Short frames: signals beyond the data are absent.
    let short = Frame::extended(0x0CFE_45F0, &[0x64, 0x40]).unwrap();
    let d: Vec<_> = m.decode(&short).map(|(_, v)| v).collect();
    assert_eq!(d[0], SignalValue::Value(40.0));
    assert_eq!(d[3], SignalValue::Absent);
}

#[test]
fn encode_range_errors_are_clear() {
    let db = Database::isobus();
    let m = db
        .message(db.message_index("RearHitchStatus").unwrap())
        .unwrap();
    let mut v = vec![None; m.signals.len()];
    v[0] = Some(100.5);
    let e = m.encode_data(&v).unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains("RearHitchStatus.RearHitchPosition") && text.contains("[0, 100]"),
        "{text}"
    );
    v[0] = Some(f64::NAN);
    assert!(
        m.encode_data(&v)
            .unwrap_err()
            .to_string()
            .contains("finite")
    );
}

#[test]
fn motorola_and_signed_layouts() {
    // Hand-computed: MotoU12 at start bit 7 (MSB of byte 0), 12 bits -> byte0 + high nibble of
    // byte1. raw 0xABC -> byte0 0xAB, byte1 0xC?.
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/motorola.dbc"
    ))
    .unwrap();
    let db = Database::from_str(&text, "motorola.dbc").unwrap();
    let m = db.message(db.message_index("MotoMix").unwrap()).unwrap();
    let mut v = vec![None; m.signals.len()];
    // raw 0xABC = 2748 -> phys 2748*0.5+10
    v[0] = Some(2748.0 * 0.5 + 10.0);
    // MotoS9 at start 11: MSB byte1 bit3, 9 bits: bits 3..0 of byte1 and byte2 bits 7..3.
    // raw -1 (0x1FF) -> phys -0.25
    v[1] = Some(-0.25);
    v[2] = Some(-3.0); // IntelS7 at bit 24 -> byte 3 bits 0..6 = 0x7D
    v[3] = Some(-100.0); // raw 0
    v[4] = Some(1.0); // byte 6 bit 3
    v[5] = Some(1.0); // raw 0
    let data = m.encode_data(&v).unwrap();
    assert_eq!(data[0], 0xAB);
    assert_eq!(data[1], 0xCF);
    assert_eq!(data[2] & 0xF8, 0xF8);
    assert_eq!(data[3] & 0x7F, 0x7D);
    assert_eq!(data[6] & 0x08, 0x08);
    let f = m.frame(data, None);
    let back: Vec<f64> = m.decode(&f).map(|(_, v)| v.value().unwrap()).collect();
    for (a, b) in back.iter().zip(v.iter()) {
        assert!((a - b.unwrap()).abs() < 1e-9, "{a} vs {b:?}");
    }
}

#[test]
fn default_map_roundtrip_in_si_units() {
    let c = MappedCodec::isobus();
    let vals: std::collections::HashMap<String, f64> = [
        ("hitch_position", 0.4),
        ("hitch_in_work", 1.0),
        ("draft_n", 25_000.0),
        ("wheel_speed_mps", 2.5),
        ("wheel_distance_m", 123.456),
        ("ground_speed_mps", 2.3),
        ("ground_distance_m", 10.0),
        ("engine_speed_rpm", 1800.0),
        ("draft_left_n", 12_000.0),
        ("draft_right_n", 13_000.0),
        ("lockstep_tick", 42.0),
        ("lockstep_time_s", 4.2),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let frames = c.encode_outgoing(Direction::PlantToEcu, &vals).unwrap();
    assert_eq!(frames.len(), 8);
    let rhs = frames
        .iter()
        .find(|f| J1939Id::from_raw(f.id()).pgn == Pgn::new(65093))
        .unwrap();
    assert_eq!(rhs.id(), 0x0CFE_45F0);
    assert_eq!(rhs.data()[0], 0x64); // 0.4 -> 40 % -> raw 100
    assert_eq!(
        frames
            .iter()
            .find(|f| J1939Id::from_raw(f.id()).pgn == Pgn::new(61444))
            .unwrap()
            .id(),
        0x0CF0_0400
    );
    let mut got = std::collections::HashMap::new();
    for f in &frames {
        let (m, sigs) = c.decode_incoming(f).unwrap();
        assert_eq!(m.direction, Direction::PlantToEcu);
        for (n, v) in sigs {
            got.insert(n.to_string(), v);
        }
    }
    for (k, v) in &vals {
        let g = got[k].unwrap();
        assert!((g - v).abs() < 1e-6 * v.abs().max(1.0), "{k}: {g} vs {v}");
    }
    // Unset bench signals arrive as None (sent as n/a).
    assert_eq!(got["wheel_slip"], None);
    // ECU side: the rear hitch position command from the ECU at 0x80, decoded from any SA.
    let cmd = c
        .encode_outgoing(Direction::EcuToPlant, &[("hitch_position_command", 0.62)])
        .unwrap();
    // The command and the lockstep acknowledgement (Proprietary B 0xFF13, priority 3, from
    // 0x80: J1939 id 3 << 26 | 0xFF13 << 8 | 0x80).
    assert_eq!(cmd.len(), 2);
    assert_eq!(cmd[1].id(), (3 << 26) | (0xFF13 << 8) | 0x80);
    assert_eq!(cmd[0].id(), 0x0CFE_4280);
    assert_eq!(cmd[0].data()[1], 155); // 62 % / 0.4
    assert_eq!(cmd[0].data()[0], 0xFF); // front command n/a
    let other_sa = Frame::extended(0x18FE_4226, cmd[0].data()).unwrap();
    let (_, s) = c.decode_incoming(&other_sa).unwrap();
    assert!((s[0].1.unwrap() - 0.62).abs() < 1e-12);
}

#[test]
fn map_errors_name_file_and_entry() {
    let bad = "[[message]]\nmessage = \"NoSuch\"\ndirection = \"plant_to_ecu\"\n";
    let m = SignalMap::from_toml(bad, "x.toml").unwrap();
    let e = MappedCodec::new(Database::isobus(), &m, "x.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("x.toml") && e.contains("NoSuch"), "{e}");
    let e = SignalMap::from_toml("[[message]]\nmessage = 3\n", "y.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("y.toml") && e.contains("line 2"), "{e}");
    let overlap = "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: A\n\nBO_ 1 M: 8 A\n SG_ a : 0|8@1+ (1,0) [0|0] \"\" A\n SG_ b : 7|4@1+ (1,0) [0|0] \"\" A\n";
    let e = Database::from_str(overlap, "ov.dbc")
        .unwrap_err()
        .to_string();
    assert!(e.contains("ov.dbc") && e.contains("overlaps"), "{e}");
    let e = Database::from_str("VERSION \"\"\nBO_ x y\n", "bad.dbc")
        .unwrap_err()
        .to_string();
    assert!(e.contains("bad.dbc"), "{e}");
}

#[test]
fn shipped_files_agree_with_the_embedded_copies() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../../bench-configs/can/");
    let c = MappedCodec::from_files(
        std::path::Path::new(&format!("{root}isobus-map.toml")),
        Some(std::path::Path::new(&format!("{root}isobus.dbc"))),
    )
    .unwrap();
    assert_eq!(c.messages().len(), MappedCodec::isobus().messages().len());
    // Every message documented (CM_) and every signal too.
    for m in Database::isobus().messages() {
        assert!(!m.comment.is_empty(), "{} has no CM_", m.name);
        assert!(m.j1939);
        for s in &m.signals {
            assert!(!s.comment.is_empty(), "{}.{} has no CM_", m.name, s.name);
        }
    }
}

#[test]
fn the_map_chooses_the_hitch_command_interface() {
    use hitchbench_can::map::HitchCommandInterface;
    let text = include_str!("../../../bench-configs/can/isobus-map.toml");
    // Default (position): HitchPtoCommands exchanged, the valve message left out.
    let c = MappedCodec::isobus();
    assert_eq!(c.hitch_command(), HitchCommandInterface::Position);
    assert!(c.message("HitchPtoCommands").is_some());
    assert!(c.message("HbHitchValveCommand").is_none());
    assert!(c.message_of_signal("hitch_valve_command").is_none());
    // Valve: the other way round, and the valve frame is Proprietary B 0xFF14 from 0x80,
    // priority 3; 0.01 %/bit with offset -320 %: +50 % is raw 37000 (0x9088), -100 % raw 22000.
    let valve_text = text.replace(
        "\nhitch_command = \"position\"",
        "\nhitch_command = \"valve\"",
    );
    assert_ne!(valve_text, text);
    // The shipped valve map is exactly this, under its own header.
    let shipped = include_str!("../../../bench-configs/can/isobus-valve-map.toml");
    let first = text.lines().next().unwrap();
    let body = &shipped[shipped.find(first).expect("the ISOBUS map's first line")..];
    assert_eq!(
        body, valve_text,
        "isobus-valve-map.toml differs from isobus-map.toml"
    );
    assert!(
        shipped[..shipped.len() - body.len()]
            .lines()
            .all(|l| l.starts_with('#'))
    );
    let m = SignalMap::from_toml(&valve_text, "valve.toml").unwrap();
    let v = MappedCodec::new(Database::isobus(), &m, "valve.toml").unwrap();
    assert_eq!(v.hitch_command(), HitchCommandInterface::Valve);
    assert!(v.message("HitchPtoCommands").is_none());
    let msg = v
        .message("HbHitchValveCommand")
        .expect("valve message mapped");
    assert_eq!(msg.direction, Direction::EcuToPlant);
    let f = v
        .encode_message(msg, &[("hitch_valve_command", 0.5)])
        .unwrap();
    assert_eq!(f.id(), (3 << 26) | (0xFF14 << 8) | 0x80);
    assert_eq!(&f.data()[..2], &[0x88, 0x90]);
    assert!(f.data()[2..].iter().all(|b| *b == 0xFF));
    let f = v
        .encode_message(msg, &[("hitch_valve_command", -1.0)])
        .unwrap();
    assert_eq!(u16::from_le_bytes([f.data()[0], f.data()[1]]), 22000);
    let (_, s) = v.decode_incoming(&f).unwrap();
    assert!((s[0].1.unwrap() + 1.0).abs() < 1e-12);
    // Out of the DBC's [-100 | 100] % range: refused on encode.
    assert!(
        v.encode_message(msg, &[("hitch_valve_command", 1.2)])
            .is_err()
    );
    // An unknown interface is refused at load.
    let bad = text.replace(
        "\nhitch_command = \"position\"",
        "\nhitch_command = \"flow\"",
    );
    assert!(SignalMap::from_toml(&bad, "bad.toml").is_err());
}
