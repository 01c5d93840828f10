//! Electro-hydraulic rear lift: proportional valve, pump, gravity lowering through an orifice,
//! single-acting lift cylinders with oil compliance (issue 14 item 1; dynamics.md s.3).
//!
//! # Model
//! Positions are fractions of the full stroke (0 lowered, 1 raised) as everywhere in the plant;
//! the cylinders act on the lift arms at the constant lever r (`hitch.lift_cylinder_lever_m`),
//! so the piston stroke is S = r (theta_lowered - theta_raised) and the hitch fraction is
//! x / S (x: piston extension from fully retracted).
//!
//! ```text
//!  command ──> [servo or valve cmd] u ──> dead time T_d ──> dead band ──> spool (1st order, tau)
//!                                                                             │ s in [-1, 1]
//!   s > 0: pump  Q = s Q_raise            (no flow into the cylinder once p >= p_relief)
//!   s < 0: drain Q = s Q_ref sqrt(p / p_ref)   (orifice: Q = Cd A sqrt(2 p / rho))
//!   p > p_relief: the relief valve opens with the override and passes oil out (the arm drops)
//!                                                                             │
//!   oil volume V0 (at zero pressure) += Q h / (1 - p / beta);   V_chamber = V0 (1 - p / beta);   x = (V_chamber - V_dead) / A
//! ```
//!
//! - **Load pressure.** The linkage is massless in this plant (each step is a static pose), so
//!   the cylinder pressure is the one that holds the lift arms: p = T / (n A r) with T the
//!   lifting torque the last static solve needed (`lift_arm_torque_nm`), clamped at 0 (the
//!   cylinders are single-acting: they cannot pull the arms down). The coupling is explicit:
//!   the pressure of step k moves the piston in step k + 1. It converges because the oil
//!   compliance moves the hitch by only ~1 % of the stroke over the whole pressure range.
//! - **Oil compliance** (bulk modulus beta with hose and cylinder dead volume): the chamber
//!   holds the oil volume V0 compressed by p / beta, so the hitch droops under load and
//!   springs back when it is unloaded. By default a static compliance; with
//!   `implement_on_oil` (dynamic plant) the hitch is a degree of freedom on it (below).
//! - **Raising** is pumped: flow s Q_raise into the cylinder (the pump's share for the lift
//!   at full spool opening), none once the load pressure reaches the relief pressure: the
//!   pump's flow goes over the relief valve, and a load above it pushes oil out through the
//!   relief valve, so the hitch settles where the load pressure equals the relief pressure.
//!   The lift capacity is therefore the relief pressure through the cylinder area and lever,
//!   [`crate::config::HitchConfig::lift_capacity_nm`].
//! - **Lowering** drains under the implement's weight through the lowering orifice,
//!   Q = Cd A_o sqrt(2 p / rho), written here with a reference point: Q = |s| Q_ref sqrt(p /
//!   p_ref) (Q_ref is the full-open flow at p_ref; Cd A_o sqrt(2 / rho) = Q_ref / sqrt(p_ref)).
//!   So lowering speed rises with the square root of the load, and an unloaded lift does not
//!   lower at all.
//! - **Position servo.** With a position command (the tractor's own hitch servo: what an
//!   ISOBUS implement or the bench's emulated ECU asks for), the spool demand is
//!   u = clamp(K (command - position), -1, 1), zero inside the servo's dead band. With a valve
//!   command (an ECU under test driving the valve itself) u is the command.
//! - **Valve.** The valve acts on u after the dead time T_d; a |u| below the valve's dead band
//!   gives no flow, above it the opening rises from 0 to 1 as |u| goes from the dead band to 1;
//!   the spool follows the opening with the first-order time constant tau.
//!
//! # Implement on the oil (`implement_on_oil`, on by default; the dynamic plant)
//! The hitch angle becomes a degree of freedom of the linkage's Newton system instead of a
//! position the lift prescribes: the oil's force on the pistons balances the linkage along its
//! own motion, every inertial force included ([`crate::multibody::OilColumn`]), so the
//! implement's own motion and the tractor's pitch and bounce both load the oil, and the oil's
//! spring and damper act between tractor and implement. Per step ([`OilStep`]):
//! - the spool moves over the step's substeps first, the servo reading the position at the
//!   step's start (the tractor's hitch servo samples once per plant step);
//! - for a piston extension y the pressure solves the step's oil balance with the flow at the
//!   step's end pressure (backward Euler, stable for the stiff orifice and relief valve at any
//!   step): p = beta (1 - (V_dead + n A y) / V0'), V0' = V0 + h Q(p) / (1 - p_n / beta), never
//!   below zero (single-acting: the oil cavitates rather than pull);
//! - the force on the pistons is n A p + c (Q / (n A) - y') with c = 2 zeta sqrt(k M), k the
//!   column's stiffness (n A)^2 beta (1 - p / beta) / V and M = J / r^2 the linkage's and
//!   implement's inertia about the lift shaft referred to the pistons, both at the step's
//!   start (`oil_column_damping_ratio`); the damper acts on the column's compression rate, so
//!   a steady raise or drop is not braked. Stiff end stops (100 k) beyond the stroke.
//! - The relief valve passes the pump's flow and then the load's over its override band,
//!   continuously: Q = (1 - o) (s+ Q_raise + s- Q_orifice) - o Q_orifice, o rising from 0 at
//!   the relief pressure to 1 at the override. So a pressure in the override band is the
//!   valve's characteristic, not an excess.
//! - Nothing holds the implement down: where its soil contacts lift a held plough (negative
//!   lifting torque) it floats up at zero pressure; the static compliance holds it down.
//!
//! What it gives (tests/dynamics.rs, tests/hydraulics.rs, 2026-12-24):
//! - the default plough raised to 0.7 on the standing tractor, valve closed: three coupled
//!   modes, 1.05 Hz (pitch, damping ratio 0.034), 2.08 Hz (bounce, 0.066) and 9.4 Hz (the
//!   implement on the oil, 0.29), equal to the eigenvalues of the hand-derived 3-DOF system
//!   within 0.2 % (damping within 2 %);
//! - the tractor's position servo settles at the default gain 30 and limit-cycles at 60 (at
//!   10 ms steps; at 2 ms 60 settles too: the servo's sampling is part of its loop);
//! - in transport over the rough track at 25 km/h the oil's spring and damper lower the
//!   pitch-rate RMS from 0.126 to 0.048 rad/s with the hitch held (transport battery), and the
//!   emulated ECU's ride control, tuned on the static compliance and acting through the servo,
//!   no longer improves on that (best tuned cost 1.67 against 1.56 without it);
//! - a plough beyond the lift's capacity (3.5 t, CG 2.5 m behind) swings about the point where
//!   the relief valve holds it, with the pressure in the valve's override band: a pendulum on
//!   the slope of its own lifting torque, coupled with the tractor's heave and pitch, damped
//!   only by the valve's pressure-flow slope. Period 2.34 s and damping ratio 0.021 against
//!   2.33 s and 0.022 from that 3-DOF relation (tests/hydraulics.rs); the static compliance
//!   stops there instead.
//!
//! Why the option is off by default: the ride control and the presets tuned on the static
//! compliance need re-tuning on it first (the note of issue 14).
//!
//! # Integration
//! Fixed substeps of at most `substep_s` inside every step (any step length `dt`, split into
//! n = ceil(dt / substep) equal substeps; at most [`MAX_SUBSTEPS`], longer steps take longer
//! substeps). The spool's first-order lag is integrated exactly (s += (u - s)(1 - e^(-h/tau))),
//! which is stable for every h; the oil volume integrates a flow that is bounded and does not
//! depend on V0 (the load pressure is held over the step), so forward Euler is exact for it and
//! has no stability bound (on the oil: backward Euler in the pressure, above). The dead time is a record of the demand u at each substep start; the
//! valve reads the newest demand issued at or before t - T_d. Nothing depends on wall time, so
//! repeats are bit-identical.

use crate::hitch_actuator::clamp01;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Most substeps per step; a longer step takes proportionally longer substeps.
pub const MAX_SUBSTEPS: usize = 100_000;

/// Parameters of the electro-hydraulic lift (`[actuator.hydraulic]`). Cylinder count, bore,
/// lever and relief pressure are the hitch's (`[hitch]`), shared with the lift capacity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HydraulicLiftParams {
    /// Hitch servo gain K [spool demand per stroke fraction of position error]: the tractor's
    /// own position loop. \[E\] 30: the valve opens fully at 3.3 % of stroke error, which gives
    /// the same small-signal time constant as the first-order actuator's 0.1 s at the 3 s
    /// full-raise rate (tau = 1 / (K Q_raise / (A S)) = 0.1 s). With `implement_on_oil` the
    /// loop is resonance-limited: at 10 ms steps 30 settles, 60 limit-cycles.
    pub servo_gain_per_fraction: f64,
    /// Dead band of the hitch servo [stroke fraction]: no valve demand for a smaller error.
    /// \[T\] 1 % (ECU dead band 1-2 %, plant-model.md), as the first-order actuator's.
    pub servo_deadband_fraction: f64,
    /// Valve dead time T_d [s]: from a demand to the spool starting to move (solenoid pilot).
    /// \[E\] 0.03 s (a design variable of active damping, IMECE2004; no value found).
    pub valve_dead_time_s: f64,
    /// Valve dead band [fraction of full demand]: the spool's overlap. \[E\] 0.05.
    pub valve_deadband: f64,
    /// Spool time constant tau [s] (first order). \[E\] 0.03 s.
    pub spool_time_constant_s: f64,
    /// Flow into the lift cylinders at full raise opening [m^3/s] (the pump's share for the
    /// lift). \[E\] 1.05e-3 m^3/s (63 l/min, of a 220 l/min load-sensing pump, dynamics.md s.3):
    /// with the default cylinders (2 x 105 mm, 0.18 m stroke: 3.14 l) a full raise takes
    /// 3 s, the manuals' "usually 3 s to raise" \[S\].
    pub raise_flow_m3_s: f64,
    /// Lowering flow at full opening at `lower_reference_pressure_pa` [m^3/s] (the orifice's
    /// rating). \[E\] chosen so that the default plough drops the full stroke in about 2 s,
    /// the manuals' advice (">= 2 s", dynamics.md s.3).
    pub lower_flow_at_reference_m3_s: f64,
    /// Reference pressure of the lowering orifice's rating [Pa]. 100 bar.
    pub lower_reference_pressure_pa: f64,
    /// Effective bulk modulus of oil, hoses and cylinder walls [Pa]. \[S\] mineral oil ~1.7 GPa
    /// (dynamics.md s.3); \[E\] 1.2 GPa with hose compliance and a little free air.
    pub oil_bulk_modulus_pa: f64,
    /// Oil volume of hoses and valve to the cylinders and the cylinders' dead volume [m^3].
    /// \[E\] 1 l.
    pub dead_volume_m3: f64,
    /// Longest substep [s]. 0.5 ms: a tenth of the spool's time constant and of the dead time.
    pub substep_s: f64,
    /// Pressure override of the relief valve [fraction of the relief pressure] at which it
    /// passes the full lowering flow (its pressure-flow characteristic, linear from the
    /// cracking pressure). \[E\] 5 % (no characteristic of a hitch relief valve found).
    pub relief_override_fraction: f64,
    /// The implement on the oil column (the dynamic plant): the hitch angle is a degree of
    /// freedom of the linkage's solve, balanced by the oil's force, so the implement moves on
    /// the oil spring against its own and the tractor's inertial forces ("Implement on the
    /// oil" below); the default. Off, and always in the static plant: the oil is a static
    /// compliance (the hitch droops with the load, no mode of its own).
    pub implement_on_oil: bool,
    /// Damping ratio of the implement-on-oil mode (valve leakage, seal friction, the oil's
    /// losses). \[E\] 0.15: valve-controlled cylinders are lightly damped, hydraulic damping
    /// ratios of 0.1-0.2 being the usual textbook range; no measured value for a hitch found.
    pub oil_column_damping_ratio: f64,
}

impl HydraulicLiftParams {
    /// Flow through the fully open lowering orifice at pressure `p_pa` >= 0 [m^3/s]:
    /// Q_ref sqrt(p / p_ref).
    pub fn orifice_flow_m3_s(&self, p_pa: f64) -> f64 {
        self.lower_flow_at_reference_m3_s * (p_pa / self.lower_reference_pressure_pa).sqrt()
    }
}

impl Default for HydraulicLiftParams {
    fn default() -> Self {
        Self {
            servo_gain_per_fraction: 30.0,
            servo_deadband_fraction: 0.01,
            valve_dead_time_s: 0.03,
            valve_deadband: 0.05,
            spool_time_constant_s: 0.03,
            raise_flow_m3_s: 1.05e-3,
            lower_flow_at_reference_m3_s: 2.2e-3,
            lower_reference_pressure_pa: 100.0e5,
            oil_bulk_modulus_pa: 1.2e9,
            dead_volume_m3: 1.0e-3,
            substep_s: 0.5e-3,
            relief_override_fraction: 0.05,
            implement_on_oil: true,
            oil_column_damping_ratio: 0.15,
        }
    }
}

/// Stiffness of the cylinders' end stops over the oil column's stiffness (the piston at the
/// end of its stroke meets steel, not oil). \[E\] numerical: stiff against the oil; no
/// measured stop stiffness used.
pub const END_STOP_STIFFNESS_PER_OIL: f64 = 100.0;

/// One step of the lift with the implement on the oil column solved together with the
/// linkage (the dynamic plant): the hitch angle is a degree of freedom of the linkage's
/// Newton system, balanced by the oil's force, so the tractor's pitch and bounce load the
/// oil as the implement's own motion does ([`crate::multibody`], row 14). Over the step the
/// spool's mean raise and lower openings are held (the spool moved in
/// [`HydraulicLift::begin_on_oil`]); the oil volume follows the flow at the step's end
/// pressure (backward Euler: the orifice and the relief valve, stiff at a 10 ms step, stay
/// stable), so for a piston extension y the pressure solves
///
/// ```text
/// p = max(0, beta (1 - (V_dead + n A y) / V0'(p))),   V0'(p) = V0 + h Q(p) / (1 - p_n / beta)
/// Q(p) = (1 - o(p)) (s+ Q_raise + s- Q_ref sqrt(p / p_ref)) - o(p) Q_ref sqrt(p / p_ref)
/// o(p) = clamp((p - p_relief) / (override p_relief), 0, 1)
/// ```
///
/// (Q falls with p, so the root is unique; the relief valve passes the pump's flow and then
/// the load's over its override band, continuously.)
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OilStep {
    pub dt_s: f64,
    /// Oil volume at zero pressure at the step's start [m^3].
    pub oil_volume_m3: f64,
    /// 1 / (1 - p_n / beta): flows at the cylinder's pressure to volumes at zero pressure.
    pub to_free: f64,
    /// Mean raise (>= 0) and lower (<= 0) spool openings over the step.
    pub spool_raise: f64,
    pub spool_lower: f64,
    /// The lift's parameters and cylinders.
    pub params: HydraulicLiftParams,
    pub cylinders: LiftCylinders,
    pub min_oil_volume_m3: f64,
    /// Damper on the column's compression rate, c = 2 zeta sqrt(k M) at the step's start
    /// [N s/m].
    pub damping_n_s_per_m: f64,
    /// End stops beyond the stroke [N/m].
    pub stop_stiffness_n_per_m: f64,
}

/// The oil's state for one piston extension in an [`OilStep`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OilPressure {
    pub pressure_pa: f64,
    /// dp / dy [Pa/m] (0 where the oil cavitates).
    pub dp_dy_pa_per_m: f64,
    /// Flow into the cylinders over the step [m^3/s] and its slope dQ/dp.
    pub flow_m3_s: f64,
    pub dq_dp_m3_s_per_pa: f64,
    pub relief_open: bool,
}

impl OilStep {
    /// Flow into the cylinders at pressure `p` and its derivative dQ/dp (module docs).
    fn flow(&self, p: f64) -> (f64, f64, bool) {
        let p = p.max(0.0);
        let orifice = self.params.orifice_flow_m3_s(p);
        let d_orifice = if p > 0.0 { 0.5 * orifice / p } else { 0.0 };
        let relief = self.cylinders.relief_pressure_pa;
        let band = self.params.relief_override_fraction.max(1e-6) * relief;
        let (open, d_open) = if p <= relief {
            (0.0, 0.0)
        } else if p >= relief + band {
            (1.0, 0.0)
        } else {
            ((p - relief) / band, 1.0 / band)
        };
        let through = self.spool_raise * self.params.raise_flow_m3_s + self.spool_lower * orifice;
        let d_through = self.spool_lower * d_orifice;
        let q = (1.0 - open) * through - open * orifice;
        let dq = -d_open * through + (1.0 - open) * d_through - d_open * orifice - open * d_orifice;
        (q, dq, open > 0.0)
    }

    /// Oil volume at zero pressure after the step with flow `q` [m^3].
    pub fn oil_volume_after(&self, q_m3_s: f64) -> f64 {
        (self.oil_volume_m3 + q_m3_s * self.dt_s * self.to_free).max(self.min_oil_volume_m3)
    }

    /// Pressure, its slope, the flow and the relief valve at piston extension `piston_m`.
    /// Newton on the scalar balance, bracketed (bisection where a step leaves the bracket).
    pub fn pressure(&self, piston_m: f64) -> OilPressure {
        let beta = self.params.oil_bulk_modulus_pa;
        let area = self.cylinders.area_m2;
        let chamber = self.params.dead_volume_m3 + area * piston_m;
        // F(p) = p - beta (1 - chamber / V0'(p)) rises with p (Q and V0' fall).
        let balance = |p: f64| {
            let (q, dq, open) = self.flow(p);
            let v = self.oil_volume_after(q);
            let clamped = v <= self.min_oil_volume_m3;
            let g = beta * (1.0 - chamber / v);
            let dg_dv = beta * chamber / (v * v);
            let dv_dp = if clamped {
                0.0
            } else {
                self.dt_s * self.to_free * dq
            };
            (p - g, 1.0 - dg_dv * dv_dp, q, dq, open)
        };
        let (f0, _, q0, _, open0) = balance(0.0);
        if !(f0.is_finite()) || f0 >= 0.0 {
            // Cavitation: the oil does not reach the chamber's volume at zero pressure.
            return OilPressure {
                pressure_pa: 0.0,
                dp_dy_pa_per_m: 0.0,
                flow_m3_s: if q0.is_finite() { q0 } else { 0.0 },
                dq_dp_m3_s_per_pa: 0.0,
                relief_open: open0,
            };
        }
        let (mut lo, mut hi) = (0.0, beta);
        let mut p = (-f0).min(beta * 0.5);
        let mut out = (p, 1.0, q0, 0.0, open0);
        for _ in 0..60 {
            let (f, df, q, dq, open) = balance(p);
            out = (p, df, q, dq, open);
            if !f.is_finite() {
                break;
            }
            if f > 0.0 {
                hi = p;
            } else {
                lo = p;
            }
            if f.abs() <= 1e-12 * (1.0 + p) || hi - lo <= 1e-12 * (1.0 + p) {
                break;
            }
            let next = p - f / df;
            p = if df > 0.0 && next > lo && next < hi {
                next
            } else {
                0.5 * (lo + hi)
            };
        }
        let (p, df, q, dq, open) = out;
        let v = self.oil_volume_after(q);
        // dp/dy from the balance: dF/dp dp + dF/dy dy = 0, dF/dy = beta n A / V0'.
        let dp_dy = -(beta * area / v) / df;
        OilPressure {
            pressure_pa: p,
            dp_dy_pa_per_m: if dp_dy.is_finite() { dp_dy } else { 0.0 },
            flow_m3_s: q,
            dq_dp_m3_s_per_pa: dq,
            relief_open: open,
        }
    }

    /// Force of the oil on the pistons, extending, at extension `piston_m` and speed
    /// `piston_mps` [N]: n A p, the damper c (Q / (n A) - y') and the end stops; with its
    /// derivatives with respect to y and y'.
    pub fn piston_force(&self, piston_m: f64, piston_mps: f64) -> (f64, f64, f64) {
        let o = self.pressure(piston_m);
        let c = self.damping_n_s_per_m;
        let area = self.cylinders.area_m2;
        let stroke = self.cylinders.stroke_m;
        let mut f = area * o.pressure_pa + c * (o.flow_m3_s / area - piston_mps);
        let mut df_dy = area * o.dp_dy_pa_per_m + c * o.dq_dp_m3_s_per_pa * o.dp_dy_pa_per_m / area;
        if piston_m < 0.0 {
            f += -self.stop_stiffness_n_per_m * piston_m;
            df_dy += -self.stop_stiffness_n_per_m;
        } else if piston_m > stroke {
            f += -self.stop_stiffness_n_per_m * (piston_m - stroke);
            df_dy += -self.stop_stiffness_n_per_m;
        }
        (f, df_dy, -c)
    }
}

/// The cylinder side of the lift, from the hitch configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiftCylinders {
    /// Total piston area n pi D^2 / 4 [m^2].
    pub area_m2: f64,
    /// Lever of the cylinders on the lift arms r [m].
    pub lever_m: f64,
    /// Piston stroke S over the hitch's full travel [m].
    pub stroke_m: f64,
    /// Relief pressure [Pa].
    pub relief_pressure_pa: f64,
}

impl LiftCylinders {
    /// From the hitch configuration: n cylinders of bore D acting at lever r over the lift
    /// arms' travel from `lowered` to `raised` [rad].
    pub fn new(
        count: u32,
        bore_m: f64,
        lever_m: f64,
        arm_travel_rad: f64,
        relief_pressure_pa: f64,
    ) -> Self {
        Self {
            area_m2: f64::from(count) * std::f64::consts::PI * bore_m * bore_m / 4.0,
            lever_m,
            stroke_m: lever_m * arm_travel_rad.abs(),
            relief_pressure_pa,
        }
    }

    /// Cylinder pressure that holds the lifting torque `lifting_torque_nm` [Pa] (0 for a
    /// torque that would need a pull: single-acting cylinders).
    pub fn load_pressure_pa(&self, lifting_torque_nm: f64) -> f64 {
        let p = lifting_torque_nm / (self.area_m2 * self.lever_m);
        if p.is_finite() { p.max(0.0) } else { 0.0 }
    }

    /// Swept volume of the full stroke A S [m^3].
    pub fn stroke_volume_m3(&self) -> f64 {
        self.area_m2 * self.stroke_m
    }
}

/// What the lift is asked to do in one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LiftDemand {
    /// A hitch position [stroke fraction] for the tractor's hitch servo.
    Position(f64),
    /// A valve command: signed flow fraction in [-1, 1] (+ raise, - lower).
    Valve(f64),
}

/// What one step of the lift reports besides the position.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LiftState {
    /// Hitch position [stroke fraction].
    pub position_fraction: f64,
    /// Cylinder pressure [Pa] (at the step's end).
    pub cylinder_pressure_pa: f64,
    /// Spool opening, signed [-1, 1] (+ raise, - lower).
    pub spool: f64,
    /// Flow into the cylinders, signed [m^3/s] (at the step's end).
    pub flow_m3_s: f64,
    /// The relief valve was open in this step (the load or the demand exceeded the lift's
    /// capacity).
    pub relief_open: bool,
}

/// The electro-hydraulic lift (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct HydraulicLift {
    params: HydraulicLiftParams,
    cylinders: LiftCylinders,
    /// Oil volume in the cylinder side at zero pressure [m^3].
    oil_volume_m3: f64,
    /// Pressure the piston position was last computed at [Pa].
    pressure_pa: f64,
    spool: f64,
    /// Time since start [s] (the dead time's clock).
    time_s: f64,
    /// Demands (issue time [s], u), oldest first; the front is the one in effect.
    demands: VecDeque<(f64, f64)>,
    last: LiftState,
    /// Piston extension [m] (the solved one on the oil; else the position's).
    piston_m: f64,
}

impl HydraulicLift {
    /// A lift at rest at `initial_position_fraction` (clamped to [0, 1]) with no load.
    pub fn new(
        params: HydraulicLiftParams,
        cylinders: LiftCylinders,
        initial_position_fraction: f64,
    ) -> Self {
        let mut lift = Self {
            params,
            cylinders,
            oil_volume_m3: 0.0,
            pressure_pa: 0.0,
            spool: 0.0,
            time_s: 0.0,
            demands: VecDeque::new(),
            last: LiftState::default(),
            piston_m: 0.0,
        };
        lift.set_position(clamp01(initial_position_fraction, 0.0), 0.0);
        lift
    }

    /// The parameters.
    pub fn params(&self) -> &HydraulicLiftParams {
        &self.params
    }

    /// The cylinders.
    pub fn cylinders(&self) -> &LiftCylinders {
        &self.cylinders
    }

    /// The state after the last step.
    pub fn state(&self) -> LiftState {
        self.last
    }

    /// Position [stroke fraction] of the piston for oil volume `v0` at pressure `p`.
    fn position_of(&self, v0: f64, p: f64) -> f64 {
        let chamber = v0 * (1.0 - p / self.params.oil_bulk_modulus_pa);
        (chamber - self.params.dead_volume_m3) / self.cylinders.stroke_volume_m3()
    }

    /// The oil volume at zero pressure that puts the piston at `fraction` under `p`.
    fn oil_volume_for(&self, fraction: f64, p: f64) -> f64 {
        (self.params.dead_volume_m3 + fraction * self.cylinders.stroke_volume_m3())
            / (1.0 - p / self.params.oil_bulk_modulus_pa)
    }

    fn set_position(&mut self, fraction: f64, p: f64) {
        self.pressure_pa = p;
        self.oil_volume_m3 = self.oil_volume_for(fraction, p);
        self.piston_m = fraction * self.cylinders.stroke_m;
        self.last = LiftState {
            position_fraction: fraction,
            cylinder_pressure_pa: p,
            spool: self.spool,
            flow_m3_s: 0.0,
            relief_open: false,
        };
    }

    /// Measured (bypass) mode: the ECU reports the actual position; the lift takes it as its
    /// state under the load pressure of `lifting_torque_nm`, closes the valve and returns it
    /// (clamped to [0, 1]; a non-finite value keeps the current position).
    pub fn set_measured(&mut self, measured_fraction: f64, lifting_torque_nm: f64) -> f64 {
        let fraction = clamp01(measured_fraction, self.last.position_fraction);
        let p = self
            .cylinders
            .load_pressure_pa(lifting_torque_nm)
            .min(self.cylinders.relief_pressure_pa);
        self.spool = 0.0;
        self.demands.clear();
        self.set_position(fraction, p);
        fraction
    }

    /// Valve opening for the demand u: zero inside the dead band, then 0 .. 1 over
    /// |u| in (dead band, 1].
    fn opening(&self, u: f64) -> f64 {
        let db = self.params.valve_deadband.clamp(0.0, 0.99);
        let a = u.abs().min(1.0);
        if a <= db {
            0.0
        } else {
            u.signum() * (a - db) / (1.0 - db)
        }
    }

    /// Spool demand of the hitch servo for `command` at `position`.
    fn servo_demand(&self, command: f64, position: f64) -> f64 {
        let e = command.clamp(0.0, 1.0) - position;
        if e.abs() <= self.params.servo_deadband_fraction.max(0.0) {
            0.0
        } else {
            (self.params.servo_gain_per_fraction * e).clamp(-1.0, 1.0)
        }
    }

    /// The valve demand u of `demand` with the hitch at `position` (None: a non-finite demand,
    /// the last one holds).
    fn demand_at(&self, demand: LiftDemand, position: f64) -> Option<f64> {
        match demand {
            LiftDemand::Position(c) if c.is_finite() => Some(self.servo_demand(c, position)),
            LiftDemand::Valve(u) if u.is_finite() => Some(u.clamp(-1.0, 1.0)),
            _ => None,
        }
    }

    /// The demand in effect at time `t` (issued at or before t - T_d; 0 before any).
    fn delayed_demand(&mut self, t: f64) -> f64 {
        let due = t - self.params.valve_dead_time_s.max(0.0);
        while self.demands.len() > 1 && self.demands[1].0 <= due {
            self.demands.pop_front();
        }
        match self.demands.front() {
            Some(&(issued, u)) if issued <= due => u,
            _ => 0.0,
        }
    }

    /// Flow into the cylinders [m^3/s] at spool `s` under pressure `p`, and whether the relief
    /// valve is open.
    fn flow(&self, s: f64, p: f64) -> (f64, bool) {
        let relief = self.cylinders.relief_pressure_pa;
        let orifice = self.params.orifice_flow_m3_s(p.max(0.0));
        if p > relief {
            // The load is above what the relief valve holds: it opens in proportion to the
            // override and passes oil out, the full lowering flow at the full override.
            let open = ((p - relief) / (self.params.relief_override_fraction * relief)).min(1.0);
            return (-open * orifice, true);
        }
        if s > 0.0 {
            if p >= relief {
                (0.0, true)
            } else {
                (s * self.params.raise_flow_m3_s, false)
            }
        } else {
            (s * orifice, false)
        }
    }

    /// `dt_s` split into n equal substeps of at most `h_max`: (n, their length, the spool's
    /// first-order step factor over one).
    fn substeps(&self, dt_s: f64) -> (usize, f64, f64) {
        let h_max = if self.params.substep_s > 0.0 {
            self.params.substep_s
        } else {
            dt_s
        };
        let n = ((dt_s / h_max).ceil() as usize).clamp(1, MAX_SUBSTEPS);
        let h = dt_s / n as f64;
        let lag = if self.params.spool_time_constant_s > 0.0 {
            1.0 - (-h / self.params.spool_time_constant_s).exp()
        } else {
            1.0
        };
        (n, h, lag)
    }

    /// One substep of the valve at time `t`: records the demand at `position`, moves the spool
    /// towards the opening of the demand issued one dead time ago.
    fn advance_spool(&mut self, demand: LiftDemand, t: f64, position: f64, lag: f64) {
        let u = self.demand_at(demand, position);
        if let Some(u) = u
            && self.demands.back().is_none_or(|&(_, last)| last != u)
        {
            self.demands.push_back((t, u));
        }
        let target = {
            let u = self.delayed_demand(t);
            self.opening(u)
        };
        self.spool += (target - self.spool) * lag;
        // A closing spool reaches exactly closed (then the lift can rest, in `step`).
        if target == 0.0 && self.spool.abs() < 1e-12 {
            self.spool = 0.0;
        }
    }

    /// Starts a step of `dt_s` with the implement on the oil solved with the linkage
    /// ([`OilStep`]): the spool moves over the step's substeps with the servo reading the
    /// position at the step's start (the tractor's hitch servo samples once per plant step);
    /// the oil volume is left for [`HydraulicLift::end_on_oil`] once the solve has found the
    /// piston's position. `inertia_kg_m2` (the linkage's and implement's about the lift
    /// shaft, at the last pose) sets the column's damper. None for a step the lift cannot
    /// take this way (no time step, a non-finite or non-positive inertia).
    pub fn begin_on_oil(
        &mut self,
        demand: LiftDemand,
        dt_s: f64,
        inertia_kg_m2: f64,
    ) -> Option<OilStep> {
        let r = self.cylinders.lever_m;
        let a = self.cylinders.area_m2;
        let mass = inertia_kg_m2 / (r * r);
        if !(dt_s > 0.0 && dt_s.is_finite() && mass.is_finite() && mass > 0.0) {
            return None;
        }
        let stroke = self.cylinders.stroke_m;
        let beta = self.params.oil_bulk_modulus_pa;
        let chamber = self.params.dead_volume_m3 + a * self.piston_m.clamp(0.0, stroke);
        // The column's stiffness at the step's start: (n A)^2 beta (1 - p / beta) / V.
        let k = a * a * beta * (1.0 - self.pressure_pa / beta).max(0.0) / chamber.max(1e-9);
        let (n, h, lag) = self.substeps(dt_s);
        let position = (self.piston_m / stroke).clamp(0.0, 1.0);
        let (mut raise, mut lower) = (0.0, 0.0);
        for i in 0..n {
            let t = self.time_s + i as f64 * h;
            self.advance_spool(demand, t, position, lag);
            raise += self.spool.max(0.0);
            lower += self.spool.min(0.0);
        }
        self.time_s += dt_s;
        let p = self.pressure_pa;
        Some(OilStep {
            dt_s,
            oil_volume_m3: self.oil_volume_m3,
            to_free: 1.0 / (1.0 - p / beta),
            spool_raise: raise / n as f64,
            spool_lower: lower / n as f64,
            params: self.params,
            cylinders: self.cylinders,
            min_oil_volume_m3: self.oil_volume_for(0.0, 0.0) * 0.5,
            damping_n_s_per_m: 2.0
                * self.params.oil_column_damping_ratio.max(0.0)
                * (k * mass).sqrt(),
            stop_stiffness_n_per_m: END_STOP_STIFFNESS_PER_OIL * k.max(1.0),
        })
    }

    /// Ends a step begun with [`HydraulicLift::begin_on_oil`] at the piston's solved
    /// extension `piston_m`: the oil volume the step's flow left, the pressure, and the state.
    /// Returns the hitch position (stroke fraction).
    pub fn end_on_oil(&mut self, step: &OilStep, piston_m: f64) -> f64 {
        if !piston_m.is_finite() {
            // Nothing solved: the oil keeps its volume and the piston its place.
            self.last.spool = self.spool;
            return self.last.position_fraction;
        }
        let o = step.pressure(piston_m);
        self.oil_volume_m3 = step.oil_volume_after(o.flow_m3_s);
        self.pressure_pa = o.pressure_pa;
        let stroke = self.cylinders.stroke_m;
        self.piston_m = piston_m.clamp(0.0, stroke);
        let position = (self.piston_m / stroke).clamp(0.0, 1.0);
        self.last = LiftState {
            position_fraction: position,
            cylinder_pressure_pa: o.pressure_pa,
            spool: self.spool,
            flow_m3_s: o.flow_m3_s,
            relief_open: o.relief_open,
        };
        position
    }

    /// Advance by `dt_s` with `demand` while the linkage needs `lifting_torque_nm` at the
    /// lift arms (from the last static solve) and return the new position. A non-finite
    /// demand holds the last one; `dt_s <= 0` (or not finite) does not move.
    pub fn step(&mut self, demand: LiftDemand, dt_s: f64, lifting_torque_nm: f64) -> f64 {
        if !(dt_s > 0.0 && dt_s.is_finite()) {
            return self.last.position_fraction;
        }
        let p = self.cylinders.load_pressure_pa(lifting_torque_nm);
        let (n, h, lag) = self.substeps(dt_s);
        // The cylinder never holds more than the relief pressure: the oil is compressed by
        // the smaller of the two.
        let p_cyl = p.min(self.cylinders.relief_pressure_pa);
        let v_min = self.oil_volume_for(0.0, p_cyl);
        let v_max = self.oil_volume_for(1.0, p_cyl);
        // Flows are volumes at the cylinder's pressure; the state counts oil at zero pressure.
        let to_free = 1.0 / (1.0 - p_cyl / self.params.oil_bulk_modulus_pa);
        let mut relief_open = false;
        let mut flow = 0.0;
        let mut position = self.position_of(self.oil_volume_m3, p_cyl).clamp(0.0, 1.0);
        // At rest (spool closed, no open demand in the dead-time record, the demand now zero,
        // the load within the relief pressure) nothing moves within the step: the position
        // changes only with the pressure, and the servo's demand stays zero. The substeps
        // would give the same state; they are skipped.
        let demand_now = self.demand_at(demand, position);
        let at_rest = self.spool == 0.0
            && p <= self.cylinders.relief_pressure_pa
            && demand_now.is_none_or(|u| u == 0.0)
            && self.demands.iter().all(|&(_, u)| u == 0.0);
        if at_rest {
            if self.demands.is_empty() && demand_now.is_some() {
                self.demands.push_back((self.time_s, 0.0));
            }
            self.time_s += dt_s;
            self.pressure_pa = p_cyl;
            self.last = LiftState {
                position_fraction: position,
                cylinder_pressure_pa: p_cyl,
                spool: 0.0,
                flow_m3_s: 0.0,
                relief_open: false,
            };
            self.piston_m = position * self.cylinders.stroke_m;
            return position;
        }
        for i in 0..n {
            let t = self.time_s + i as f64 * h;
            self.advance_spool(demand, t, position, lag);
            let (q, open) = self.flow(self.spool, p);
            relief_open |= open;
            flow = q;
            self.oil_volume_m3 = (self.oil_volume_m3 + q * h * to_free).clamp(v_min, v_max);
            position = self.position_of(self.oil_volume_m3, p_cyl).clamp(0.0, 1.0);
        }
        self.time_s += dt_s;
        self.pressure_pa = p_cyl;
        self.piston_m = position * self.cylinders.stroke_m;
        self.last = LiftState {
            position_fraction: position,
            cylinder_pressure_pa: p_cyl,
            spool: self.spool,
            flow_m3_s: flow,
            relief_open,
        };
        position
    }
}

#[cfg(test)]
mod tests;
