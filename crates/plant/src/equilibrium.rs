//! Block 3: horizontal force equilibrium (plant-model.md section 3; Langer 2017).
//!
//! sum F_x = 0 = sum_i F_p.x(i) - mu* sum_j F_N(j), so mu* = pull / sum_j F_N(j), j over the
//! driven axles. Rolling resistance may be added to the pull, but never twice: Brixius' motion
//! resistance ratio MRR already holds the driven wheels' rolling resistance, so
//! - when the pull excludes it, mu* is a *net* traction ratio: invert NTR;
//! - when the pull includes it (given as a force), mu* is a *gross* traction ratio: invert GTR.
//!
//! [`DrivenRollingResistance`] makes that choice explicit and [`traction_demand`] returns the
//! matching [`TractionBasis`].

use crate::tire::TractionBasis;
use serde::{Deserialize, Serialize};

/// How the driven axles' own rolling resistance enters the demand.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum DrivenRollingResistance {
    /// Left to Brixius' MRR: mu* excludes it and is inverted as NTR (default).
    #[default]
    FromBrixius,
    /// Already known as a force \[N\] added to the pull: mu* includes it and is inverted as GTR.
    Included {
        /// Rolling resistance of the driven axles \[N\].
        force_n: f64,
    },
}

/// The horizontal loads the driven wheels must overcome.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PullDemand {
    /// Sum of the plough bodies' horizontal forces \[N\] (positive opposes travel).
    pub plough_horizontal_n: f64,
    /// Rolling resistance of the non-driven axles (and a gauge wheel) \[N\].
    #[serde(default)]
    pub non_driven_rolling_resistance_n: f64,
    /// Any further drawbar demand \[N\] (e.g. a trailed load, a grade component).
    #[serde(default)]
    pub drawbar_n: f64,
    /// Driven axles' rolling resistance: by Brixius or included here.
    #[serde(default)]
    pub driven_rolling_resistance: DrivenRollingResistance,
}

impl PullDemand {
    /// The pull the driven wheels must deliver \[N\] (the basis follows
    /// [`PullDemand::driven_rolling_resistance`]).
    pub fn pull_n(&self) -> f64 {
        let driven = match self.driven_rolling_resistance {
            DrivenRollingResistance::FromBrixius => 0.0,
            DrivenRollingResistance::Included { force_n } => force_n,
        };
        self.plough_horizontal_n + self.non_driven_rolling_resistance_n + self.drawbar_n + driven
    }

    /// The Brixius ratio mu* must be inverted as.
    pub fn basis(&self) -> TractionBasis {
        match self.driven_rolling_resistance {
            DrivenRollingResistance::FromBrixius => TractionBasis::Net,
            DrivenRollingResistance::Included { .. } => TractionBasis::Gross,
        }
    }
}

/// Outcome of the force equilibrium.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TractionDemand {
    /// mu* = pull / driven normal load, to be inverted with `basis`.
    Ratio {
        /// mu* (dimensionless).
        mu_star: f64,
        /// Which Brixius ratio mu* is.
        basis: TractionBasis,
        /// The pull \[N\].
        pull_n: f64,
        /// Sum of the driven axles' normal forces \[N\].
        driven_normal_n: f64,
    },
    /// The driven axles carry no load (sum <= 0 or not finite): no traction is possible. A
    /// reported outcome, not a division by zero.
    NoDrivenLoad {
        /// The pull \[N\] that cannot be delivered.
        pull_n: f64,
        /// The offending normal-load sum \[N\].
        driven_normal_n: f64,
    },
}

/// mu* = (sum plough H + optional rolling resistance + drawbar) / sum_j F_N(j) over the driven
/// axles' normal forces `driven_normal_loads_n` \[N\] (Langer 2017 force equilibrium).
pub fn traction_demand(demand: &PullDemand, driven_normal_loads_n: &[f64]) -> TractionDemand {
    let pull_n = demand.pull_n();
    let driven_normal_n: f64 = driven_normal_loads_n.iter().sum();
    let mu_star = pull_n / driven_normal_n;
    if driven_normal_n > 0.0 && mu_star.is_finite() {
        TractionDemand::Ratio {
            mu_star,
            basis: demand.basis(),
            pull_n,
            driven_normal_n,
        }
    } else {
        TractionDemand::NoDrivenLoad {
            pull_n,
            driven_normal_n,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tire::{BrixiusConstants, SlipSolution, gtr, invert_slip, mrr, ntr};

    #[test]
    fn mu_star_is_pull_over_driven_load() {
        let d = PullDemand {
            plough_horizontal_n: 30_000.0,
            non_driven_rolling_resistance_n: 1_500.0,
            drawbar_n: 500.0,
            driven_rolling_resistance: DrivenRollingResistance::FromBrixius,
        };
        match traction_demand(&d, &[40_000.0, 40_000.0]) {
            TractionDemand::Ratio { mu_star, basis, .. } => {
                assert_eq!(mu_star, 32_000.0 / 80_000.0);
                assert_eq!(basis, TractionBasis::Net);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn zero_or_negative_load_is_reported() {
        let d = PullDemand {
            plough_horizontal_n: 1000.0,
            ..PullDemand::default()
        };
        for loads in [&[][..], &[0.0][..], &[-5.0, 2.0][..], &[f64::NAN][..]] {
            assert!(matches!(
                traction_demand(&d, loads),
                TractionDemand::NoDrivenLoad { .. }
            ));
        }
    }

    /// Counting the driven rolling resistance once: including it as the force Brixius' MRR
    /// gives at the NTR solution, and inverting GTR, reproduces the same slip.
    #[test]
    fn rolling_resistance_never_counted_twice() {
        let c = BrixiusConstants::default();
        let bn = 35.0;
        let load = 60_000.0;
        let plough = 18_000.0;
        let net = traction_demand(
            &PullDemand {
                plough_horizontal_n: plough,
                ..Default::default()
            },
            &[load],
        );
        let TractionDemand::Ratio { mu_star, basis, .. } = net else {
            panic!()
        };
        let SlipSolution::Slip(s_net) = invert_slip(&c, bn, mu_star, basis) else {
            panic!()
        };
        let rr = mrr(&c, bn, s_net) * load;
        let gross = traction_demand(
            &PullDemand {
                plough_horizontal_n: plough,
                driven_rolling_resistance: DrivenRollingResistance::Included { force_n: rr },
                ..Default::default()
            },
            &[load],
        );
        let TractionDemand::Ratio { mu_star, basis, .. } = gross else {
            panic!()
        };
        assert_eq!(basis, TractionBasis::Gross);
        let SlipSolution::Slip(s_gross) = invert_slip(&c, bn, mu_star, basis) else {
            panic!()
        };
        assert!((s_gross - s_net).abs() < 1e-9);
        assert!((gtr(&c, bn, s_net) - ntr(&c, bn, s_net) - mrr(&c, bn, s_net)).abs() < 1e-15);
    }
}
