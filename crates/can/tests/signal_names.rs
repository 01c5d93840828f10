//! Issue 16, item 1: the bench signals are a typed contract. A map file is resolved once, at
//! load: a misspelt bench name, DBC message or DBC signal is refused with `file:line:column`
//! and the valid names; after that the typed and the by-name paths of the codec agree.

use hitchbench_can::map::BENCH_SIGNALS;
use hitchbench_can::{BenchSignal, Direction, MappedCodec, SignalValues};

const MAP: &str = hitchbench_can::ISOBUS_MAP;

/// Writes `map` to a file and loads it; the error text and the file's path.
fn load_err(map: &str) -> (String, String) {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("my-map.toml");
    std::fs::write(&path, map).expect("write");
    let e = MappedCodec::from_files(&path, None)
        .expect_err("a misspelt map must be refused")
        .to_string();
    (e, path.display().to_string())
}

/// 1-based line and column of the first occurrence of `needle`.
fn place_of(text: &str, needle: &str) -> (usize, usize) {
    let at = text
        .find(needle)
        .unwrap_or_else(|| panic!("{needle} not in the text"));
    let head = &text[..at];
    let line = head.matches('\n').count() + 1;
    let column = at - head.rfind('\n').map_or(0, |i| i + 1) + 1;
    (line, column)
}

#[test]
fn a_misspelt_bench_signal_in_a_map_file_is_refused_with_file_line_column_and_the_names() {
    let bad = MAP.replacen("name = \"draft_n\"", "name = \"draft_newtons\"", 1);
    assert_ne!(bad, MAP);
    let (line, column) = place_of(&bad, "\"draft_newtons\"");
    let (e, path) = load_err(&bad);
    let want = format!(
        "signal map {path}:{line}:{column}: [[signal]] name = \"draft_newtons\" is not a bench signal; valid names: {}",
        BENCH_SIGNALS.join(", ")
    );
    assert_eq!(e, want);
    // The value's column, not the key's: `name = "` is 7 characters.
    assert_eq!(column, 8);
}

#[test]
fn a_misspelt_dbc_signal_is_refused_at_its_value_with_the_message_signals() {
    let bad = MAP.replacen(
        "signal = \"RearHitchPosition\"",
        "signal = \"RearHitchPositon\"",
        1,
    );
    assert_ne!(bad, MAP);
    let (line, column) = place_of(&bad, "\"RearHitchPositon\"");
    let (e, path) = load_err(&bad);
    assert!(e.contains(&format!("{path}:{line}:{column}: ")), "{e}");
    assert!(
        e.contains("DBC message RearHitchStatus has no signal \"RearHitchPositon\""),
        "{e}"
    );
    assert!(
        e.contains("its signals: ") && e.contains("RearHitchPosition,"),
        "{e}"
    );
}

#[test]
fn a_signal_in_an_unlisted_message_is_refused_at_its_value_with_the_messages() {
    let bad = MAP.replacen(
        "message = \"RearHitchStatus\"\nsignal = \"RearHitchPosition\"",
        "message = \"RearHitchStatu\"\nsignal = \"RearHitchPosition\"",
        1,
    );
    assert_ne!(bad, MAP);
    let (line, column) = place_of(&bad, "\"RearHitchStatu\"");
    let (e, path) = load_err(&bad);
    assert!(e.contains(&format!("{path}:{line}:{column}: ")), "{e}");
    assert!(
        e.contains("the [[message]] entries: RearHitchStatus, "),
        "{e}"
    );
}

#[test]
fn the_typed_and_the_named_paths_agree_on_the_shipped_map() {
    let c = MappedCodec::isobus();
    // Every mapped signal is found by its slot as by its name, once.
    let mut mapped = 0;
    for s in BenchSignal::ALL {
        let by_name = c.message_of_signal(s.name()).map(|m| m.name.clone());
        let typed = c.message_of(s).map(|m| m.name.clone());
        assert_eq!(typed, by_name, "{s}");
        if let Some(i) = c.message_index_of(s) {
            let carriers = c.messages()[i]
                .signals
                .iter()
                .filter(|m| m.signal == s)
                .count();
            assert_eq!(carriers, 1, "{s}");
            mapped += 1;
        }
    }
    // The valve command's message is left out with hitch_command = "position".
    assert_eq!(
        c.message_of(BenchSignal::HitchValveCommand)
            .map(|m| m.name.clone()),
        None
    );
    assert_eq!(mapped, BENCH_SIGNALS.len() - 1);
    assert_eq!(
        c.message_of_signal("no_such_signal")
            .map(|m| m.name.clone()),
        None
    );
    // Encoding from slots and from names gives the same frames; decoding gives the same values.
    let mut values = SignalValues::new();
    let mut named = Vec::new();
    for (i, s) in BenchSignal::ALL.into_iter().enumerate() {
        let v = 0.01 * i as f64;
        values.set(s, Some(v));
        named.push((s.name(), v));
    }
    for direction in [Direction::PlantToEcu, Direction::EcuToPlant] {
        for m in c.outgoing(direction) {
            let typed = c.encode_values(m, &values).expect("typed");
            let by_name = c.encode_message(m, named.as_slice()).expect("by name");
            assert_eq!(typed, by_name, "{}", m.name);
            let mut a = Vec::new();
            let mut b = Vec::new();
            c.decode_incoming_signals_with(&typed, |s, v| a.push((s.name(), v)));
            c.decode_incoming_with(&typed, |s, v| b.push((s, v)));
            assert_eq!(a, b, "{}", m.name);
            assert_eq!(a.len(), m.signals.len());
        }
    }
}
