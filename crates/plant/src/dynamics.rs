//! Pitch and bounce: the six bodies' inertia and the tyres' damping in the force and moment
//! balance of the multibody system (rows 16-17 of [`crate::multibody`]), integrated in time.
//!
//! # Model
//!
//! The tractor rides on its front and rear tyres, vertical springs k_j (`vertical_stiffness`)
//! with dampers c_j (`dynamics.*_tyre_damping`), the force F_j = max(0, k_j d_j + c_j d'_j)
//! while the tyre deflection d_j > 0 (a tyre never pulls; a lifted wheel carries nothing).
//! The linkage and the implement hang on the tractor through the constraints: for a given hitch
//! position (the lift's output, prescribed in the step) the system is one rigid body with two
//! degrees of freedom, heave and pitch, plus the prescribed hitch motion. Rows 16-17 become
//!
//! ```text
//! sum F_y(ext) - sum_b m_b a_y,b                                        = 0
//! sum M_P(ext) - sum_b [ (x_b - x_P) m_b a_y,b - y_b m_b a_x,b + I_b phi''_b ] = 0
//! ```
//!
//! with a_b the acceleration of body b's centre of gravity (x_b, y_b), I_b its pitch inertia
//! about it, and P = (x_tractor, 0) the point at ground level under the rear axle that moves
//! with the prescribed forward motion: the tyres' horizontal forces act at ground level and
//! add no moment about it. Horizontal accelerations are the tracked ones, relative to the
//! tractor's forward motion, plus, with the ground speed a state of its own ([`crate::vehicle`]),
//! the vehicle's acceleration of the last step at every body (explicit, one step late: the
//! speed changes slowly against the 1-3 Hz modes); tests/forces.rs
//! `hand_dynamics_of_a_recorded_run_close` rebuilds these accelerations from the reported
//! poses and ground speeds and closes the plough's balance with them. In work the soil reactions of the implement (share forces,
//! heel, gauge wheel) follow the pose as in the static model, so the soil stiffens and loads
//! the modes, and the soil contacts damp them: each heel on the furrow floor and the gauge
//! wheel on the surface is a unilateral spring-damper k pen + c pen' with c = tau k
//! (`dynamics.soil_contact_damping_time_s`, [E] 0.02 s; the same fade-in and smooth lift-off
//! as the tyres). Without it the tractor pitches in work at ~1.45 Hz with a damping ratio of
//! ~0.05 (the tyres' alone), which a draft loop with the pins in it drives into a limit cycle;
//! Crolla (1976) found that a plough in work damps ride vibration (dynamics.md s.4). The
//! share forces carry no velocity term (the share's path angle changes with the plough's
//! vertical velocity, v_z / v, which would act on the rake; not modelled). The load pins
//! carry the implement's inertial forces (its accelerations enter the
//! linkage's external forces, see [`crate::multibody::Multibody::reactions`]), so the draft
//! signal shows the bounce (Crolla 1976).
//!
//! With `actuator.hydraulic.implement_on_oil = false` the oil column is a static compliance:
//! the lift sees the quasi-static lifting torque (without inertial forces) and the hitch angle
//! is prescribed in the step. With it on (the default) the hitch angle is a degree of freedom of the same
//! Newton system: row 14 becomes the linkage's balance along its own motion with the oil's
//! force ([`crate::multibody::OilColumn`], [`crate::hydraulics::OilStep`]), so every inertial
//! force, the tractor's pitch and bounce included, loads the oil, and the oil's spring and
//! damper act between tractor and implement. Three coupled modes for the default plough raised
//! to 0.7 on the standing tractor: 1.05 Hz (pitch, damping 0.034), 2.08 Hz (bounce, 0.066)
//! and 9.4 Hz (the implement on the oil, 0.29), equal to the hand-derived 3-DOF eigenvalues
//! within 0.2 % (tests/dynamics.rs). The same BDF2 scheme integrates it; the oil volume is
//! backward Euler (below, "Integration"). The cost: 6.2 -> 8.1 us per step median on the
//! uniform field, 27.5 -> 43.6 us on the undulating field (km_bench, 2026-12-24). With the
//! hitch held by a position command on the undulating field (session 19, one sitting, medians
//! of 3): static 16.6 us (p99 46), oil compliance 29.3 us (p99 63), on the oil 47.1 us (p99
//! 94); criterion 18.7 / 42.7 / 64.4 us.
//!
//! `[dynamics] model = "rigid_body"` (the default) turns it on; `"static"` solves the static
//! equilibrium every step (the paper's model). Known limit, with the quasi-static motion (the
//! ground speed from the slip every step, `vehicle.motion = "quasi_static"`, the default with a
//! prescribed wheel speed): a plough held in position far too deep (commanded to 0.25 over the
//! 0.1 m undulating field at 9 km/h: 0.3-0.4 m deep, pins over 200 kN, the rear axle unloading
//! to near zero) makes the solve fail now and then near the traction limit in the troughs: the
//! coupling of pose, plough forces and ground speed converges slowly and its
//! `solver.max_coupling_iterations` run out. Session 10 counted 27 failed steps in 200 m at 10
//! ms; on 2026-12-23 it was 1 of 9 004, and with the dynamic motion (the ground speed a state:
//! the default with `drive = "engine"`) none of 9 174 (crates/plant/tests/vehicle.rs,
//! `over_the_undulating_field_*`). A failed step restarts the dynamics at rest and is
//! flagged. The static solve rides through it.
//!
//! At rest (all velocities and accelerations zero) the rows are the static ones: the dynamic
//! model's fixed point is the static solve, and `operating-point` stays it.
//!
//! # Integration
//!
//! Every tracked quantity z (per body the centre of gravity's x relative to the tractor, its
//! y, the body angle; per axle the tyre deflection; the cab point's height; per plough body
//! the heel's penetration of the floor, and the gauge wheel's) is integrated by
//! the two-step backward differentiation formula, applied twice:
//!
//! ```text
//! z'_{n+1}  = (c0 z_{n+1}  + c1 z_n  + c2 z_{n-1}) / h
//! z''_{n+1} = (c0 z'_{n+1} + c1 z'_n + c2 z'_{n-1}) / h
//! c0 = (1 + 2w)/(1 + w), c1 = -(1 + w), c2 = w^2/(1 + w), w = h / h_previous
//! ```
//!
//! so the inertial and damping terms are linear in the new pose and the step is one implicit
//! Newton solve of the same system as the static one (the terms add c0^2/h^2 m and c0/h c to
//! the Jacobian). Why BDF2:
//! - it is A-stable, so no step length is unstable for the linear modes (tyres, soil);
//! - it is L-stable: a kink in a prescribed motion (the first-order actuator's rate limit,
//!   a jump of a measured hitch input) gives an acceleration spike that dies out in a few
//!   steps. The average-acceleration Newmark scheme, also A-stable, keeps such a spike
//!   ringing +-forever (its amplification at infinite frequency is -1);
//! - its error on a mode of angular frequency w at step h is a frequency low by about
//!   (wh)^2/3 and an added damping ratio of about (wh)^3/4 (from the principal root of
//!   (3/2 - z) r^2 - 2r + 1/2 = 0, z = i w h; checked in the tests below): at the default
//!   10 ms and the 2.1 Hz bounce of the default tractor (wh = 0.13) 0.5 % and 0.0005, below
//!   the 2 % the free-decay test allows; a 6 Hz soil-stiffened mode in work loses 4 % of its
//!   frequency and gains 0.01 of damping at 10 ms.
//!   A longer plant step is split into substeps of at most `dynamics.max_substep_s`.
//!
//! A step ratio w above 2 (BDF2 is zero-stable only for w < 1 + sqrt 2) falls back to the
//! backward Euler coefficients (c0 = 1, c1 = -1, c2 = 0) for that step.

/// Tracked quantities: 3 per body (CG x relative to the tractor, CG y, angle), the front and
/// rear tyre deflection, the cab point's height, each plough body's heel penetration below
/// the furrow floor, the gauge wheel's penetration below the surface.
pub const NT: usize = 22 + crate::config::MAX_BODIES;
/// Index of axle j's tyre deflection in the tracked quantities.
pub const TYRE: usize = 18;
/// Index of the cab point's height.
pub const CAB: usize = 20;
/// Index of body i's heel penetration.
pub const HEEL: usize = 21;
/// Index of the gauge wheel's penetration.
pub const GAUGE: usize = HEEL + crate::config::MAX_BODIES;

/// The inertial and damping terms of one dynamic step, held during its solve: for a tracked
/// quantity z the velocity is v = kv z + bv and the acceleration a = kv v + ba.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DynamicTerms {
    /// c0 / h [1/s].
    pub kv: f64,
    /// Known parts of the velocities [unit/s] and accelerations [unit/s^2].
    pub bv: [f64; NT],
    pub ba: [f64; NT],
}

impl DynamicTerms {
    /// Velocity of quantity `i` at value `z`.
    #[inline]
    pub fn velocity(&self, i: usize, z: f64) -> f64 {
        self.kv * z + self.bv[i]
    }

    /// Acceleration of quantity `i` at value `z`.
    #[inline]
    pub fn acceleration(&self, i: usize, z: f64) -> f64 {
        self.kv * self.velocity(i, z) + self.ba[i]
    }

    /// d(acceleration)/dz = kv^2.
    #[inline]
    pub fn accel_per_value(&self) -> f64 {
        self.kv * self.kv
    }
}

/// The last two accepted values and velocities of every tracked quantity, and the last step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct History {
    z: [[f64; NT]; 2],
    v: [[f64; NT]; 2],
    a: [f64; NT],
    h_prev_s: Option<f64>,
}

impl History {
    /// At rest at `z` (velocities and accelerations zero, and so in the past).
    pub fn at_rest(z: [f64; NT]) -> Self {
        Self {
            z: [z; 2],
            v: [[0.0; NT]; 2],
            a: [0.0; NT],
            h_prev_s: None,
        }
    }

    /// BDF2 coefficients (c0, c1, c2) for a step of `h` after the last one.
    fn coefficients(&self, h: f64) -> (f64, f64, f64) {
        let w = match self.h_prev_s {
            // At rest the past is constant: any ratio is exact; take 1.
            None => 1.0,
            Some(hp) => h / hp,
        };
        if !(w.is_finite() && w > 0.0 && w <= 2.0) {
            return (1.0, -1.0, 0.0);
        }
        ((1.0 + 2.0 * w) / (1.0 + w), -(1.0 + w), w * w / (1.0 + w))
    }

    /// The terms of a step of `h` > 0 [s].
    pub fn terms(&self, h: f64) -> DynamicTerms {
        let (c0, c1, c2) = self.coefficients(h);
        let mut bv = [0.0; NT];
        let mut ba = [0.0; NT];
        for i in 0..NT {
            bv[i] = (c1 * self.z[0][i] + c2 * self.z[1][i]) / h;
            ba[i] = (c1 * self.v[0][i] + c2 * self.v[1][i]) / h;
        }
        DynamicTerms { kv: c0 / h, bv, ba }
    }

    /// Accepts the step of `h` [s] solved with `terms` and ending at `z`.
    pub fn advance(&mut self, terms: &DynamicTerms, h: f64, z: [f64; NT]) {
        let mut v = [0.0; NT];
        let mut a = [0.0; NT];
        for i in 0..NT {
            v[i] = terms.velocity(i, z[i]);
            a[i] = terms.kv * v[i] + terms.ba[i];
        }
        self.z = [z, self.z[0]];
        self.v = [v, self.v[0]];
        self.a = a;
        self.h_prev_s = Some(h);
    }

    /// Moves the history of the quantities in `range` by `after - before` (a jump of the
    /// prescribed motion): values shift, velocities and accelerations stay.
    pub fn shift(&mut self, range: std::ops::Range<usize>, before: &[f64; NT], after: &[f64; NT]) {
        for i in range {
            let d = after[i] - before[i];
            self.z[0][i] += d;
            self.z[1][i] += d;
        }
    }

    /// Last accepted value, velocity and acceleration of quantity `i`.
    pub fn value(&self, i: usize) -> f64 {
        self.z[0][i]
    }
    pub fn velocity(&self, i: usize) -> f64 {
        self.v[0][i]
    }
    pub fn acceleration(&self, i: usize) -> f64 {
        self.a[i]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// z'' = -w^2 z integrated by the scheme: frequency and decay of the discrete response
    /// against the stated error estimates.
    fn oscillator(w: f64, h: f64, steps: usize) -> Vec<f64> {
        let mut hist = History::at_rest([0.0; NT]);
        // Start displaced at rest.
        hist.z = [[1.0; NT]; 2];
        let mut out = Vec::new();
        for _ in 0..steps {
            let t = hist.terms(h);
            // a = kv (kv z + bv) + ba = -w^2 z  =>  z (kv^2 + w^2) = -(kv bv + ba).
            let z = -(t.kv * t.bv[0] + t.ba[0]) / (t.kv * t.kv + w * w);
            hist.advance(&t, h, [z; NT]);
            out.push(z);
        }
        out
    }

    #[test]
    fn the_scheme_keeps_a_2_hz_mode_within_the_stated_errors_at_10_ms() {
        let w = 2.0 * std::f64::consts::PI * 2.0;
        let h = 0.01;
        let z = oscillator(w, h, 2000);
        // Period from the upward zero crossings (linear interpolation).
        let mut crossings = Vec::new();
        for k in 1..z.len() {
            if z[k - 1] < 0.0 && z[k] >= 0.0 {
                crossings.push((k - 1) as f64 + z[k - 1] / (z[k - 1] - z[k]));
            }
        }
        let n = crossings.len() - 1;
        let period = (crossings[n] - crossings[0]) / n as f64 * h;
        let rel = (period * 2.0 - 1.0).abs();
        assert!(rel < (w * h).powi(2) / 3.0 * 1.5, "period error {rel}");
        // Decay per cycle against the damping-ratio estimate (w h)^3 / 4.
        let peak = |a: usize| z[a..a + 50].iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let decay = (peak(100) / peak(1100)).ln() / (1000.0 * h * 2.0);
        let zeta = decay / (2.0 * std::f64::consts::PI);
        assert!(
            zeta > 0.0 && zeta < (w * h).powi(3) / 4.0 * 2.0,
            "zeta {zeta}"
        );
    }

    #[test]
    fn a_kink_in_a_prescribed_motion_gives_a_spike_that_dies_out() {
        // z moves at 1 m/s from rest: the acceleration is one spike, then decays.
        let h = 0.01;
        let mut hist = History::at_rest([0.0; NT]);
        let mut accel = Vec::new();
        for k in 1..=20 {
            let t = hist.terms(h);
            hist.advance(&t, h, [k as f64 * h; NT]);
            accel.push(hist.acceleration(0));
        }
        assert!(accel[0] > 50.0);
        assert!(accel[19].abs() < 1e-6 * accel[0], "{accel:?}");
        assert!((hist.velocity(0) - 1.0).abs() < 1e-9);
    }
}
