//! Hand-written SVG line plots: axes with ticks and labels, decimated series (one min/max
//! envelope per pixel column, [`crate::envelope`]), horizontal reference lines and bands, and
//! vertical event markers. The markup is plain SVG 1.1 with no font, script or external
//! reference; class names (`series`, `event`, `axis-label`) are what the tests and the page's
//! CSS use.

use crate::envelope::{Column, Envelope};
use std::fmt::Write;

/// Plot size in SVG user units (the page scales it to its width).
pub const WIDTH: f64 = 960.0;
/// Height of a plot.
pub const HEIGHT: f64 = 230.0;
const LEFT: f64 = 72.0;
const RIGHT: f64 = 12.0;
const TOP: f64 = 12.0;
const BOTTOM: f64 = 40.0;

/// Series colours (colour-blind safe, Okabe-Ito), by series index.
pub const PALETTE: [&str; 8] = [
    "#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000", "#F0E442",
];

/// Dash patterns, by recording index (the first recording solid).
pub const DASHES: [&str; 4] = ["", "7 3", "2 2", "9 3 2 3"];

/// One series of a plot.
pub struct Line<'a> {
    /// Legend text.
    pub label: String,
    /// Stroke colour.
    pub color: &'static str,
    /// Dash pattern ("" for solid).
    pub dash: &'static str,
    /// The data.
    pub env: &'a Envelope,
}

/// A horizontal reference (a set value or a limit), optionally with a band around it.
pub struct Reference {
    /// Legend text.
    pub label: String,
    /// Value.
    pub y: f64,
    /// A band `[lo, hi]` drawn behind the series.
    pub band: Option<(f64, f64)>,
    /// Colour.
    pub color: &'static str,
}

/// A vertical event marker.
pub struct Marker {
    /// Where, on the plot's x axis.
    pub x: f64,
    /// Category (CSS class `event-<class>`): `fault`, `ecu-state`, `event`.
    pub class: &'static str,
    /// Kind (`data-kind`).
    pub kind: String,
    /// Tooltip text.
    pub text: String,
}

/// A plot.
pub struct Plot<'a> {
    /// Title above the plot.
    pub title: String,
    /// x axis label with unit.
    pub x_label: String,
    /// y axis label with unit.
    pub y_label: String,
    /// x axis range `[0, x_span]`.
    pub x_span: f64,
    /// Series.
    pub lines: Vec<Line<'a>>,
    /// Reference lines.
    pub references: Vec<Reference>,
    /// Event markers.
    pub markers: Vec<Marker>,
}

/// Escapes text for HTML/XML content and attribute values.
pub fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// About `target` round tick values over `[lo, hi]` (steps of 1, 2, 5 x 10^k) and the decimals
/// they need.
pub fn ticks(lo: f64, hi: f64, target: usize) -> (Vec<f64>, usize) {
    let span = hi - lo;
    if !(span.is_finite() && span > 0.0) {
        return (vec![lo], 2);
    }
    let raw = span / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    let v = (first..=last).map(|i| i as f64 * step).collect();
    (v, decimals.min(9))
}

fn fmt_tick(v: f64, decimals: usize) -> String {
    let s = format!("{v:.decimals$}");
    if s.starts_with('-') && s.trim_start_matches(['-', '0', '.']).is_empty() {
        s[1..].to_string()
    } else {
        s
    }
}

/// Builds a path's `d` from points, dropping points that repeat the previous one and the
/// middle of horizontal runs.
struct PathBuilder {
    d: String,
    pts: Vec<(f64, f64)>,
}

impl PathBuilder {
    fn new() -> Self {
        PathBuilder {
            d: String::new(),
            pts: Vec::new(),
        }
    }

    fn point(&mut self, x: f64, y: f64) {
        let (x, y) = ((x * 10.0).round() / 10.0, (y * 10.0).round() / 10.0);
        let n = self.pts.len();
        if n > 0 && self.pts[n - 1] == (x, y) {
            return;
        }
        if n >= 2 && self.pts[n - 1].1 == y && self.pts[n - 2].1 == y {
            self.pts[n - 1] = (x, y);
            return;
        }
        self.pts.push((x, y));
    }

    fn break_line(&mut self) {
        if self.pts.is_empty() {
            return;
        }
        for (i, (x, y)) in self.pts.drain(..).enumerate() {
            let _ = write!(self.d, "{}{x} {y}", if i == 0 { "M" } else { "L" });
        }
    }

    fn finish(mut self) -> String {
        self.break_line();
        self.d
    }
}

impl Plot<'_> {
    /// The y range: every series and reference, padded by 5 %.
    fn y_range(&self) -> (f64, f64) {
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for l in &self.lines {
            if let Some((a, b)) = l.env.y_range() {
                lo = lo.min(a);
                hi = hi.max(b);
            }
        }
        for r in &self.references {
            lo = lo.min(r.y);
            hi = hi.max(r.y);
            if let Some((a, b)) = r.band {
                lo = lo.min(a);
                hi = hi.max(b);
            }
        }
        if !lo.is_finite() || !hi.is_finite() {
            return (0.0, 1.0);
        }
        if hi - lo < 1e-12 * hi.abs().max(1.0) {
            let pad = if hi.abs() > 0.0 { hi.abs() * 0.1 } else { 1.0 };
            return (lo - pad, hi + pad);
        }
        let pad = (hi - lo) * 0.05;
        (lo - pad, hi + pad)
    }

    /// The plot as an `<svg>` element.
    pub fn to_svg(&self) -> String {
        let pw = WIDTH - LEFT - RIGHT;
        let ph = HEIGHT - TOP - BOTTOM;
        let x_span = if self.x_span > 0.0 { self.x_span } else { 1.0 };
        let (y0, y1) = self.y_range();
        let sx = |x: f64| LEFT + x / x_span * pw;
        let sy = |y: f64| TOP + (1.0 - (y - y0) / (y1 - y0)) * ph;
        let mut s = String::with_capacity(64 * 1024);
        let _ = write!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {WIDTH} {HEIGHT}" role="img" aria-label="{}">"#,
            esc(&self.title)
        );
        let _ = write!(
            s,
            r##"<rect class="frame" x="{LEFT}" y="{TOP}" width="{pw}" height="{ph}" fill="#fff" stroke="#888"/>"##
        );
        // Bands and reference lines behind the data.
        for r in &self.references {
            if let Some((a, b)) = r.band {
                let (ya, yb) = (sy(b), sy(a));
                let _ = write!(
                    s,
                    r#"<rect class="band" x="{LEFT}" y="{ya:.1}" width="{pw}" height="{:.1}" fill="{}" fill-opacity="0.12"><title>{}</title></rect>"#,
                    (yb - ya).max(0.0),
                    r.color,
                    esc(&format!("{} band: {} .. {}", r.label, short(a), short(b)))
                );
            }
        }
        // Grid and ticks.
        let (yt, yd) = ticks(y0, y1, 5);
        for v in &yt {
            let y = sy(*v);
            let _ = write!(
                s,
                r##"<line class="grid" x1="{LEFT}" x2="{:.1}" y1="{y:.1}" y2="{y:.1}" stroke="#e3e3e3"/><text class="tick y" x="{:.1}" y="{:.1}" text-anchor="end" font-size="11">{}</text>"##,
                LEFT + pw,
                LEFT - 5.0,
                y + 4.0,
                fmt_tick(*v, yd)
            );
        }
        let (xt, xd) = ticks(0.0, x_span, 8);
        for v in &xt {
            let x = sx(*v);
            let _ = write!(
                s,
                r##"<line class="grid" x1="{x:.1}" x2="{x:.1}" y1="{TOP}" y2="{:.1}" stroke="#e3e3e3"/><text class="tick x" x="{x:.1}" y="{:.1}" text-anchor="middle" font-size="11">{}</text>"##,
                TOP + ph,
                TOP + ph + 15.0,
                fmt_tick(*v, xd)
            );
        }
        let _ = write!(
            s,
            r#"<text class="axis-label x" x="{:.1}" y="{:.1}" text-anchor="middle" font-size="12">{}</text>"#,
            LEFT + pw / 2.0,
            HEIGHT - 6.0,
            esc(&self.x_label)
        );
        let _ = write!(
            s,
            r#"<text class="axis-label y" transform="translate(14 {:.1}) rotate(-90)" text-anchor="middle" font-size="12">{}</text>"#,
            TOP + ph / 2.0,
            esc(&self.y_label)
        );
        for r in &self.references {
            let y = sy(r.y);
            let _ = write!(
                s,
                r#"<line class="reference" data-label="{}" x1="{LEFT}" x2="{:.1}" y1="{y:.1}" y2="{y:.1}" stroke="{}" stroke-width="1.2" stroke-dasharray="5 4"><title>{}</title></line>"#,
                esc(&r.label),
                LEFT + pw,
                r.color,
                esc(&format!("{} = {}", r.label, short(r.y)))
            );
        }
        // Series: one column per pixel; in each, the first value at the column's first x, the
        // extremes, and the last value at its last x.
        let cols = pw.round() as usize;
        for l in &self.lines {
            let mut p = PathBuilder::new();
            let mut empty = 0usize;
            for c in l.env.columns(cols, x_span) {
                let Some(Column {
                    first,
                    min,
                    max,
                    last,
                    x_min,
                    x_max,
                }) = c
                else {
                    empty += 1;
                    if empty == 3 {
                        p.break_line();
                    }
                    continue;
                };
                empty = 0;
                let xm = sx((x_min + x_max) / 2.0);
                p.point(sx(x_min), sy(first));
                if (first - min).abs() <= (first - max).abs() {
                    p.point(xm, sy(min));
                    p.point(xm, sy(max));
                } else {
                    p.point(xm, sy(max));
                    p.point(xm, sy(min));
                }
                p.point(sx(x_max), sy(last));
            }
            let d = p.finish();
            let dash = if l.dash.is_empty() {
                String::new()
            } else {
                format!(r#" stroke-dasharray="{}""#, l.dash)
            };
            let _ = write!(
                s,
                r#"<path class="series" data-label="{}" data-samples="{}" d="{d}" fill="none" stroke="{}" stroke-width="1.3"{dash}><title>{}</title></path>"#,
                esc(&l.label),
                l.env.samples(),
                l.color,
                esc(&l.label)
            );
        }
        // Event markers on top.
        if !self.markers.is_empty() {
            s.push_str(r#"<g class="events">"#);
            for m in &self.markers {
                let x = sx(m.x.clamp(0.0, x_span));
                let _ = write!(
                    s,
                    r#"<line class="event event-{}" data-kind="{}" x1="{x:.1}" x2="{x:.1}" y1="{TOP}" y2="{:.1}"><title>{}</title></line>"#,
                    m.class,
                    esc(&m.kind),
                    TOP + ph,
                    esc(&m.text)
                );
            }
            s.push_str("</g>");
        }
        s.push_str("</svg>");
        s
    }
}

/// A number with at most 6 significant digits (tables and tooltips).
pub fn short(v: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if !(1e-4..1e7).contains(&a) {
        return format!("{v:.4e}");
    }
    let digits = (5 - a.log10().floor() as i32).clamp(0, 9) as usize;
    let s = format!("{v:.digits$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_inside() {
        let (t, d) = ticks(0.0, 1000.0, 8);
        assert_eq!(t.first(), Some(&0.0));
        assert_eq!(t.last(), Some(&1000.0));
        assert_eq!(d, 0);
        let (t, d) = ticks(0.213, 0.287, 5);
        assert!(t.iter().all(|v| (0.213..=0.287).contains(v)), "{t:?}");
        assert_eq!(d, 2);
    }

    #[test]
    fn short_numbers() {
        assert_eq!(short(0.25), "0.25");
        assert_eq!(short(12345.678), "12345.7");
        assert_eq!(short(-3.0), "-3");
    }

    #[test]
    fn a_peak_is_drawn() {
        let mut e = Envelope::new(4000, 0.01);
        for i in 0..100_000 {
            e.push(i as f64 * 0.01, if i == 50_000 { 10.0 } else { 0.0 });
        }
        let p = Plot {
            title: "t".into(),
            x_label: "distance [m]".into(),
            y_label: "y".into(),
            x_span: 1000.0,
            lines: vec![Line {
                label: "a".into(),
                color: PALETTE[0],
                dash: "",
                env: &e,
            }],
            references: vec![],
            markers: vec![],
        };
        let svg = p.to_svg();
        // The top of the plot area (y = 10 plus 5 % padding) is reached.
        let top = TOP + (1.0 - (10.0 - -0.5) / 11.0) * (HEIGHT - TOP - BOTTOM);
        assert!(
            svg.contains(&format!(" {:.1}", (top * 10.0).round() / 10.0)),
            "{svg}"
        );
        assert!(svg.len() < 20_000, "{}", svg.len());
    }
}
