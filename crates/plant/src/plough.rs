//! Block 2: plough force per mouldboard body.
//!
//! Universal earthmoving equation (McKyes 1985; Godwin & O'Dogherty) with the speed term, the
//! failure-plane angle beta chosen by minimising F; ASABE D497 as a selectable alternative.
//! (Skeleton: signatures fixed for the integrators; bodies filled by the plough work.)

use crate::soil::Soil;
use serde::{Deserialize, Serialize};

/// Which draught model the plant uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PloughModel {
    /// Universal earthmoving equation per body (default).
    #[default]
    McKyes,
    /// ASABE D497 mouldboard plough draft, split evenly over the bodies.
    AsabeD497,
}

/// ASABE D497 soil texture factor F_i.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SoilTexture {
    Fine,
    #[default]
    Medium,
    Coarse,
}

/// Geometry of one body as the force model sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyGeometry {
    /// Cutting width w [m] (the furrow width).
    pub width_m: f64,
    /// Rake angle alpha [rad].
    pub rake_angle_rad: f64,
    /// Surcharge q on the failure wedge [Pa].
    pub surcharge_pa: f64,
}

/// Force on one body, in the direction convention of the paper's Fig. 5.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BodyForce {
    /// Horizontal (draught) force H [N], positive opposing forward travel.
    pub horizontal_n: f64,
    /// Vertical force V [N], positive pulling the body down into the soil.
    pub vertical_n: f64,
    /// Failure-plane angle beta that minimised F [rad] (0 for D497 or no contact).
    pub failure_angle_rad: f64,
}
