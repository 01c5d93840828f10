//! Plant configuration: what the TOML says, checked once, then plain values.
//!
//! [`PlantConfig::from_toml_str`] parses (serde, `deny_unknown_fields`, so a misspelt key is an
//! error with its line and column) and then [`PlantConfig::validate`] checks every number against
//! a physically sensible range, naming the key (`tractor.rear_axle.vertical_stiffness_n_per_m`)
//! and the range expected. After that the core uses the fields directly: no `Option`s left
//! except for genuinely optional parts (the gauge wheel).
//!
//! Frames (planar, x forward, y up, angles counter-clockwise, as in the paper's Fig. 4):
//! - tractor frame: origin at the rear axle centre, x along the tractor towards the front axle;
//! - plough frame: origin at the lower hitch points (the lower-link balls), x forward, y up;
//!   with phi = 0 the plough frame is parallel to the tractor's level frame.
//!
//! Sources of the numbers are tagged as in `plant-model.md`: [S] read in a cited source, [D]
//! derived from [S], [T] textbook knowledge kept configurable.

use crate::hitch_actuator::HitchActuatorParams;
use crate::plough::{BodyGeometry, PloughModel, SoilTexture};
use crate::soil::Soil;
use crate::tire::BrixiusConstants;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A point [x, y] in a body frame [m].
pub type Point2 = [f64; 2];

/// Most plough bodies the plant supports (fixed-size arrays keep the step allocation-free).
pub const MAX_BODIES: usize = 8;

/// Errors from reading or checking a plant configuration.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// The TOML did not parse or did not match the schema (message has line and column).
    #[error("{source_name}: {message}")]
    Parse {
        source_name: String,
        message: String,
    },
    /// A value is outside its physically sensible range.
    #[error("{key} = {} is out of range: expected {expected}", hitchbench_files::ShortF64(*value))]
    OutOfRange {
        key: String,
        value: f64,
        expected: String,
    },
    /// A structural rule is broken (list lengths, ordering, missing preset values).
    #[error("{key}: {message}")]
    Invalid { key: String, message: String },
}

impl ConfigError {
    fn invalid(key: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Invalid {
            key: key.into(),
            message: message.into(),
        }
    }
}

/// Checks `lo <= value <= hi` (and finiteness), naming the key on failure.
pub(crate) fn check_range(
    key: &str,
    value: f64,
    lo: f64,
    hi: f64,
    unit: &str,
) -> Result<(), ConfigError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange {
            key: key.to_string(),
            value,
            expected: format!("{lo} ..= {hi} {unit}").trim_end().to_string(),
        })
    }
}

fn check_point(key: &str, p: Point2, lim_m: f64) -> Result<(), ConfigError> {
    check_range(&format!("{key}[0]"), p[0], -lim_m, lim_m, "m")?;
    check_range(&format!("{key}[1]"), p[1], -lim_m, lim_m, "m")
}

/// The whole plant: tractor, hitch, plough, soil, traction, actuator and solver settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantConfig {
    pub tractor: TractorConfig,
    pub hitch: HitchConfig,
    pub plough: PloughConfig,
    /// Reference soil (used for a uniform field and by `operating-point`).
    pub soil: Soil,
    /// Brixius constants for every driven tire.
    #[serde(default)]
    pub traction: BrixiusConstants,
    /// Hitch actuator (position command -> hitch position).
    #[serde(default)]
    pub actuator: HitchActuatorParams,
    #[serde(default)]
    pub solver: SolverConfig,
    /// Pitch and bounce: inertia, tyre damping, integration (see [`crate::dynamics`]).
    #[serde(default)]
    pub dynamics: DynamicsConfig,
    /// Engine and driveline, or a prescribed wheel speed (see [`crate::driveline`]).
    #[serde(default)]
    pub driveline: crate::driveline::DrivelineConfig,
    /// Longitudinal motion: quasi-static or with mass and tyre relaxation (see
    /// [`crate::vehicle`]).
    #[serde(default)]
    pub vehicle: crate::vehicle::VehicleConfig,
}

impl PlantConfig {
    /// Parses and validates a TOML text; `source_name` (a file name) prefixes parse errors.
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<Self, ConfigError> {
        let cfg: PlantConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            source_name: source_name.to_string(),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks every value against its range; the error names the key and the range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.tractor.validate("tractor")?;
        self.hitch.validate("hitch")?;
        self.plough.validate("plough")?;
        validate_soil("soil", &self.soil)?;
        let t = &self.traction;
        check_range("traction.a", t.a, 0.1, 2.0, "")?;
        check_range("traction.b", t.b, 0.001, 2.0, "")?;
        check_range("traction.c", t.c, 0.1, 50.0, "")?;
        check_range("traction.d", t.d, 0.0, 0.5, "")?;
        check_range("traction.e", t.e, 0.0, 5.0, "")?;
        validate_actuator("actuator", &self.actuator)?;
        self.solver.validate("solver")?;
        self.dynamics.validate("dynamics")?;
        self.driveline.validate("driveline")?;
        self.vehicle.validate("vehicle")
    }

    /// Total mass of all six bodies [kg].
    pub fn total_mass_kg(&self) -> f64 {
        self.tractor.mass_kg
            + self.hitch.lower_link_mass_kg
            + self.hitch.top_link_mass_kg
            + self.hitch.lift_arm_mass_kg
            + self.hitch.lift_rod_mass_kg
            + self.plough.mass_kg
    }
}

/// Soil ranges: wide enough for sand to heavy clay, narrow enough to catch unit mistakes.
pub fn validate_soil(key: &str, s: &Soil) -> Result<(), ConfigError> {
    check_range(
        &format!("{key}.bulk_unit_weight_n_m3"),
        s.bulk_unit_weight_n_m3,
        5_000.0,
        25_000.0,
        "N/m^3",
    )?;
    check_range(
        &format!("{key}.cohesion_pa"),
        s.cohesion_pa,
        0.0,
        200_000.0,
        "Pa",
    )?;
    check_range(
        &format!("{key}.friction_angle_deg"),
        s.friction_angle_deg,
        0.0,
        50.0,
        "deg",
    )?;
    check_range(
        &format!("{key}.soil_metal_friction_deg"),
        s.soil_metal_friction_deg,
        0.0,
        45.0,
        "deg",
    )?;
    check_range(
        &format!("{key}.adhesion_pa"),
        s.adhesion_pa,
        0.0,
        100_000.0,
        "Pa",
    )?;
    check_range(
        &format!("{key}.cone_index_kpa"),
        s.cone_index_kpa,
        50.0,
        5_000.0,
        "kPa",
    )
}

/// The tractor body: mass, CG and the two axles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TractorConfig {
    /// Operating mass including ballast [kg].
    pub mass_kg: f64,
    /// Centre of gravity in the tractor frame [m] (origin rear axle centre).
    pub cg_m: Point2,
    /// Wheelbase: front axle centre is at x = wheelbase_m in the tractor frame [m].
    pub wheelbase_m: f64,
    /// Height of the front axle centre above the rear axle centre in the tractor frame [m]
    /// (negative: smaller front wheels).
    pub front_axle_dy_m: f64,
    pub front_axle: AxleConfig,
    pub rear_axle: AxleConfig,
    /// Add the undriven wheels' rolling resistance to the pull demand and invert the driven
    /// tires' gross traction instead of net traction (never counted twice, see `equilibrium`).
    #[serde(default)]
    pub rolling_resistance: bool,
}

impl TractorConfig {
    fn validate(&self, key: &str) -> Result<(), ConfigError> {
        check_range(
            &format!("{key}.mass_kg"),
            self.mass_kg,
            1_000.0,
            40_000.0,
            "kg",
        )?;
        check_point(&format!("{key}.cg_m"), self.cg_m, 5.0)?;
        check_range(
            &format!("{key}.wheelbase_m"),
            self.wheelbase_m,
            1.5,
            5.0,
            "m",
        )?;
        check_range(
            &format!("{key}.front_axle_dy_m"),
            self.front_axle_dy_m,
            -1.0,
            1.0,
            "m",
        )?;
        self.front_axle.validate(&format!("{key}.front_axle"))?;
        self.rear_axle.validate(&format!("{key}.rear_axle"))?;
        if !self.front_axle.driven && !self.rear_axle.driven {
            return Err(ConfigError::invalid(
                format!("{key}.rear_axle.driven"),
                "at least one axle must be driven",
            ));
        }
        Ok(())
    }

    /// The two axles, front first.
    pub fn axles(&self) -> [&AxleConfig; 2] {
        [&self.front_axle, &self.rear_axle]
    }
}

/// One axle: its tires (all alike) and whether it is driven.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxleConfig {
    /// Tires on the axle (2 for single wheels).
    pub tire_count: u32,
    /// Tire section width b [m].
    pub section_width_m: f64,
    /// Tire overall (unloaded) diameter d [m].
    pub overall_diameter_m: f64,
    /// Tire section height h [m].
    pub section_height_m: f64,
    /// Static loaded radius SLR [m]; the rolling radius follows from it (plant-model.md s.4)
    /// unless `rolling_radius_m` is given.
    pub static_loaded_radius_m: f64,
    /// Rolling radius [m], overriding the one derived from the static loaded radius.
    #[serde(default)]
    pub rolling_radius_m: Option<f64>,
    /// Vertical stiffness of the whole axle (all its tires together) [N/m].
    pub vertical_stiffness_n_per_m: f64,
    /// Whether the axle is driven (its tires pull; Brixius applies).
    pub driven: bool,
}

impl AxleConfig {
    /// The rolling radius [m]: the configured one, else derived from the overall diameter and
    /// the static loaded radius ([`crate::tire::rolling_radius_m`]).
    pub fn effective_rolling_radius_m(&self) -> f64 {
        self.rolling_radius_m.unwrap_or_else(|| {
            crate::tire::rolling_radius_m(self.overall_diameter_m, self.static_loaded_radius_m)
        })
    }

    fn validate(&self, key: &str) -> Result<(), ConfigError> {
        check_range(
            &format!("{key}.tire_count"),
            f64::from(self.tire_count),
            1.0,
            8.0,
            "",
        )?;
        check_range(
            &format!("{key}.section_width_m"),
            self.section_width_m,
            0.15,
            1.2,
            "m",
        )?;
        check_range(
            &format!("{key}.overall_diameter_m"),
            self.overall_diameter_m,
            0.5,
            2.5,
            "m",
        )?;
        check_range(
            &format!("{key}.section_height_m"),
            self.section_height_m,
            0.05,
            0.8,
            "m",
        )?;
        let r = self.overall_diameter_m / 2.0;
        check_range(
            &format!("{key}.static_loaded_radius_m"),
            self.static_loaded_radius_m,
            0.7 * r,
            r,
            "m (0.7 .. 1.0 of the unloaded radius)",
        )?;
        if let Some(rr) = self.rolling_radius_m {
            check_range(&format!("{key}.rolling_radius_m"), rr, 0.7 * r, r, "m")?;
        }
        check_range(
            &format!("{key}.vertical_stiffness_n_per_m"),
            self.vertical_stiffness_n_per_m,
            5.0e4,
            1.0e7,
            "N/m",
        )
    }

    /// Unloaded radius R = d / 2 [m].
    pub fn free_radius_m(&self) -> f64 {
        self.overall_diameter_m / 2.0
    }
}

/// ISO 730 hitch category.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum HitchCategory {
    #[serde(rename = "II")]
    II,
    #[serde(rename = "III")]
    III,
    #[serde(rename = "IV")]
    IV,
}

/// Three-point hitch geometry (planar: left and right links lumped into one body each).
///
/// In TOML give `category = "III"` to start from the ISO 730 preset and override any key, or
/// give every key without a category.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawHitch", into = "RawHitch")]
pub struct HitchConfig {
    /// Category the values started from (None: all given explicitly).
    pub category: Option<HitchCategory>,
    /// Lower-link pivot on the tractor, tractor frame [m].
    pub lower_link_pivot_m: Point2,
    /// Top-link pivot on the tractor, tractor frame [m].
    pub top_link_pivot_m: Point2,
    /// Lift-arm (rocker) pivot on the tractor, tractor frame [m].
    pub lift_arm_pivot_m: Point2,
    /// Lower link, pivot to hitch ball [m].
    pub lower_link_length_m: f64,
    /// Lift-rod joint on the lower link, distance from the lower-link pivot [m].
    pub lift_rod_attachment_m: f64,
    /// Top link, pivot to plough pin [m].
    pub top_link_length_m: f64,
    /// Lift arm, pivot to lift-rod joint [m].
    pub lift_arm_length_m: f64,
    /// Lift rod, lift-arm joint to lower-link joint [m].
    pub lift_rod_length_m: f64,
    /// Lift-arm angle to the tractor x axis at hitch position 0 (fully lowered) [deg].
    pub lift_arm_angle_lowered_deg: f64,
    /// Lift-arm angle to the tractor x axis at hitch position 1 (fully raised) [deg].
    pub lift_arm_angle_raised_deg: f64,
    /// Lower hitch-point span (ISO 730), informational for the side-load split [m].
    pub lower_hitch_span_m: f64,
    /// Both lower links together [kg].
    pub lower_link_mass_kg: f64,
    /// Top link [kg].
    pub top_link_mass_kg: f64,
    /// Both lift arms together [kg].
    pub lift_arm_mass_kg: f64,
    /// Both lift rods together [kg].
    pub lift_rod_mass_kg: f64,
    /// Share of the lower-link draft carried by the left pin (0.5: symmetric, the default).
    pub left_pin_fraction: f64,
    /// Sensing axis of the lower-link load pins, angle to the tractor's x axis [deg]
    /// (counter-clockwise, fixed in the tractor body). A pin measures shear along its axis;
    /// 0 (along the tractor's x axis) is the usual mounting (dynamics.md s.1).
    pub load_pin_axis_deg: f64,
    /// Lift cylinders acting on the lift arms (both sides together).
    pub lift_cylinder_count: u32,
    /// Lift cylinder bore [m]: 95 and 105 mm on tractors of this class [S: dynamics.md s.3,
    /// workshop manual copy].
    pub lift_cylinder_bore_m: f64,
    /// Relief (shock) valve pressure of the lift circuit [Pa]: 200-210 bar on a Bosch EHR5
    /// [S: dynamics.md s.3].
    pub relief_pressure_pa: f64,
    /// Effective lever of the cylinder force about the lift-arm pivot [m] (the cylinder's
    /// perpendicular distance from the rocker shaft). [E] not measured, no source found. The
    /// preset's 0.40 m (2 x 105 mm at 200 bar: 138.5 kN m at the rocker shaft) was first
    /// chosen to hold the default plough raised; the ISO 730 audit ([`HitchConfig::iso730`])
    /// keeps it on an independent check: through the preset linkage it gives 102-104 kN at
    /// the lower hitch points over the whole range (measured as ISO 789-2 does), inside the
    /// [E] 60-110 kN quoted for 150-250 kW tractors (dynamics.md s.3), near its top. A lever
    /// giving 50-80 kN m (an unsourced "usual" figure stated here before) would give only
    /// ~35-60 kN there and could not hold the default plough raised (109 kN m needed).
    pub lift_cylinder_lever_m: f64,
}

impl HitchConfig {
    /// ISO 730 preset. Span and category range are [S] (Lemken manual table, plant-model.md);
    /// link lengths follow the [T] ranges there (Cat III lower links 0.95-1.10 m, top link
    /// 0.6-0.9 m), scaled by span for Cat II and IV [T]. Pivot positions and lift-arm geometry
    /// are [T] values for a typical tractor of the class (measure and override for a real one).
    ///
    /// # ISO 730 audit, Category III (issue 13 item 4)
    ///
    /// ISO 730 fixes the hitch and implement side (span, pins, mast) and the linkage's
    /// movement (heights, ranges, pitch); the tractor-side geometry (pivots, lift arm, lift
    /// rods, link lengths) is the tractor designer's and is not in it. What could be read in a
    /// cited copy, against the preset (Cat III) and `bench-configs/default.toml` (top link
    /// 0.62 m); preset numbers are the plant's own (`crates/plant/tests/iso730.rs`, hitch
    /// positions 0 and 1 at standstill, heights above the ground with the tractor settled on
    /// its tyres):
    ///
    /// | Dimension (Cat 3) | ISO 730 | Source | Preset | |
    /// |---|---|---|---|---|
    /// | Lower hitch-point span | 965 mm | [S] a | 965 mm | meets |
    /// | Lower hitch pin | 36.6 mm | [S] a | not modelled | - |
    /// | Mast height | 685 mm | [S] c | 685 mm (default.toml) | meets |
    /// | Tractor power | 80-185 kW | [S] a | 150 kW class | meets |
    /// | Lower links' spacing at the tractor | 480-635 mm | [S] a | planar: not modelled | - |
    /// | Convergence (cross shaft to where the lower links meet, plan) | 1900-2700 mm | [S] a | [D] met for a spacing of 480-609 mm (plan length 0.995 m at 0.22 m) | meets |
    /// | Lower hitch-point height, lowest | [?] | d | 0.41 m (0.39 m relative to the tractor at its static radius) | not audited |
    /// | Transport height / movement range | [?] | d | 0.92 m / 0.52 m (1.00 / 0.60 m relative to the tractor) | not audited |
    /// | Transport pitch ("mast kick-up"), defined in ISO 730:2009 3.2.24 | [?] | d, e | 15.6 deg, tail up | not audited |
    /// | Mast adjustment (+-5 deg of mast inclination over a height range) | [?] | d, f | top-link length setting | not audited |
    /// | Levelling adjustment | [?] | d | planar: not modelled | - |
    /// | PTO to lower hitch points | [?] | d | no PTO modelled | - |
    /// | Lift capacity at the hitch points, through the range (ISO 789-2) | [E] 60-110 kN | g | 102-104 kN; 54-105 kN 610 mm behind | within |
    /// | Lift capacity 610 mm behind on the test frame (Cat III mast 559 mm, vertical with the lower links horizontal) | method [S], no value | h | 68.7-138.7 kN over the range (top link 0.600 m, lower links horizontal at hitch position 0.025) | measured |
    ///
    /// Sources: (a) Lemken Thorit 9 K operator's manual s.5.2, table "according to ISO 730-1"
    /// (manualshive.com/en/manual/lemken/thorit-9-k/1875049, page 21; the Lemken Juwel 8
    /// manual s.7.5 prints the same table with a 960 mm span), and the Fendt 926 Vario manual
    /// s.19.1 ("II = 825 mm, III = 965 mm distance between the lift support points");
    /// (c) plant-model.md "Typical machine numbers"; (d) ASAE S217.12 DEC01 = ISO 730-1:1994
    /// (stored copy: only its first page and foreword, which lists the mast height, the PTO
    /// to lower-hitch-point distance, the power stroke and the mast kick-up as where it
    /// differs from S217.11; the table of values was not readable) and ISO 730:2009 (stored:
    /// definitions only); (e) ISO 730:2009 3.2.24: "pitch reached by the mast when lifted to
    /// standard transport height from a position with lower links horizontal"; (f) a forum
    /// reading of S217.12 (eng-tips.com thread 320699: the +-5 deg mast inclination must be
    /// reachable between the "mast adjustment heights"; the geometry kicks the implement's
    /// tail up at the top of the lift for long implements such as ploughs); (g) ISO 789-2
    /// scope (the largest vertical force at the lower hitch points throughout their range,
    /// and at 610 mm behind them on a frame) and dynamics.md s.3 [E]; (h) ASAE S349.2 DEC97
    /// s.4.1 (stored copy, scribd 556532991): test-frame mast heights 457 / 483 / 559 / 686 mm
    /// for Cat I-IV, "with the lower links horizontal, adjust the upper link such that the
    /// mast is vertical" (`crates/plant/tests/iso730.rs`, `lift_capacity_on_the_s349_test_frame`).
    /// ISO 730:2009 s.3.2, Note 2 after 3.2.4 in the stored copy (jiaotongmap.com): the mast
    /// adjustment "controls the pitch of the implement" and lets the implement designer
    /// "determine the range of operating depths of the implement over which pitch adjustment
    /// can be obtained": the standard expects the implement's pitch to be re-set with the top
    /// link for its working depth, as the plant's linkage arc (~0.25 rad per m of depth at
    /// the plough) requires.
    ///
    /// No cited dimension is violated, so the geometry is unchanged. The raised pose with the
    /// default 2.1 t plough (CG 1.9 m behind the hitch points): lower links 36.7 deg, top link
    /// 66 deg to the horizontal in tension 96.0 kN, lift rods 185.0 kN, 109.4 kN m of the
    /// 138.5 kN m capacity (79 %). The plough's moment (39 kN m) is carried by the top link,
    /// whose steep pull adds ~88 kN to what the lower links lift: the demand is set by the
    /// kick-up of this four-bar (top link 0.62 m against lower links 1.02 m), not by the lift.
    /// It is very sensitive to the [T] tractor side: a 0.70 / 0.80 m top link with its pivot
    /// moved forward along the link (same lowered pose) gives 77 / 53 kN m raised and a
    /// kick-up of ~10 / ~5 deg, but raises the load-pin draft at 0.22 m / 7 km/h from 1.5 to
    /// 1.8 / 2.1 implement draughts. Which is right needs the standard's transport pitch
    /// limits and a real tractor's top-link bracket: not found (issue 13 note).
    pub fn iso730(category: HitchCategory) -> Self {
        // Scale from Cat III by the lower hitch-point span ([S] 825 / 965 / 1166 mm).
        let (span_m, k, mass_k) = match category {
            HitchCategory::II => (0.825, 0.90, 0.7),
            HitchCategory::III => (0.965, 1.0, 1.0),
            HitchCategory::IV => (1.166, 1.12, 1.5),
        };
        Self {
            category: Some(category),
            lower_link_pivot_m: [-0.20 * k, -0.48 * k],
            top_link_pivot_m: [-0.62 * k, 0.22 * k],
            lift_arm_pivot_m: [-0.15 * k, 0.42 * k],
            lower_link_length_m: 1.02 * k,
            lift_rod_attachment_m: 0.55 * k,
            top_link_length_m: 0.60 * k,
            lift_arm_length_m: 0.72 * k,
            lift_rod_length_m: 0.88 * k,
            lift_arm_angle_lowered_deg: 182.0,
            lift_arm_angle_raised_deg: 156.0,
            lower_hitch_span_m: span_m,
            lower_link_mass_kg: 70.0 * mass_k,
            top_link_mass_kg: 25.0 * mass_k,
            lift_arm_mass_kg: 50.0 * mass_k,
            lift_rod_mass_kg: 20.0 * mass_k,
            left_pin_fraction: 0.5,
            load_pin_axis_deg: 0.0,
            lift_cylinder_count: 2,
            lift_cylinder_bore_m: 0.105 * k.sqrt(),
            relief_pressure_pa: 200.0e5,
            lift_cylinder_lever_m: 0.40 * k,
        }
    }

    /// Largest torque the lift hydraulics can apply to the lift arms [N m]: relief pressure
    /// x total cylinder area x lever, n p (pi D^2 / 4) r.
    pub fn lift_capacity_nm(&self) -> f64 {
        f64::from(self.lift_cylinder_count)
            * self.relief_pressure_pa
            * std::f64::consts::PI
            * self.lift_cylinder_bore_m
            * self.lift_cylinder_bore_m
            / 4.0
            * self.lift_cylinder_lever_m
    }

    /// Unit vector of the load pins' sensing axis in the world frame for a tractor pitch
    /// [rad].
    pub fn load_pin_axis(&self, tractor_pitch_rad: f64) -> [f64; 2] {
        let a = tractor_pitch_rad + self.load_pin_axis_deg.to_radians();
        [a.cos(), a.sin()]
    }

    fn validate(&self, key: &str) -> Result<(), ConfigError> {
        check_point(
            &format!("{key}.lower_link_pivot_m"),
            self.lower_link_pivot_m,
            3.0,
        )?;
        check_point(
            &format!("{key}.top_link_pivot_m"),
            self.top_link_pivot_m,
            3.0,
        )?;
        check_point(
            &format!("{key}.lift_arm_pivot_m"),
            self.lift_arm_pivot_m,
            3.0,
        )?;
        let lengths = [
            ("lower_link_length_m", self.lower_link_length_m),
            ("top_link_length_m", self.top_link_length_m),
            ("lift_arm_length_m", self.lift_arm_length_m),
            ("lift_rod_length_m", self.lift_rod_length_m),
        ];
        for (name, v) in lengths {
            check_range(&format!("{key}.{name}"), v, 0.2, 2.0, "m")?;
        }
        check_range(
            &format!("{key}.lift_rod_attachment_m"),
            self.lift_rod_attachment_m,
            0.05,
            self.lower_link_length_m,
            "m (within the lower link)",
        )?;
        check_range(
            &format!("{key}.lift_arm_angle_lowered_deg"),
            self.lift_arm_angle_lowered_deg,
            -360.0,
            360.0,
            "deg",
        )?;
        check_range(
            &format!("{key}.lift_arm_angle_raised_deg"),
            self.lift_arm_angle_raised_deg,
            -360.0,
            360.0,
            "deg",
        )?;
        if (self.lift_arm_angle_raised_deg - self.lift_arm_angle_lowered_deg).abs() < 1.0 {
            return Err(ConfigError::invalid(
                format!("{key}.lift_arm_angle_raised_deg"),
                "must differ from lift_arm_angle_lowered_deg by at least 1 deg",
            ));
        }
        check_range(
            &format!("{key}.lower_hitch_span_m"),
            self.lower_hitch_span_m,
            0.5,
            1.5,
            "m",
        )?;
        for (name, v) in [
            ("lower_link_mass_kg", self.lower_link_mass_kg),
            ("top_link_mass_kg", self.top_link_mass_kg),
            ("lift_arm_mass_kg", self.lift_arm_mass_kg),
            ("lift_rod_mass_kg", self.lift_rod_mass_kg),
        ] {
            check_range(&format!("{key}.{name}"), v, 0.0, 500.0, "kg")?;
        }
        check_range(
            &format!("{key}.left_pin_fraction"),
            self.left_pin_fraction,
            0.0,
            1.0,
            "",
        )?;
        check_range(
            &format!("{key}.load_pin_axis_deg"),
            self.load_pin_axis_deg,
            -45.0,
            45.0,
            "deg",
        )?;
        check_range(
            &format!("{key}.lift_cylinder_count"),
            f64::from(self.lift_cylinder_count),
            1.0,
            4.0,
            "",
        )?;
        check_range(
            &format!("{key}.lift_cylinder_bore_m"),
            self.lift_cylinder_bore_m,
            0.03,
            0.2,
            "m",
        )?;
        check_range(
            &format!("{key}.relief_pressure_pa"),
            self.relief_pressure_pa,
            50.0e5,
            350.0e5,
            "Pa",
        )?;
        check_range(
            &format!("{key}.lift_cylinder_lever_m"),
            self.lift_cylinder_lever_m,
            0.03,
            0.6,
            "m",
        )
    }

    /// The lift cylinders' extension y as a function of the lift arms' angle theta relative
    /// to the tractor (the constant lever r): y = (theta - theta_0) dy/dtheta, returned as
    /// (theta_0 [rad], dy/dtheta [m/rad]); theta_0 is the lowered angle, where the pistons
    /// are retracted, and |dy/dtheta| = r.
    pub fn piston_geometry(&self) -> (f64, f64) {
        let travel = self.lift_arm_angle_raised_deg - self.lift_arm_angle_lowered_deg;
        (
            self.lift_arm_angle_lowered_deg.to_radians(),
            self.lift_cylinder_lever_m * travel.signum(),
        )
    }

    /// Lift-arm angle relative to the tractor for a hitch position fraction (0 lowered,
    /// 1 raised), linear in between [rad]; the fraction is clamped to 0..=1.
    pub fn lift_arm_angle_rad(&self, position_fraction: f64) -> f64 {
        let f = position_fraction.clamp(0.0, 1.0);
        let lo = self.lift_arm_angle_lowered_deg;
        let hi = self.lift_arm_angle_raised_deg;
        (lo + (hi - lo) * f).to_radians()
    }
}

/// The TOML shape of [`HitchConfig`]: optional keys over a category preset.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHitch {
    #[serde(skip_serializing_if = "Option::is_none")]
    category: Option<HitchCategory>,
    lower_link_pivot_m: Option<Point2>,
    top_link_pivot_m: Option<Point2>,
    lift_arm_pivot_m: Option<Point2>,
    lower_link_length_m: Option<f64>,
    lift_rod_attachment_m: Option<f64>,
    top_link_length_m: Option<f64>,
    lift_arm_length_m: Option<f64>,
    lift_rod_length_m: Option<f64>,
    lift_arm_angle_lowered_deg: Option<f64>,
    lift_arm_angle_raised_deg: Option<f64>,
    lower_hitch_span_m: Option<f64>,
    lower_link_mass_kg: Option<f64>,
    top_link_mass_kg: Option<f64>,
    lift_arm_mass_kg: Option<f64>,
    lift_rod_mass_kg: Option<f64>,
    left_pin_fraction: Option<f64>,
    load_pin_axis_deg: Option<f64>,
    lift_cylinder_count: Option<u32>,
    lift_cylinder_bore_m: Option<f64>,
    relief_pressure_pa: Option<f64>,
    lift_cylinder_lever_m: Option<f64>,
}

impl TryFrom<RawHitch> for HitchConfig {
    type Error = String;

    fn try_from(r: RawHitch) -> Result<Self, String> {
        let base = r.category.map(HitchConfig::iso730);
        let lift = base
            .clone()
            .unwrap_or_else(|| HitchConfig::iso730(HitchCategory::III));
        macro_rules! pick {
            ($f:ident) => {
                match (r.$f, base.as_ref()) {
                    (Some(v), _) => v,
                    (None, Some(b)) => b.$f,
                    (None, None) => {
                        return Err(format!(
                            "hitch.{} is missing (give it, or `category = \"III\"` for the ISO 730 preset)",
                            stringify!($f)
                        ));
                    }
                }
            };
        }
        Ok(HitchConfig {
            category: r.category,
            lower_link_pivot_m: pick!(lower_link_pivot_m),
            top_link_pivot_m: pick!(top_link_pivot_m),
            lift_arm_pivot_m: pick!(lift_arm_pivot_m),
            lower_link_length_m: pick!(lower_link_length_m),
            lift_rod_attachment_m: pick!(lift_rod_attachment_m),
            top_link_length_m: pick!(top_link_length_m),
            lift_arm_length_m: pick!(lift_arm_length_m),
            lift_rod_length_m: pick!(lift_rod_length_m),
            lift_arm_angle_lowered_deg: pick!(lift_arm_angle_lowered_deg),
            lift_arm_angle_raised_deg: pick!(lift_arm_angle_raised_deg),
            lower_hitch_span_m: pick!(lower_hitch_span_m),
            lower_link_mass_kg: pick!(lower_link_mass_kg),
            top_link_mass_kg: pick!(top_link_mass_kg),
            lift_arm_mass_kg: pick!(lift_arm_mass_kg),
            lift_rod_mass_kg: pick!(lift_rod_mass_kg),
            left_pin_fraction: r.left_pin_fraction.unwrap_or(0.5),
            // Sensor and lift-capacity keys default to the Cat III preset's values when no
            // category is given (they do not change the geometry).
            load_pin_axis_deg: r.load_pin_axis_deg.unwrap_or(0.0),
            lift_cylinder_count: r.lift_cylinder_count.unwrap_or(lift.lift_cylinder_count),
            lift_cylinder_bore_m: r.lift_cylinder_bore_m.unwrap_or(lift.lift_cylinder_bore_m),
            relief_pressure_pa: r.relief_pressure_pa.unwrap_or(lift.relief_pressure_pa),
            lift_cylinder_lever_m: r
                .lift_cylinder_lever_m
                .unwrap_or(lift.lift_cylinder_lever_m),
        })
    }
}

impl From<HitchConfig> for RawHitch {
    fn from(h: HitchConfig) -> Self {
        RawHitch {
            category: h.category,
            lower_link_pivot_m: Some(h.lower_link_pivot_m),
            top_link_pivot_m: Some(h.top_link_pivot_m),
            lift_arm_pivot_m: Some(h.lift_arm_pivot_m),
            lower_link_length_m: Some(h.lower_link_length_m),
            lift_rod_attachment_m: Some(h.lift_rod_attachment_m),
            top_link_length_m: Some(h.top_link_length_m),
            lift_arm_length_m: Some(h.lift_arm_length_m),
            lift_rod_length_m: Some(h.lift_rod_length_m),
            lift_arm_angle_lowered_deg: Some(h.lift_arm_angle_lowered_deg),
            lift_arm_angle_raised_deg: Some(h.lift_arm_angle_raised_deg),
            lower_hitch_span_m: Some(h.lower_hitch_span_m),
            lower_link_mass_kg: Some(h.lower_link_mass_kg),
            top_link_mass_kg: Some(h.top_link_mass_kg),
            lift_arm_mass_kg: Some(h.lift_arm_mass_kg),
            lift_rod_mass_kg: Some(h.lift_rod_mass_kg),
            left_pin_fraction: Some(h.left_pin_fraction),
            load_pin_axis_deg: Some(h.load_pin_axis_deg),
            lift_cylinder_count: Some(h.lift_cylinder_count),
            lift_cylinder_bore_m: Some(h.lift_cylinder_bore_m),
            relief_pressure_pa: Some(h.relief_pressure_pa),
            lift_cylinder_lever_m: Some(h.lift_cylinder_lever_m),
        }
    }
}

/// A gauge (depth, support) wheel on the plough frame: what an operator sets is its height,
/// the tyre-and-soil contact is a unilateral spring (it lifts off), and its rolling
/// resistance adds to the implement draught (see [`crate::multibody`] for the force system).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GaugeWheelConfig {
    /// Position of the wheel's contact point along the plough frame, x [m] (behind the last
    /// body on a mounted reversible plough).
    pub x_m: f64,
    /// The depth setting (the operator's adjustment): the wheel's lowest point sits this far
    /// above the share tips' level in the plough frame [m]. With the plough level on flat
    /// ground the wheel touches the surface when the shares run this deep.
    pub depth_setting_m: f64,
    /// Vertical stiffness of tyre and soil in series [N/m]; pushes up only when the contact
    /// point is below the surface. [E] 50-400 kN/m: a 10.0/80-12 class implement tyre at
    /// 2-3 bar is ~200-400 kN/m on a hard surface (scaled from the 495/70R24 figures in
    /// dynamics.md s.4, 328-645 kN/m [S]), the soil under it in series softens it.
    pub stiffness_n_per_m: f64,
    /// Rolling resistance coefficient of the wheel on the land it runs on, force / wheel load
    /// (dimensionless). [E] 0.04-0.25: Wismer-Luth's towed-wheel MRR = 1.2 / Cn + 0.04
    /// (plant-model.md s.4 [T]) gives 0.08-0.16 for a small wheel at Cn 10-30.
    #[serde(default = "GaugeWheelConfig::default_rolling_resistance")]
    pub rolling_resistance_coefficient: f64,
}

impl GaugeWheelConfig {
    fn default_rolling_resistance() -> f64 {
        0.10
    }
}

/// The mounted plough.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PloughConfig {
    /// Mass [kg].
    pub mass_kg: f64,
    /// CG in the plough frame (origin lower hitch points) [m].
    pub cg_m: Point2,
    /// Top-link pin on the headstock, plough frame [m] (mast height = its distance above the
    /// lower hitch points: ISO 730 Cat III 685 mm [S]).
    pub top_link_point_m: Point2,
    /// Number of mouldboard bodies (1..=MAX_BODIES).
    pub body_count: usize,
    /// Body spacing along the frame [m] (informational: `share_tips_m` is what the model uses).
    pub body_spacing_m: f64,
    /// Furrow (cutting) width per body w [m].
    pub furrow_width_m: f64,
    /// Rake angle alpha [deg].
    pub rake_angle_deg: f64,
    /// Surcharge on the failure wedge q [Pa].
    #[serde(default)]
    pub surcharge_pa: f64,
    /// Lateral soil force on each body's share and mouldboard over its draught H
    /// (dimensionless): the furrow slice is pushed sideways and the landside takes the
    /// reaction from the furrow wall, so landside normal force = ratio x H and landside
    /// friction = tan(delta) x that (Kepner et al.; Gill & Vanden Berg: the "useful" soil force
    /// has a lateral component resisted by the landside). [E] 0.1-0.5 (no measured ratio found;
    /// 0.3 with tan(22 deg) puts landside friction at ~11 % of the share draught, heel friction
    /// adds the rest of Godwin et al.'s (2007) 15-30 % [S: abstract]).
    #[serde(default = "PloughConfig::default_side_force_ratio")]
    pub side_force_ratio: f64,
    /// Angle through which the mouldboard turns the furrow slice's path relative to the body
    /// (entry along travel to exit off the wing) [deg], for the soil acceleration term of the
    /// mouldboard ([`crate::plough::mouldboard_momentum_coefficient`]); 0 leaves only the
    /// wedge's own term. [E] 60-150 deg: the wing leaves the slice moving sideways, up and
    /// over (inverted), default 110 deg.
    #[serde(default = "PloughConfig::default_mouldboard_turn_angle")]
    pub mouldboard_turn_angle_deg: f64,
    /// Rate effect on the soil's cohesion in the earthmoving equation, k_r in
    /// c (1 + k_r ln(v / v_ref)) ([`crate::plough::cohesion_rate_factor`]; form: Stafford &
    /// Tanner 1983, cohesion logarithmic in the deformation rate, friction angle not \[S,
    /// abstract\]). The coefficient was not found \[?\]: default 0 (no rate effect).
    #[serde(default)]
    pub cohesion_rate_coefficient: f64,
    /// Reference speed v_ref of the rate effect \[m/s\] \[E\] (default 1 m/s).
    #[serde(default = "BodyGeometry::default_rate_reference_speed")]
    pub cohesion_rate_reference_speed_mps: f64,
    /// The heel (rear end of the landside and sole) of every body relative to its share tip,
    /// plough frame [m]: [x, y]. A landside is ~0.5-0.8 m long [E]; the heel sits a few mm
    /// above the share point's level ("vertical suction", Kepner et al.: a clearance that
    /// lets the share point enter; [E] 3-13 mm). Landside friction and the heel's floor
    /// contact act at this point.
    #[serde(default = "PloughConfig::default_heel_offset")]
    pub heel_offset_m: Point2,
    /// Stiffness of the furrow floor under one heel/sole [N/m], a penalty contact on the
    /// heel's penetration below the floor its share cuts. [E] 0.1-5 MN/m: a sole of ~0.05 m^2
    /// on a floor with a modulus of subgrade reaction of 5-50 MN/m^3 (soft to medium soils,
    /// textbook plate-sinkage values) gives 0.25-2.5 MN/m.
    #[serde(default = "PloughConfig::default_heel_stiffness")]
    pub heel_stiffness_n_per_m: f64,
    /// Share tip of each body, front body first, plough frame [m].
    pub share_tips_m: Vec<Point2>,
    /// Optional gauge wheel.
    #[serde(default)]
    pub gauge_wheel: Option<GaugeWheelConfig>,
    /// Force model.
    #[serde(default)]
    pub model: PloughModel,
    /// Soil texture for ASABE D497.
    #[serde(default)]
    pub soil_texture: SoilTexture,
}

impl PloughConfig {
    /// The body geometry the force model needs.
    pub fn body_geometry(&self) -> BodyGeometry {
        BodyGeometry {
            width_m: self.furrow_width_m,
            rake_angle_rad: self.rake_angle_deg.to_radians(),
            surcharge_pa: self.surcharge_pa,
            // Landside and heel friction are forces of their own in the plant (multibody).
            landside_fraction: 0.0,
            mouldboard_turn_angle_rad: self.mouldboard_turn_angle_deg.to_radians(),
            cohesion_rate_coefficient: self.cohesion_rate_coefficient,
            cohesion_rate_reference_speed_mps: self.cohesion_rate_reference_speed_mps,
        }
    }

    fn default_side_force_ratio() -> f64 {
        0.3
    }

    fn default_mouldboard_turn_angle() -> f64 {
        110.0
    }

    fn default_heel_offset() -> Point2 {
        [-0.60, 0.008]
    }

    fn default_heel_stiffness() -> f64 {
        5.0e5
    }

    /// The lowest share tip's y in the plough frame [m] (the gauge wheel's reference level).
    pub fn lowest_tip_y_m(&self) -> f64 {
        self.share_tips_m
            .iter()
            .map(|p| p[1])
            .fold(f64::INFINITY, f64::min)
    }

    /// The gauge wheel's contact point in the plough frame [m], if fitted.
    pub fn gauge_contact_point_m(&self) -> Option<Point2> {
        self.gauge_wheel
            .map(|g| [g.x_m, self.lowest_tip_y_m() + g.depth_setting_m])
    }

    fn validate(&self, key: &str) -> Result<(), ConfigError> {
        check_range(
            &format!("{key}.mass_kg"),
            self.mass_kg,
            50.0,
            10_000.0,
            "kg",
        )?;
        check_point(&format!("{key}.cg_m"), self.cg_m, 8.0)?;
        check_point(
            &format!("{key}.top_link_point_m"),
            self.top_link_point_m,
            2.0,
        )?;
        check_range(
            &format!("{key}.body_count"),
            self.body_count as f64,
            1.0,
            MAX_BODIES as f64,
            "",
        )?;
        check_range(
            &format!("{key}.body_spacing_m"),
            self.body_spacing_m,
            0.5,
            2.0,
            "m",
        )?;
        check_range(
            &format!("{key}.furrow_width_m"),
            self.furrow_width_m,
            0.2,
            0.8,
            "m",
        )?;
        check_range(
            &format!("{key}.rake_angle_deg"),
            self.rake_angle_deg,
            5.0,
            60.0,
            "deg",
        )?;
        check_range(
            &format!("{key}.surcharge_pa"),
            self.surcharge_pa,
            0.0,
            100_000.0,
            "Pa",
        )?;
        check_range(
            &format!("{key}.side_force_ratio"),
            self.side_force_ratio,
            0.0,
            1.0,
            "",
        )?;
        check_range(
            &format!("{key}.mouldboard_turn_angle_deg"),
            self.mouldboard_turn_angle_deg,
            0.0,
            180.0,
            "deg",
        )?;
        check_range(
            &format!("{key}.cohesion_rate_coefficient"),
            self.cohesion_rate_coefficient,
            0.0,
            1.0,
            "(per e-fold of speed)",
        )?;
        check_range(
            &format!("{key}.cohesion_rate_reference_speed_mps"),
            self.cohesion_rate_reference_speed_mps,
            0.01,
            10.0,
            "m/s",
        )?;
        check_range(
            &format!("{key}.heel_offset_m[0]"),
            self.heel_offset_m[0],
            -2.0,
            0.0,
            "m (behind the share tip)",
        )?;
        check_range(
            &format!("{key}.heel_offset_m[1]"),
            self.heel_offset_m[1],
            -0.05,
            0.10,
            "m",
        )?;
        check_range(
            &format!("{key}.heel_stiffness_n_per_m"),
            self.heel_stiffness_n_per_m,
            1.0e4,
            1.0e8,
            "N/m",
        )?;
        if self.share_tips_m.len() != self.body_count {
            return Err(ConfigError::invalid(
                format!("{key}.share_tips_m"),
                format!(
                    "has {} points but body_count is {}",
                    self.share_tips_m.len(),
                    self.body_count
                ),
            ));
        }
        for (i, p) in self.share_tips_m.iter().enumerate() {
            check_point(&format!("{key}.share_tips_m[{i}]"), *p, 10.0)?;
        }
        if let Some(g) = &self.gauge_wheel {
            check_range(&format!("{key}.gauge_wheel.x_m"), g.x_m, -10.0, 2.0, "m")?;
            check_range(
                &format!("{key}.gauge_wheel.depth_setting_m"),
                g.depth_setting_m,
                0.0,
                0.6,
                "m",
            )?;
            check_range(
                &format!("{key}.gauge_wheel.stiffness_n_per_m"),
                g.stiffness_n_per_m,
                1.0e3,
                1.0e7,
                "N/m",
            )?;
            check_range(
                &format!("{key}.gauge_wheel.rolling_resistance_coefficient"),
                g.rolling_resistance_coefficient,
                0.0,
                0.5,
                "",
            )?;
        }
        Ok(())
    }
}

/// Range checks for the hitch actuator parameters (the type lives in `hitch_actuator`).
fn validate_actuator(key: &str, p: &HitchActuatorParams) -> Result<(), ConfigError> {
    check_range(
        &format!("{key}.lift_rate_per_s"),
        p.lift_rate_per_s,
        0.01,
        10.0,
        "1/s (fractions of stroke per second)",
    )?;
    check_range(
        &format!("{key}.lower_rate_per_s"),
        p.lower_rate_per_s,
        0.01,
        10.0,
        "1/s (fractions of stroke per second)",
    )?;
    check_range(
        &format!("{key}.deadband_fraction"),
        p.deadband_fraction,
        0.0,
        0.2,
        "",
    )?;
    check_range(
        &format!("{key}.lag_time_constant_s"),
        p.lag_time_constant_s,
        0.0,
        5.0,
        "s",
    )?;
    let h = &p.hydraulic;
    let key = format!("{key}.hydraulic");
    for (name, value, lo, hi, unit) in [
        (
            "servo_gain_per_fraction",
            h.servo_gain_per_fraction,
            0.1,
            1000.0,
            "per stroke fraction",
        ),
        (
            "servo_deadband_fraction",
            h.servo_deadband_fraction,
            0.0,
            0.2,
            "",
        ),
        ("valve_dead_time_s", h.valve_dead_time_s, 0.0, 1.0, "s"),
        ("valve_deadband", h.valve_deadband, 0.0, 0.5, ""),
        (
            "spool_time_constant_s",
            h.spool_time_constant_s,
            0.0,
            1.0,
            "s",
        ),
        ("raise_flow_m3_s", h.raise_flow_m3_s, 1e-6, 0.05, "m^3/s"),
        (
            "lower_flow_at_reference_m3_s",
            h.lower_flow_at_reference_m3_s,
            1e-6,
            0.05,
            "m^3/s",
        ),
        (
            "lower_reference_pressure_pa",
            h.lower_reference_pressure_pa,
            1e5,
            1e8,
            "Pa",
        ),
        (
            "oil_bulk_modulus_pa",
            h.oil_bulk_modulus_pa,
            1e8,
            1e10,
            "Pa",
        ),
        ("dead_volume_m3", h.dead_volume_m3, 0.0, 0.05, "m^3"),
        ("substep_s", h.substep_s, 1e-5, 0.01, "s"),
        (
            "relief_override_fraction",
            h.relief_override_fraction,
            1e-3,
            1.0,
            "(fraction of the relief pressure)",
        ),
        (
            "oil_column_damping_ratio",
            h.oil_column_damping_ratio,
            0.0,
            2.0,
            "(damping ratio)",
        ),
    ] {
        check_range(&format!("{key}.{name}"), value, lo, hi, unit)?;
    }
    Ok(())
}

/// Which model a step solves for the tractor's heave and pitch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DynamicsModel {
    /// Tractor, linkage and implement as rigid bodies on damped tyre springs: the
    /// inertial forces of all six bodies enter the force and moment balance, integrated by
    /// BDF2 (see [`crate::dynamics`]); bounce and pitch oscillate, the pins carry the
    /// dynamic loads. The default.
    #[default]
    RigidBody,
    /// Every step a static equilibrium (the paper's model, kept for comparison and for runs
    /// that hold a plough far too deep with the quasi-static motion, where the dynamic solve
    /// fails a step now and then, see crate::dynamics).
    Static,
}

/// Pitch and bounce settings (`[dynamics]`). Inertias are about each body's own centre of
/// gravity; the links are uniform rods (m l^2 / 12 from their lengths [D]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DynamicsConfig {
    pub model: DynamicsModel,
    /// Tractor pitch inertia about its CG [kg m^2].
    pub tractor_pitch_inertia_kg_m2: f64,
    /// Implement pitch inertia about its own CG [kg m^2].
    pub plough_pitch_inertia_kg_m2: f64,
    /// Vertical damping of the front and rear axle's tyres together [N s/m] (rolling tyres;
    /// applied while the tyre is in contact, the tyre force never pulling).
    pub front_tyre_damping_n_s_per_m: f64,
    pub rear_tyre_damping_n_s_per_m: f64,
    /// Point of the cab where the vertical acceleration is reported, tractor frame [m].
    pub cab_point_m: Point2,
    /// Longest integration step [s]: a longer plant step is split into equal substeps.
    pub max_substep_s: f64,
    /// Damping of the plough's soil contacts (heel/sole on the furrow floor, gauge wheel on
    /// the surface) as a retardation time tau = c / k [s]: each contact's force is
    /// k pen + c pen' with c = tau k (Kelvin-Voigt), in dynamic steps only (the static solve
    /// has no velocities). \[E\] 0.02 s: soil under a loaded contact damps much more than a
    /// tyre on a hard road at about the same stiffness (Keen, EAEC 2001, dynamics.md s.4
    /// \[S\], no value); the default tyres' c / k is 4-5 ms, and 0.02 s is four times that.
    /// 0 leaves the contacts undamped.
    pub soil_contact_damping_time_s: f64,
}

impl Default for DynamicsConfig {
    fn default() -> Self {
        Self {
            model: DynamicsModel::RigidBody,
            tractor_pitch_inertia_kg_m2: 14_000.0,
            plough_pitch_inertia_kg_m2: 3_500.0,
            front_tyre_damping_n_s_per_m: 8_000.0,
            rear_tyre_damping_n_s_per_m: 8_000.0,
            cab_point_m: [0.5, 1.1],
            max_substep_s: 0.01,
            soil_contact_damping_time_s: 0.02,
        }
    }
}

impl DynamicsConfig {
    fn validate(&self, key: &str) -> Result<(), ConfigError> {
        for (name, v, hi) in [
            (
                "tractor_pitch_inertia_kg_m2",
                self.tractor_pitch_inertia_kg_m2,
                1e6,
            ),
            (
                "plough_pitch_inertia_kg_m2",
                self.plough_pitch_inertia_kg_m2,
                1e6,
            ),
        ] {
            check_range(&format!("{key}.{name}"), v, 1.0, hi, "kg m^2")?;
        }
        for (name, v) in [
            (
                "front_tyre_damping_n_s_per_m",
                self.front_tyre_damping_n_s_per_m,
            ),
            (
                "rear_tyre_damping_n_s_per_m",
                self.rear_tyre_damping_n_s_per_m,
            ),
        ] {
            check_range(&format!("{key}.{name}"), v, 0.0, 1e6, "N s/m")?;
        }
        check_point(&format!("{key}.cab_point_m"), self.cab_point_m, 10.0)?;
        check_range(
            &format!("{key}.soil_contact_damping_time_s"),
            self.soil_contact_damping_time_s,
            0.0,
            1.0,
            "s",
        )?;
        check_range(
            &format!("{key}.max_substep_s"),
            self.max_substep_s,
            1e-4,
            0.02,
            "s",
        )
    }
}

/// Numerical settings of the static solve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SolverConfig {
    /// Newton tolerance on every constraint residual [m] (equilibrium rows scaled to metres).
    pub tolerance_m: f64,
    /// Newton iterations per solve before giving up.
    pub max_newton_iterations: u32,
    /// Plough-force <-> pose fixed-point passes per step before giving up.
    pub max_coupling_iterations: u32,
    /// Coupling tolerance on the plough forces, relative to the total weight.
    pub force_tolerance_rel: f64,
    /// Whether horizontal forces (plough draught at the share tips, traction at the tire
    /// contacts) enter the moment balance. The paper assumes they act at one height and add
    /// no moment (`false`); the default `true` keeps their couple (draught at depth d below
    /// the traction line: H d), which is the exact planar statics and costs nothing.
    pub horizontal_forces_in_moment: bool,
    /// How the plough forces and the pose are coupled in a step (see [`Coupling`]).
    pub coupling: Coupling,
}

/// How a step couples the plough forces with the multibody pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Coupling {
    /// Newton on the coupled problem (default): the plough forces' derivatives with respect to
    /// the working depths enter the pose Jacobian (forces linearised about the current pose),
    /// the warm start is extrapolated from the last two steps; falls back to `fixed_point`
    /// when it does not converge.
    #[default]
    Newton,
    /// Plain fixed point: the forces are held during each pose solve and re-evaluated at the
    /// new pose until they stop changing (the reference method; slower on a moving surface).
    FixedPoint,
}

impl Default for SolverConfig {
    fn default() -> Self {
        Self {
            tolerance_m: 1e-10,
            max_newton_iterations: 30,
            max_coupling_iterations: 30,
            force_tolerance_rel: 1e-9,
            horizontal_forces_in_moment: true,
            coupling: Coupling::Newton,
        }
    }
}

impl SolverConfig {
    fn validate(&self, key: &str) -> Result<(), ConfigError> {
        check_range(
            &format!("{key}.tolerance_m"),
            self.tolerance_m,
            1e-14,
            1e-6,
            "m",
        )?;
        check_range(
            &format!("{key}.max_newton_iterations"),
            f64::from(self.max_newton_iterations),
            1.0,
            1000.0,
            "",
        )?;
        check_range(
            &format!("{key}.max_coupling_iterations"),
            f64::from(self.max_coupling_iterations),
            1.0,
            1000.0,
            "",
        )?;
        check_range(
            &format!("{key}.force_tolerance_rel"),
            self.force_tolerance_rel,
            1e-14,
            1e-3,
            "",
        )
    }
}
