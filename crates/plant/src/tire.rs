//! Block 4: tire mechanics, Brixius (1987) as in ASABE D497.
//! (Skeleton: types fixed for the integrators; functions filled by the tire work.)

use serde::{Deserialize, Serialize};

/// The five Brixius constants: GTR = a (1 - e^(-b Bn)) (1 - e^(-c s)) + d,
/// MRR = 1/Bn + d + e s / sqrt(Bn).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BrixiusConstants {
    pub a: f64,
    pub b: f64,
    pub c: f64,
    pub d: f64,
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
