//! Engine and driveline: the rear wheels' angular speed as an outcome of a governed diesel
//! engine, a gearbox and the reflected inertia (`[driveline]`, `drive = "engine"`), instead of
//! an input held by the run (`drive = "prescribed_wheel_speed"`, the paper's mode).
//!
//! Model (per plant step, after the plant's solve at the current wheel speed):
//! * **Full-load curve** `T_full(n)`: the configured table of (engine speed, torque), linear
//!   between points, held flat outside them.
//! * **Governor with droop** (an all-speed governor at a fixed lever): the hand throttle sets
//!   the no-load (high-idle) speed `n_nl`; the full-load governed speed is
//!   `n_fl = n_nl / (1 + droop)` (droop: the speed rise from full load to no load over the
//!   full-load speed, dynamics.md s.5). Between them the torque the governor allows falls on a
//!   straight line, `T_gov(n) = T_full(n_fl) (n_nl - n) / (n_nl - n_fl)`; the engine gives
//!   `T_e(n) = max(min(T_full(n), T_gov(n)), -T_m)`: above the no-load speed the fuel is cut
//!   and the wheels motor the engine against its friction and pumping torque `T_m`
//!   (`motoring_torque_nm`; below it the curve's values are net).
//! * **Gearbox**: overall ratio `i` (engine speed over rear-wheel speed) of the selected gear
//!   and a mechanical efficiency `eta`: wheel torque `eta i T_e`.
//! * **Inertia**: the engine's `J_e`, reflected to the rear wheel shaft as `J_e i^2`, plus the
//!   wheels' and axles' `J_w`: `J = J_e i^2 + J_w` (inertias of the gear trains neglected).
//! * **Motion**: `J dw/dt = eta i T_e(i w) - T_load`, with `T_load` the wheel torque of the
//!   tyres at the solved slip (gross traction times the rolling radius, see
//!   [`crate::plant::PlantOutputs::wheel_torque_nm`]) held over the step. Linearly implicit
//!   Euler in the engine's torque slope: `w' = w + dt (eta i T_e(i w) - T_load) / (J + dt k)`
//!   with `k = -eta i^2 dT_e/dn >= 0`, so the governor's stiff droop line (a time constant of
//!   about 0.1 s at the default values) is stable at any step.
//! * **Stall**: engine speed below `stall_speed_rpm` stalls the engine (latched): it stops,
//!   or with `on_stall = "idle"` the operator declutches and it idles at `idle_speed_rpm`; the
//!   wheels get no torque either way and stop with the tractor (the wheel speed is set to 0).
//!
//! * **CVT** (`transmission = "cvt"`, `[driveline.cvt]`): the overall ratio `i` is a state.
//!   It holds the operator's wheel speed `u*` (`target_wheel_speed_mps`): the ratio that
//!   gives it at the present engine speed, `i_v = w_e r / u*`. Engine load control keeps the
//!   engine at or above `w_lim = w_nl (1 - engine_load_control)` (how far the revs may fall
//!   before the ratio drops, dynamics.md s.5):
//!   - below the limit the target is `max(i_v, i w_lim / w_e)` (the ratio that puts the
//!     engine back on `w_lim` at the present wheel speed): the wheels slow, the engine keeps
//!     its revs;
//!   - speeding up (`i_v < i`) the target is `i + lambda (i_v - i)`, `lambda = min(1,
//!     (w_e - w_lim) / (b w_nl))` with the band `b` (`load_control_band`): the full way with
//!     the engine a band above the limit, holding at the limit (continuous at `w_lim`; in a
//!     load-limited steady state the engine sits on `w_lim`);
//!   - otherwise (slowing down) `i_v`.
//!
//!   The ratio follows the target in first order (`ratio_time_constant_s`), at most
//!   `ratio_rate_per_s` of itself per second, within `[ratio_min, ratio_max]`. A changing
//!   ratio spins the engine up or down through the wheels: `J dw/dt` gains `-J_e i w di/dt`
//!   (rigid coupling, momentum kept). A set speed of 0 is the CVT's active standstill: the
//!   wheels are held at rest and the engine runs unloaded at its set speed. A run starts at
//!   `ratio_max` (standstill without a clutch: the control takes the tractor up to the set
//!   speed). With a powershift the ratio is the gear's, and the run starts with the clutch
//!   engaged in gear.
//!
//! Not modelled (yet): gear shifts during a run, fuel consumption (the engine power is the
//! output).

use crate::config::{ConfigError, check_range};
use crate::vehicle::WheelDrive;
use serde::{Deserialize, Serialize};

/// rad/s per rpm.
pub const RAD_S_PER_RPM: f64 = std::f64::consts::PI / 30.0;

/// Where the rear wheels' angular speed comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Drive {
    /// The run prescribes the wheel speed (the paper's mode): an input of every step.
    PrescribedWheelSpeed,
    /// The engine through the gearbox: the wheel speed is a state (module docs).
    #[default]
    Engine,
}

/// What a stalled engine does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OnStall {
    /// The engine stops; the run service ends the run with a `stall` event.
    #[default]
    End,
    /// The operator declutches: the engine idles at `idle_speed_rpm`, the tractor stops, the
    /// run goes on.
    Idle,
}

/// The gearbox.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Transmission {
    /// The selected gear of `gear_ratios`.
    Powershift,
    /// A continuously variable ratio with engine load control (module docs).
    #[default]
    Cvt,
}

/// CVT settings (`[driveline.cvt]`, with `transmission = "cvt"`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CvtConfig {
    /// The wheel speed the operator sets [m/s] (peripheral, rear wheels); 0 is the CVT's
    /// active standstill (the wheels held, the engine unloaded at its set speed).
    pub target_wheel_speed_mps: f64,
    /// How far the engine speed may fall below the no-load set point before the ratio drops
    /// (engine load control) [-].
    pub engine_load_control: f64,
    /// Overall ratio range (engine speed / rear-wheel speed) [-].
    pub ratio_min: f64,
    pub ratio_max: f64,
    /// Engine load control's band above the limit, over the no-load set speed [-]: with the
    /// engine this far above the limit the ratio goes the full way towards the set speed,
    /// at the limit it holds (module docs).
    pub load_control_band: f64,
    /// Fastest ratio change, relative to the ratio [1/s].
    pub ratio_rate_per_s: f64,
    /// Time constant of the ratio control towards its target [s].
    pub ratio_time_constant_s: f64,
}

impl Default for CvtConfig {
    fn default() -> Self {
        Self {
            target_wheel_speed_mps: 2.5,
            // [E] The load-control setting is the operator's (dynamics.md s.5: how far revs
            // may fall); 10 %.
            engine_load_control: 0.10,
            // [E] 2 % of the set speed (~46 rpm at full throttle): a proportional band.
            load_control_band: 0.02,
            // [E] 0 .. 50 km/h at 2100 rpm on the 0.90 m radius: the lowest field gear's
            // ratio of the powershift table down to a road ratio.
            ratio_min: 14.0,
            ratio_max: 500.0,
            // [E] A ratio change of at most 50 % per second, towards the target with 1 s.
            ratio_rate_per_s: 0.5,
            ratio_time_constant_s: 1.0,
        }
    }
}

/// Engine and driveline settings (`[driveline]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DrivelineConfig {
    pub drive: Drive,
    /// Full-load curve: (engine speed [rpm], net torque [N m]) at increasing speeds.
    pub full_load_torque_nm: Vec<[f64; 2]>,
    /// Governor droop: speed rise from full load to no load over the full-load speed [-].
    pub governor_droop: f64,
    /// Hand throttle: the no-load (high-idle) speed the governor holds [rpm].
    pub engine_speed_setpoint_rpm: f64,
    /// Low idle: the speed a declutched engine idles at after a stall (`on_stall = "idle"`)
    /// [rpm].
    pub idle_speed_rpm: f64,
    /// Below this engine speed the engine stalls [rpm].
    pub stall_speed_rpm: f64,
    pub on_stall: OnStall,
    /// Engine (flywheel, crank train) moment of inertia [kg m^2].
    pub engine_inertia_kg_m2: f64,
    /// Wheels, tyres and axles, all driven wheels reflected to the rear wheel shaft [kg m^2].
    pub wheel_inertia_kg_m2: f64,
    /// Overall ratios (engine speed / rear-wheel speed) of the gears, any order.
    pub gear_ratios: Vec<f64>,
    /// The gear in use: 1-based index into `gear_ratios`.
    pub gear: usize,
    /// Mechanical efficiency of the driveline, engine to wheels [-].
    pub efficiency: f64,
    /// Friction and pumping torque of the engine when the wheels drive it (fuel cut) [N m].
    pub motoring_torque_nm: f64,
    pub transmission: Transmission,
    pub cvt: CvtConfig,
}

impl Default for DrivelineConfig {
    /// A 150 kW class tractor (bench-configs/default.toml documents the sources).
    fn default() -> Self {
        Self {
            drive: Drive::Engine,
            full_load_torque_nm: vec![
                [800.0, 650.0],
                [1000.0, 800.0],
                [1300.0, 921.0],
                [1660.0, 863.0],
                [2100.0, 682.0],
            ],
            governor_droop: 0.10,
            engine_speed_setpoint_rpm: 2310.0,
            idle_speed_rpm: 800.0,
            stall_speed_rpm: 700.0,
            on_stall: OnStall::End,
            engine_inertia_kg_m2: 3.0,
            wheel_inertia_kg_m2: 600.0,
            gear_ratios: vec![
                178.1, 158.3, 142.5, 127.2, 113.1, 101.8, 91.3, 81.9, 73.4, 66.0, 59.4, 52.8,
            ],
            gear: 8,
            efficiency: 0.88,
            motoring_torque_nm: 80.0,
            transmission: Transmission::Cvt,
            cvt: CvtConfig::default(),
        }
    }
}

impl DrivelineConfig {
    pub(crate) fn validate(&self, key: &str) -> Result<(), ConfigError> {
        let t = &self.full_load_torque_nm;
        if t.len() < 2 {
            return Err(ConfigError::Invalid {
                key: format!("{key}.full_load_torque_nm"),
                message: format!(
                    "expected at least 2 [rpm, N m] points, got {}: the full-load curve",
                    t.len()
                ),
            });
        }
        for (i, [n, tq]) in t.iter().enumerate() {
            let k = format!("{key}.full_load_torque_nm[{i}]");
            check_range(&format!("{k} speed"), *n, 100.0, 10_000.0, "rpm")?;
            check_range(&format!("{k} torque"), *tq, 1.0, 1e5, "N m")?;
            if i > 0 && *n <= t[i - 1][0] {
                return Err(ConfigError::Invalid {
                    key: k,
                    message: format!("speeds must increase: {n} rpm after {} rpm", t[i - 1][0]),
                });
            }
        }
        check_range(
            &format!("{key}.governor_droop"),
            self.governor_droop,
            0.01,
            0.5,
            "",
        )?;
        let n_max = t[t.len() - 1][0] * 1.5;
        check_range(
            &format!("{key}.engine_speed_setpoint_rpm"),
            self.engine_speed_setpoint_rpm,
            self.idle_speed_rpm.max(100.0),
            n_max,
            "rpm (low idle .. 1.5 x the curve's last speed)",
        )?;
        check_range(
            &format!("{key}.idle_speed_rpm"),
            self.idle_speed_rpm,
            100.0,
            5_000.0,
            "rpm",
        )?;
        check_range(
            &format!("{key}.stall_speed_rpm"),
            self.stall_speed_rpm,
            10.0,
            self.idle_speed_rpm,
            "rpm (below the idle speed)",
        )?;
        check_range(
            &format!("{key}.engine_inertia_kg_m2"),
            self.engine_inertia_kg_m2,
            0.01,
            100.0,
            "kg m^2",
        )?;
        check_range(
            &format!("{key}.wheel_inertia_kg_m2"),
            self.wheel_inertia_kg_m2,
            0.0,
            1e5,
            "kg m^2",
        )?;
        check_range(&format!("{key}.efficiency"), self.efficiency, 0.3, 1.0, "")?;
        let c = &self.cvt;
        let k = format!("{key}.cvt");
        check_range(
            &format!("{k}.target_wheel_speed_mps"),
            c.target_wheel_speed_mps,
            0.0,
            15.0,
            "m/s",
        )?;
        check_range(
            &format!("{k}.engine_load_control"),
            c.engine_load_control,
            0.0,
            0.5,
            "",
        )?;
        check_range(
            &format!("{k}.load_control_band"),
            c.load_control_band,
            0.001,
            0.5,
            "",
        )?;
        check_range(&format!("{k}.ratio_min"), c.ratio_min, 1.0, 2000.0, "")?;
        check_range(
            &format!("{k}.ratio_max"),
            c.ratio_max,
            c.ratio_min,
            2000.0,
            "(ratio_min ..)",
        )?;
        check_range(
            &format!("{k}.ratio_rate_per_s"),
            c.ratio_rate_per_s,
            0.001,
            10.0,
            "1/s",
        )?;
        check_range(
            &format!("{k}.ratio_time_constant_s"),
            c.ratio_time_constant_s,
            0.01,
            60.0,
            "s",
        )?;
        check_range(
            &format!("{key}.motoring_torque_nm"),
            self.motoring_torque_nm,
            0.0,
            t[0][1].max(1.0),
            "N m (0 .. the curve's first torque)",
        )?;
        if self.gear_ratios.is_empty() {
            return Err(ConfigError::Invalid {
                key: format!("{key}.gear_ratios"),
                message: "expected at least one overall ratio".into(),
            });
        }
        for (i, r) in self.gear_ratios.iter().enumerate() {
            check_range(&format!("{key}.gear_ratios[{i}]"), *r, 1.0, 2000.0, "")?;
        }
        if self.gear == 0 || self.gear > self.gear_ratios.len() {
            return Err(ConfigError::Invalid {
                key: format!("{key}.gear"),
                message: format!(
                    "gear {} does not exist: expected 1 ..= {} (the entries of gear_ratios)",
                    self.gear,
                    self.gear_ratios.len()
                ),
            });
        }
        Ok(())
    }

    /// Whether the engine drives through the CVT (then a run's wheel speed is its set speed).
    pub fn cvt_in_use(&self) -> bool {
        self.drive == Drive::Engine && self.transmission == Transmission::Cvt
    }

    /// The overall ratio of the selected gear.
    pub fn ratio(&self) -> f64 {
        self.gear_ratios
            .get(self.gear.saturating_sub(1))
            .copied()
            .unwrap_or(1.0)
    }

    /// Full-load torque at engine speed `n_rpm` [N m] (table, linear, flat outside).
    pub fn full_load_torque_at(&self, n_rpm: f64) -> f64 {
        let t = &self.full_load_torque_nm;
        let (Some(first), Some(last)) = (t.first(), t.last()) else {
            return 0.0;
        };
        if n_rpm <= first[0] {
            return first[1];
        }
        if n_rpm >= last[0] {
            return last[1];
        }
        let i = t.partition_point(|p| p[0] <= n_rpm).clamp(1, t.len() - 1);
        let ([n0, t0], [n1, t1]) = (t[i - 1], t[i]);
        t0 + (t1 - t0) * (n_rpm - n0) / (n1 - n0)
    }

    /// The full-load governed speed `n_fl = n_nl / (1 + droop)` [rpm].
    pub fn full_load_governed_speed_rpm(&self) -> f64 {
        self.engine_speed_setpoint_rpm / (1.0 + self.governor_droop)
    }

    /// The torque the engine gives at `n_rpm` with the lever at the set point [N m] (module
    /// docs), and its slope dT/dn [N m per rpm].
    pub fn engine_torque(&self, n_rpm: f64) -> (f64, f64) {
        let n_nl = self.engine_speed_setpoint_rpm;
        let n_fl = self.full_load_governed_speed_rpm();
        let t_fl = self.full_load_torque_at(n_fl);
        let slope_gov = -t_fl / (n_nl - n_fl);
        let gov = t_fl + slope_gov * (n_rpm - n_fl);
        let full = self.full_load_torque_at(n_rpm);
        if gov <= -self.motoring_torque_nm {
            (-self.motoring_torque_nm, 0.0)
        } else if gov < full {
            (gov, slope_gov)
        } else {
            // The table's slope by a central difference over +-1 rpm.
            let slope = (self.full_load_torque_at(n_rpm + 1.0)
                - self.full_load_torque_at(n_rpm - 1.0))
                / 2.0;
            (full, slope)
        }
    }
}

/// The engine's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EngineState {
    /// Rear-wheel angular speed [rad/s].
    pub wheel_rad_s: f64,
    /// Engine speed [rad/s].
    pub engine_rad_s: f64,
    /// Engine torque of the last step [N m].
    pub engine_torque_nm: f64,
    /// Latched once the engine speed fell below the stall speed.
    pub stalled: bool,
    /// The overall ratio in use (the gear's, or the CVT's state) [-].
    pub ratio: f64,
    /// Its rate of change over the last step [1/s].
    pub ratio_rate_per_s: f64,
}

impl EngineState {
    /// The engine at the governed speed for `load_torque_nm` at the wheels (steady state:
    /// `eta i T_e(n) = T_load` on the droop line or the full-load curve; no load: high idle).
    pub fn steady(cfg: &DrivelineConfig, load_torque_nm: f64) -> EngineState {
        Self::steady_at(cfg, cfg.ratio(), load_torque_nm)
    }

    /// [`EngineState::steady`] at the overall ratio `i`.
    pub fn steady_at(cfg: &DrivelineConfig, i: f64, load_torque_nm: f64) -> EngineState {
        let target = load_torque_nm.max(0.0) / (cfg.efficiency * i);
        // T_e(n) falls with n from the governed range up; bisect on [stall, high idle].
        let (mut lo, mut hi) = (cfg.stall_speed_rpm, cfg.engine_speed_setpoint_rpm);
        for _ in 0..80 {
            let mid = 0.5 * (lo + hi);
            if cfg.engine_torque(mid).0 > target {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let n = 0.5 * (lo + hi);
        EngineState {
            wheel_rad_s: n * RAD_S_PER_RPM / i,
            engine_rad_s: n * RAD_S_PER_RPM,
            engine_torque_nm: cfg.engine_torque(n).0,
            stalled: false,
            ratio: i,
            ratio_rate_per_s: 0.0,
        }
    }

    /// The engine for a start, unloaded at high idle: in the gear, or with a CVT at its
    /// slowest ratio (`ratio_max`), from which its control takes the tractor up to the set
    /// speed at its rate limit (a CVT starts from standstill without a clutch).
    pub fn start(cfg: &DrivelineConfig) -> EngineState {
        let i = match cfg.transmission {
            Transmission::Powershift => cfg.ratio(),
            Transmission::Cvt => cfg.cvt.ratio_max,
        };
        let mut e = Self::steady_at(cfg, i, 0.0);
        if e.in_standstill(cfg) {
            e.hold_standstill(cfg);
        }
        e
    }

    /// Whether the CVT holds the tractor at a standstill: a set speed of 0 (module docs).
    pub fn in_standstill(&self, cfg: &DrivelineConfig) -> bool {
        cfg.transmission == Transmission::Cvt
            && !self.stalled
            && cfg.cvt.target_wheel_speed_mps <= 0.0
    }

    /// Active standstill: the wheels held at 0 and the engine unloaded at the governor's
    /// no-load speed, the ratio at its slowest (so that a set speed given later takes the
    /// tractor off from rest at the ratio's rate limit).
    pub fn hold_standstill(&mut self, cfg: &DrivelineConfig) {
        let n_nl = cfg.engine_speed_setpoint_rpm;
        self.wheel_rad_s = 0.0;
        self.engine_rad_s = n_nl * RAD_S_PER_RPM;
        self.engine_torque_nm = cfg.engine_torque(n_nl).0;
        self.ratio = cfg.cvt.ratio_max;
        self.ratio_rate_per_s = 0.0;
    }

    /// The CVT's ratio control over a step of `dt_s` (module docs; nothing with a
    /// powershift). Call before [`EngineState::drive`].
    pub fn control_ratio(&mut self, cfg: &DrivelineConfig, rolling_radius_m: f64, dt_s: f64) {
        self.ratio_rate_per_s = 0.0;
        if cfg.transmission != Transmission::Cvt
            || self.stalled
            || dt_s <= 0.0
            || self.in_standstill(cfg)
        {
            return;
        }
        let c = &cfg.cvt;
        let i = self.ratio;
        let w_e = self.wheel_rad_s * i;
        let w_lim = cfg.engine_speed_setpoint_rpm * RAD_S_PER_RPM * (1.0 - c.engine_load_control);
        let i_v = w_e * rolling_radius_m / c.target_wheel_speed_mps;
        let target = if w_e < w_lim {
            // Below the limit: back up the ratio that puts the engine on the limit at the
            // present wheel speed (or the set speed's, if more).
            if w_e > 0.0 {
                (i * w_lim / w_e).max(i_v)
            } else {
                c.ratio_max
            }
        } else if i_v < i {
            // Speeding up: the full way to the set speed's ratio with the engine a band
            // above the limit, none at the limit (continuous with the branch above).
            let band = c.load_control_band * cfg.engine_speed_setpoint_rpm * RAD_S_PER_RPM;
            let lambda = ((w_e - w_lim) / band).min(1.0);
            i + lambda * (i_v - i)
        } else {
            i_v
        };
        if !target.is_finite() {
            return;
        }
        // First order towards it (exact over the step), at most the rate limit.
        let max_step = c.ratio_rate_per_s * i * dt_s;
        let approach = (target - i) * (1.0 - (-dt_s / c.ratio_time_constant_s).exp());
        let next = (i + approach.clamp(-max_step, max_step)).clamp(c.ratio_min, c.ratio_max);
        self.ratio_rate_per_s = (next - i) / dt_s;
        self.ratio = next;
        self.engine_rad_s = self.wheel_rad_s * next;
    }

    /// Advances by `dt_s` against the wheel load torque `load_torque_nm` (module docs).
    /// Returns true when the engine stalled in this step.
    pub fn advance(&mut self, cfg: &DrivelineConfig, load_torque_nm: f64, dt_s: f64) -> bool {
        if self.stalled {
            self.wheel_rad_s = 0.0;
            self.engine_torque_nm = 0.0;
            return false;
        }
        if dt_s <= 0.0 || !load_torque_nm.is_finite() {
            return false;
        }
        let WheelDrive::Engine {
            wheel_rad_s,
            torque_nm,
            stiffness_nm_s,
            inertia_kg_m2,
        } = self.drive(cfg)
        else {
            return false;
        };
        let w = wheel_rad_s
            + dt_s * (torque_nm - load_torque_nm) / (inertia_kg_m2 + dt_s * stiffness_nm_s);
        self.set_wheel_speed(cfg, w)
    }

    /// The engine's drive at the wheel shaft at the present speed: `eta i T_e`, its stiffness
    /// `k = -d(eta i T_e)/dw >= 0` and the reflected inertia `J = J_e i^2 + J_w`.
    pub fn drive(&self, cfg: &DrivelineConfig) -> WheelDrive {
        let i = self.ratio;
        let eta = cfg.efficiency;
        let n_rpm = self.wheel_rad_s * i / RAD_S_PER_RPM;
        let (t_e, dt_dn) = cfg.engine_torque(n_rpm);
        // A changing ratio accelerates the engine through the wheels: -J_e i w di/dt.
        let ratio_change = cfg.engine_inertia_kg_m2 * i * self.wheel_rad_s * self.ratio_rate_per_s;
        // dT_wheel/dw = eta i dT_e/dn dn/dw, dn/dw = i / RAD_S_PER_RPM.
        WheelDrive::Engine {
            wheel_rad_s: self.wheel_rad_s,
            torque_nm: eta * i * t_e - ratio_change,
            stiffness_nm_s: (-eta * i * dt_dn * i / RAD_S_PER_RPM).max(0.0),
            inertia_kg_m2: cfg.engine_inertia_kg_m2 * i * i + cfg.wheel_inertia_kg_m2,
        }
    }

    /// Takes the wheel speed `w_rad_s` at the end of a step: the engine speed and its torque
    /// at that speed follow; below the stall speed the engine stalls (module docs). Returns
    /// true when it stalled now.
    pub fn set_wheel_speed(&mut self, cfg: &DrivelineConfig, w_rad_s: f64) -> bool {
        let i = self.ratio;
        self.wheel_rad_s = w_rad_s.max(0.0);
        self.engine_rad_s = self.wheel_rad_s * i;
        self.engine_torque_nm = cfg.engine_torque(self.engine_rad_s / RAD_S_PER_RPM).0;
        if self.engine_rad_s < cfg.stall_speed_rpm * RAD_S_PER_RPM {
            self.stalled = true;
            self.wheel_rad_s = 0.0;
            self.engine_torque_nm = 0.0;
            self.engine_rad_s = match cfg.on_stall {
                OnStall::End => 0.0,
                OnStall::Idle => cfg.idle_speed_rpm * RAD_S_PER_RPM,
            };
            return true;
        }
        false
    }

    /// The engine's power output [W].
    pub fn power_w(&self) -> f64 {
        self.engine_torque_nm * self.engine_rad_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_curve_interpolates_and_holds_flat_outside() {
        let c = DrivelineConfig::default();
        assert_eq!(c.full_load_torque_at(500.0), 650.0);
        assert_eq!(c.full_load_torque_at(3000.0), 682.0);
        let mid = 921.0 + (863.0 - 921.0) * (1500.0 - 1300.0) / (1660.0 - 1300.0);
        assert!((c.full_load_torque_at(1500.0) - mid).abs() < 1e-9);
    }

    #[test]
    fn the_governor_line_runs_from_full_load_to_zero_at_high_idle() {
        let c = DrivelineConfig::default();
        let n_fl = 2310.0 / 1.1;
        let t_fl = c.full_load_torque_at(n_fl);
        assert!((c.engine_torque(n_fl).0 - t_fl).abs() < 1e-6);
        assert_eq!(c.engine_torque(2310.0).0, 0.0);
        let n = n_fl + 0.25 * (2310.0 - n_fl);
        assert!((c.engine_torque(n).0 - 0.75 * t_fl).abs() < 1e-6);
        // Below n_fl the full-load curve limits.
        assert!((c.engine_torque(1500.0).0 - c.full_load_torque_at(1500.0)).abs() < 1e-9);
    }

    #[test]
    fn above_high_idle_the_wheels_motor_the_engine_against_its_friction() {
        let c = DrivelineConfig::default();
        let n_nl = c.engine_speed_setpoint_rpm;
        let n_fl = c.full_load_governed_speed_rpm();
        let slope = -c.full_load_torque_at(n_fl) / (n_nl - n_fl);
        // Just above n_nl: the droop line continued (negative); far above: -T_m, flat.
        let (t, k) = c.engine_torque(n_nl + 10.0);
        assert!((t - 10.0 * slope).abs() < 1e-9 && t < 0.0 && k == slope);
        assert_eq!(c.engine_torque(n_nl + 500.0), (-c.motoring_torque_nm, 0.0));
    }

    #[test]
    fn a_load_step_settles_with_the_time_constant_of_inertia_over_droop_slope() {
        // On the droop line the linear model is J dw/dt = -K (w - w_inf) with
        // K = eta i^2 T_fl / (n_nl - n_fl) [per rpm] / RAD_S_PER_RPM.
        let c = DrivelineConfig::default();
        let i = c.ratio();
        let eta = c.efficiency;
        let n_nl = c.engine_speed_setpoint_rpm;
        let n_fl = n_nl / (1.0 + c.governor_droop);
        let t_fl = c.full_load_torque_at(n_fl);
        let k = eta * i * i * t_fl / (n_nl - n_fl) / RAD_S_PER_RPM;
        let j = c.engine_inertia_kg_m2 * i * i + c.wheel_inertia_kg_m2;
        let tau = j / k;
        let (l0, l1) = (0.3 * eta * i * t_fl, 0.6 * eta * i * t_fl);
        let mut s = EngineState::steady(&c, l0);
        let w0 = s.wheel_rad_s;
        let w_inf = EngineState::steady(&c, l1).wheel_rad_s;
        let dt = tau / 1000.0;
        let mut t = 0.0;
        while t < tau - 0.5 * dt {
            s.advance(&c, l1, dt);
            t += dt;
        }
        let frac = (w0 - s.wheel_rad_s) / (w0 - w_inf);
        let expected = 1.0 - (-1.0f64).exp();
        assert!(
            (frac - expected).abs() < 0.01,
            "after tau = {tau:.4} s: {frac:.4} of the step, expected {expected:.4}"
        );
    }

    #[test]
    fn a_load_above_the_peak_torque_stalls_the_engine() {
        let c = DrivelineConfig::default();
        let i = c.ratio();
        let peak = c
            .full_load_torque_nm
            .iter()
            .map(|p| p[1])
            .fold(0.0, f64::max);
        let mut s = EngineState::steady(&c, 0.5 * c.efficiency * i * peak);
        let mut stalled_at = None;
        for k in 0..2000 {
            if s.advance(&c, 1.1 * c.efficiency * i * peak, 0.01) {
                stalled_at = Some(k);
                break;
            }
        }
        assert!(stalled_at.is_some(), "no stall: {s:?}");
        assert!(s.stalled && s.engine_rad_s == 0.0 && s.wheel_rad_s == 0.0);
    }
}
