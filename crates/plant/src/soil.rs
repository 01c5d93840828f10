//! Soil parameters shared by the plough force model, the tire model and the field profile.

use serde::{Deserialize, Serialize};

/// The soil at one point of the field, in SI units.
///
/// The five parameters of the universal earthmoving equation (Godwin et al. 2007), plus the
/// cone index that drives the Brixius mobility number.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Soil {
    /// Bulk unit weight gamma \[N/m^3\].
    pub bulk_unit_weight_n_m3: f64,
    /// Cohesion c \[Pa\].
    pub cohesion_pa: f64,
    /// Angle of internal friction (shearing resistance) phi \[deg\].
    pub friction_angle_deg: f64,
    /// Soil-metal friction angle delta \[deg\].
    pub soil_metal_friction_deg: f64,
    /// Soil-metal adhesion c_a \[Pa\].
    pub adhesion_pa: f64,
    /// Cone index CI \[kPa\] (kPa as in Brixius' mobility number).
    pub cone_index_kpa: f64,
}

impl Soil {
    /// Reference firm loam, calibrated so that the default 5 x 0.40 m mouldboard plough
    /// ([`crate::plough::BodyGeometry::mouldboard_default`]) gives the ASABE D497 medium-soil
    /// draught within the D497 band (test `plough::tests::default_plough_tracks_d497_medium`).
    ///
    /// Value by value (\[T\] = textbook range, kept configurable):
    /// - `bulk_unit_weight_n_m3` 17 000: a loam at dry bulk density ~1.45 t/m^3 with ~20 %
    ///   gravimetric water is ~1.74 t/m^3 wet, i.e. 17.0 kN/m^3 (textbook 15-18 kN/m^3) \[T\].
    /// - `cohesion_pa` 20 000: firm, moist loam; McKyes (1985) tables give c ~ 5-30 kPa for
    ///   agricultural loams, clays up to ~50+ kPa \[T\].
    /// - `friction_angle_deg` 30: loams 25-35 deg \[T\].
    /// - `soil_metal_friction_deg` 22: steel on moist loam tan(delta) ~ 0.3-0.5, often taken as
    ///   ~2/3 phi \[T\].
    /// - `adhesion_pa` 3 000: adhesion is usually a fraction (~0.1-0.3) of cohesion \[T\].
    /// - `cone_index_kpa` 1 200: the lower edge of the "firm" band 1200-1799 kPa
    ///   (plant-model.md section 4 \[S\]).
    pub fn loam() -> Soil {
        Soil {
            bulk_unit_weight_n_m3: 17_000.0,
            cohesion_pa: 20_000.0,
            friction_angle_deg: 30.0,
            soil_metal_friction_deg: 22.0,
            adhesion_pa: 3_000.0,
            cone_index_kpa: 1_200.0,
        }
    }
}

impl Default for Soil {
    /// [`Soil::loam`].
    fn default() -> Self {
        Soil::loam()
    }
}
