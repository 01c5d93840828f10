//! Block 5: slip formulation.
//!
//! sigma = (omega r - s_g) / (omega r), so s_g = (1 - sigma) omega r (plant-model.md section 5).
//! Neither ISOBUS speed message carries slip: it is derived from wheel- and ground-based speed.

/// Wheel speed \[m/s\] below which [`slip_from_speeds`] returns `None` (slip is undefined at
/// standstill).
pub const MIN_WHEEL_SPEED_MPS: f64 = 0.05;

/// Ground speed s_g = (1 - slip) omega r \[m/s\] (Langer 2017, slip formulation).
pub fn ground_speed_mps(slip: f64, wheel_angular_speed_rad_s: f64, rolling_radius_m: f64) -> f64 {
    (1.0 - slip) * wheel_angular_speed_rad_s * rolling_radius_m
}

/// Wheel circumferential speed omega r \[m/s\].
pub fn wheel_speed_mps(wheel_angular_speed_rad_s: f64, rolling_radius_m: f64) -> f64 {
    wheel_angular_speed_rad_s * rolling_radius_m
}

/// Slip sigma = (v_wheel - v_ground) / v_wheel from the two speeds \[m/s\]; `None` when
/// |v_wheel| < [`MIN_WHEEL_SPEED_MPS`] or an input is not finite. Negative slip means the
/// ground runs faster than the wheel (skid, braking).
pub fn slip_from_speeds(wheel_speed_mps: f64, ground_speed_mps: f64) -> Option<f64> {
    if !(wheel_speed_mps.is_finite() && ground_speed_mps.is_finite())
        || wheel_speed_mps.abs() < MIN_WHEEL_SPEED_MPS
    {
        return None;
    }
    Some((wheel_speed_mps - ground_speed_mps) / wheel_speed_mps)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ground_speed_formula() {
        // 650/65R42 rolling radius 0.90 m at 2.5 rad/s, 12 % slip: 0.88 * 2.25 = 1.98 m/s.
        assert!((ground_speed_mps(0.12, 2.5, 0.90) - 1.98).abs() < 1e-12);
        assert_eq!(ground_speed_mps(0.0, 2.0, 0.5), 1.0);
        assert_eq!(ground_speed_mps(1.0, 2.0, 0.5), 0.0);
    }

    #[test]
    fn slip_round_trip_and_low_speed() {
        let omega = 2.2;
        let r = 0.9;
        for s in [-0.1, 0.0, 0.05, 0.2, 0.6, 1.0] {
            let vg = ground_speed_mps(s, omega, r);
            let back = slip_from_speeds(wheel_speed_mps(omega, r), vg).unwrap();
            assert!((back - s).abs() < 1e-12);
        }
        assert_eq!(slip_from_speeds(0.01, 0.0), None);
        assert_eq!(slip_from_speeds(f64::NAN, 1.0), None);
        assert_eq!(slip_from_speeds(2.0, 1.5), Some(0.25));
    }
}
