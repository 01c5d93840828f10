//! `hitchbench operating-point`: the plant's steady state at one operating point.
//!
//! The hitch is held at a mean working depth (`--depth-m`, the hitch position is solved for) or
//! at a hitch position (`--hitch-position`, fraction 0 lowered .. 1 raised); `--speed-kmh` is
//! the ground speed, the wheel speed giving it is solved for. Without `--config` the embedded
//! `bench-configs/default.toml` is used, so the command works from any directory.
//! `--texture`, `--moisture` and `--dry-density-t-m3` replace the configured soil by a soil
//! state's six parameters (the plant's soil relations, as a field file's `[soil]`); the output
//! adds the wheel torque the tyres take and the engine torque it asks in the config's gear
//! (`--gear`), against the full-load curve's peak: whether that gear can pull it.

use anyhow::{Context, Result, bail};
use hitchbench_plant::config::PlantConfig;
use hitchbench_plant::plant::{OperatingHitch, Plant, PlantOutputs};
use hitchbench_plant::soil::{SoilClass, SoilState};
use std::path::PathBuf;

/// The default plant configuration, embedded at build time.
pub const DEFAULT_CONFIG_TOML: &str = include_str!("../../bench-configs/default.toml");

#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("hitch").required(true).args(["depth_m", "hitch_position"])))]
pub struct Args {
    /// Plant configuration (TOML); default: the embedded bench-configs/default.toml.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Mean working depth of the plough bodies [m]; the hitch position is solved for.
    #[arg(long, value_name = "D")]
    pub depth_m: Option<f64>,
    /// Hitch position [fraction: 0 fully lowered .. 1 fully raised].
    #[arg(long, value_name = "P")]
    pub hitch_position: Option<f64>,
    /// Ground speed [km/h]; the wheel speed giving it is solved for.
    #[arg(long, value_name = "V")]
    pub speed_kmh: f64,
    /// Cone index of the (uniform) field [kPa], replacing the configured soil's.
    #[arg(long, value_name = "CI")]
    pub cone_index_kpa: Option<f64>,
    /// Soil texture class of a soil state (`loam`, `clay`) replacing the configured soil: the
    /// six soil parameters follow from texture, `--moisture` and `--dry-density-t-m3` by the
    /// plant's soil relations (crates/plant/src/soil.rs), as in a field file's `[soil]`.
    #[arg(long, value_name = "CLASS", requires_all = ["moisture", "dry_density_t_m3"])]
    pub texture: Option<String>,
    /// Gravimetric water content of the soil state [kg/kg] (0.02 ..= 0.60).
    #[arg(long, value_name = "W", requires = "texture")]
    pub moisture: Option<f64>,
    /// Dry bulk density of the soil state [t/m^3] (0.8 ..= 2.2).
    #[arg(long, value_name = "RHO", requires = "texture")]
    pub dry_density_t_m3: Option<f64>,
    /// Gear (1-based) for the engine torque the wheels' load asks (default: the config's).
    #[arg(long, value_name = "N")]
    pub gear: Option<usize>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> Result<()> {
    let mut config = load_config(args.config.as_ref())?;
    if let (Some(t), Some(w), Some(rho)) = (&args.texture, args.moisture, args.dry_density_t_m3) {
        let class = SoilClass::from_name(t).with_context(|| {
            let names: Vec<&str> = SoilClass::ALL.iter().map(|c| c.name()).collect();
            format!("--texture {t}: expected one of {}", names.join(", "))
        })?;
        if !(w.is_finite() && (0.02..=0.60).contains(&w)) {
            bail!(
                "--moisture {} is out of range: expected 0.02 ..= 0.6 kg/kg",
                hitchbench_files::ShortF64(w)
            );
        }
        if !(rho.is_finite() && (0.8..=2.2).contains(&rho)) {
            bail!(
                "--dry-density-t-m3 {} is out of range: expected 0.8 ..= 2.2 t/m^3",
                hitchbench_files::ShortF64(rho)
            );
        }
        config.soil = SoilState {
            class,
            moisture: w,
            dry_density_t_m3: rho,
        }
        .soil();
        hitchbench_plant::config::validate_soil("soil (from --texture)", &config.soil)
            .context("the soil state's parameters")?;
    }
    if let Some(g) = args.gear {
        let n = config.driveline.gear_ratios.len();
        if !(1..=n).contains(&g) {
            bail!("--gear {g} is out of range: expected 1 ..= {n} (driveline.gear_ratios)");
        }
        config.driveline.gear = g;
    }
    let hitch = match (args.depth_m, args.hitch_position) {
        (Some(d), None) => OperatingHitch::MeanDepth(d),
        (None, Some(p)) => OperatingHitch::Position(p),
        _ => bail!("give exactly one of --depth-m and --hitch-position"),
    };
    if let Some(ci) = args.cone_index_kpa
        && !(ci.is_finite() && (50.0..=5000.0).contains(&ci))
    {
        bail!(
            "--cone-index-kpa {} is out of range: expected 50 ..= 5000 kPa",
            hitchbench_files::ShortF64(ci)
        );
    }
    if !(args.speed_kmh.is_finite() && (0.0..=54.0).contains(&args.speed_kmh)) {
        bail!(
            "--speed-kmh {} is out of range: expected 0 ..= 54 km/h",
            hitchbench_files::ShortF64(args.speed_kmh)
        );
    }
    let out = Plant::operating_point(
        config.clone(),
        hitch,
        args.speed_kmh / 3.6,
        args.cone_index_kpa,
    )
    .with_context(|| {
        format!(
            "solving the operating point of {}",
            args.config
                .as_ref()
                .map_or("the embedded plant config".to_string(), |p| p
                    .display()
                    .to_string())
        )
    })?;
    let engine = EngineNeed::of(&config, &out);
    if args.json {
        let mut v = to_json(&out);
        if let Some(m) = v.as_object_mut() {
            m.insert("wheel_torque_nm".into(), out.wheel_torque_nm.into());
            m.insert("soil".into(), serde_json::to_value(config.soil)?);
            m.insert("gear".into(), engine.gear.into());
            m.insert(
                "engine_torque_needed_nm".into(),
                engine.torque_needed_nm.into(),
            );
            m.insert("engine_peak_torque_nm".into(), engine.peak_torque_nm.into());
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print!("{}", table(&out));
        println!("{:<28} {:.0}", "wheel torque [N m]", out.wheel_torque_nm);
        println!(
            "{:<28} {:.0} of {:.0} peak (ratio {}, efficiency {})",
            format!("engine torque, gear {} [N m]", engine.gear),
            engine.torque_needed_nm,
            engine.peak_torque_nm,
            config.driveline.ratio(),
            config.driveline.efficiency
        );
    }
    Ok(())
}

/// The engine torque the wheels' load asks in a gear, against the full-load curve's peak.
struct EngineNeed {
    gear: usize,
    torque_needed_nm: f64,
    peak_torque_nm: f64,
}

impl EngineNeed {
    fn of(config: &PlantConfig, out: &PlantOutputs) -> EngineNeed {
        let d = &config.driveline;
        EngineNeed {
            gear: d.gear,
            torque_needed_nm: out.wheel_torque_nm / (d.efficiency * d.ratio()),
            peak_torque_nm: d
                .full_load_torque_nm
                .iter()
                .map(|p| p[1])
                .fold(0.0, f64::max),
        }
    }
}

fn load_config(path: Option<&PathBuf>) -> Result<PlantConfig> {
    match path {
        Some(p) => {
            let text = hitchbench_files::read_to_string(p)
                .with_context(|| format!("reading plant config {}", p.display()))?;
            PlantConfig::from_toml_str(&text, &p.display().to_string())
                .with_context(|| format!("plant config {}", p.display()))
        }
        None => Ok(PlantConfig::from_toml_str(
            DEFAULT_CONFIG_TOML,
            "bench-configs/default.toml (embedded)",
        )?),
    }
}

fn driven_mobility(out: &PlantOutputs) -> Vec<f64> {
    (0..2)
        .filter(|&j| out.driven_axles[j])
        .map(|j| out.mobility_numbers[j])
        .collect()
}

fn to_json(out: &PlantOutputs) -> serde_json::Value {
    let axle_names = ["front", "rear"];
    let driven: Vec<&str> = (0..2)
        .filter(|&j| out.driven_axles[j])
        .map(|j| axle_names[j])
        .collect();
    serde_json::json!({
        "draft_n": out.draft_n,
        "draft_left_n": out.draft_left_n,
        "draft_right_n": out.draft_right_n,
        "implement_draught_n": out.implement_draught_n,
        "plough_horizontal_n": out.plough_horizontal_n,
        "plough_vertical_n": out.plough_vertical_n,
        "top_link_force_n": out.top_link_force_n,
        "lift_rod_force_n": out.lift_rod_force_n,
        "lift_arm_torque_nm": out.lift_arm_torque_nm,
        "lift_cylinder_pressure_pa": out.lift_cylinder_pressure_pa,
        "heel_normal_n": out.contacts.heel_normal_n[..out.body_count].to_vec(),
        "heel_friction_n": out.contacts.heel_friction_n[..out.body_count].to_vec(),
        "landside_friction_n": out.contacts.landside_friction_n[..out.body_count].to_vec(),
        "gauge_wheel_n": out.contacts.gauge_normal_n,
        "gauge_rolling_resistance_n": out.contacts.gauge_rolling_resistance_n,
        "lift_capacity_exceeded": out.flags.lift_capacity_exceeded,
        "slip": out.slip,
        "mu_star": out.mu_star,
        "ground_speed_mps": out.ground_speed_mps,
        "wheel_speed_mps": out.wheel_speed_mps,
        "depths_m": out.depths(),
        "mean_depth_m": out.mean_depth_m,
        "hitch_position": out.hitch_position_fraction,
        "axle_loads_n": out.axle_loads_n,
        "mobility_number": driven_mobility(out),
        "driven_axles": driven,
        "tractor_pitch_rad": out.pose.tractor_pitch_rad(),
        "traction_limited": out.flags.traction_limited,
        "raised": out.flags.raised,
    })
}

fn table(out: &PlantOutputs) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let mut row = |name: &str, value: String| {
        let _ = writeln!(s, "{name:<28} {value}");
    };
    row(
        "hitch position [%]",
        format!("{:.2}", out.hitch_position_fraction * 100.0),
    );
    let depths: Vec<String> = out.depths().iter().map(|d| format!("{:.3}", d)).collect();
    row("depths [m]", depths.join(" "));
    row("mean depth [m]", format!("{:.3}", out.mean_depth_m));
    row("load-pin draft [kN]", format!("{:.2}", out.draft_n / 1e3));
    row(
        "  left / right pin [kN]",
        format!(
            "{:.2} / {:.2}",
            out.draft_left_n / 1e3,
            out.draft_right_n / 1e3
        ),
    );
    row(
        "implement draught [kN]",
        format!("{:.2}", out.implement_draught_n / 1e3),
    );
    row(
        "  share/mouldboard H [kN]",
        format!("{:.2}", out.plough_horizontal_n / 1e3),
    );
    let sum = |a: &[f64]| a[..out.body_count].iter().sum::<f64>() / 1e3;
    row(
        "  landside/heel friction [kN]",
        format!(
            "{:.2} / {:.2}",
            sum(&out.contacts.landside_friction_n),
            sum(&out.contacts.heel_friction_n)
        ),
    );
    row(
        "  gauge wheel rolling [kN]",
        format!("{:.2}", out.contacts.gauge_rolling_resistance_n / 1e3),
    );
    row(
        "heel / gauge normal [kN]",
        format!(
            "{:.2} / {:.2}",
            sum(&out.contacts.heel_normal_n),
            out.contacts.gauge_normal_n / 1e3
        ),
    );
    row(
        "top link (+tension) [kN]",
        format!("{:.2}", out.top_link_force_n / 1e3),
    );
    row(
        "lift cylinders [bar]",
        format!("{:.1}", out.lift_cylinder_pressure_pa / 1e5),
    );
    row(
        "plough sum V [kN]",
        format!("{:.2}", out.plough_vertical_n / 1e3),
    );
    row(
        "axle loads front/rear [kN]",
        format!(
            "{:.2} / {:.2}",
            out.axle_loads_n[0] / 1e3,
            out.axle_loads_n[1] / 1e3
        ),
    );
    let bn: Vec<String> = driven_mobility(out)
        .iter()
        .map(|b| format!("{b:.1}"))
        .collect();
    row("mobility number (driven)", bn.join(" / "));
    row("mu*", format!("{:.4}", out.mu_star));
    row("slip [%]", format!("{:.2}", out.slip * 100.0));
    row(
        "wheel speed [km/h]",
        format!("{:.2}", out.wheel_speed_mps * 3.6),
    );
    row(
        "ground speed [km/h]",
        format!("{:.2}", out.ground_speed_mps * 3.6),
    );
    row("traction limited", out.flags.traction_limited.to_string());
    row("raised", out.flags.raised.to_string());
    s
}
