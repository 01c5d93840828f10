//! Longitudinal motion of tractor and implement (`[vehicle]`): ground speed and tyre slip as
//! states, instead of the force equilibrium of every step (the paper's quasi-static slip).
//!
//! * **Quasi-static** (`motion = "quasi_static"`, the paper): in every step the driven tyres
//!   give exactly the pull; the slip is the inverted traction curve at that demand and the
//!   ground speed is `(1 - s) w r`. At the traction limit no equilibrium exists: slip 1,
//!   ground speed 0, and back on the next step (the chatter of a mud ramp).
//! * **Dynamic** (`motion = "dynamic"`): the states are the ground speed `v`, the slips
//!   `s_f`, `s_r` of the front and rear tyres and (with `drive = "engine"`) the rear-wheel
//!   speed `w`:
//!   - Mass: `m dv/dt = N_f(s_f) + N_r(s_r) - P - F_db - m g sin(alpha)`, `m` the whole mass
//!     of tractor, linkage and implement ([`crate::config::PlantConfig::total_mass_kg`]),
//!     `N_j` a driven axle's net traction (Brixius NTR times its load; 0 when not driven),
//!     `P` the pull demand of the step's solve (implement draught and the non-driven
//!     axles' rolling resistance, at the step's pose and speed), `F_db` an external drawbar
//!     load ([`crate::plant::Plant::set_drawbar_load_n`]), `alpha` the field surface's slope
//!     between the axles (uphill positive; with `grade = true`).
//!   - Tyre relaxation: the slip that makes the force lags the kinematic slip over the
//!     relaxation length `sigma`: `sigma ds_j/dt = u_j (1 - s_j) - v` (the longitudinal
//!     relaxation of Pacejka's tyre models, written on the wheel-speed basis of the tractor
//!     slip `s = 1 - v / u`, to which it relaxes with the time constant `sigma / u`), with the
//!     peripheral speeds `u_r = w r` and `u_f = (1 + lead) w r`: front-wheel assist drives
//!     the front tyres with a lead (`front_lead_ratio`, so that they pull rather than push
//!     when the rear slips). So slip at the traction limit grows over time instead of
//!     jumping to 1.
//!   - Wheel (engine drive, [`crate::driveline`]): `J dw/dt = eta i T_e(i w) - r (G_r(s_r) +
//!     (1 + lead) G_f(s_f))`, `G_j` the gross traction (Brixius GTR times the load; the front
//!     axle's torque reflected through its lead); with a prescribed wheel speed `w` is the
//!     input.
//!
//!   Integration: the linearly implicit trapezoid (a Rosenbrock step with gamma = 1/2:
//!   second order, A-stable) with the Jacobian in `v`, `s` and `w` (the demand `P` held over
//!   the step), so the fore-and-aft mode of mass on tyre (about 2 Hz, lightly damped at the
//!   default values) keeps its frequency and damping at 10 ms steps.
//!   The ground speed is held at or above 0 (no reverse: at standstill the implement's
//!   resistance only reacts). Slip below 0 (a wheel turning slower than the ground, e.g.
//!   after a stall) brakes on the point-symmetric extension of the Brixius curves
//!   ([`crate::tire::ntr`], an estimate: Brixius fitted tractive slip only).
//!
//! The reported slip is the rear tyres' (rear wheel speed against radar speed, as a hitch
//! ECU computes it). The quasi-static model has one common slip and no lead.
//!
//! With pitch and bounce (`[dynamics] model = "rigid_body"`) the solve also carries the
//! acceleration: the inertial force `-m_b a` at every body's CG (the last step's `a`,
//! explicit), balanced by the tyres' horizontal forces `P + m a`. So speeding up or slowing
//! down pitches the tractor (load transfer) and the links carry the implement's inertia to the
//! load pins. With the static solve the pose has no inertial forces.
//!
//! Not modelled: reverse driving.

use crate::config::{ConfigError, check_range};
use crate::tire::{BrixiusConstants, gtr, ntr};
use serde::{Deserialize, Serialize};

/// How the ground speed follows from the forces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Motion {
    /// Force equilibrium in every step (the paper; module docs).
    QuasiStatic,
    /// Mass, tyre relaxation and (engine drive) wheel inertia as states (module docs).
    Dynamic,
}

/// Longitudinal motion settings (`[vehicle]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleConfig {
    /// The motion model; unset: dynamic with `drive = "engine"`, quasi-static with a
    /// prescribed wheel speed (the paper's mode, whose results it reproduces).
    pub motion: Option<Motion>,
    /// Longitudinal relaxation length of the driven tyres on soil [m] (estimate, module
    /// docs).
    pub relaxation_length_m: f64,
    /// Whether the field surface's slope between the axles loads the tractor (dynamic
    /// motion only; the quasi-static model has no grade term).
    pub grade: bool,
    /// Front-wheel-assist lead: the front tyres' peripheral speed over the rear's, minus 1
    /// [-] (dynamic motion only).
    pub front_lead_ratio: f64,
}

impl Default for VehicleConfig {
    fn default() -> Self {
        Self {
            motion: None,
            // [E] No published value for large radial tractor tyres on soil was found; car
            // tyres relax over a fraction of their radius to a radius; 0.5 m is about 0.55 x
            // the default 710/70R42's rolling radius. Configurable.
            relaxation_length_m: 0.5,
            grade: true,
            // [E] Mechanical front-wheel drives lead by about 1-5 % (a common design range,
            // no source read here); 2 %.
            front_lead_ratio: 0.02,
        }
    }
}

impl VehicleConfig {
    pub(crate) fn validate(&self, key: &str) -> Result<(), ConfigError> {
        check_range(
            &format!("{key}.relaxation_length_m"),
            self.relaxation_length_m,
            0.01,
            5.0,
            "m",
        )?;
        check_range(
            &format!("{key}.front_lead_ratio"),
            self.front_lead_ratio,
            -0.1,
            0.2,
            "",
        )
    }

    /// The motion model in use for `drive` (module docs of [`VehicleConfig::motion`]).
    pub fn motion_for(&self, drive: crate::driveline::Drive) -> Motion {
        self.motion.unwrap_or(match drive {
            crate::driveline::Drive::Engine => Motion::Dynamic,
            crate::driveline::Drive::PrescribedWheelSpeed => Motion::QuasiStatic,
        })
    }
}

/// The driven tyres of one step: each driven axle's load and mobility number (one common
/// slip on all of them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrivenTyres {
    pub loads_n: [f64; 2],
    pub mobility_numbers: [f64; 2],
    pub driven: [bool; 2],
}

impl DrivenTyres {
    fn axle(&self, j: usize) -> Option<(f64, f64)> {
        (self.driven[j]
            && self.loads_n[j] > 0.0
            && self.mobility_numbers[j].is_finite()
            && self.mobility_numbers[j] > 0.0)
            .then_some((self.loads_n[j], self.mobility_numbers[j]))
    }

    /// Axle `j`'s net traction `N_j(s)` [N] and its slope dN_j/ds [N] (0 when not driven).
    pub fn net_n(&self, c: &BrixiusConstants, j: usize, s: f64) -> (f64, f64) {
        self.of(j, |bn, s| ntr(c, bn, s), s)
    }

    /// Axle `j`'s gross traction `G_j(s)` [N] and its slope dG_j/ds [N].
    pub fn gross_n(&self, c: &BrixiusConstants, j: usize, s: f64) -> (f64, f64) {
        self.of(j, |bn, s| gtr(c, bn, s), s)
    }

    fn of(&self, j: usize, ratio: impl Fn(f64, f64) -> f64, s: f64) -> (f64, f64) {
        // The slope by a central difference (the curves are smooth; |s| has a kink at 0 in
        // MRR's slip term, which the difference rounds over 2e-6).
        const H: f64 = 1e-6;
        match self.axle(j) {
            Some((w, bn)) => (
                w * ratio(bn, s),
                w * (ratio(bn, s + H) - ratio(bn, s - H)) / (2.0 * H),
            ),
            None => (0.0, 0.0),
        }
    }
}

/// The wheel's drive in a step: the engine's torque at the wheel shaft and its stiffness, or
/// a prescribed speed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WheelDrive {
    /// The wheel speed is given [rad/s].
    Prescribed(f64),
    /// The engine drives the wheel (module docs of [`crate::driveline`]).
    Engine {
        /// Present wheel speed [rad/s].
        wheel_rad_s: f64,
        /// `eta i T_e` at the present speed [N m].
        torque_nm: f64,
        /// `-d(eta i T_e)/dw >= 0` [N m s].
        stiffness_nm_s: f64,
        /// Reflected inertia at the wheel shaft [kg m^2].
        inertia_kg_m2: f64,
    },
}

/// What one step of the motion sees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionLoads {
    pub tyres: DrivenTyres,
    /// Pull demand `P` [N] (held over the step).
    pub pull_n: f64,
    /// External drawbar load [N].
    pub drawbar_n: f64,
    /// Surface slope between the axles, rise over run (uphill positive) [-].
    pub grade: f64,
    pub rolling_radius_m: f64,
    pub mass_kg: f64,
    pub relaxation_length_m: f64,
    /// Front-wheel-assist lead (front peripheral speed over the rear's, minus 1).
    pub front_lead_ratio: f64,
}

/// Ground speed and slip: the states of the dynamic motion.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VehicleState {
    /// Ground speed [m/s].
    pub ground_speed_mps: f64,
    /// The rear tyres' (relaxed) slip [-].
    pub slip: f64,
    /// The front tyres' (relaxed) slip [-].
    pub front_slip: f64,
}

impl VehicleState {
    /// Advances `dt_s` (module docs); returns the wheel speed at the end of the step [rad/s]
    /// (the prescribed one, or the engine-driven state).
    pub fn advance(
        &mut self,
        c: &BrixiusConstants,
        loads: &MotionLoads,
        wheel: WheelDrive,
        dt_s: f64,
    ) -> f64 {
        let w0 = match wheel {
            WheelDrive::Prescribed(w) => w,
            WheelDrive::Engine { wheel_rad_s, .. } => wheel_rad_s,
        };
        if dt_s.is_nan() || dt_s <= 0.0 || !loads.pull_n.is_finite() || !w0.is_finite() {
            return w0;
        }
        let r = loads.rolling_radius_m;
        let m = loads.mass_kg;
        let sigma = loads.relaxation_length_m;
        let lead = 1.0 + loads.front_lead_ratio;
        let t = &loads.tyres;
        let (v, sf, sr) = (self.ground_speed_mps, self.front_slip, self.slip);
        let (nf, dnf) = t.net_n(c, 0, sf);
        let (nr, dnr) = t.net_n(c, 1, sr);
        let sin_alpha = loads.grade / (1.0 + loads.grade * loads.grade).sqrt();
        let resist = loads.pull_n + loads.drawbar_n + m * crate::G_MPS2 * sin_alpha;
        let (uf, ur) = (lead * w0 * r, w0 * r);
        // (I - g A) d = h f in (v, s_f, s_r, w), A the Jacobian, g = h / 2: the linearly
        // implicit trapezoid (second order, A-stable). A prescribed wheel speed: w's row is
        // the identity with no change.
        let h = dt_s;
        let g = 0.5 * h;
        let mut a = nalgebra::Matrix4::<f64>::identity();
        let mut f = nalgebra::Vector4::new(
            (nf + nr - resist) / m,
            (uf * (1.0 - sf) - v) / sigma,
            (ur * (1.0 - sr) - v) / sigma,
            0.0,
        );
        a[(0, 1)] = -g * dnf / m;
        a[(0, 2)] = -g * dnr / m;
        a[(1, 0)] = g / sigma;
        a[(1, 1)] = 1.0 + g * uf / sigma;
        a[(2, 0)] = g / sigma;
        a[(2, 2)] = 1.0 + g * ur / sigma;
        if let WheelDrive::Engine {
            torque_nm,
            stiffness_nm_s,
            inertia_kg_m2: j,
            ..
        } = wheel
        {
            let (gf, dgf) = t.gross_n(c, 0, sf);
            let (gr, dgr) = t.gross_n(c, 1, sr);
            f[3] = (torque_nm - r * (gr + lead * gf)) / j;
            a[(1, 3)] = -g * lead * r * (1.0 - sf) / sigma;
            a[(2, 3)] = -g * r * (1.0 - sr) / sigma;
            a[(3, 1)] = g * r * lead * dgf / j;
            a[(3, 2)] = g * r * dgr / j;
            a[(3, 3)] = 1.0 + g * stiffness_nm_s / j;
        }
        let Some(d) = a.lu().solve(&(f * h)) else {
            return w0;
        };
        let (v1, sf1, sr1, w1) = (v + d[0], sf + d[1], sr + d[2], w0 + d[3]);
        if !(v1.is_finite() && sf1.is_finite() && sr1.is_finite() && w1.is_finite()) {
            return w0;
        }
        self.ground_speed_mps = v1.max(0.0);
        self.front_slip = sf1.clamp(-1.0, 1.0);
        self.slip = sr1.clamp(-1.0, 1.0);
        match wheel {
            WheelDrive::Prescribed(_) => w0,
            WheelDrive::Engine { .. } => w1.max(0.0),
        }
    }

    /// At rest, held (wheels and tractor): speed and slips 0.
    pub fn hold(&mut self) {
        self.ground_speed_mps = 0.0;
        self.front_slip = 0.0;
        self.slip = 0.0;
    }

    /// Gross traction of the driven tyres at the state, reflected to the rear wheel shaft
    /// `r (G_r + (1 + lead) G_f)` [N m].
    pub fn wheel_torque_nm(&self, c: &BrixiusConstants, loads: &MotionLoads) -> f64 {
        let t = &loads.tyres;
        loads.rolling_radius_m
            * (t.gross_n(c, 1, self.slip).0
                + (1.0 + loads.front_lead_ratio) * t.gross_n(c, 0, self.front_slip).0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tyres() -> DrivenTyres {
        DrivenTyres {
            loads_n: [40e3, 60e3],
            mobility_numbers: [40.0, 45.0],
            driven: [true, true],
        }
    }

    fn loads(pull_n: f64) -> MotionLoads {
        MotionLoads {
            tyres: tyres(),
            pull_n,
            drawbar_n: 0.0,
            grade: 0.0,
            rolling_radius_m: 0.9,
            mass_kg: 11_000.0,
            relaxation_length_m: 0.5,
            front_lead_ratio: 0.0,
        }
    }

    /// Both axles' net traction at one slip (no lead: the slips agree).
    fn net(c: &BrixiusConstants, s: f64) -> f64 {
        tyres().net_n(c, 0, s).0 + tyres().net_n(c, 1, s).0
    }

    #[test]
    fn at_a_steady_pull_it_settles_on_the_inverted_traction_curve() {
        let c = BrixiusConstants::default();
        let mut st = VehicleState::default();
        let w = 3.0;
        for _ in 0..20_000 {
            st.advance(&c, &loads(20e3), WheelDrive::Prescribed(w), 1e-3);
        }
        // N(s) = P and v = (1 - s) w r.
        let n = net(&c, st.slip);
        assert!((st.front_slip - st.slip).abs() < 1e-9);
        assert!((n - 20e3).abs() < 1.0, "N(s) = {n}");
        assert!((st.ground_speed_mps - (1.0 - st.slip) * w * 0.9).abs() < 1e-6);
        // The slip an independent bisection of the same curves gives.
        let (mut lo, mut hi) = (0.0, 1.0);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if net(&c, mid) < 20e3 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        assert!((st.slip - lo).abs() < 1e-6, "slip {} vs {lo}", st.slip);
    }

    #[test]
    fn above_the_traction_limit_the_tractor_slows_to_a_stop_at_full_slip() {
        let c = BrixiusConstants::default();
        let n_max = net(&c, 1.0);
        let mut st = VehicleState {
            ground_speed_mps: 2.0,
            slip: 0.1,
            front_slip: 0.1,
        };
        let w = 2.0 / (0.9 * 0.9);
        let mut last = st;
        for _ in 0..10_000 {
            st.advance(&c, &loads(n_max + 5e3), WheelDrive::Prescribed(w), 1e-3);
            assert!(st.ground_speed_mps <= last.ground_speed_mps + 1e-12);
            last = st;
        }
        assert_eq!(st.ground_speed_mps, 0.0);
        assert!(st.slip > 0.999, "slip {}", st.slip);
    }

    #[test]
    fn motion_follows_the_drive_unless_set() {
        use crate::driveline::Drive;
        let mut v = VehicleConfig::default();
        assert_eq!(v.motion_for(Drive::Engine), Motion::Dynamic);
        assert_eq!(
            v.motion_for(Drive::PrescribedWheelSpeed),
            Motion::QuasiStatic
        );
        v.motion = Some(Motion::Dynamic);
        assert_eq!(v.motion_for(Drive::PrescribedWheelSpeed), Motion::Dynamic);
    }
}
