use super::*;
use proptest::prelude::*;

fn k() -> BrixiusConstants {
    BrixiusConstants::default()
}

/// NTR worked points of plant-model.md section 4, within 1e-3.
#[test]
fn ntr_worked_points() {
    for (bn, n10, n20) in [
        (10.0, 0.178, 0.301),
        (20.0, 0.340, 0.519),
        (40.0, 0.423, 0.630),
        (80.0, 0.446, 0.660),
    ] {
        assert!((ntr(&k(), bn, 0.10) - n10).abs() < 1e-3, "Bn {bn} 10 %");
        assert!((ntr(&k(), bn, 0.20) - n20).abs() < 1e-3, "Bn {bn} 20 %");
        assert!((ntr(&k(), bn, 0.0) + 1.0 / bn).abs() < 1e-15);
    }
}

/// Peak slips ~0.44 / 0.52 / 0.59 for Bn 10 / 20 / 40, and the peak is a maximum.
#[test]
fn peak_slips() {
    for (bn, want) in [(10.0, 0.44), (20.0, 0.52), (40.0, 0.59)] {
        let (s, r) = peak_ntr(&k(), bn);
        assert!((s - want).abs() < 0.006, "Bn {bn}: {s}");
        assert!(ntr(&k(), bn, s - 0.01) < r && ntr(&k(), bn, s + 0.01) < r);
    }
    let (s, r) = peak_gtr(&k(), 40.0);
    assert_eq!(s, 1.0);
    assert!(gtr(&k(), 40.0, 0.99) < r);
}

/// Inversion worked points: Bn 40: 0.3 -> 6.4 %, 0.5 -> 12.9 %; Bn 10: 0.3 -> ~20 %,
/// 0.4 -> traction limited.
#[test]
fn inversion_worked_points() {
    let slip = |bn, d| match invert_slip(&k(), bn, d, TractionBasis::Net) {
        SlipSolution::Slip(s) => s,
        other => panic!("{other:?}"),
    };
    assert!((slip(40.0, 0.3) - 0.064).abs() < 0.0006);
    assert!((slip(40.0, 0.5) - 0.129).abs() < 0.0006);
    assert!((slip(10.0, 0.3) - 0.20).abs() < 0.005);
    match invert_slip(&k(), 10.0, 0.4, TractionBasis::Net) {
        SlipSolution::TractionLimited {
            peak_slip,
            peak_ratio,
        } => {
            assert!((peak_slip - 0.44).abs() < 0.006);
            assert!(peak_ratio < 0.4 && peak_ratio > 0.3);
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn degenerate_inputs_never_nan() {
    for bn in [0.0, -1.0, f64::NAN] {
        assert!(matches!(
            invert_slip(&k(), bn, 0.3, TractionBasis::Net),
            SlipSolution::TractionLimited { .. }
        ));
    }
    assert!(matches!(
        invert_slip(&k(), 40.0, f64::NAN, TractionBasis::Gross),
        SlipSolution::TractionLimited { .. }
    ));
    // Unloaded wheel: Bn = inf, ratios finite.
    let bn = mobility_number(1200.0, 0.65, 1.912, 0.0, 0.08, 0.42);
    assert_eq!(bn, f64::INFINITY);
    assert!(ntr(&k(), bn, 0.1).is_finite());
    assert!(
        matches!(invert_slip(&k(), bn, 0.3, TractionBasis::Net), SlipSolution::Slip(s) if s.is_finite())
    );
    assert_eq!(mobility_number(0.0, 0.65, 1.912, 36_800.0, 0.08, 0.42), 0.0);
}

/// A pushing load (demand below NTR(0)) gives negative slip; far below: skid-limited.
#[test]
fn negative_demand() {
    let bn = 30.0;
    match invert_slip(&k(), bn, -0.2, TractionBasis::Net) {
        SlipSolution::Slip(s) => {
            assert!(s < 0.0);
            assert!((ntr(&k(), bn, s) + 0.2).abs() < 1e-9);
        }
        other => panic!("{other:?}"),
    }
    // Between NTR(0) = -1/30 and 0: small positive slip (rolling resistance still to overcome).
    assert!(
        matches!(invert_slip(&k(), bn, -0.01, TractionBasis::Net), SlipSolution::Slip(s) if s > 0.0)
    );
    assert!(matches!(
        invert_slip(&k(), bn, -2.0, TractionBasis::Net),
        SlipSolution::TractionLimited { peak_slip, .. } if peak_slip < 0.0
    ));
}

/// 650/65R42 at 36.8 kN: Bn ~10/15/30/40/60 at CI 300/450/900/1200/1800 kPa, with section
/// height 0.65 x 0.65 m, overall diameter 42 in + 2 h, deflection 0.2 h (a typical radial
/// deflection ratio).
#[test]
fn tire_650_65r42_mobility() {
    let b = 0.65;
    let h = 0.65 * b;
    let d = 42.0 * 0.0254 + 2.0 * h;
    for (ci, want) in [
        (300.0, 10.0),
        (450.0, 15.0),
        (900.0, 30.0),
        (1200.0, 40.0),
        (1800.0, 60.0),
    ] {
        let bn = mobility_number(ci, b, d, 36_800.0, 0.2 * h, h);
        assert!((bn - want).abs() / want < 0.03, "CI {ci}: Bn {bn}");
    }
    // Rolling radius ~0.90 m with SLR = R - deflection.
    let r = rolling_radius_m(d, 0.5 * d - 0.2 * h);
    assert!((r - 0.90).abs() < 0.01, "{r}");
}

#[test]
fn tractive_efficiency_formula() {
    let bn = 40.0;
    let s = 0.1;
    let te = tractive_efficiency(&k(), bn, s);
    assert!((te - ntr(&k(), bn, s) / gtr(&k(), bn, s) * 0.9).abs() < 1e-15);
    assert!(te > 0.6 && te < 0.9);
}

proptest! {
    /// ntr(invert(x)) == x on the rising branch, both bases, both signs.
    #[test]
    fn inversion_round_trip(bn in 5.0f64..120.0, frac in -1.5f64..1.0, gross in any::<bool>()) {
        let basis = if gross { TractionBasis::Gross } else { TractionBasis::Net };
        let (_, peak) = match basis { TractionBasis::Net => peak_ntr(&k(), bn), TractionBasis::Gross => peak_gtr(&k(), bn) };
        let demand = frac * peak;
        match invert_slip(&k(), bn, demand, basis) {
            SlipSolution::Slip(s) => {
                prop_assert!((traction_ratio(&k(), bn, s, basis) - demand).abs() < 1e-9);
            }
            SlipSolution::TractionLimited { peak_ratio, .. } => {
                prop_assert!(demand < peak_ratio, "limited only beyond the skid trough");
            }
        }
    }

    /// A demand above the peak is always TractionLimited.
    #[test]
    fn above_peak_is_limited(bn in 2.0f64..120.0, excess in 1e-9f64..1.0) {
        let (_, peak) = peak_ntr(&k(), bn);
        let limited = matches!(invert_slip(&k(), bn, peak + excess, TractionBasis::Net), SlipSolution::TractionLimited { .. });
        prop_assert!(limited);
    }
}

/// Two driven axles at one common slip: the load-weighted curve's solution makes
/// sum_j W_j NTR_j(s) equal the pull; one axle (or identical axles) equals invert_slip.
#[test]
fn load_weighted_common_slip() {
    let c = k();
    let one = TractionCurve::load_weighted(&c, &[(30.0, 50_000.0)], TractionBasis::Net).unwrap();
    assert_eq!(
        one.invert(0.4),
        invert_slip(&c, 30.0, 0.4, TractionBasis::Net)
    );
    let twin = TractionCurve::load_weighted(
        &c,
        &[(30.0, 25_000.0), (30.0, 25_000.0)],
        TractionBasis::Net,
    )
    .unwrap();
    let (SlipSolution::Slip(a), SlipSolution::Slip(b)) = (twin.invert(0.4), one.invert(0.4)) else {
        panic!()
    };
    assert!((a - b).abs() < 1e-14);
    let axles = [(18.0, 30_000.0), (40.0, 60_000.0)];
    let pull = 30_000.0;
    let curve = TractionCurve::load_weighted(&c, &axles, TractionBasis::Net).unwrap();
    let SlipSolution::Slip(s) = curve.invert(pull / 90_000.0) else {
        panic!()
    };
    let delivered: f64 = axles.iter().map(|(bn, w)| w * ntr(&c, *bn, s)).sum();
    assert!((delivered - pull).abs() < 1e-6, "{delivered}");
    assert!(
        TractionCurve::load_weighted(&c, &[(30.0, 0.0), (0.0, 5.0)], TractionBasis::Net).is_none()
    );
    // Gross basis: the weighted GTR.
    let g = TractionCurve::load_weighted(&c, &axles, TractionBasis::Gross).unwrap();
    let SlipSolution::Slip(s) = g.invert(0.5) else {
        panic!()
    };
    let delivered: f64 = axles.iter().map(|(bn, w)| w * gtr(&c, *bn, s)).sum();
    assert!((delivered - 0.5 * 90_000.0).abs() < 1e-6);
}
