//! The end-of-run summary, accumulated step by step (sans-IO).
//!
//! Integrals use the rectangle rule over the plant steps (each step's outputs held for its
//! `dt`). "In work" means the plough is in the soil (`!flags.raised`): depth, draft and their
//! errors are taken over in-work steps only, so the lowering at the start does not count.
//! Two forces are reported apart: the load-pin draft (`draft_*`, what the lower-link pins
//! read and the ECU controls on) and the implement draught (`implement_draught_*`, every
//! horizontal soil force on the plough: what the tractor pulls).
//! Energy: drawbar work `W = integral(F_draught * v_ground dt)`; slip loss
//! `W_slip = integral(F_draught * (v_wheel - v_ground) dt)` (the pull times the slip velocity:
//! the power the driven wheels spend on slip, Zoz & Grisso 2003 tractive efficiency terms),
//! with F_draught the implement draught.

use hitchbench_plant::plant::PlantOutputs;
use serde::Serialize;

/// Accumulator (call [`SummaryAcc::step`] once per plant step).
#[derive(Debug, Clone, Default)]
pub struct SummaryAcc {
    target_depth_m: f64,
    engine_speed_sum: f64,
    engine_speed_min_rad_s: Option<f64>,
    engine_work_j: f64,
    engine_stalled: bool,
    sim_time_s: f64,
    distance_m: f64,
    steps: u64,
    work_time_s: f64,
    depth_sum: f64,
    depth_err_sq_sum: f64,
    draft_sum: f64,
    draft_max_n: f64,
    draught_sum: f64,
    slip_sum: f64,
    slip_time_s: f64,
    slip_max: f64,
    traction_limited_s: f64,
    drawbar_work_j: f64,
    slip_loss_j: f64,
    pitch_rate_sq_sum: f64,
    cab_acc_sq_sum: f64,
    stepped_s: f64,
}

/// The summary of a run (`--json` prints it as one object).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RunSummary {
    /// Run name.
    pub name: String,
    /// Clock mode (`lockstep`, `realtime`).
    pub clock_mode: String,
    /// Interface (`mem`, `vcan0`).
    pub interface: String,
    /// Why the run ended.
    pub end_reason: String,
    /// Plant steps.
    pub steps: u64,
    /// Distance travelled [m].
    pub distance_m: f64,
    /// Simulated time [s].
    pub sim_time_s: f64,
    /// Wall time [s].
    pub wall_time_s: f64,
    /// Simulated over wall time.
    pub real_time_factor: f64,
    /// Time the plough was in the soil [s].
    pub in_work_time_s: f64,
    /// Target depth [m].
    pub target_depth_m: f64,
    /// Mean working depth in work [m].
    pub depth_mean_m: f64,
    /// RMS of (mean depth - target) in work [m].
    pub depth_rms_error_m: f64,
    /// Mean load-pin draft in work (both lower-link pins) [N].
    pub draft_mean_n: f64,
    /// Largest load-pin draft [N].
    pub draft_max_n: f64,
    /// Mean implement draught in work (horizontal soil forces on the plough) [N].
    pub implement_draught_mean_n: f64,
    /// Mean slip in work.
    pub slip_mean: f64,
    /// Largest slip.
    pub slip_max: f64,
    /// Time traction-limited (wheel spin) [s].
    pub traction_limited_s: f64,
    /// Drawbar work integral(implement draught * ground speed dt) [J].
    pub drawbar_work_j: f64,
    /// Slip loss integral(implement draught * (wheel - ground speed) dt) [J].
    pub slip_loss_j: f64,
    /// RMS tractor pitch rate over the run [rad/s] (0 with the static plant).
    pub pitch_rate_rms_rad_s: f64,
    /// RMS vertical acceleration at the cab over the run [m/s^2] (0 with the static plant).
    pub cab_acceleration_rms_mps2: f64,
    /// Engine (`drive = "engine"`; zeros with a prescribed wheel speed): mean engine speed
    /// over the run [rad/s], the lowest while running [rad/s], the engine's work [J] and
    /// whether it stalled.
    pub engine_speed_mean_rad_s: f64,
    pub engine_speed_min_rad_s: f64,
    pub engine_work_j: f64,
    pub engine_stalled: bool,
    /// ECU timeouts entered.
    pub ecu_timeouts: u64,
    /// Received frames the plant did not use, per kind (`unknown_id`, `foreign_source`,
    /// `own_message`, `short_frame`, `error_value` / `not_available` commands).
    pub invalid_frames: hitchbench_can::InvalidCounts,
    /// The same for the emulated ECU when it runs in this process (`null` otherwise).
    pub ecu_invalid_frames: Option<hitchbench_can::InvalidCounts>,
    /// Real-time loop overruns (0 in lockstep).
    pub overruns: u64,
    /// Records the recorder dropped.
    pub dropped_records: u64,
    /// Messages in the recording.
    pub recorded_messages: u64,
    /// The plant's bus: socket counters, failed sends, interface outages (all zero for the
    /// in-process run, which has no bus).
    pub bus: crate::bus_monitor::BusSummary,
    /// The recording.
    pub recording: String,
}

impl SummaryAcc {
    /// An empty accumulator with the target depth the depth error refers to.
    pub fn new(target_depth_m: f64) -> Self {
        SummaryAcc {
            target_depth_m,
            ..Default::default()
        }
    }

    /// Accounts one step at simulated time `t_s`; its length is the time since the previous
    /// step (0 for the first; longer after skipped real-time deadlines).
    pub fn step(&mut self, o: &PlantOutputs, t_s: f64) {
        let dt_s = if self.steps == 0 {
            0.0
        } else {
            (t_s - self.sim_time_s).max(0.0)
        };
        self.steps += 1;
        self.sim_time_s = t_s;
        self.distance_m = o.distance_m;
        if o.flags.traction_limited {
            self.traction_limited_s += dt_s;
        }
        let pull = o.implement_draught_n;
        self.drawbar_work_j += pull * o.ground_speed_mps * dt_s;
        self.slip_loss_j += pull * (o.wheel_speed_mps - o.ground_speed_mps) * dt_s;
        self.stepped_s += dt_s;
        self.pitch_rate_sq_sum += o.tractor_pitch_rate_rad_s.powi(2) * dt_s;
        self.cab_acc_sq_sum += o.cab_vertical_acceleration_mps2.powi(2) * dt_s;
        self.engine_speed_sum += o.engine_speed_rad_s * dt_s;
        self.engine_work_j += o.engine_power_w * dt_s;
        if o.engine_speed_rad_s > 0.0 && !o.flags.engine_stalled {
            self.engine_speed_min_rad_s = Some(
                self.engine_speed_min_rad_s
                    .map_or(o.engine_speed_rad_s, |m| m.min(o.engine_speed_rad_s)),
            );
        }
        self.engine_stalled |= o.flags.engine_stalled;
        self.draft_max_n = self.draft_max_n.max(o.draft_n);
        self.slip_max = self.slip_max.max(o.slip);
        if !o.flags.raised {
            self.work_time_s += dt_s;
            self.depth_sum += o.mean_depth_m * dt_s;
            let e = o.mean_depth_m - self.target_depth_m;
            self.depth_err_sq_sum += e * e * dt_s;
            self.draft_sum += o.draft_n * dt_s;
            self.draught_sum += o.implement_draught_n * dt_s;
            self.slip_sum += o.slip * dt_s;
            self.slip_time_s += dt_s;
        }
    }

    /// Simulated time so far [s].
    pub fn sim_time_s(&self) -> f64 {
        self.sim_time_s
    }

    /// Distance so far [m].
    pub fn distance_m(&self) -> f64 {
        self.distance_m
    }

    /// The summary (fields that need the run's context are filled by the caller).
    pub fn finish(&self, wall_time_s: f64) -> RunSummary {
        let per_work = |x: f64| {
            if self.work_time_s > 0.0 {
                x / self.work_time_s
            } else {
                0.0
            }
        };
        let per_run = |x: f64| {
            if self.stepped_s > 0.0 {
                (x / self.stepped_s).max(0.0)
            } else {
                0.0
            }
        };
        RunSummary {
            name: String::new(),
            clock_mode: String::new(),
            interface: String::new(),
            end_reason: String::new(),
            steps: self.steps,
            distance_m: self.distance_m,
            sim_time_s: self.sim_time_s,
            wall_time_s,
            real_time_factor: if wall_time_s > 0.0 {
                self.sim_time_s / wall_time_s
            } else {
                0.0
            },
            in_work_time_s: self.work_time_s,
            target_depth_m: self.target_depth_m,
            depth_mean_m: per_work(self.depth_sum),
            depth_rms_error_m: per_work(self.depth_err_sq_sum).sqrt(),
            draft_mean_n: per_work(self.draft_sum),
            draft_max_n: self.draft_max_n,
            implement_draught_mean_n: per_work(self.draught_sum),
            slip_mean: if self.slip_time_s > 0.0 {
                self.slip_sum / self.slip_time_s
            } else {
                0.0
            },
            slip_max: self.slip_max,
            traction_limited_s: self.traction_limited_s,
            drawbar_work_j: self.drawbar_work_j,
            slip_loss_j: self.slip_loss_j,
            pitch_rate_rms_rad_s: per_run(self.pitch_rate_sq_sum).sqrt(),
            cab_acceleration_rms_mps2: per_run(self.cab_acc_sq_sum).sqrt(),
            engine_speed_mean_rad_s: per_run(self.engine_speed_sum),
            engine_speed_min_rad_s: self.engine_speed_min_rad_s.unwrap_or(0.0),
            engine_work_j: self.engine_work_j,
            engine_stalled: self.engine_stalled,
            ecu_timeouts: 0,
            invalid_frames: hitchbench_can::InvalidCounts::default(),
            ecu_invalid_frames: None,
            overruns: 0,
            dropped_records: 0,
            recorded_messages: 0,
            bus: Default::default(),
            recording: String::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hitchbench_plant::config::PlantConfig;
    use hitchbench_plant::field::FieldProfile;
    use hitchbench_plant::plant::{HitchInput, Plant, PlantInputs, PlantOutputs};

    /// The outputs of one step of the default plant at a prescribed wheel speed (no engine),
    /// for the tests to overwrite.
    fn plant_outputs() -> PlantOutputs {
        let mut cfg = PlantConfig::from_toml_str(crate::config::DEFAULT_PLANT_TOML, "d").unwrap();
        cfg.driveline.drive = hitchbench_plant::driveline::Drive::PrescribedWheelSpeed;
        let field = FieldProfile::uniform(cfg.soil, 0.0, 100.0);
        let mut plant = Plant::new(cfg, field).unwrap();
        plant.step(
            &PlantInputs {
                hitch: HitchInput::Measured(0.3),
                wheel_angular_speed_rad_s: 2.0,
            },
            0.01,
        )
    }

    #[test]
    fn integrals_match_hand_computed_values_for_constant_outputs() {
        let mut o = plant_outputs();
        // Fixed, hand-picked numbers: 20 kN implement draught (25 kN on the pins), 2.0 m/s
        // wheel, 1.8 m/s ground, 0.2 m depth.
        o.implement_draught_n = 20_000.0;
        o.draft_n = 25_000.0;
        o.wheel_speed_mps = 2.0;
        o.ground_speed_mps = 1.8;
        o.slip = 0.1;
        o.mean_depth_m = 0.2;
        o.flags.raised = false;
        o.flags.traction_limited = false;
        let mut acc = SummaryAcc::new(0.25);
        for k in 0..=100 {
            acc.step(&o, f64::from(k) * 0.01);
        }
        let s = acc.finish(0.5);
        // 1 s: W = 20 kN * 1.8 m/s * 1 s = 36 kJ; slip loss = 20 kN * 0.2 m/s * 1 s = 4 kJ.
        assert!((s.drawbar_work_j - 36_000.0).abs() < 1e-6);
        assert!((s.slip_loss_j - 4_000.0).abs() < 1e-6);
        assert!((s.draft_mean_n - 25_000.0).abs() < 1e-6);
        assert!((s.implement_draught_mean_n - 20_000.0).abs() < 1e-6);
        assert!((s.depth_mean_m - 0.2).abs() < 1e-12);
        assert!((s.depth_rms_error_m - 0.05).abs() < 1e-12);
        assert!((s.real_time_factor - 2.0).abs() < 1e-9);
        assert_eq!(s.traction_limited_s, 0.0);
        // No engine with the prescribed wheel speed.
        assert_eq!(s.engine_work_j, 0.0);
        assert_eq!(s.engine_speed_min_rad_s, 0.0);
        assert!(!s.engine_stalled);
    }

    #[test]
    fn engine_integrals_and_the_lowest_running_speed() {
        let mut o = plant_outputs();
        let mut acc = SummaryAcc::new(0.25);
        // 1 s at 220 rad/s and 100 kW, then 1 s at 200 rad/s and 120 kW, then a stall.
        for k in 0..=200 {
            let fast = k <= 100;
            o.engine_speed_rad_s = if fast { 220.0 } else { 200.0 };
            o.engine_power_w = if fast { 100e3 } else { 120e3 };
            acc.step(&o, f64::from(k) * 0.01);
        }
        o.engine_speed_rad_s = 0.0;
        o.engine_power_w = 0.0;
        o.flags.engine_stalled = true;
        acc.step(&o, 2.01);
        let s = acc.finish(1.0);
        // Step k's values count over the interval ending at k: 1 s of 220 rad/s, 1 s of 200,
        // 0.01 s of 0; work 100 kJ + 120 kJ.
        assert!(
            (s.engine_work_j - 220e3).abs() < 1e-6,
            "{}",
            s.engine_work_j
        );
        assert!((s.engine_speed_mean_rad_s - 420.0 / 2.01).abs() < 1e-9);
        assert_eq!(s.engine_speed_min_rad_s, 200.0);
        assert!(s.engine_stalled);
    }
}
