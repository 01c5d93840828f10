//! hitchbench's codec against cantools (an independent DBC implementation), on the shipped
//! ISOBUS DBC and a Motorola/signed test DBC: for 1000 random values per message,
//! hitchbench-encoded bytes decode identically in cantools, cantools-encoded bytes decode
//! identically in hitchbench, and both encoders agree on every bit that belongs to a signal.
//! One Python process for everything; data exchanged as JSON on stdin/stdout.

use hitchbench_can::Database;
use rand::{Rng, SeedableRng};
use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};

const N: usize = 1000;

fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("HITCHBENCH_PYTHON") {
        return PathBuf::from(p);
    }
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../.venv/bin/python"
    ))
}

const SCRIPT: &str = r#"
import json, sys
import cantools
req = json.load(sys.stdin)
out = []
for dbc in req:
    db = cantools.database.load_file(dbc["path"], strict=True)
    res = []
    for c in dbc["cases"]:
        m = db.get_message_by_name(c["message"])
        ours = bytes.fromhex(c["data"])
        dec = m.decode(ours, decode_choices=False, scaling=True)
        theirs = m.encode(c["values"], scaling=True, strict=True)
        res.append({"decoded": {k: float(v) for k, v in dec.items()}, "data": theirs.hex(), "frame_id": m.frame_id})
    out.append(res)
json.dump(out, sys.stdout)
"#;

fn random_value(rng: &mut impl Rng, s: &hitchbench_can::SignalDef) -> f64 {
    let (lo, hi) = s.raw_limits();
    for _ in 0..1000 {
        let raw = rng.random_range(lo as i128..=hi as i128) as f64;
        let v = raw * s.factor + s.offset;
        if s.range.is_none_or(|(min, max)| v >= min && v <= max) {
            return v;
        }
    }
    panic!("no value in range for {}", s.name);
}

#[test]
fn hitchbench_and_cantools_agree() {
    let py = python();
    if !py.exists() {
        panic!(
            "Python interpreter {} not found: cantools is needed for this test. Fix: run `bash tests/setup.sh` \
             (or `python3 -m venv .venv && .venv/bin/pip install cantools python-can mcap` in the workspace), \
             or set HITCHBENCH_PYTHON to a python with cantools",
            py.display()
        );
    }
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../../");
    let paths = [
        format!("{root}bench-configs/can/isobus.dbc"),
        concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/motorola.dbc").to_string(),
    ];
    let mut rng = rand::rngs::StdRng::seed_from_u64(0x5EED_CA17);
    let mut dbs = Vec::new();
    let mut req = Vec::new();
    let mut expect = Vec::new();
    for p in &paths {
        let db = Database::from_file(std::path::Path::new(p)).unwrap();
        let mut cases = Vec::new();
        let mut exp = Vec::new();
        for m in db.messages() {
            for _ in 0..N {
                let vals: Vec<f64> = m
                    .signals
                    .iter()
                    .map(|s| random_value(&mut rng, s))
                    .collect();
                let opt: Vec<Option<f64>> = vals.iter().map(|v| Some(*v)).collect();
                let data = m.encode_data(&opt).unwrap();
                let values: serde_json::Map<String, serde_json::Value> = m
                    .signals
                    .iter()
                    .zip(&vals)
                    .map(|(s, v)| (s.name.clone(), serde_json::json!(v)))
                    .collect();
                cases.push(serde_json::json!({
                    "message": m.name,
                    "data": data.iter().map(|b| format!("{b:02x}")).collect::<String>(),
                    "values": values,
                }));
                exp.push((m.name.clone(), vals, data));
            }
        }
        req.push(serde_json::json!({"path": p, "cases": cases}));
        expect.push(exp);
        dbs.push(db);
    }
    let mut child = Command::new(&py)
        .args(["-c", SCRIPT])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run {}: {e} (fix: bash tests/setup.sh)",
                py.display()
            )
        });
    let body = serde_json::to_vec(&req).unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let writer = std::thread::spawn(move || stdin.write_all(&body));
    let out = child.wait_with_output().unwrap();
    writer.join().unwrap().unwrap();
    assert!(
        out.status.success(),
        "cantools script failed (is cantools installed in {}? fix: bash tests/setup.sh): {}",
        py.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let res: Vec<Vec<serde_json::Value>> = serde_json::from_slice(&out.stdout).unwrap();
    let mut checked = 0;
    for ((db, exp), res) in dbs.iter().zip(&expect).zip(&res) {
        assert_eq!(exp.len(), res.len());
        for ((name, vals, ours), r) in exp.iter().zip(res) {
            let m = db.message(db.message_index(name).unwrap()).unwrap();
            assert_eq!(
                r["frame_id"].as_u64().unwrap() as u32,
                m.id,
                "{name} frame id"
            );
            let theirs_hex = r["data"].as_str().unwrap();
            let theirs: Vec<u8> = (0..theirs_hex.len())
                .step_by(2)
                .map(|i| u8::from_str_radix(&theirs_hex[i..i + 2], 16).unwrap())
                .collect();
            let mut t8 = [0u8; 8];
            t8[..theirs.len()].copy_from_slice(&theirs);
            let frame = m.frame(t8, None);
            for ((s, v), (_, ours_dec)) in m.signals.iter().zip(vals).zip(m.decode(&frame)) {
                let tol = s.factor.abs() * 1e-6 + 1e-9 * v.abs();
                // cantools decodes hitchbench's bytes
                let c = r["decoded"][&s.name].as_f64().unwrap();
                assert!(
                    (c - v).abs() <= tol,
                    "{name}.{}: cantools decoded {c}, hitchbench encoded {v}",
                    s.name
                );
                // hitchbench decodes cantools' bytes
                let h = ours_dec.value().unwrap_or_else(|| {
                    panic!(
                        "{name}.{}: missing from cantools bytes {theirs_hex}",
                        s.name
                    )
                });
                assert!(
                    (h - v).abs() <= tol,
                    "{name}.{}: hitchbench decoded {h} from cantools, want {v}",
                    s.name
                );
                // identical signal bits
                let fp = s.footprint();
                assert_eq!(
                    u64::from_le_bytes(*ours) & fp,
                    u64::from_le_bytes(t8) & fp,
                    "{name}.{} bits",
                    s.name
                );
            }
            checked += 1;
        }
    }
    assert!(checked >= N * 11, "checked {checked}");
}
