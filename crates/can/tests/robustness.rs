//! Decoding arbitrary identifiers, lengths and data never panics.

use hitchbench_can::{Database, Frame, MappedCodec};
use proptest::prelude::*;
use std::sync::OnceLock;

fn db() -> &'static Database {
    static DB: OnceLock<Database> = OnceLock::new();
    DB.get_or_init(Database::isobus)
}
fn codec() -> &'static MappedCodec {
    static C: OnceLock<MappedCodec> = OnceLock::new();
    C.get_or_init(MappedCodec::isobus)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(20_000))]
    #[test]
    fn decode_arbitrary_frames(id in any::<u32>(), ext in any::<bool>(), len in 0usize..=8, data in any::<[u8; 8]>(), pick in any::<u8>()) {
        let db = db();
        let codec = codec();
        // Bias a quarter of the cases onto the shipped PGNs so signal paths are exercised.
        let id = if pick % 4 == 0 {
            let m = &db.messages()[usize::from(pick) % db.messages().len()];
            (m.id & !0xFF) | (id & 0x1C00_00FF)
        } else { id };
        let f = if ext { Frame::extended(id, &data[..len]) } else { Frame::standard((id & 0x7FF) as u16, &data[..len]) };
        let f = f.unwrap();
        if let Some(m) = db.message_for(&f) {
            for (_, v) in m.decode(&f) { let _ = v.value(); }
        }
        let _ = codec.decode_incoming(&f);
        let _ = f.j1939_id();
        let _ = Frame::from_candump(&f.to_candump());
    }

}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1_000))]
    #[test]
    fn candump_parser_never_panics(s in "\\PC{0,40}") {
        let _ = Frame::from_candump(&s);
    }

    #[test]
    fn dbc_loader_never_panics(s in "(BO_|SG_|VERSION|CM_|BA_| |[0-9]{1,4}|:|@|\\||\\(|\\)|,|\\+|-|\"|\n){0,60}") {
        let _ = Database::from_str(&s, "fuzz.dbc");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(5_000))]
    /// Encoding arbitrary numbers never panics; whatever encodes decodes back within half a
    /// scaling step (the quantisation).
    #[test]
    fn encode_arbitrary_values_roundtrips_or_errors(msg in 0usize..9, vals in proptest::collection::vec(proptest::option::of(any::<f64>()), 0..10), scale in proptest::sample::select(vec![1e-3, 1.0, 1e3, 1e6])) {
        let db = db();
        let m = &db.messages()[msg % db.messages().len()];
        let vals: Vec<Option<f64>> = vals.iter().map(|v| v.map(|x| if x.is_finite() { (x % 1e7) / scale } else { x })).collect();
        if let Ok(f) = m.encode(&vals, None) {
            for ((s, got), want) in m.decode(&f).zip(vals.iter().chain(std::iter::repeat(&None))) {
                match (got.value(), want) {
                    (Some(g), Some(w)) => prop_assert!((g - w).abs() <= s.factor.abs() * 0.5 + 1e-9 * w.abs(), "{}: {g} vs {w}", s.name),
                    (None, None) => {}
                    // Opted out of the missing rule: a missing value is sent as all ones, a number.
                    (Some(_), None) if s.missing == hitchbench_can::MissingRule::None => {}
                    (g, w) => prop_assert!(false, "{}: decoded {g:?}, encoded {w:?}", s.name),
                }
            }
        }
    }
}
