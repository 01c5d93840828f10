//! Helpers shared by the plant's integration tests.

use hitchbench_plant::config::PlantConfig;

/// Linear interpolation in the configured full-load table (flat outside).
pub fn table_torque(cfg: &PlantConfig, n_rpm: f64) -> f64 {
    let t = &cfg.driveline.full_load_torque_nm;
    if n_rpm <= t[0][0] {
        return t[0][1];
    }
    for w in t.windows(2) {
        if n_rpm <= w[1][0] {
            return w[0][1] + (w[1][1] - w[0][1]) * (n_rpm - w[0][0]) / (w[1][0] - w[0][0]);
        }
    }
    t[t.len() - 1][1]
}
