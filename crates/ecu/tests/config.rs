//! ECU config files: the shipped default, and refusal of bad files with the promised message.

use std::path::PathBuf;

use hitchbench_ecu::{
    ConfigError, ControlMode, DraftSetpoint, EcuConfig, EcuParams, HitchRequest, OperatorSettings,
};

fn default_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../bench-configs/ecu/default.toml")
}

fn err(text: &str) -> String {
    EcuConfig::from_toml_str(text, "my.toml")
        .expect_err("must be refused")
        .to_string()
}

#[test]
fn shipped_default_file_matches_the_code_defaults() {
    let from_file = EcuConfig::from_file(&default_path()).unwrap();
    assert_eq!(from_file.params, EcuParams::default());
    assert_eq!(
        from_file.operator,
        OperatorSettings {
            mode: ControlMode::Draft,
            position_setpoint: 0.313,
            draft_setpoint: DraftSetpoint::Learned,
            mix: 0.5,
            slip_limit: Some(0.15),
            request: HitchRequest::Work,
        }
    );
    assert_eq!(EcuConfig::embedded_default().unwrap(), from_file);
}

#[test]
fn every_key_of_the_default_file_documents_its_unit_and_the_enforced_range() {
    let text = std::fs::read_to_string(default_path()).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    for spec in EcuParams::tunable() {
        let i = lines
            .iter()
            .position(|l| l.starts_with(&format!("{} = ", spec.name)))
            .unwrap_or_else(|| panic!("{} missing from default.toml", spec.name));
        let expected = format!("# [{}] range {:?} ..= {:?}", spec.unit, spec.min, spec.max);
        assert_eq!(lines[i - 1], expected, "comment above {}", spec.name);
    }
}

#[test]
fn out_of_range_value_names_file_line_column_key_and_range() {
    let text = "# tuned preset\ninput_period_s = 0.1\nlift_rate_per_s = 7.0\n";
    assert_eq!(
        err(text),
        "my.toml:3:19: `lift_rate_per_s` = 7 is out of range: expected 0.01 ..= 5 fraction of stroke/s"
    );
    // Both ends of every range are enforced, the ends themselves accepted.
    for spec in EcuParams::tunable() {
        for ok in [spec.min, spec.max] {
            // Slip control off: slip_hysteresis at its maximum would exceed the default limit.
            let t = format!(
                "{} = {:?}\n[operator]\nslip_limit = \"off\"\n",
                spec.name, ok
            );
            EcuConfig::from_toml_str(&t, "my.toml").unwrap_or_else(|e| panic!("{t}: {e}"));
        }
        let below = spec.min - 0.001 * (spec.max - spec.min);
        let msg = err(&format!("{} = {:?}\n", spec.name, below));
        assert!(
            msg.starts_with("my.toml:1:")
                && msg.contains(&format!("`{}`", spec.name))
                && msg.contains(&format!(
                    "expected {} ..= {} {}",
                    spec.min, spec.max, spec.unit
                )),
            "{msg}"
        );
    }
}

#[test]
fn operator_values_out_of_range_are_refused() {
    let msg = err("[operator]\nmode = \"mixed\"\nmix = 1.5\n");
    assert_eq!(
        msg,
        "my.toml:3:7: `operator.mix` = 1.5 is out of range: expected 0 ..= 1 fraction (0 position .. 1 draft)"
    );
    let msg = err("[operator]\ndraft_setpoint = 500\n");
    assert!(
        msg.starts_with("my.toml:2:18: `operator.draft_setpoint` = 500 is out of range: expected 1000 ..= 300000 N"),
        "{msg}"
    );
    let msg = err("[operator]\nposition_setpoint = -0.1\n");
    assert!(msg.contains("`operator.position_setpoint` = -0.1"), "{msg}");
}

#[test]
fn unknown_keys_are_refused_with_their_position() {
    let msg = err("input_period_s = 0.1\nlift_rate = 0.5\n");
    assert!(msg.starts_with("my.toml:2:1: "), "{msg}");
    assert!(msg.contains("unknown field `lift_rate`"), "{msg}");
    assert!(
        msg.contains("lift_rate_per_s"),
        "lists the valid keys: {msg}"
    );
    let msg = err("[operator]\nmode = \"draft\"\nslip = 0.1\n");
    assert!(
        msg.starts_with("my.toml:3:1: ") && msg.contains("unknown field `slip`"),
        "{msg}"
    );
}

#[test]
fn wrong_types_and_unknown_words_are_refused() {
    let msg = err("lift_rate_per_s = \"fast\"\n");
    assert!(msg.starts_with("my.toml:1:19: "), "{msg}");
    assert!(msg.contains("invalid type"), "{msg}");
    let msg = err("[operator]\nmode = \"automatic\"\n");
    assert!(msg.starts_with("my.toml:2:8: "), "{msg}");
    assert!(
        msg.contains("automatic") && msg.contains("position") && msg.contains("float"),
        "{msg}"
    );
    let msg = err("[operator]\ndraft_setpoint = \"learnt\"\n");
    assert!(
        msg.starts_with("my.toml:2:18: ") && msg.contains("a draft set-point in N or \"learned\""),
        "{msg}"
    );
    let msg = err("[operator]\nslip_limit = \"none\"\n");
    assert!(msg.contains("\"off\""), "{msg}");
    let msg = err("lift_rate_per_s = = 1\n");
    assert!(msg.starts_with("my.toml:1:"), "{msg}");
}

#[test]
fn slip_limit_must_exceed_the_hysteresis() {
    let msg = err("slip_hysteresis = 0.05\n[operator]\nslip_limit = 0.04\n");
    assert!(
        msg.starts_with("my.toml:3:14: `operator.slip_limit`: operator.slip_limit (0.04) must exceed slip_hysteresis (0.05)"),
        "{msg}"
    );
    // With slip control off the hysteresis is irrelevant.
    EcuConfig::from_toml_str(
        "slip_hysteresis = 0.05\n[operator]\nslip_limit = \"off\"\n",
        "my.toml",
    )
    .unwrap();
}

#[test]
fn missing_keys_take_defaults_and_partial_presets_override() {
    let c = EcuConfig::from_toml_str(
        "draft_gain_per_ref = 1.25\n[operator]\ndraft_setpoint = 30000\nslip_limit = \"off\"\n",
        "my.toml",
    )
    .unwrap();
    let expected = EcuParams {
        draft_gain_per_ref: 1.25,
        ..EcuParams::default()
    };
    assert_eq!(c.params, expected);
    assert_eq!(
        c.operator.draft_setpoint,
        DraftSetpoint::Fixed { draft_n: 30000.0 }
    );
    assert_eq!(c.operator.slip_limit, None);
    assert_eq!(c.operator.mode, ControlMode::Draft);
}

#[test]
fn written_preset_reads_back_identically() {
    let mut c = EcuConfig::default();
    c.params.set_by_name("slip_gain_per_slip", 3.7).unwrap();
    c.params
        .set_by_name("draft_reference_floor_n", 1234.5)
        .unwrap();
    c.params.set_by_name("position_deadband", 0.0).unwrap();
    c.operator.mode = ControlMode::Mixed;
    c.operator.mix = 0.35;
    c.operator.draft_setpoint = DraftSetpoint::Fixed { draft_n: 28000.0 };
    c.operator.slip_limit = None;
    c.operator.request = HitchRequest::Transport;
    let text = c.to_toml_string();
    assert_eq!(EcuConfig::from_toml_str(&text, "preset.toml").unwrap(), c);
}

#[test]
fn operator_line_carries_every_setting_and_is_checked() {
    let mut c = EcuConfig::default();
    c.operator.mode = ControlMode::Mixed;
    c.operator.mix = 0.35;
    c.operator.position_setpoint = 0.125;
    c.operator.draft_setpoint = DraftSetpoint::Learned;
    c.operator.slip_limit = None;
    c.operator.request = HitchRequest::Transport;
    let line = c.operator_line();
    assert!(!line.contains('\n'), "{line}");
    let mut d = EcuConfig::default();
    d.apply_operator_line(&line, "stdin:1").unwrap();
    assert_eq!(d, c);
    // A subset changes only what it names.
    d.apply_operator_line("operator = { request = \"work\" }", "stdin:2")
        .unwrap();
    assert_eq!(d.operator.request, HitchRequest::Work);
    assert_eq!(d.operator.mix, 0.35);
    // Out of range and unknown keys are refused with the line's origin and column; the
    // settings stay as they were.
    let before = d;
    let e = d
        .apply_operator_line("operator = { mix = 1.5 }", "stdin:3")
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("stdin:3:1:20: `operator.mix` = 1.5 is out of range"),
        "{e}"
    );
    let e = d
        .apply_operator_line("operator = { speed = 2 }", "stdin:4")
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("stdin:4:1:") && e.contains("unknown field `speed`"),
        "{e}"
    );
    assert_eq!(d, before);
    // The slip limit is checked against the hysteresis as in a file.
    let e = d
        .apply_operator_line("operator = { slip_limit = 0.025 }", "stdin:5")
        .unwrap_err()
        .to_string();
    assert!(e.contains("must exceed slip_hysteresis"), "{e}");
}

#[test]
fn missing_file_names_the_path() {
    let e = EcuConfig::from_file(std::path::Path::new("/nonexistent/ecu.toml")).unwrap_err();
    assert!(matches!(e, ConfigError::Io { .. }));
    assert!(
        e.to_string()
            .starts_with("/nonexistent/ecu.toml: cannot read ECU config")
    );
}

mod robustness {
    use super::*;
    use proptest::prelude::*;

    fn key() -> impl Strategy<Value = String> {
        let mut names: Vec<String> = EcuParams::tunable()
            .iter()
            .map(|s| s.name.to_owned())
            .collect();
        names.extend(
            [
                "[operator]",
                "mode",
                "mix",
                "slip_limit",
                "draft_setpoint",
                "x",
            ]
            .map(String::from),
        );
        prop::sample::select(names)
    }

    fn value() -> impl Strategy<Value = String> {
        prop_oneof![
            any::<f64>().prop_map(|v| format!("{v:?}")),
            any::<i64>().prop_map(|v| v.to_string()),
            "[a-z\"=\\[\\]. ]{0,12}",
            Just("\"learned\"".to_owned()),
            Just("\"off\"".to_owned()),
            Just("inf".to_owned()),
            Just("nan".to_owned()),
        ]
    }

    proptest! {
        /// Any text, and any mix of real keys with odd values, gives a config or an error with
        /// a position - never a panic, and never a value outside its range.
        #[test]
        fn arbitrary_files_never_panic(
            lines in prop::collection::vec((key(), value()), 0..12),
            noise in "\\PC{0,64}",
        ) {
            let text: String = lines
                .iter()
                .map(|(k, v)| if k.starts_with('[') { format!("{k}\n") } else { format!("{k} = {v}\n") })
                .collect();
            for t in [text.as_str(), noise.as_str()] {
                match EcuConfig::from_toml_str(t, "fuzz.toml") {
                    Ok(c) => prop_assert!(c.params.validate().is_ok()),
                    Err(e) => prop_assert!(e.to_string().starts_with("fuzz.toml")),
                }
            }
        }
    }
}
