//! Block 4: tire mechanics, Brixius (1987) as in ASABE D497 (plant-model.md section 4).
//!
//! Bn = (CI b d / W) (1 + 5 delta/h) / (1 + 3 b/d);
//! GTR = a (1 - e^(-b Bn)) (1 - e^(-c s)) + d; MRR = 1/Bn + d + e s / sqrt(Bn);
//! NTR = GTR - MRR; TE = (NTR / GTR) (1 - s).
//!
//! Slip is inverted on the rising branch only ([`invert_slip`]). For negative slip (a load that
//! pushes the tractor, the wheel skidding) the curves are extended point-symmetrically about
//! s = 0: ratio(-s) = 2 ratio(0) - ratio(s). That is a modelling assumption of this crate (Brixius
//! gives no braking curve); it is continuous with a continuous slope at s = 0 and monotone.

use serde::{Deserialize, Serialize};

/// The five Brixius constants: GTR = a (1 - e^(-b Bn)) (1 - e^(-c s)) + d,
/// MRR = 1/Bn + d + e s / sqrt(Bn).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BrixiusConstants {
    /// Gross traction asymptote factor a (0.88).
    pub a: f64,
    /// Mobility-number rate b (0.1).
    pub b: f64,
    /// Slip rate c (7.5).
    pub c: f64,
    /// Offset d in GTR and MRR (0.04).
    pub d: f64,
    /// Slip term of MRR e (0.5).
    pub e: f64,
}

impl Default for BrixiusConstants {
    /// Brixius (1987) bias-ply values, as in ASABE D497.
    fn default() -> Self {
        Self {
            a: 0.88,
            b: 0.1,
            c: 7.5,
            d: 0.04,
            e: 0.5,
        }
    }
}

/// Which Brixius ratio a traction demand is expressed in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TractionBasis {
    /// Net traction ratio NTR = GTR - MRR: the demand excludes the driven wheels' own rolling
    /// resistance (Brixius' MRR supplies it).
    #[default]
    Net,
    /// Gross traction ratio GTR: the demand already includes the driven wheels' rolling
    /// resistance.
    Gross,
}

/// Result of [`invert_slip`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SlipSolution {
    /// The slip (dimensionless, on the rising branch; negative when the load pushes).
    Slip(f64),
    /// The demand exceeds the curve's peak: the wheels spin (or skid, for a negative demand).
    /// `peak_slip` / `peak_ratio` is the peak point (negative for the skid side).
    TractionLimited {
        /// Slip at the peak of the ratio.
        peak_slip: f64,
        /// The peak ratio (largest deliverable demand).
        peak_ratio: f64,
    },
}

/// Brixius mobility number Bn = (CI b d / W) (1 + 5 delta/h) / (1 + 3 b/d) with CI \[kPa\], b
/// section width \[m\], d overall diameter \[m\], W load \[kN\] (converted from `load_n` inside),
/// delta tire deflection \[m\], h section height \[m\] (Brixius 1987; ASABE D497).
///
/// Limits instead of NaN: `load_n <= 0` gives +inf (an unloaded wheel; the ratios stay finite),
/// a non-positive or non-finite cone index or geometry gives 0.
///
/// Example: 650/65R42 (b 0.65 m, h 0.65 x 0.65 = 0.4225 m, d = 42 in + 2 h = 1.912 m) at
/// 36.8 kN with deflection 0.2 h = 0.0845 m: Bn = 10/15/30/40/60 at CI 300/450/900/1200/1800 kPa.
pub fn mobility_number(
    cone_index_kpa: f64,
    section_width_m: f64,
    overall_diameter_m: f64,
    load_n: f64,
    deflection_m: f64,
    section_height_m: f64,
) -> f64 {
    let ok = |v: f64| v.is_finite() && v > 0.0;
    if !(ok(cone_index_kpa)
        && ok(section_width_m)
        && ok(overall_diameter_m)
        && ok(section_height_m))
    {
        return 0.0;
    }
    let deflection = if deflection_m.is_finite() {
        deflection_m.max(0.0)
    } else {
        0.0
    };
    if load_n.is_nan() {
        return 0.0;
    }
    if load_n <= 0.0 {
        return f64::INFINITY;
    }
    let w_kn = load_n / 1000.0;
    (cone_index_kpa * section_width_m * overall_diameter_m / w_kn)
        * (1.0 + 5.0 * deflection / section_height_m)
        / (1.0 + 3.0 * section_width_m / overall_diameter_m)
}

/// Gross traction ratio GTR = a (1 - e^(-b Bn)) (1 - e^(-c s)) + d for slip s >= 0
/// (point-symmetric extension for s < 0, see the module docs).
pub fn gtr(c: &BrixiusConstants, bn: f64, slip: f64) -> f64 {
    if slip < 0.0 {
        return 2.0 * gtr(c, bn, 0.0) - gtr(c, bn, -slip);
    }
    c.a * (1.0 - (-c.b * bn).exp()) * (1.0 - (-c.c * slip).exp()) + c.d
}

/// Motion resistance ratio MRR = 1/Bn + d + e s / sqrt(Bn) (|s| for s < 0).
pub fn mrr(c: &BrixiusConstants, bn: f64, slip: f64) -> f64 {
    1.0 / bn + c.d + c.e * slip.abs() / bn.sqrt()
}

/// Net traction ratio NTR = GTR - MRR for s >= 0 (point-symmetric extension for s < 0).
/// NTR(0) = -1/Bn.
pub fn ntr(c: &BrixiusConstants, bn: f64, slip: f64) -> f64 {
    if slip < 0.0 {
        return 2.0 * ntr(c, bn, 0.0) - ntr(c, bn, -slip);
    }
    gtr(c, bn, slip) - mrr(c, bn, slip)
}

/// The ratio of `basis` at `slip`: [`ntr`] or [`gtr`].
pub fn traction_ratio(c: &BrixiusConstants, bn: f64, slip: f64, basis: TractionBasis) -> f64 {
    match basis {
        TractionBasis::Net => ntr(c, bn, slip),
        TractionBasis::Gross => gtr(c, bn, slip),
    }
}

/// Tractive efficiency TE = (NTR / GTR) (1 - s), 0 where GTR <= 0 or the result is not finite.
pub fn tractive_efficiency(c: &BrixiusConstants, bn: f64, slip: f64) -> f64 {
    let g = gtr(c, bn, slip);
    let te = ntr(c, bn, slip) / g * (1.0 - slip);
    if g > 0.0 && te.is_finite() { te } else { 0.0 }
}

/// Peak of NTR over slip in \[0, 1\]: (slip, NTR). From dNTR/ds = 0:
/// s* = ln(a (1 - e^(-b Bn)) c sqrt(Bn) / e) / c, clamped to \[0, 1\].
pub fn peak_ntr(c: &BrixiusConstants, bn: f64) -> (f64, f64) {
    TractionCurve::single(c, bn, TractionBasis::Net).peak()
}

/// Peak of GTR over slip in \[0, 1\]: GTR rises monotonically, so (1, GTR(1)).
pub fn peak_gtr(c: &BrixiusConstants, bn: f64) -> (f64, f64) {
    TractionCurve::single(c, bn, TractionBasis::Gross).peak()
}

/// The rising branch of a Brixius ratio as r(s) = r0 + A (1 - e^(-c s)) - k s, for one axle or
/// the load-weighted mean over several driven axles running at one common slip.
///
/// One axle: A = a (1 - e^(-b Bn)); NTR: k = e / sqrt(Bn), r0 = -1/Bn; GTR: k = 0, r0 = d.
/// Several axles j with loads W_j at the same slip (front-wheel assist, lead ratio neglected):
/// the pull is sum_j W_j ratio_j(s), so mu* = pull / sum_j W_j is the same form with
/// load-weighted means of A, k and r0 (the d terms cancel in NTR). The curve is concave;
/// its peak is at e^(-c s*) = k / (A c).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TractionCurve {
    /// A = a (1 - e^(-b Bn)) (load-weighted mean for several axles).
    pub big_a: f64,
    /// Slope of the linear term k (e / sqrt(Bn) for NTR, 0 for GTR).
    pub k: f64,
    /// Ratio at zero slip r0 (-1/Bn for NTR, d for GTR).
    pub r0: f64,
    /// Brixius slip rate c.
    pub c: f64,
}

impl TractionCurve {
    /// The curve of one axle with mobility number `bn`.
    pub fn single(c: &BrixiusConstants, bn: f64, basis: TractionBasis) -> TractionCurve {
        let big_a = c.a * (1.0 - (-c.b * bn).exp());
        let (k, r0) = match basis {
            TractionBasis::Net => (c.e / bn.sqrt(), -1.0 / bn),
            TractionBasis::Gross => (0.0, c.d),
        };
        TractionCurve {
            big_a,
            k,
            r0,
            c: c.c,
        }
    }

    /// Load-weighted curve of several driven axles `(bn, load_n)` at one common slip. Axles
    /// with a non-positive load or Bn are skipped (they carry no traction); `None` when no
    /// axle is left (no driven load: nothing can be pulled).
    pub fn load_weighted(
        c: &BrixiusConstants,
        axles: &[(f64, f64)],
        basis: TractionBasis,
    ) -> Option<TractionCurve> {
        let mut sum = TractionCurve {
            big_a: 0.0,
            k: 0.0,
            r0: 0.0,
            c: c.c,
        };
        let mut w_sum = 0.0;
        for &(bn, w) in axles {
            if !(w > 0.0 && w.is_finite() && bn > 0.0) {
                continue;
            }
            let one = TractionCurve::single(c, bn, basis);
            sum.big_a += w * one.big_a;
            sum.k += w * one.k;
            sum.r0 += w * one.r0;
            w_sum += w;
        }
        if w_sum > 0.0 {
            sum.big_a /= w_sum;
            sum.k /= w_sum;
            sum.r0 /= w_sum;
            Some(sum)
        } else {
            None
        }
    }

    /// r(s) on the rising branch for s >= 0; point-symmetric about s = 0 for s < 0
    /// (module docs).
    pub fn ratio(&self, slip: f64) -> f64 {
        if slip < 0.0 {
            return 2.0 * self.r0 - self.ratio(-slip);
        }
        self.r0 + self.big_a * (1.0 - (-self.c * slip).exp()) - self.k * slip
    }

    /// Peak (slip, ratio) over s in \[0, 1\]: e^(-c s*) = k / (A c), so
    /// r(s*) = r0 + A - k/c - k s* (no exp needed); s* clamped to \[0, 1\].
    pub fn peak(&self) -> (f64, f64) {
        let arg = self.big_a * self.c / self.k; // +inf for GTR
        if arg > 1.0 {
            let s_star = arg.ln() / self.c;
            if s_star < 1.0 {
                (
                    s_star,
                    self.r0 + self.big_a - self.k / self.c - self.k * s_star,
                )
            } else {
                (1.0, self.ratio(1.0))
            }
        } else {
            (0.0, self.r0)
        }
    }

    /// Slip at which r(s) = `demand`, on the rising branch; see [`invert_slip`] for the method
    /// and for what a demand above the peak or below r(0) gives.
    pub fn invert(&self, demand: f64) -> SlipSolution {
        let ok = self.big_a.is_finite() && self.k.is_finite() && self.r0.is_finite();
        if !(demand.is_finite() && ok && self.big_a > 0.0 && self.c > 0.0 && self.k >= 0.0) {
            return SlipSolution::TractionLimited {
                peak_slip: 0.0,
                peak_ratio: 0.0,
            };
        }
        let r0 = self.r0;
        if demand >= r0 {
            self.solve_rising(demand)
        } else {
            match self.solve_rising(2.0 * r0 - demand) {
                SlipSolution::Slip(s) => SlipSolution::Slip(-s),
                SlipSolution::TractionLimited {
                    peak_slip,
                    peak_ratio,
                } => SlipSolution::TractionLimited {
                    peak_slip: -peak_slip,
                    peak_ratio: 2.0 * r0 - peak_ratio,
                },
            }
        }
    }

    /// Halley on the rising branch for demand >= r0.
    fn solve_rising(&self, demand: f64) -> SlipSolution {
        let TractionCurve { big_a, k, r0, c } = *self;
        let (s_peak, r_peak) = self.peak();
        if demand > r_peak || r_peak.is_nan() {
            return SlipSolution::TractionLimited {
                peak_slip: s_peak,
                peak_ratio: r_peak,
            };
        }
        let frac = (demand - r0) / big_a;
        let mut s = if frac < 1.0 {
            (-(1.0 - frac).ln() / c).clamp(0.0, s_peak)
        } else {
            s_peak
        };
        for _ in 0..30 {
            let e = (-c * s).exp();
            let f = big_a * (1.0 - e) - k * s + r0 - demand;
            let df = big_a * c * e - k;
            let d2f = -big_a * c * c * e;
            if df.is_nan() || df <= 0.0 {
                break;
            }
            // Halley's step (cubic convergence). On this concave, rising branch an iterate past
            // the root is brought back from the right by the next step (the tangent lies above
            // the curve), and the clamp keeps it in [0, s*].
            let den = 2.0 * df * df - f * d2f;
            let step = if den > 0.0 {
                2.0 * f * df / den
            } else {
                f / df
            };
            s = (s - step).clamp(0.0, s_peak);
            // Once the step is below 1e-8 the slip is exact to ~1e-16.
            if step.abs() <= 1e-8 {
                break;
            }
        }
        SlipSolution::Slip(s)
    }
}

/// Slip at which the `basis` ratio equals `demand`, on the rising branch s in \[0, s_peak\].
///
/// Halley's method started from s0 = -ln(1 - (demand - ratio(0)) / A) / c, A = a(1 - e^(-b Bn)),
/// the root of the curve without its linear MRR term (s0 lies left of the root); every iterate is
/// kept in \[0, s_peak\] and the concave branch brings any overshoot back; typically 2-3
/// iterations (5 within 0.1 % of the peak). A demand above the peak ratio is
/// [`SlipSolution::TractionLimited`] (never clamped, never NaN). A demand below ratio(0) (the
/// load pushes) gives negative slip from the point-symmetric extension (module docs), and
/// `TractionLimited` with the negative peak beyond its trough. A non-finite demand, or Bn not
/// positive / NaN, gives `TractionLimited { peak_slip: 0, peak_ratio: 0 }`.
pub fn invert_slip(
    c: &BrixiusConstants,
    bn: f64,
    demand: f64,
    basis: TractionBasis,
) -> SlipSolution {
    if !(demand.is_finite() && bn > 0.0) {
        return SlipSolution::TractionLimited {
            peak_slip: 0.0,
            peak_ratio: 0.0,
        };
    }
    TractionCurve::single(c, bn, basis).invert(demand)
}

/// Rolling radius on a hard surface r = 2.5 R SLR / (1.5 R + SLR) with R = d/2 \[m\]
/// (ASABE D497 / Brixius). 0 for non-positive or non-finite input.
pub fn rolling_radius_m(overall_diameter_m: f64, static_loaded_radius_m: f64) -> f64 {
    let r = 0.5 * overall_diameter_m;
    let slr = static_loaded_radius_m;
    let out = 2.5 * r * slr / (1.5 * r + slr);
    if r > 0.0 && slr > 0.0 && out.is_finite() {
        out
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests;
