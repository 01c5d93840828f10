//! Ride control (issue 14 item 4) end to end: transport over the ISO 8608 class C rough track
//! at 25 km/h, the dynamic plant with the implement on the oil column, the bench's emulated ECU
//! driving the lift valve over the in-memory bus, once with ride control on (the shipped
//! `bench-configs/runs/transport-rough-track.toml`) and once off (the same run, gain 0, the
//! hitch held at the same height). The built binary runs; Python reads both recordings with
//! `mcap` and computes the ride score (pitch-rate RMS after 10 s) and the phase of the hitch's
//! motion against the pitching, independently of our scores.

mod replay_common;

use anyhow::{Result, ensure};
use replay_common::{hitchbench, json_output, python};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

const ANALYSE: &str = concat!(
    "import sys\nsys.path.insert(0, \"",
    env!("CARGO_MANIFEST_DIR"),
    "/tests/py\")\nfrom payload import payload\n",
    r#"
import json, sys, math, cmath
from mcap.reader import make_reader
rows = []
with open(sys.argv[1], "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages(topics=["/plant/state"]):
        d = payload(schema, channel, message)
        rows.append((d["t_s"], d["tractor_pitch_rate_rad_s"], d["hitch_position"],
                     d["cab_vertical_acceleration_mps2"], d["flags"]["solver_not_converged"],
                     d["lift_valve_spool"], d["draft_n"]))
w = [r for r in rows if r[0] >= 10.0]
t = [r[0] for r in w]
q = [r[1] for r in w]
h = [r[2] for r in w]
dt = t[1] - t[0]
rms = lambda xs: math.sqrt(sum(x * x for x in xs) / len(xs))
mean = lambda xs: sum(xs) / len(xs)
hv = [(h[i + 1] - h[i - 1]) / (2 * dt) for i in range(1, len(h) - 1)]
q2, t2 = q[1:-1], t[1:-1]
pin = [r[6] for r in w][1:-1]
def dft(x, f):
    m = mean(x)
    return sum((xi - m) * cmath.exp(-2j * math.pi * f * ti) for xi, ti in zip(x, t2))
# The pitch mode: the peak of the pitch rate's spectrum, or the frequency given (the run
# without ride control's).
f0 = float(sys.argv[2]) if len(sys.argv) > 2 else max(
    (abs(dft(q2, f / 100)), f / 100) for f in range(50, 300, 2))[1]
# At the pitch mode: the pitch rate's amplitude, the hitch's velocity against the pitch rate
# and the valve spool against the pin force (phase in degrees, positive: the first leads).
phase = lambda a, b: math.degrees(cmath.phase(dft(a, f0) / dft(b, f0)))
print(json.dumps({
    "pitch_rate_rms": rms(q), "cab_rms": rms([r[3] for r in w]),
    "spool_rms": rms([r[5] for r in w]),
    "f0_hz": f0, "pitch_rate_amplitude_at_f0": 2 * abs(dft(q2, f0)) / len(q2),
    "hitch_velocity_vs_pitch_rate_deg": phase(hv, q2),
    "spool_vs_pin_force_deg": phase([r[5] for r in w][1:-1], pin),
    "not_converged": sum(r[4] for r in rows), "samples": len(rows),
    # Over the whole run, rectangle rule (each sample held since the previous one), as the
    # run summary states it.
    "pitch_rate_rms_run": math.sqrt(sum(r[1] ** 2 for r in rows[1:]) / (len(rows) - 1))}))
"#
);

/// The run's summary (`--json`) and the Python analysis of its recording.
fn run_and_analyse(config: &Path, out: &Path, f0_hz: Option<f64>) -> Result<(Value, Value)> {
    let summary = json_output(
        hitchbench()
            .args(["run", "--duration-s", "40", "--json", "--config"])
            .arg(config)
            .arg("--out")
            .arg(out),
        "hitchbench run",
    )?;
    let analysis = json_output(
        Command::new(python())
            .args(["-c", ANALYSE])
            .arg(out)
            .args(f0_hz.map(|f| f.to_string())),
        "the analysis (Python, mcap: bash tests/setup.sh)",
    )?;
    Ok((summary, analysis))
}

#[test]
fn ride_control_cuts_the_pitch_rate_rms_by_a_third_and_damps_the_pitch_mode() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let shipped = root().join("bench-configs/runs/transport-rough-track.toml");
    // Off: the same run with the gain 0 and the hitch held where ride control centres it.
    let b = root().join("bench-configs");
    let ecu = std::fs::read_to_string(b.join("ecu/transport-ride-control.toml"))?;
    ensure!(
        ecu.contains("\nride_control_gain_per_s = 0.1\n"),
        "shipped ECU file changed"
    );
    let ecu_off = ecu.replace(
        "\nride_control_gain_per_s = 0.1\n",
        "\nride_control_gain_per_s = 0.0\ntransport_position = 0.9\n",
    );
    std::fs::write(dir.path().join("ecu-off.toml"), ecu_off)?;
    let run = std::fs::read_to_string(&shipped)?;
    let run_off = run
        .replace(
            "\"../default.toml\"",
            &format!("{:?}", b.join("default.toml")),
        )
        .replace(
            "\"../fields/rough-track.toml\"",
            &format!("{:?}", b.join("fields/rough-track.toml")),
        )
        .replace(
            "\"../can/isobus-valve-map.toml\"",
            &format!("{:?}", b.join("can/isobus-valve-map.toml")),
        )
        .replace("\"../ecu/transport-ride-control.toml\"", "\"ecu-off.toml\"");
    ensure!(
        run_off.contains("ecu-off.toml") && !run_off.contains("\"../"),
        "shipped run file changed"
    );
    let off_config = dir.path().join("off.toml");
    std::fs::write(&off_config, run_off)?;

    let f = |v: &Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    let (off_summary, off) = run_and_analyse(&off_config, &dir.path().join("off.mcap"), None)?;
    let f0 = f(&off, "f0_hz");
    let (on_summary, on) = run_and_analyse(&shipped, &dir.path().join("on.mcap"), Some(f0))?;
    println!("ride control on:  {on}\nride control off: {off}");
    for (v, summary) in [(&on, &on_summary), (&off, &off_summary)] {
        ensure!(f(v, "not_converged") == 0.0, "solver failures: {v}");
        ensure!(f(v, "samples") >= 4000.0, "short recording: {v}");
        // The summary's ride figure is the recording's (steps 10 ms apart, all recorded).
        let (ours, theirs) = (
            f(summary, "pitch_rate_rms_rad_s"),
            f(v, "pitch_rate_rms_run"),
        );
        ensure!(
            (ours / theirs - 1.0).abs() < 1e-6,
            "summary pitch-rate RMS {ours}, recording {theirs}"
        );
    }
    let (rms_on, rms_off) = (f(&on, "pitch_rate_rms"), f(&off, "pitch_rate_rms"));
    ensure!(
        rms_on <= 0.7 * rms_off,
        "pitch-rate RMS {rms_on} rad/s with ride control, {rms_off} without: less than 30 % cut"
    );
    // The valve works with ride control and stays closed without it (the ECU's position loop
    // holds the hitch inside its dead band; on the oil the hitch still moves a little).
    ensure!(
        f(&on, "spool_rms") > 0.05,
        "valve still with ride control: {on}"
    );
    ensure!(
        f(&off, "spool_rms") < 0.01,
        "valve moving without ride control: {off}"
    );
    // The pitch mode of the tractor without ride control (1.05 Hz in the linearised model of
    // the free-decay test) is damped, not shifted: its amplitude at least halves.
    ensure!((0.8..1.3).contains(&f0), "pitch mode at {f0} Hz: {off}");
    let (a_on, a_off) = (
        f(&on, "pitch_rate_amplitude_at_f0"),
        f(&off, "pitch_rate_amplitude_at_f0"),
    );
    ensure!(
        a_on < 0.5 * a_off,
        "pitch rate at {f0} Hz: {a_on} rad/s with ride control, {a_off} without"
    );
    // The law through the whole chain (pin forces over CAN, the ECU, the valve): at the pitch
    // mode the valve opens to raise while the pin force is above its mean, within 90 deg (the
    // delays of the 100 ms force message, the valve's dead time and spool lag, and the
    // centring shift it; the opposite sign, which session 18 found to worsen the ride, would
    // put it near 180 deg).
    let lag = f(&on, "spool_vs_pin_force_deg");
    ensure!(
        lag.abs() < 90.0,
        "valve spool at {lag} deg to the pin force"
    );
    Ok(())
}
