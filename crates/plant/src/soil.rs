//! Soil parameters shared by the plough force model, the tire model and the field profile.

use serde::{Deserialize, Serialize};

/// The soil at one point of the field, in SI units.
///
/// The five parameters of the universal earthmoving equation (Godwin et al. 2007), plus the
/// cone index that drives the Brixius mobility number.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Soil {
    /// Bulk unit weight gamma [N/m^3].
    pub bulk_unit_weight_n_m3: f64,
    /// Cohesion c [Pa].
    pub cohesion_pa: f64,
    /// Angle of internal friction (shearing resistance) phi [deg].
    pub friction_angle_deg: f64,
    /// Soil-metal friction angle delta [deg].
    pub soil_metal_friction_deg: f64,
    /// Soil-metal adhesion c_a [Pa].
    pub adhesion_pa: f64,
    /// Cone index CI [kPa] (kPa as in Brixius' mobility number).
    pub cone_index_kpa: f64,
}
