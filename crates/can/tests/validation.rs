//! Map and DBC validation at load (issue 12, class 6), and frame acceptance by message and
//! source address (class 4). Every bad input is a variation of the shipped files, so each test
//! changes exactly one thing.

use hitchbench_can::map::{BENCH_SIGNALS, MapError};
use hitchbench_can::{
    Database, Direction, Frame, InvalidKind, MappedCodec, SignalMap, SignalValue,
};

const MAP: &str = hitchbench_can::ISOBUS_MAP;
const DBC: &str = hitchbench_can::ISOBUS_DBC;

fn load(map: &str, label: &str) -> Result<MappedCodec, MapError> {
    let m = SignalMap::from_toml(map, label)?;
    MappedCodec::new(Database::isobus(), &m, label)
}

fn line_of(text: &str, needle: &str) -> usize {
    text.lines()
        .position(|l| l.contains(needle))
        .unwrap_or_else(|| panic!("{needle} not in the text"))
        + 1
}

#[test]
fn a_misspelt_bench_signal_is_refused_with_file_line_and_the_valid_names() {
    let bad = MAP.replace("name = \"wheel_speed_mps\"", "name = \"wheel_sped_mps\"");
    let line = line_of(&bad, "wheel_sped_mps");
    let e = load(&bad, "my-map.toml").unwrap_err().to_string();
    assert!(e.contains(&format!("my-map.toml:{line}:")), "{e}");
    assert!(
        e.contains("\"wheel_sped_mps\" is not a bench signal"),
        "{e}"
    );
    for n in BENCH_SIGNALS {
        assert!(e.contains(n), "{n} missing from {e}");
    }
}

#[test]
fn every_bench_signal_of_the_shipped_map_is_known_and_every_known_one_is_mapped() {
    let m = SignalMap::isobus();
    let mut names: Vec<&str> = m.signals.iter().map(|s| s.name.as_str()).collect();
    names.sort_unstable();
    let mut known = BENCH_SIGNALS.to_vec();
    known.sort_unstable();
    assert_eq!(names, known);
}

#[test]
fn periods_out_of_range_are_refused_with_the_line_of_the_key() {
    for bad_period in ["1e308", "-0.1", "61.0", "0.0001", "nan", "inf"] {
        let bad = MAP.replacen("period_s = 0.02", &format!("period_s = {bad_period}"), 1);
        let line = line_of(&bad, &format!("period_s = {bad_period}"));
        let e = load(&bad, "p.toml").unwrap_err().to_string();
        assert!(e.contains(&format!("p.toml:{line}:")), "{bad_period}: {e}");
        assert!(e.contains("EEC1") && e.contains("period_s"), "{e}");
        assert!(e.contains("0.001 ..= 60"), "{e}");
    }
    // The limits themselves and 0 (on demand) are fine.
    for ok in ["0.001", "60.0", "0.0"] {
        let m = MAP.replacen("period_s = 0.02", &format!("period_s = {ok}"), 1);
        load(&m, "ok.toml").unwrap_or_else(|e| panic!("{ok}: {e}"));
    }
}

fn dbc_err(text: &str) -> String {
    Database::from_str(text, "my.dbc").unwrap_err().to_string()
}

#[test]
fn duplicate_dbc_message_ids_are_refused() {
    // A copy of HbLockstepTick (PGN 0xFF11 from 0xF0) under another name.
    let dup = DBC.replacen(
        "BO_ 2365526512 HbLockstepTick: 8 Tractor",
        "BO_ 2365526512 HbCopy: 8 Tractor\n SG_ X : 0|8@1+ (1,0) [0|0] \"\" HitchECU\n\nBO_ 2365526512 HbLockstepTick: 8 Tractor",
        1,
    );
    let e = dbc_err(&dup);
    assert!(
        e.contains("my.dbc") && e.contains("HbCopy") && e.contains("HbLockstepTick"),
        "{e}"
    );
    // Same PGN 0xFF11 from another source (0x33): frames are matched by PGN, still ambiguous.
    let same_pgn = DBC.replacen(
        "BO_ 2365526512 HbLockstepTick: 8 Tractor",
        "BO_ 2365526323 HbOther: 8 Tractor\n SG_ X : 0|8@1+ (1,0) [0|0] \"\" HitchECU\n\nBO_ 2365526512 HbLockstepTick: 8 Tractor",
        1,
    );
    let e = dbc_err(&same_pgn);
    assert!(e.contains("same PGN 65297") && e.contains("HbOther"), "{e}");
    // Plain CAN: two messages with one 11-bit id.
    let plain = "VERSION \"\"\n\nNS_ :\n\nBS_:\n\nBU_: A\n\nBO_ 256 M1: 8 A\n SG_ a : 0|8@1+ (1,0) [0|0] \"\" A\n\nBO_ 256 M2: 8 A\n SG_ b : 0|8@1+ (1,0) [0|0] \"\" A\n";
    let e = dbc_err(plain);
    assert!(e.contains("M1 and M2") && e.contains("0x100"), "{e}");
}

#[test]
fn inverted_dbc_ranges_are_refused_at_load() {
    let bad = DBC.replacen(
        "SG_ RearHitchPositionCommand : 8|8@1+ (0.4,0) [0|100]",
        "SG_ RearHitchPositionCommand : 8|8@1+ (0.4,0) [100|0]",
        1,
    );
    assert_ne!(bad, DBC);
    let e = dbc_err(&bad);
    assert!(
        e.contains("my.dbc") && e.contains("RearHitchPositionCommand") && e.contains("inverted"),
        "{e}"
    );
}

#[test]
fn addresses_are_validated() {
    let with = |key: &str, value: &str| {
        let old = format!(
            "{key} = {}",
            if key == "ecu_address" { "0x80" } else { "0xF0" }
        );
        assert!(MAP.contains(&old), "{old}");
        MAP.replacen(&old, &format!("{key} = {value}"), 1)
    };
    let e = load(&with("ecu_address", "0xF0"), "a.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("both 0xF0"), "{e}");
    let e = load(&with("plant_address", "0xFF"), "a.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("plant_address = 0xFF is not a unicast"), "{e}");
    // The ECU's message from an address other than ecu_address.
    let bad = MAP.replace("source_address = 0x80", "source_address = 0x81");
    let e = load(&bad, "a.toml").unwrap_err().to_string();
    assert!(
        e.contains("HitchPtoCommands") && e.contains("ecu_address = 0x80"),
        "{e}"
    );
    // A plant message from the ECU's address.
    let bad = MAP.replacen("source_address = 0xF0 ", "source_address = 0x80 ", 1);
    let e = load(&bad, "a.toml").unwrap_err().to_string();
    assert!(
        e.contains("RearHitchStatus") && e.contains("the ECU's address"),
        "{e}"
    );
    // Moving the ECU: its messages follow when they name no address of their own.
    let moved = with("ecu_address", "0x90").replace("source_address = 0x80", "");
    let c = load(&moved, "m.toml").unwrap();
    assert_eq!(c.ecu_address(), 0x90);
    let cmd = c.message("HitchPtoCommands").unwrap();
    assert_eq!(cmd.source_address, Some(0x90));
    let f = c
        .encode_message(cmd, &[("hitch_position_command", 0.5)])
        .unwrap();
    assert_eq!(f.id(), 0x0CFE_4290);
}

#[test]
fn frames_are_accepted_by_message_and_source_address() {
    let c = MappedCodec::isobus();
    assert_eq!((c.plant_address(), c.ecu_address()), (0xF0, 0x80));
    let cmd = c.message("HitchPtoCommands").unwrap();
    let good = c
        .encode_message(cmd, &[("hitch_position_command", 0.5)])
        .unwrap();
    let kind = |f: &Frame, sent_by| c.accept(f, sent_by).err().map(|r| r.kind);
    assert_eq!(kind(&good, Direction::EcuToPlant), None);
    // Same frame from 0x81: foreign; the plant's own messages received by the plant: own.
    let spoofed = Frame::extended((good.id() & !0xFF) | 0x81, good.data()).unwrap();
    assert_eq!(
        kind(&spoofed, Direction::EcuToPlant),
        Some(InvalidKind::ForeignSource)
    );
    assert_eq!(
        kind(&good, Direction::PlantToEcu),
        Some(InvalidKind::OwnMessage)
    );
    let tick = c.message("HbLockstepTick").unwrap();
    let t = c
        .encode_message(tick, &[("lockstep_tick", 1.0), ("lockstep_time_s", 0.01)])
        .unwrap();
    assert_eq!(t.id(), 0x0CFF_11F0);
    assert_eq!(kind(&t, Direction::PlantToEcu), None);
    let foreign_tick = Frame::extended(0x18FF_1133, &[0; 8]).unwrap();
    assert_eq!(
        kind(&foreign_tick, Direction::PlantToEcu),
        Some(InvalidKind::ForeignSource)
    );
    // EEC1 is sent from the engine's 0x00 (its [[message]] source_address) and accepted so.
    let eec1 = Frame::extended(0x0CF0_0400, &[0xFF; 8]).unwrap();
    assert_eq!(kind(&eec1, Direction::PlantToEcu), None);
    let eec1_f0 = Frame::extended(0x0CF0_04F0, &[0xFF; 8]).unwrap();
    assert_eq!(
        kind(&eec1_f0, Direction::PlantToEcu),
        Some(InvalidKind::ForeignSource)
    );
    // Short frames and unknown ids.
    for len in 0..8 {
        let short = Frame::extended(good.id(), &good.data()[..len]).unwrap();
        assert_eq!(
            kind(&short, Direction::EcuToPlant),
            Some(InvalidKind::ShortFrame),
            "{len}"
        );
    }
    let unknown = Frame::extended(0x18FE_F133, &[0xFF; 8]).unwrap();
    assert_eq!(
        kind(&unknown, Direction::EcuToPlant),
        Some(InvalidKind::UnknownId)
    );
    assert_eq!(
        kind(
            &Frame::standard(0x123, &[1]).unwrap(),
            Direction::EcuToPlant
        ),
        Some(InvalidKind::UnknownId)
    );
    // Values keep their kind: the command "not available" (0xFF) and "error" (0xFE).
    for (byte, want) in [
        (0xFF, SignalValue::NotAvailable),
        (0xFE, SignalValue::Error),
    ] {
        let mut d = [0xFF; 8];
        d[1] = byte;
        let f = Frame::extended(good.id(), &d).unwrap();
        let m = c.accept(&f, Direction::EcuToPlant).unwrap();
        let mut got = None;
        c.decode_values_with(m, &f, |n, v| {
            if n == "hitch_position_command" {
                got = Some(v);
            }
        });
        assert_eq!(got, Some(want));
    }
}
