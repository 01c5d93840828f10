//! The report page: a pure function of what was read ([`Report`] -> HTML text).
//!
//! Layout: warnings on top; the recordings' plots over distance (a CSS-only toggle shows them
//! over time instead: two radio buttons, no script), every plot with the events of every
//! recording as vertical markers; the summary and score tables (one column per recording,
//! each number also in `data-value` exactly as the run's JSON holds it); the events; each
//! recording's path, size, SHA-256 and configuration digest; then one section per battery
//! field, the totals, the difference between two battery results, and a tuning history's
//! convergence plot.

use crate::battery::{BatteryData, TuneData};
use crate::envelope::Envelope;
use crate::run::{PlotId, RunData};
use crate::svg::{self, DASHES, Line, Marker, PALETTE, Plot, Reference, esc, short};
use serde_json::Value;
use std::collections::BTreeMap;
use std::fmt::Write;

/// Event markers drawn per recording and plot (the event table lists every kept event).
pub const MAX_MARKERS: usize = 200;

/// Everything a report shows.
#[derive(Debug, Default)]
pub struct Report {
    /// Page title.
    pub title: String,
    /// Who made it (`hitchbench 0.1.0 (rev)`).
    pub generator: String,
    /// Recordings, overlaid on the same plots.
    pub runs: Vec<RunData>,
    /// Battery results (two or more: differences against the first).
    pub batteries: Vec<BatteryData>,
    /// A tuning history.
    pub tune: Option<TuneData>,
}

const STYLE: &str = r#"
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,Helvetica,Arial,sans-serif;margin:0 auto;max-width:1200px;padding:0 16px 40px;color:#222;background:#fafafa}
h1{font-size:1.5em;margin:16px 0 4px}h2{font-size:1.2em;margin:28px 0 8px;border-bottom:1px solid #ccc}
h3{font-size:1.05em;margin:18px 0 6px}
.meta{color:#666;font-size:.9em}
.warning{background:#fff3cd;border:1px solid #e0b84f;padding:8px 12px;margin:8px 0;border-radius:4px}
figure.plot{margin:10px 0;background:#fff;border:1px solid #ddd;border-radius:4px;padding:6px}
figure.plot svg{width:100%;height:auto;display:block}
figcaption{font-weight:600;font-size:.95em}
ul.legend{list-style:none;margin:2px 0 0;padding:0;font-size:.85em;display:flex;flex-wrap:wrap;gap:4px 16px}
ul.legend .swatch{display:inline-block;width:22px;height:0;border-top:2px solid;vertical-align:middle;margin-right:5px}
.event{stroke-width:1.2;opacity:.75}.event-fault{stroke:#c00}.event-ecu-state{stroke:#7a4fbf}.event-event{stroke:#2a8a2a}
.event-legend span{margin-right:14px}.event-legend i{display:inline-block;width:3px;height:12px;margin-right:4px;vertical-align:middle}
table{border-collapse:collapse;font-size:.85em;background:#fff;margin:4px 0}
th,td{border:1px solid #ddd;padding:2px 7px;text-align:left}td.num{text-align:right;font-variant-numeric:tabular-nums}
tr.total{font-weight:600;background:#f1f1f1}
.toggle{margin:8px 0}.toggle label{margin-right:16px;cursor:pointer;padding:2px 8px;border:1px solid #bbb;border-radius:4px;background:#fff}
input[name=axis]{position:absolute;opacity:0;pointer-events:none}
#axis-distance:checked~.toggle label[for=axis-distance],#axis-time:checked~.toggle label[for=axis-time]{background:#0072B2;color:#fff;border-color:#0072B2}
#axis-time:checked~.plots .by-distance{display:none}
#axis-distance:checked~.plots .by-time{display:none}
.scroll{overflow-x:auto}
pre{background:#fff;border:1px solid #ddd;padding:8px;overflow-x:auto;font-size:.8em}
code{font-size:.95em}
"#;

/// A JSON value as a table cell: numbers right-aligned with their exact JSON text in
/// `data-value`.
fn cell(key: &str, v: &Value, run: usize) -> String {
    match v {
        Value::Number(n) => {
            let f = n.as_f64().unwrap_or(f64::NAN);
            format!(
                r#"<td class="num" data-key="{}" data-run="{run}" data-value="{}">{}</td>"#,
                esc(key),
                n,
                if n.is_f64() { short(f) } else { n.to_string() }
            )
        }
        Value::Null => format!(
            r#"<td class="num" data-key="{}" data-run="{run}" data-value="null">–</td>"#,
            esc(key)
        ),
        Value::Bool(b) => format!(
            r#"<td data-key="{}" data-run="{run}" data-value="{b}">{b}</td>"#,
            esc(key)
        ),
        Value::String(s) => format!(
            r#"<td data-key="{}" data-run="{run}">{}</td>"#,
            esc(key),
            esc(s)
        ),
        other => format!(
            r#"<td data-key="{}" data-run="{run}">{}</td>"#,
            esc(key),
            esc(&other.to_string())
        ),
    }
}

/// `v` flattened into `prefix.key` paths (objects only; arrays kept whole).
fn flatten(prefix: &str, v: &Value, out: &mut BTreeMap<String, Value>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&key, x, out);
            }
        }
        other => {
            out.insert(prefix.to_string(), other.clone());
        }
    }
}

/// A table of flattened JSON objects, one column per object (`None`: not available).
fn json_table(
    class: &str,
    prefix: &str,
    heads: &[String],
    values: &[Option<&Value>],
    out: &mut String,
) {
    let flat: Vec<Option<BTreeMap<String, Value>>> = values
        .iter()
        .map(|v| {
            v.map(|v| {
                let mut m = BTreeMap::new();
                flatten("", v, &mut m);
                m
            })
        })
        .collect();
    let mut keys: Vec<&String> = flat.iter().flatten().flat_map(|m| m.keys()).collect();
    keys.sort();
    keys.dedup();
    let _ = write!(
        out,
        r#"<div class="scroll"><table class="{class}"><thead><tr><th>key</th>"#
    );
    for h in heads {
        let _ = write!(out, "<th>{}</th>", esc(h));
    }
    out.push_str("</tr></thead><tbody>");
    for k in keys {
        let full = format!("{prefix}{k}");
        let _ = write!(out, "<tr><th><code>{}</code></th>", esc(&full));
        for (i, f) in flat.iter().enumerate() {
            match f.as_ref().and_then(|m| m.get(k)) {
                Some(v) => out.push_str(&cell(&full, v, i)),
                None => out.push_str("<td></td>"),
            }
        }
        out.push_str("</tr>");
    }
    out.push_str("</tbody></table></div>");
}

fn legend(out: &mut String, items: &[(String, &str, &str)]) {
    out.push_str(r#"<ul class="legend">"#);
    for (label, color, dash) in items {
        let style = if dash.is_empty() { "solid" } else { "dashed" };
        let _ = write!(
            out,
            r#"<li data-label="{}"><span class="swatch" style="border-top-color:{color};border-top-style:{style}"></span>{}</li>"#,
            esc(label),
            esc(label)
        );
    }
    out.push_str("</ul>");
}

fn run_plots(runs: &[RunData], out: &mut String) {
    let by_distance = runs
        .iter()
        .map(|r| r.acc.distance_end_m)
        .fold(0.0, f64::max);
    let by_time = runs.iter().map(|r| r.acc.time_end_s).fold(0.0, f64::max);
    let has_engine = runs.iter().any(|r| r.acc.has_engine);
    out.push_str(
        r#"<input type="radio" name="axis" id="axis-distance" checked><input type="radio" name="axis" id="axis-time" style="margin-left:0">"#,
    );
    out.push_str(r#"<div class="toggle"><label for="axis-distance">over distance</label><label for="axis-time">over time</label> <span class="event-legend meta"><span><i style="background:#c00"></i>fault</span><span><i style="background:#7a4fbf"></i>ECU state change</span><span><i style="background:#2a8a2a"></i>event</span></span></div>"#);
    out.push_str(r#"<div class="plots">"#);
    let all: Vec<&RunData> = runs.iter().collect();
    for time_axis in [false, true] {
        let (class, span) = if time_axis {
            ("plot by-time", by_time)
        } else {
            ("plot by-distance", by_distance)
        };
        for plot in PlotId::ALL {
            if plot == PlotId::Engine && !has_engine {
                continue;
            }
            plot_figure(&all, plot, time_axis, span, class, out);
        }
    }
    out.push_str("</div>");
}

/// One plot of `plot` over distance or time (`time_axis`) with `runs` overlaid (their events
/// marked), as a `<figure class="{class}">`; nothing when no run has data for it.
fn plot_figure(
    runs: &[&RunData],
    plot: PlotId,
    time_axis: bool,
    span: f64,
    class: &str,
    out: &mut String,
) {
    let (axis, x_label) = if time_axis {
        ("time", "simulated time [s]")
    } else {
        ("distance", "distance [m]")
    };
    let mut lines: Vec<Line> = Vec::new();
    let mut refs: Vec<Reference> = Vec::new();
    let mut markers: Vec<Marker> = Vec::new();
    for (ri, r) in runs.iter().enumerate() {
        let dash = DASHES[ri % DASHES.len()];
        for (k, s) in r.acc.signals.iter().filter(|s| s.plot == plot).enumerate() {
            let env: &Envelope = if time_axis {
                &s.by_time
            } else {
                &s.by_distance
            };
            let color = PALETTE[k % PALETTE.len()];
            if env.samples() == 0 {
                continue;
            }
            lines.push(Line {
                label: format!("{}: {}", r.label, s.label),
                color,
                dash,
                env,
            });
        }
        match plot {
            PlotId::Depth => {
                if let Some(d) = r.target_depth_m {
                    refs.push(Reference {
                        label: format!("{}: set depth (±{:.0} %)", r.label, r.depth_band * 100.0),
                        y: d,
                        band: Some((d * (1.0 - r.depth_band), d * (1.0 + r.depth_band))),
                        color: "#555",
                    });
                }
            }
            PlotId::Slip => {
                if let Some(l) = r.slip_limit {
                    refs.push(Reference {
                        label: format!("{}: slip limit", r.label),
                        y: l * 100.0,
                        band: None,
                        color: "#c00",
                    });
                }
            }
            _ => {}
        }
        for e in r.acc.events.iter().take(MAX_MARKERS) {
            markers.push(Marker {
                x: if time_axis { e.t_s } else { e.distance_m },
                class: e.class,
                kind: e.kind.clone(),
                text: format!(
                    "{}: {} at {:.1} m, {:.2} s: {}",
                    r.label, e.kind, e.distance_m, e.t_s, e.detail
                ),
            });
        }
    }
    if lines.is_empty() {
        return;
    }
    let mut items: Vec<(String, &str, &str)> = lines
        .iter()
        .map(|l| (l.label.clone(), l.color, l.dash))
        .collect();
    items.extend(refs.iter().map(|r| (r.label.clone(), r.color, "4 4")));
    let p = Plot {
        title: plot.title().to_string(),
        x_label: x_label.to_string(),
        y_label: plot.y_label().to_string(),
        x_span: span,
        lines,
        references: refs,
        markers,
    };
    let _ = write!(
        out,
        r#"<figure class="{class}" data-signal="{}" data-axis="{axis}"><figcaption>{}</figcaption>"#,
        plot.key(),
        esc(plot.title())
    );
    out.push_str(&p.to_svg());
    legend(out, &items);
    out.push_str("</figure>");
}

fn run_sections(runs: &[RunData], out: &mut String) {
    out.push_str(r#"<section id="runs"><h2>Recordings</h2>"#);
    run_plots(runs, out);
    let heads: Vec<String> = runs.iter().map(|r| r.label.clone()).collect();
    out.push_str("<h2>Summary</h2>");
    let sums: Vec<Option<&Value>> = runs.iter().map(|r| r.summary.as_ref()).collect();
    if sums.iter().any(Option::is_some) {
        json_table("summary", "", &heads, &sums, out);
    } else {
        out.push_str("<p>No recording holds a summary (see the warnings).</p>");
    }
    out.push_str("<h2>Scores</h2>");
    let scores: Vec<Option<&Value>> = runs.iter().map(|r| r.scores.as_ref()).collect();
    if scores.iter().any(Option::is_some) {
        json_table("scores", "scores.", &heads, &scores, out);
    } else {
        out.push_str("<p>No recording holds scores (see the warnings).</p>");
    }
    out.push_str("<h2>Events</h2>");
    for r in runs {
        let _ = write!(
            out,
            r#"<h3>{}</h3><div class="scroll"><table class="events" data-run-label="{}"><thead><tr><th>#</th><th>time [s]</th><th>distance [m]</th><th>kind</th><th>detail</th></tr></thead><tbody>"#,
            esc(&r.label),
            esc(&r.label)
        );
        for (i, e) in r.acc.events.iter().enumerate() {
            let _ = write!(
                out,
                r#"<tr class="event-row event-{}" data-kind="{}"><td>{}</td><td class="num">{:.3}</td><td class="num">{:.2}</td><td>{}</td><td>{}</td></tr>"#,
                e.class,
                esc(&e.kind),
                i + 1,
                e.t_s,
                e.distance_m,
                esc(&e.kind),
                esc(&e.detail)
            );
        }
        out.push_str("</tbody></table></div>");
    }
    out.push_str("<h2>Files and configuration</h2>");
    for r in runs {
        let _ = write!(
            out,
            r#"<h3>{}</h3><table class="recording"><tr><th>path</th><td><code>{}</code></td></tr><tr><th>size</th><td>{} bytes</td></tr><tr><th>SHA-256</th><td><code class="sha256">{}</code></td></tr><tr><th>messages</th><td>{}</td></tr><tr><th>plant states read</th><td>{}</td></tr>"#,
            esc(&r.label),
            esc(&r.path.display().to_string()),
            r.file_len,
            r.sha256,
            r.messages,
            r.acc.plant_states
        );
        if let Some(h) = &r.config_sha256 {
            let _ = write!(
                out,
                r#"<tr><th>config.toml SHA-256</th><td><code>{h}</code></td></tr>"#
            );
        }
        for (name, m) in &r.metadata {
            if name == "hitchbench.summary" {
                continue;
            }
            for (k, v) in m {
                let _ = write!(
                    out,
                    r#"<tr><th><code>{}</code></th><td><code>{}</code></td></tr>"#,
                    esc(&format!("{name}.{k}")),
                    esc(v)
                );
            }
        }
        out.push_str("</table>");
        if let Some(c) = &r.config_toml {
            let _ = write!(
                out,
                "<details><summary>resolved configuration (config.toml)</summary><pre>{}</pre></details>",
                esc(c)
            );
        }
    }
    out.push_str("</section>");
}

fn score_value(s: &impl serde::Serialize) -> Value {
    serde_json::to_value(s).unwrap_or(Value::Null)
}

/// The battery's score table: one row per (label, cost, violations, scores).
fn battery_table(class: &str, rows: &[(String, bool, Value)], out: &mut String) {
    let mut keys: Vec<String> = rows
        .iter()
        .flat_map(|(_, _, v)| {
            let mut m = BTreeMap::new();
            flatten("", v, &mut m);
            m.into_keys()
        })
        .collect();
    keys.sort();
    keys.dedup();
    let _ = write!(
        out,
        r#"<div class="scroll"><table class="{class}"><thead><tr><th>run</th>"#
    );
    for k in &keys {
        let _ = write!(out, "<th><code>{}</code></th>", esc(k));
    }
    out.push_str("</tr></thead><tbody>");
    for (i, (label, total, v)) in rows.iter().enumerate() {
        let mut m = BTreeMap::new();
        flatten("", v, &mut m);
        let _ = write!(
            out,
            r#"<tr{} data-row="{}"><th>{}</th>"#,
            if *total { r#" class="total""# } else { "" },
            esc(label),
            esc(label)
        );
        for k in &keys {
            match m.get(k) {
                Some(x) => out.push_str(&cell(k, x, i)),
                None => out.push_str("<td></td>"),
            }
        }
        out.push_str("</tr>");
    }
    out.push_str("</tbody></table></div>");
}

fn params_label(p: &BTreeMap<String, f64>) -> String {
    if p.is_empty() {
        return "preset".into();
    }
    p.iter()
        .map(|(k, v)| format!("{k}={v}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn job_row(j: &hitchbench_service::battery::JobResult) -> Value {
    let mut v = serde_json::json!({
        "cost": j.cost,
        "violations": j.violations.len(),
        "distance_m": j.distance_m,
        "sim_time_s": j.sim_time_s,
        "end_reason": j.end_reason,
    });
    v["scores"] = score_value(&j.scores);
    v
}

fn totals_row(t: &hitchbench_service::battery::PointTotals) -> Value {
    let mut v = serde_json::json!({
        "cost": t.cost,
        "violations": t.violations,
        "fields": t.fields,
    });
    v["scores"] = score_value(&t.scores);
    v
}

fn numeric_diff(a: &Value, b: &Value) -> Value {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let mut m = serde_json::Map::new();
            for (k, va) in x {
                if let Some(vb) = y.get(k) {
                    let d = numeric_diff(va, vb);
                    if !d.is_null() {
                        m.insert(k.clone(), d);
                    }
                }
            }
            Value::Object(m)
        }
        (Value::Number(x), Value::Number(y)) => match (x.as_f64(), y.as_f64()) {
            (Some(x), Some(y)) => serde_json::Number::from_f64(y - x)
                .map(Value::Number)
                .unwrap_or(Value::Null),
            _ => Value::Null,
        },
        _ => Value::Null,
    }
}

fn battery_sections(bs: &[BatteryData], out: &mut String) {
    for b in bs {
        let r = &b.results;
        let _ = write!(
            out,
            r#"<section class="battery" data-battery="{}"><h2>Battery {} ({})</h2><p class="meta">file <code>{}</code>, battery hash <code>{}</code>, {} of {} jobs</p>"#,
            esc(&b.label),
            esc(&r.battery),
            esc(&b.label),
            esc(&b.path.display().to_string()),
            esc(&r.battery_hash),
            r.results.len(),
            r.jobs_total
        );
        for field in &r.fields {
            let rows: Vec<(String, bool, Value)> = r
                .results
                .iter()
                .filter(|j| &j.field == field)
                .map(|j| {
                    (
                        format!("point {}: {}", j.point, params_label(&j.params)),
                        false,
                        job_row(j),
                    )
                })
                .collect();
            let _ = write!(
                out,
                r#"<section class="battery-field" data-battery="{}" data-field="{}"><h3>{}</h3>"#,
                esc(&b.label),
                esc(field),
                esc(field)
            );
            battery_table("battery-scores", &rows, out);
            // The field's runs: depth, hitch, draft and slip over distance, every recorded
            // grid point overlaid.
            let runs: Vec<&RunData> = b
                .recordings
                .iter()
                .filter(|f| &f.field == field)
                .map(|f| &f.run)
                .collect();
            if !runs.is_empty() {
                let span = runs
                    .iter()
                    .map(|r| r.acc.distance_end_m)
                    .fold(0.0, f64::max);
                out.push_str(r#"<div class="field-plots">"#);
                for plot in [PlotId::Depth, PlotId::Hitch, PlotId::Draft, PlotId::Slip] {
                    plot_figure(&runs, plot, false, span, "plot field-plot", out);
                }
                out.push_str("</div>");
            }
            for j in r.results.iter().filter(|j| &j.field == field) {
                if !j.recording.is_empty() {
                    let _ = write!(
                        out,
                        r#"<p class="meta">point {}: recording <code>{}</code>{}</p>"#,
                        j.point,
                        esc(&j.recording),
                        if j.violations.is_empty() {
                            String::new()
                        } else {
                            format!(
                                "; violations: {}",
                                esc(&j
                                    .violations
                                    .iter()
                                    .map(|v| v.rule.to_string())
                                    .collect::<Vec<_>>()
                                    .join(", "))
                            )
                        }
                    );
                }
            }
            out.push_str("</section>");
        }
        for n in &b.recording_notes {
            let _ = write!(out, r#"<p class="meta recording-note">{}</p>"#, esc(n));
        }
        let rows: Vec<(String, bool, Value)> = r
            .totals
            .iter()
            .map(|t| {
                (
                    format!("TOTAL point {}: {}", t.point, params_label(&t.params)),
                    true,
                    totals_row(t),
                )
            })
            .collect();
        let _ = write!(
            out,
            r#"<section class="battery-totals" data-battery="{}"><h3>Totals</h3>"#,
            esc(&b.label)
        );
        if rows.is_empty() {
            out.push_str("<p>No totals: a slice (merge all slices with `hitchbench merge`).</p>");
        } else {
            battery_table("battery-totals", &rows, out);
        }
        out.push_str("</section></section>");
    }
    if bs.len() >= 2 {
        let a = &bs[0];
        for b in &bs[1..] {
            let _ = write!(
                out,
                r#"<section class="battery-diff" data-a="{}" data-b="{}"><h2>Difference {} − {}</h2><p class="meta">per score, second minus first (negative: lower in {})</p>"#,
                esc(&a.label),
                esc(&b.label),
                esc(&b.label),
                esc(&a.label),
                esc(&b.label)
            );
            let mut rows = Vec::new();
            for jb in &b.results.results {
                if let Some(ja) =
                    a.results.results.iter().find(|j| {
                        j.field == jb.field && j.params == jb.params && j.point == jb.point
                    })
                {
                    rows.push((
                        format!("{} point {}", jb.field, jb.point),
                        false,
                        numeric_diff(&job_row(ja), &job_row(jb)),
                    ));
                }
            }
            for tb in &b.results.totals {
                if let Some(ta) = a.results.totals.iter().find(|t| t.point == tb.point) {
                    rows.push((
                        format!("TOTAL point {}", tb.point),
                        true,
                        numeric_diff(&totals_row(ta), &totals_row(tb)),
                    ));
                }
            }
            if rows.is_empty() {
                out.push_str("<p>No field and grid point in common.</p>");
            } else {
                battery_table("battery-diff", &rows, out);
            }
            out.push_str("</section>");
        }
    }
}

fn tune_section(t: &TuneData, out: &mut String) {
    let n = t.history.len();
    let cap = n.max(2).next_power_of_two().max(svg::WIDTH as usize * 2);
    let mut obj = Envelope::new(cap, 1.0);
    let mut best = Envelope::new(cap, 1.0);
    for e in &t.history {
        let x = e.evaluation as f64;
        if let Some(o) = e.objective {
            obj.push(x, o);
        }
        if let Some(b) = e.best_objective {
            best.push(x, b);
        }
    }
    let span = t
        .history
        .iter()
        .map(|e| e.evaluation as f64)
        .fold(1.0, f64::max)
        + 1.0;
    let p = Plot {
        title: "Tuning convergence".into(),
        x_label: "evaluation".into(),
        y_label: "objective (cost + violation penalty)".into(),
        x_span: span,
        lines: vec![
            Line {
                label: "objective".into(),
                color: PALETTE[0],
                dash: "",
                env: &obj,
            },
            Line {
                label: "best objective so far".into(),
                color: PALETTE[1],
                dash: "",
                env: &best,
            },
        ],
        references: vec![],
        markers: vec![],
    };
    let _ = write!(
        out,
        r#"<section class="tune"><h2>Tuning history</h2><p class="meta">file <code>{}</code>, {n} evaluations</p><figure class="plot" data-signal="tune-convergence" data-axis="evaluation"><figcaption>Tuning convergence</figcaption>"#,
        esc(&t.path.display().to_string())
    );
    out.push_str(&p.to_svg());
    legend(
        out,
        &[
            ("objective".into(), PALETTE[0], ""),
            ("best objective so far".into(), PALETTE[1], ""),
        ],
    );
    out.push_str("</figure>");
    if let Some(b) = t
        .history
        .iter()
        .filter(|e| e.objective.is_some())
        .min_by(|a, b| {
            a.objective
                .partial_cmp(&b.objective)
                .unwrap_or(std::cmp::Ordering::Equal)
        })
    {
        let _ = write!(
            out,
            r#"<p>best: evaluation {} with objective {} (cost {}, {} violations)</p>"#,
            b.evaluation,
            b.objective.map_or("–".into(), short),
            b.cost.map_or("–".into(), short),
            b.violations
        );
    }
    out.push_str("</section>");
}

/// The page.
pub fn render(r: &Report) -> String {
    let mut out = String::with_capacity(1 << 20);
    let _ = write!(
        out,
        r#"<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width,initial-scale=1"><title>{}</title><style>{STYLE}</style></head><body><header><h1>{}</h1><p class="meta">made by {}</p></header>"#,
        esc(&r.title),
        esc(&r.title),
        esc(&r.generator)
    );
    for run in &r.runs {
        for w in &run.acc.warnings {
            let _ = write!(
                out,
                r#"<div class="warning" role="alert"><b>{}</b>: {}</div>"#,
                esc(&run.label),
                esc(w)
            );
        }
    }
    if !r.runs.is_empty() {
        run_sections(&r.runs, &mut out);
    }
    battery_sections(&r.batteries, &mut out);
    if let Some(t) = &r.tune {
        tune_section(t, &mut out);
    }
    out.push_str("</body></html>\n");
    out
}
