//! Scores of one run, one scalar cost, and hard violations (sans-IO).
//!
//! [`ScoreAcc`] takes one [`ScoreSample`] per plant step and [`ScoreAcc::finish`] gives the
//! [`Scores`]. Integrals use the rectangle rule like the run summary: each sample's values are
//! held for the time since the previous sample (`dt`, 0 for the first).
//!
//! **Scored window.** The run is scored from `settle_s` after the plough first touches the
//! soil (the first sample with `in_soil`) to the end, whatever happens after: a plough that
//! jumps out of the ground on a bump stays in the window (with depth 0 it counts as a large
//! depth error, as it should). The lowering at the start is not the controller's steady work.
//!
//! Formulas (sums over the scored samples unless noted; `T = sum dt`):
//! * `depth_rms_error_m = sqrt(sum (d - d_target)^2 dt / T)`, `d` the mean working depth;
//! * `depth_max_deviation_m = max |d - d_target|`;
//! * `depth_outside_band_s = sum dt` where `|d - d_target| > band * d_target`, and
//!   `depth_outside_band_longest_s` the longest run of consecutive such samples (sum of their dt);
//! * `slip_mean = sum s dt / T`, `slip_max = max s`, `slip_time_above_limit_s = sum dt` where
//!   `s > slip_limit` (the judge's limit from [`ScoreSettings`], not the controller's);
//! * `draft_mean_n = sum F dt / T`, `draft_std_n = sqrt(sum (F - draft_mean)^2 dt / T)` (West's
//!   weighted incremental algorithm, no cancellation);
//! * `energy_per_ha_j = (W_drawbar + W_slip) / A * 10 000`, `W_drawbar = sum F v_ground dt`,
//!   `W_slip = sum F (v_wheel - v_ground) dt` (the pull times the slip velocity, Zoz & Grisso
//!   2003), `A = working_width * sum v_ground dt` [m^2]: the tractive energy spent per hectare
//!   ploughed;
//! * `valve_activity = sum |u_k - u_{k-1}|` over consecutive scored samples: the total variation
//!   of the hitch command `u` [fraction of stroke] (how much the valve is driven);
//! * ride, over the whole run from `settle_s` after its first sample (in or out of the soil:
//!   transport is what ride control is for): `pitch_rate_rms_rad_s = sqrt(sum q^2 dt / T_r)`
//!   of the tractor's pitch rate q and `cab_acceleration_rms_mps2 = sqrt(sum a^2 dt / T_r)` of
//!   the cab's vertical acceleration a (both 0 with the static plant), `T_r = ride_scored_s`;
//! * over the whole run: `traction_limited_s = sum dt` of traction-limited samples,
//!   `ecu_faults` = number of ECU fault episodes (rising edges of `ecu_fault`: the plant had no
//!   ECU command for its timeout).
//! * engine (only with `[driveline] drive = "engine"`, i.e. when
//!   [`ScoreSettings::engine_reference_speed_rad_s`] is set; with a prescribed wheel speed
//!   they are absent, `None`, not a measured 0): the relative droop of the engine speed `n`
//!   below the governed no-load speed `n_nl` (the hand throttle), `droop = max(0, (n_nl - n) /
//!   n_nl)`, over the scored samples with the engine running: `engine_droop_mean = sum droop
//!   dt / T_e` (`T_e` the scored time with the engine running), `engine_droop_max = max droop` (the governor's own droop at full load is
//!   `1 - 1 / (1 + governor_droop)`, 9.1 % at the default 10 %);
//! * stall, over the whole run: `engine_stalls` (0 or 1: a stall is latched and ends the run
//!   with `on_stall = "end"`), `engine_stall_at_m` the distance it stalled at, and
//!   `stall_distance_lost_m = max(0, planned - stall distance)`
//!   ([`ScoreSettings::planned_distance_m`]): the field not ploughed. A stalled run ends
//!   early, so its other scores cover only the part before the stall; the lost distance is
//!   what makes it cost more than a good run, and the stall is a hard violation.
//!
//! Cost: `sum_i w_i * score_i` with the weights of [`ScoreWeights`] (a weight's unit is the
//! inverse of its score's, so each term is dimensionless). Hard violations
//! ([`Violation`]) are reported apart from the cost.

use serde::{Deserialize, Serialize};

/// One plant step as the scores see it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ScoreSample {
    /// Simulated time [s].
    pub t_s: f64,
    /// Mean working depth [m].
    pub depth_m: f64,
    /// Wheel slip (fraction).
    pub slip: f64,
    /// Draft: the implement's horizontal soil force (draught) [N]. From a plant step this is
    /// the implement draught (share forces, landside, heel and gauge-wheel friction), not the
    /// lower-link load-pin signal `draft_n` the controller sees: that one also carries the
    /// linkage's internal forces and is no measure of the work done.
    pub draft_n: f64,
    /// Ground speed [m/s].
    pub ground_speed_mps: f64,
    /// Driven-wheel circumferential speed [m/s].
    pub wheel_speed_mps: f64,
    /// Hitch command applied in the step [fraction of stroke].
    pub hitch_command: f64,
    /// The plough is in the soil.
    pub in_soil: bool,
    /// The driven wheels are at their traction limit.
    pub traction_limited: bool,
    /// The plant has no ECU command (ECU timeout).
    pub ecu_fault: bool,
    /// Tractor pitch rate [rad/s].
    pub pitch_rate_rad_s: f64,
    /// Vertical acceleration at the cab [m/s^2].
    pub cab_acceleration_mps2: f64,
    /// Engine speed [rad/s] (0 with a prescribed wheel speed).
    pub engine_speed_rad_s: f64,
    /// The engine has stalled (latched).
    pub engine_stalled: bool,
    /// Distance travelled [m].
    pub distance_m: f64,
}

impl ScoreSample {
    /// The sample of one plant-node step.
    pub fn of_step(out: &crate::node::StepOutput) -> Self {
        let o = &out.outputs;
        ScoreSample {
            t_s: out.t_s,
            depth_m: o.mean_depth_m,
            slip: o.slip,
            draft_n: o.implement_draught_n,
            ground_speed_mps: o.ground_speed_mps,
            wheel_speed_mps: o.wheel_speed_mps,
            hitch_command: out.hitch_command,
            in_soil: !o.flags.raised,
            traction_limited: o.flags.traction_limited,
            ecu_fault: out.ecu_timeout,
            pitch_rate_rad_s: o.tractor_pitch_rate_rad_s,
            cab_acceleration_mps2: o.cab_vertical_acceleration_mps2,
            engine_speed_rad_s: o.engine_speed_rad_s,
            engine_stalled: o.flags.engine_stalled,
            distance_m: o.distance_m,
        }
    }
}

/// What the scores compare against (the judge's settings, not the controller's).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScoreSettings {
    /// Target working depth [m].
    pub target_depth_m: f64,
    /// Working width of the implement [m] (bodies x furrow width).
    pub working_width_m: f64,
    /// Time after the plough first touches the soil before scoring starts [s].
    pub settle_s: f64,
    /// Slip limit of `slip_time_above_limit_s` (fraction).
    pub slip_limit: f64,
    /// Depth band half-width as a fraction of the target depth (0.1 = +-10 %).
    pub depth_band: f64,
    /// Hard violation: depth outside the band for longer than this without a break [s].
    pub depth_outside_band_max_s: f64,
    /// Hard violation: traction-limited for longer than this in total [s].
    pub traction_limited_max_s: f64,
    /// The engine's governed no-load speed, the reference of the droop [rad/s]: `Some` with
    /// `drive = "engine"` (the hand throttle), `None` with a prescribed wheel speed (no engine
    /// scores).
    pub engine_reference_speed_rad_s: Option<f64>,
    /// The distance the run is meant to plough [m] (the run's distance, else the field's
    /// length): what a stall leaves unploughed is measured against it.
    pub planned_distance_m: Option<f64>,
}

impl Default for ScoreSettings {
    fn default() -> Self {
        ScoreSettings {
            target_depth_m: 0.25,
            working_width_m: 2.0,
            settle_s: 5.0,
            slip_limit: 0.15,
            depth_band: 0.10,
            depth_outside_band_max_s: 3.0,
            traction_limited_max_s: 0.0,
            engine_reference_speed_rad_s: None,
            planned_distance_m: None,
        }
    }
}

/// The scores of one run (see the module documentation for each formula).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Scores {
    /// Scored time `T` [s].
    pub scored_s: f64,
    /// Distance travelled in the scored window [m].
    pub scored_distance_m: f64,
    /// RMS depth error [m].
    pub depth_rms_error_m: f64,
    /// Largest |depth - target| [m].
    pub depth_max_deviation_m: f64,
    /// Time outside the depth band [s].
    pub depth_outside_band_s: f64,
    /// Longest unbroken time outside the depth band [s].
    pub depth_outside_band_longest_s: f64,
    /// Mean slip.
    pub slip_mean: f64,
    /// Largest slip.
    pub slip_max: f64,
    /// Time with slip above the limit [s].
    pub slip_time_above_limit_s: f64,
    /// Mean draft [N].
    pub draft_mean_n: f64,
    /// Standard deviation of the draft [N].
    pub draft_std_n: f64,
    /// Tractive energy (drawbar + slip loss) per hectare [J/ha].
    pub energy_per_ha_j: f64,
    /// Total variation of the hitch command [fraction of stroke].
    pub valve_activity: f64,
    /// Time traction-limited, whole run [s].
    pub traction_limited_s: f64,
    /// ECU fault episodes, whole run.
    pub ecu_faults: u64,
    /// Time the ride scores cover [s].
    #[serde(default)]
    pub ride_scored_s: f64,
    /// RMS tractor pitch rate [rad/s].
    #[serde(default)]
    pub pitch_rate_rms_rad_s: f64,
    /// RMS vertical acceleration at the cab [m/s^2].
    #[serde(default)]
    pub cab_acceleration_rms_mps2: f64,
    /// Mean relative engine droop below the no-load speed (`None` without an engine or
    /// without a scored sample with the engine running).
    #[serde(default)]
    pub engine_droop_mean: Option<f64>,
    /// Largest relative engine droop (`None` as for the mean).
    #[serde(default)]
    pub engine_droop_max: Option<f64>,
    /// Engine stalls, whole run.
    #[serde(default)]
    pub engine_stalls: u64,
    /// Where the engine stalled [m] (`None`: no stall).
    #[serde(default)]
    pub engine_stall_at_m: Option<f64>,
    /// Planned distance not ploughed because of a stall [m].
    #[serde(default)]
    pub stall_distance_lost_m: f64,
}

/// Weights of the cost, one per score (unit: the inverse of the score's).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScoreWeights {
    /// Per m of RMS depth error.
    pub depth_rms_error_m: f64,
    /// Per m of largest depth deviation.
    pub depth_max_deviation_m: f64,
    /// Per unit of mean slip.
    pub slip_mean: f64,
    /// Per unit of largest slip.
    pub slip_max: f64,
    /// Per s above the slip limit.
    pub slip_time_above_limit_s: f64,
    /// Per N of draft standard deviation.
    pub draft_std_n: f64,
    /// Per J/ha.
    pub energy_per_ha_j: f64,
    /// Per unit of command total variation.
    pub valve_activity: f64,
    /// Per s traction-limited.
    pub traction_limited_s: f64,
    /// Per ECU fault episode.
    pub ecu_faults: f64,
    /// Per rad/s of RMS pitch rate.
    pub pitch_rate_rms_rad_s: f64,
    /// Per m/s^2 of RMS cab acceleration.
    pub cab_acceleration_rms_mps2: f64,
    /// Per unit of mean relative engine droop.
    pub engine_droop_mean: f64,
    /// Per unit of largest relative engine droop.
    pub engine_droop_max: f64,
    /// Per engine stall.
    pub engine_stalls: f64,
    /// Per m not ploughed after a stall.
    pub stall_distance_lost_m: f64,
}

impl Default for ScoreWeights {
    /// Each term about 1 at a value an engineer would call "clearly worth fixing": 1 cm RMS
    /// depth error, 5 cm peak deviation, 10 % mean slip, 10 s above the slip limit, 5 kN draft
    /// standard deviation, 100 MJ/ha, 10 strokes of valve travel, 1 s traction-limited, one ECU
    /// fault; slip_max is left at 0 (slip time and mean already cover it), and so are the ride
    /// scores (a ploughing score; a transport scenario weights them). Engine: 10 % mean droop
    /// (the governor's full-load droop held all along: lugging), 25 % largest droop (1730 of
    /// 2310 rpm, below the constant-power range), 50 m not ploughed; a stall counts 10: it
    /// stops the work (restart, back out of the furrow), and a run that stalls early must not
    /// score better than one that lifts through the patch (whose depth error it never meets:
    /// heavy-patch costs ~10 more in depth and draft terms when the hitch lifts through it).
    fn default() -> Self {
        ScoreWeights {
            depth_rms_error_m: 100.0,
            depth_max_deviation_m: 20.0,
            slip_mean: 10.0,
            slip_max: 0.0,
            slip_time_above_limit_s: 0.1,
            draft_std_n: 2e-4,
            energy_per_ha_j: 1e-8,
            valve_activity: 0.1,
            traction_limited_s: 1.0,
            ecu_faults: 1.0,
            pitch_rate_rms_rad_s: 0.0,
            cab_acceleration_rms_mps2: 0.0,
            engine_droop_mean: 10.0,
            engine_droop_max: 4.0,
            engine_stalls: 10.0,
            stall_distance_lost_m: 0.02,
        }
    }
}

impl ScoreWeights {
    /// `sum w_i * score_i` (an absent engine score adds nothing).
    pub fn cost(&self, s: &Scores) -> f64 {
        self.depth_rms_error_m * s.depth_rms_error_m
            + self.depth_max_deviation_m * s.depth_max_deviation_m
            + self.slip_mean * s.slip_mean
            + self.slip_max * s.slip_max
            + self.slip_time_above_limit_s * s.slip_time_above_limit_s
            + self.draft_std_n * s.draft_std_n
            + self.energy_per_ha_j * s.energy_per_ha_j
            + self.valve_activity * s.valve_activity
            + self.traction_limited_s * s.traction_limited_s
            + self.ecu_faults * s.ecu_faults as f64
            + self.pitch_rate_rms_rad_s * s.pitch_rate_rms_rad_s
            + self.cab_acceleration_rms_mps2 * s.cab_acceleration_rms_mps2
            + self.engine_droop_mean * s.engine_droop_mean.unwrap_or(0.0)
            + self.engine_droop_max * s.engine_droop_max.unwrap_or(0.0)
            + self.engine_stalls * s.engine_stalls as f64
            + self.stall_distance_lost_m * s.stall_distance_lost_m
    }

    /// Checks every weight is finite and >= 0.
    pub fn validate(&self) -> Result<(), String> {
        let all = [
            ("depth_rms_error_m", self.depth_rms_error_m),
            ("depth_max_deviation_m", self.depth_max_deviation_m),
            ("slip_mean", self.slip_mean),
            ("slip_max", self.slip_max),
            ("slip_time_above_limit_s", self.slip_time_above_limit_s),
            ("draft_std_n", self.draft_std_n),
            ("energy_per_ha_j", self.energy_per_ha_j),
            ("valve_activity", self.valve_activity),
            ("traction_limited_s", self.traction_limited_s),
            ("ecu_faults", self.ecu_faults),
            ("pitch_rate_rms_rad_s", self.pitch_rate_rms_rad_s),
            ("cab_acceleration_rms_mps2", self.cab_acceleration_rms_mps2),
            ("engine_droop_mean", self.engine_droop_mean),
            ("engine_droop_max", self.engine_droop_max),
            ("engine_stalls", self.engine_stalls),
            ("stall_distance_lost_m", self.stall_distance_lost_m),
        ];
        match all.iter().find(|(_, w)| !(w.is_finite() && *w >= 0.0)) {
            Some((k, w)) => Err(format!("weights.{k} = {w}: expected a finite value >= 0")),
            None => Ok(()),
        }
    }
}

/// A hard limit broken (reported apart from the cost).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Violation {
    /// `depth_outside_band`, `traction_limited` or `engine_stall`.
    pub rule: String,
    /// The measured value [s] (`engine_stall`: 0, any stall breaks the rule).
    pub value_s: f64,
    /// The limit [s] (`engine_stall`: 0).
    pub limit_s: f64,
    /// Where it happened [m] (`engine_stall`: the stall's distance; absent otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub at_m: Option<f64>,
}

impl ScoreSettings {
    /// The hard violations of `s`.
    pub fn violations(&self, s: &Scores) -> Vec<Violation> {
        let mut v = Vec::new();
        if s.depth_outside_band_longest_s > self.depth_outside_band_max_s {
            v.push(Violation {
                rule: "depth_outside_band".into(),
                value_s: s.depth_outside_band_longest_s,
                limit_s: self.depth_outside_band_max_s,
                at_m: None,
            });
        }
        if s.traction_limited_s > self.traction_limited_max_s {
            v.push(Violation {
                rule: "traction_limited".into(),
                value_s: s.traction_limited_s,
                limit_s: self.traction_limited_max_s,
                at_m: None,
            });
        }
        if s.engine_stalls > 0 {
            v.push(Violation {
                rule: "engine_stall".into(),
                value_s: 0.0,
                limit_s: 0.0,
                at_m: s.engine_stall_at_m,
            });
        }
        v
    }
}

/// The accumulator (one [`ScoreAcc::step`] per plant step).
#[derive(Debug, Clone)]
pub struct ScoreAcc {
    settings: ScoreSettings,
    last_t_s: Option<f64>,
    first_in_soil_t_s: Option<f64>,
    last_scored_command: Option<f64>,
    last_ecu_fault: bool,
    scored_s: f64,
    scored_distance_m: f64,
    depth_err_sq: f64,
    depth_max_dev: f64,
    outside_s: f64,
    outside_run_s: f64,
    outside_longest_s: f64,
    slip_sum: f64,
    slip_max: f64,
    slip_above_s: f64,
    draft_mean: f64,
    draft_m2: f64,
    energy_j: f64,
    valve: f64,
    traction_limited_s: f64,
    ecu_faults: u64,
    first_t_s: Option<f64>,
    ride_started: bool,
    ride_s: f64,
    pitch_rate_sq: f64,
    cab_acc_sq: f64,
    droop_samples: u64,
    droop_s: f64,
    droop_sum: f64,
    droop_max: f64,
    stall_at_m: Option<f64>,
}

impl ScoreAcc {
    /// An empty accumulator.
    pub fn new(settings: ScoreSettings) -> Self {
        ScoreAcc {
            settings,
            last_t_s: None,
            first_in_soil_t_s: None,
            last_scored_command: None,
            last_ecu_fault: false,
            scored_s: 0.0,
            scored_distance_m: 0.0,
            depth_err_sq: 0.0,
            depth_max_dev: 0.0,
            outside_s: 0.0,
            outside_run_s: 0.0,
            outside_longest_s: 0.0,
            slip_sum: 0.0,
            slip_max: 0.0,
            slip_above_s: 0.0,
            draft_mean: 0.0,
            draft_m2: 0.0,
            energy_j: 0.0,
            valve: 0.0,
            traction_limited_s: 0.0,
            ecu_faults: 0,
            first_t_s: None,
            ride_started: false,
            ride_s: 0.0,
            pitch_rate_sq: 0.0,
            cab_acc_sq: 0.0,
            droop_samples: 0,
            droop_s: 0.0,
            droop_sum: 0.0,
            droop_max: 0.0,
            stall_at_m: None,
        }
    }

    /// Accounts one sample.
    pub fn step(&mut self, x: &ScoreSample) {
        let dt = self.last_t_s.map_or(0.0, |t| (x.t_s - t).max(0.0));
        self.last_t_s = Some(x.t_s);
        if x.traction_limited {
            self.traction_limited_s += dt;
        }
        if x.ecu_fault && !self.last_ecu_fault {
            self.ecu_faults += 1;
        }
        self.last_ecu_fault = x.ecu_fault;
        if x.engine_stalled && self.stall_at_m.is_none() {
            self.stall_at_m = Some(x.distance_m);
        }
        let t_first = *self.first_t_s.get_or_insert(x.t_s);
        if x.t_s - t_first >= self.settings.settle_s {
            // The first sample of the ride window adds no time (like the scored window).
            let ride_dt = if self.ride_started { dt } else { 0.0 };
            self.ride_started = true;
            self.ride_s += ride_dt;
            self.pitch_rate_sq += x.pitch_rate_rad_s * x.pitch_rate_rad_s * ride_dt;
            self.cab_acc_sq += x.cab_acceleration_mps2 * x.cab_acceleration_mps2 * ride_dt;
        }
        if x.in_soil && self.first_in_soil_t_s.is_none() {
            self.first_in_soil_t_s = Some(x.t_s);
        }
        let Some(t0) = self.first_in_soil_t_s else {
            return;
        };
        if x.t_s - t0 < self.settings.settle_s {
            return;
        }
        // The first scored sample starts the window: no time before it counts.
        let dt = if self.last_scored_command.is_some() {
            dt
        } else {
            0.0
        };
        if let Some(u) = self.last_scored_command {
            self.valve += (x.hitch_command - u).abs();
        }
        self.last_scored_command = Some(x.hitch_command);
        let s = &self.settings;
        let e = x.depth_m - s.target_depth_m;
        self.depth_max_dev = self.depth_max_dev.max(e.abs());
        if e.abs() > s.depth_band * s.target_depth_m {
            self.outside_s += dt;
            self.outside_run_s += dt;
            self.outside_longest_s = self.outside_longest_s.max(self.outside_run_s);
        } else {
            self.outside_run_s = 0.0;
        }
        self.slip_max = self.slip_max.max(x.slip);
        if let Some(n_ref) = s.engine_reference_speed_rad_s
            && n_ref > 0.0
            && !x.engine_stalled
        {
            let droop = ((n_ref - x.engine_speed_rad_s) / n_ref).max(0.0);
            self.droop_samples += 1;
            self.droop_max = self.droop_max.max(droop);
            self.droop_sum += droop * dt;
            self.droop_s += dt;
        }
        if x.slip > s.slip_limit {
            self.slip_above_s += dt;
        }
        if dt > 0.0 {
            self.depth_err_sq += e * e * dt;
            self.slip_sum += x.slip * dt;
            self.energy_j += x.draft_n * x.wheel_speed_mps * dt;
            self.scored_distance_m += x.ground_speed_mps * dt;
            // West (1979): weighted incremental mean and sum of squared deviations.
            let total = self.scored_s + dt;
            let delta = x.draft_n - self.draft_mean;
            let r = delta * dt / total;
            self.draft_mean += r;
            self.draft_m2 += self.scored_s * delta * r;
            self.scored_s = total;
        }
    }

    /// The scores so far.
    pub fn finish(&self) -> Scores {
        let per_t = |x: f64| {
            if self.scored_s > 0.0 {
                x / self.scored_s
            } else {
                0.0
            }
        };
        let area_m2 = self.scored_distance_m * self.settings.working_width_m;
        let ride = |x: f64| {
            if self.ride_s > 0.0 {
                (x / self.ride_s).max(0.0).sqrt()
            } else {
                0.0
            }
        };
        Scores {
            scored_s: self.scored_s,
            scored_distance_m: self.scored_distance_m,
            depth_rms_error_m: per_t(self.depth_err_sq).sqrt(),
            depth_max_deviation_m: self.depth_max_dev,
            depth_outside_band_s: self.outside_s,
            depth_outside_band_longest_s: self.outside_longest_s,
            slip_mean: per_t(self.slip_sum),
            slip_max: self.slip_max,
            slip_time_above_limit_s: self.slip_above_s,
            draft_mean_n: if self.scored_s > 0.0 {
                self.draft_mean
            } else {
                0.0
            },
            draft_std_n: per_t(self.draft_m2).max(0.0).sqrt(),
            energy_per_ha_j: if area_m2 > 0.0 {
                self.energy_j / area_m2 * 10_000.0
            } else {
                0.0
            },
            valve_activity: self.valve,
            traction_limited_s: self.traction_limited_s,
            ecu_faults: self.ecu_faults,
            ride_scored_s: self.ride_s,
            pitch_rate_rms_rad_s: ride(self.pitch_rate_sq),
            cab_acceleration_rms_mps2: ride(self.cab_acc_sq),
            engine_droop_mean: (self.droop_s > 0.0).then(|| self.droop_sum / self.droop_s),
            engine_droop_max: (self.droop_samples > 0).then_some(self.droop_max),
            engine_stalls: u64::from(self.stall_at_m.is_some()),
            engine_stall_at_m: self.stall_at_m,
            stall_distance_lost_m: match (self.stall_at_m, self.settings.planned_distance_m) {
                (Some(at), Some(planned)) => (planned - at).max(0.0),
                _ => 0.0,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.01;

    fn settings() -> ScoreSettings {
        ScoreSettings {
            target_depth_m: 0.25,
            working_width_m: 2.0,
            settle_s: 0.0,
            slip_limit: 0.15,
            depth_band: 0.10,
            depth_outside_band_max_s: 3.0,
            traction_limited_max_s: 0.0,
            engine_reference_speed_rad_s: None,
            planned_distance_m: None,
        }
    }

    /// In work from t = 0, 100 Hz, `n` samples made by `f(k)`.
    fn run(s: ScoreSettings, n: usize, f: impl Fn(usize) -> ScoreSample) -> Scores {
        let mut acc = ScoreAcc::new(s);
        for k in 0..n {
            let mut x = f(k);
            x.t_s = k as f64 * DT;
            acc.step(&x);
        }
        acc.finish()
    }

    fn steady(depth_m: f64) -> ScoreSample {
        ScoreSample {
            depth_m,
            slip: 0.08,
            draft_n: 30_000.0,
            ground_speed_mps: 2.0,
            wheel_speed_mps: 2.5,
            hitch_command: 0.3,
            in_soil: true,
            ..Default::default()
        }
    }

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() <= tol, "{a} vs {b} (tol {tol})");
    }

    #[test]
    fn ride_scores_are_the_rms_of_pitch_rate_and_cab_acceleration_in_transport() {
        // Out of the soil all along (transport): 1 Hz pitch rate of amplitude 0.2 rad/s
        // (RMS 0.2 / sqrt 2 over whole periods), cab acceleration +-1.5 m/s^2 square wave
        // (RMS 1.5); the window opens settle_s = 5 s after the first sample.
        let s = ScoreSettings {
            settle_s: 5.0,
            ..settings()
        };
        let sc = run(s, 2501, |k| {
            let t = k as f64 * DT;
            ScoreSample {
                pitch_rate_rad_s: 0.2 * (2.0 * std::f64::consts::PI * t).sin(),
                cab_acceleration_mps2: if k % 2 == 0 { 1.5 } else { -1.5 },
                ..Default::default()
            }
        });
        close(sc.ride_scored_s, 20.0, 1e-9);
        close(sc.pitch_rate_rms_rad_s, 0.2 / 2f64.sqrt(), 1e-6);
        close(sc.cab_acceleration_rms_mps2, 1.5, 1e-9);
        // The ploughing scores never started.
        assert_eq!(sc.scored_s, 0.0);
        let w = ScoreWeights {
            cab_acceleration_rms_mps2: 2.0,
            ..ScoreWeights::default()
        };
        close(w.cost(&sc) - ScoreWeights::default().cost(&sc), 3.0, 1e-9);
    }

    #[test]
    fn a_constant_depth_offset_is_the_rms_and_the_max_deviation() {
        let s = run(settings(), 1001, |_| steady(0.27));
        close(s.scored_s, 10.0, 1e-9);
        close(s.depth_rms_error_m, 0.02, 1e-12);
        close(s.depth_max_deviation_m, 0.02, 1e-12);
        // 0.02 m is inside the +-0.025 m band.
        assert_eq!(s.depth_outside_band_s, 0.0);
    }

    #[test]
    fn a_square_wave_depth_error_has_its_rms_and_band_time() {
        // +-3 cm around the target, 1 s each: RMS 0.03, outside the band all the time.
        let s = run(settings(), 1001, |k| {
            steady(if (k / 100) % 2 == 0 { 0.28 } else { 0.22 })
        });
        close(s.depth_rms_error_m, 0.03, 1e-12);
        close(s.depth_outside_band_s, 10.0, 1e-9);
        close(s.depth_outside_band_longest_s, 10.0, 1e-9);
        let v = settings().violations(&s);
        assert_eq!(v.len(), 1);
        assert_eq!(v[0].rule, "depth_outside_band");
    }

    #[test]
    fn the_longest_excursion_is_the_longest_unbroken_one() {
        // Outside the band for 1 s, inside 1 s, outside 2 s (samples 300..500).
        let s = run(settings(), 601, |k| {
            let out = (100..200).contains(&k) || (300..500).contains(&k);
            steady(if out { 0.20 } else { 0.25 })
        });
        close(s.depth_outside_band_s, 3.0, 1e-9);
        close(s.depth_outside_band_longest_s, 2.0, 1e-9);
        assert!(settings().violations(&s).is_empty());
    }

    #[test]
    fn slip_mean_max_and_time_above_the_limit() {
        // Slip 0.1 for 6 s then 0.2 for 4 s: mean 0.14, max 0.2, 4 s above 0.15.
        let s = run(settings(), 1001, |k| {
            let mut x = steady(0.25);
            x.slip = if k <= 600 { 0.1 } else { 0.2 };
            x
        });
        close(s.slip_mean, 0.14, 1e-12);
        close(s.slip_max, 0.2, 0.0);
        close(s.slip_time_above_limit_s, 4.0, 1e-9);
    }

    #[test]
    fn draft_standard_deviation_of_a_two_level_draft() {
        // 20 kN and 40 kN half the time each: mean 30 kN, standard deviation 10 kN.
        let s = run(settings(), 1001, |k| {
            let mut x = steady(0.25);
            x.draft_n = if k % 2 == 0 { 20_000.0 } else { 40_000.0 };
            x
        });
        close(s.draft_mean_n, 30_000.0, 1e-6);
        close(s.draft_std_n, 10_000.0, 1e-6);
        // A constant draft has none.
        let c = run(settings(), 1001, |_| steady(0.25));
        close(c.draft_std_n, 0.0, 1e-6);
    }

    #[test]
    fn energy_per_hectare_is_pull_times_wheel_speed_over_area() {
        // 30 kN at a wheel speed of 2.5 m/s for 10 s = 750 kJ over 2.0 m/s * 10 s * 2 m =
        // 40 m^2: 187.5 MJ/ha.
        let s = run(settings(), 1001, |_| steady(0.25));
        close(s.scored_distance_m, 20.0, 1e-9);
        close(s.energy_per_ha_j, 750_000.0 / 40.0 * 10_000.0, 1e-3);
    }

    #[test]
    fn valve_activity_is_the_total_variation_of_the_command() {
        // A triangle between 0.3 and 0.4 and back, twice: 4 x 0.1.
        let s = run(settings(), 401, |k| {
            let mut x = steady(0.25);
            let phase = (k % 200) as f64 / 100.0;
            x.hitch_command = 0.3 + 0.1 * if phase <= 1.0 { phase } else { 2.0 - phase };
            x
        });
        close(s.valve_activity, 0.4, 1e-9);
    }

    #[test]
    fn traction_limited_time_and_ecu_fault_episodes_count_over_the_whole_run() {
        let s = run(settings(), 1001, |k| {
            let mut x = steady(0.25);
            x.traction_limited = (200..250).contains(&k);
            x.ecu_fault = (300..310).contains(&k) || (500..520).contains(&k);
            x
        });
        close(s.traction_limited_s, 0.5, 1e-9);
        assert_eq!(s.ecu_faults, 2);
        let v = settings().violations(&s);
        assert_eq!(v.len(), 1);
        assert_eq!(v[0].rule, "traction_limited");
        close(v[0].value_s, 0.5, 1e-9);
    }

    #[test]
    fn the_settle_time_after_entering_the_soil_is_not_scored() {
        // 2 s raised (not scored), in the soil at t = 2 s, 3 s settling at a wrong depth,
        // then 5 s at a 1 cm offset: only the last 5 s count.
        let mut st = settings();
        st.settle_s = 2.995; // t - 2 s >= settle_s first at t = 5 s (k = 500)
        let s = run(st, 1001, |k| {
            let mut x = steady(if k < 500 { 0.05 } else { 0.26 });
            x.in_soil = k >= 200;
            x
        });
        close(s.scored_s, 5.0, 1e-9);
        close(s.depth_rms_error_m, 0.01, 1e-12);
        close(s.depth_max_deviation_m, 0.01, 1e-12);
    }

    #[test]
    fn engine_droop_mean_and_max_from_a_hand_built_series() {
        // No-load 2310 rpm = 241.90 rad/s; 4 s at 2100 rpm (droop 210/2310 = 0.0909), 1 s at
        // 1617 rpm (0.3), then 5 s at 2310 (0): mean (4 x 0.0909 + 0.3) / 10 = 0.06636.
        let rpm = std::f64::consts::PI / 30.0;
        let st = ScoreSettings {
            engine_reference_speed_rad_s: Some(2310.0 * rpm),
            ..settings()
        };
        let s = run(st, 1001, |k| {
            let mut x = steady(0.25);
            x.engine_speed_rad_s = rpm
                * if k <= 400 {
                    2100.0
                } else if k <= 500 {
                    1617.0
                } else {
                    2310.0
                };
            x
        });
        let mean = (4.0 * 210.0 / 2310.0 + 0.3) / 10.0;
        close(s.engine_droop_mean.unwrap(), mean, 1e-9);
        close(s.engine_droop_max.unwrap(), 0.3, 1e-12);
        assert_eq!(s.engine_stalls, 0);
        assert!(settings().violations(&s).is_empty());
        // Weights 10 and 4: cost terms 10 x mean + 4 x 0.3.
        let w = ScoreWeights::default();
        let base = ScoreWeights {
            engine_droop_mean: 0.0,
            engine_droop_max: 0.0,
            ..w
        };
        close(w.cost(&s) - base.cost(&s), 10.0 * mean + 1.2, 1e-9);
        // An engine above its no-load speed (overrun) is no negative droop.
        let fast = run(st, 101, |_| {
            let mut x = steady(0.25);
            x.engine_speed_rad_s = 2400.0 * rpm;
            x
        });
        close(fast.engine_droop_max.unwrap(), 0.0, 0.0);
    }

    #[test]
    fn without_an_engine_the_engine_scores_are_absent() {
        // A prescribed wheel speed: engine speed 0 in every sample, no reference.
        let s = run(settings(), 1001, |_| steady(0.25));
        assert_eq!(s.engine_droop_mean, None);
        assert_eq!(s.engine_droop_max, None);
        assert_eq!(s.engine_stalls, 0);
        let w = ScoreWeights::default();
        let no_engine = ScoreWeights {
            engine_droop_mean: 0.0,
            engine_droop_max: 0.0,
            engine_stalls: 0.0,
            stall_distance_lost_m: 0.0,
            ..w
        };
        assert_eq!(w.cost(&s), no_engine.cost(&s));
    }

    #[test]
    fn a_stall_is_a_violation_and_costs_the_distance_not_ploughed() {
        // 2 m/s, stalls at k = 600 (t = 6 s, 12 m) of a planned 100 m: 88 m lost; the stalled
        // sample (engine speed 0) is no droop.
        let rpm = std::f64::consts::PI / 30.0;
        let st = ScoreSettings {
            engine_reference_speed_rad_s: Some(2310.0 * rpm),
            planned_distance_m: Some(100.0),
            ..settings()
        };
        let mut acc = ScoreAcc::new(st);
        for k in 0..=600 {
            let mut x = steady(0.25);
            x.t_s = k as f64 * DT;
            x.distance_m = 2.0 * x.t_s;
            x.engine_stalled = k == 600;
            x.engine_speed_rad_s = if k == 600 { 0.0 } else { 1155.0 * rpm };
            acc.step(&x);
        }
        let s = acc.finish();
        assert_eq!(s.engine_stalls, 1);
        close(s.engine_stall_at_m.unwrap(), 12.0, 1e-9);
        close(s.stall_distance_lost_m, 88.0, 1e-9);
        close(s.engine_droop_max.unwrap(), 0.5, 1e-12);
        let v = st.violations(&s);
        assert_eq!(v.len(), 1, "{v:?}");
        assert_eq!(v[0].rule, "engine_stall");
        close(v[0].at_m.unwrap(), 12.0, 1e-9);
        // One stall (10) plus 88 m x 0.02 in the cost.
        let w = ScoreWeights::default();
        let no_stall = ScoreWeights {
            engine_stalls: 0.0,
            stall_distance_lost_m: 0.0,
            ..w
        };
        close(w.cost(&s) - no_stall.cost(&s), 10.0 + 1.76, 1e-9);
    }

    #[test]
    fn the_cost_is_the_weighted_sum() {
        let s = Scores {
            depth_rms_error_m: 0.01,
            slip_mean: 0.1,
            draft_std_n: 5000.0,
            ecu_faults: 2,
            ..Default::default()
        };
        let w = ScoreWeights::default();
        close(w.cost(&s), 1.0 + 1.0 + 1.0 + 2.0, 1e-12);
        let mut bad = w;
        bad.slip_mean = -1.0;
        assert!(bad.validate().unwrap_err().contains("weights.slip_mean"));
    }
}
