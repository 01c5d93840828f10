//! Soil-force events along the field: the seeded draught fluctuation and stones.
//!
//! **Fluctuation.** Measured draught of a plough in steady work fluctuates about its mean:
//! for a Cat II/III mouldboard plough at 0.25 m and 1.8 m/s a mean of 17.4-19.9 kN with a
//! standard deviation of 1.6-3.3 kN, i.e. a coefficient of variation (CV) of 8-19 %
//! (Poljoprivredna tehnika 40(3):161-172, 2014) \[S\]. SAE 911860 reports the fluctuation as
//! small on sand and loess, large on heavy loam and growing as the soil dries (qualitative)
//! \[S\]. Its spectrum is not published: the shape and the correlation length here are
//! estimates \[E\].
//!
//! **Drying.** `cv` is the CV at the reference water content `w_ref` (`reference_moisture`,
//! default the texture's reference state, 0.20); where the soil state's water content `w(x)`
//! differs the CV is `cv (w_ref / w(x))^m` (`dry_exponent` m, default 1 \[E\]: the published
//! trend is qualitative; at m = 1 a loam at 15 % water fluctuates by 16 %, at 30 % by 8 %,
//! inside the measured 8-19 %), at most [`CV_RANGE`]'s upper end. A field given by soil
//! parameters rather than a soil state has the reference water content (factor 1).
//!
//! The model: a unit-variance first-order (Ornstein-Uhlenbeck) process n(x) over travelled
//! distance x with correlation length L_c, autocorrelation exp(-|d| / L_c) at distance lag d
//! \[E\]. It is generated once, when the field is built, on a grid of spacing
//! `L_c / 32` over \[0, length\] by the exact AR(1) recursion
//! `n[k+1] = phi n[k] + sqrt(1 - phi^2) e[k]`, `phi = exp(-spacing / L_c)`, `n[0]` and `e[k]`
//! standard normal (Box-Muller on a ChaCha8 stream seeded from `seed`), and sampled by linear
//! interpolation. So n is a pure function of (seed, L_c, field length, distance): independent
//! of the step size and of the order of sampling. At ground speed v the force spectrum is
//! first-order with corner frequency `f_c = v / (2 pi L_c)`. Beyond the ends the end values
//! hold (as the field's soil does).
//!
//! What the plant does with it ([`crate::plant`]): the soil force of each body (share and
//! mouldboard, H and V and their slopes) is multiplied by `max(0, 1 + cv_body n(x_tip))`,
//! with `x_tip` that body's share-tip distance. Since the bodies sample n at different
//! distances their fluctuations are only partly correlated and the plough's sum fluctuates
//! less than one body: the plant scales `cv_body = cv / sqrt(mean_ij exp(-|x_i - x_j| / L_c))`
//! (the bodies' share-tip spacing at the plant's initial pose), so that `cv` is the CV of
//! the plough's soil draught, the quantity the measurements report.
//!
//! **Stones.** A stone at `at_m` of length `length_m` gives every body whose share tip passes
//! it (in the soil) an extra horizontal force opposing travel of
//! `peak_force_n sin(pi (x_tip - at_m) / length_m)` for `x_tip` in \[at_m, at_m + length_m\]
//! (a half-sine over the stone), and an upward force of the same shape with peak
//! `vertical_peak_force_n`.

use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{RngCore, SeedableRng};
use std::sync::Arc;

/// Grid points per correlation length.
pub const POINTS_PER_CORRELATION_LENGTH: f64 = 32.0;
/// Most grid points of one fluctuation (16 MiB of `f32`).
pub const MAX_GRID_POINTS: usize = 1 << 22;
/// Coarsest grid allowed (in correlation lengths) when a long field would need more than
/// [`MAX_GRID_POINTS`] at the regular spacing.
pub const MAX_SPACING_IN_CORRELATION_LENGTHS: f64 = 1.0 / 8.0;

/// Range of `cv` (dimensionless): above ~0.5 the clamp at zero force distorts the process.
pub const CV_RANGE: (f64, f64) = (0.0, 0.5);
/// Range of `dry_exponent` (dimensionless; 0: the CV does not follow the water content).
pub const DRY_EXPONENT_RANGE: (f64, f64) = (0.0, 4.0);
/// Default `dry_exponent` \[E\] (module docs).
pub const DEFAULT_DRY_EXPONENT: f64 = 1.0;
/// Range of `correlation_length_m` \[m\].
pub const CORRELATION_LENGTH_RANGE_M: (f64, f64) = (0.05, 100.0);
/// Default correlation length \[m\] \[E\]: at 1.8 m/s a corner of 0.29 Hz (below the ECU's
/// draught filter; a draught trace at a few seconds' correlation, as plotted traces look).
pub const DEFAULT_CORRELATION_LENGTH_M: f64 = 1.0;
/// Range of a stone's `length_m` \[m\] (lower bound exclusive).
pub const STONE_LENGTH_RANGE_M: (f64, f64) = (0.0, 10.0);
/// Range of a stone's peak forces \[N\].
pub const STONE_FORCE_RANGE_N: (f64, f64) = (0.0, 1.0e6);

/// Why a fluctuation cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FluctuationError {
    #[error("cv = {} is out of range: expected {} to {} (dimensionless)", hitchbench_files::ShortF64(*.0), CV_RANGE.0, CV_RANGE.1)]
    Cv(f64),
    #[error(
        "correlation_length_m = {} is out of range: expected {} to {} m",
        hitchbench_files::ShortF64(*.0),
        CORRELATION_LENGTH_RANGE_M.0,
        CORRELATION_LENGTH_RANGE_M.1
    )]
    CorrelationLength(f64),
    #[error(
        "the fluctuation grid of a {} m field at correlation_length_m = {} would need {points} points (at most {} at a spacing of at most 1/8 correlation length): lengthen correlation_length_m or shorten the field",
        hitchbench_files::ShortF64(*length_m),
        hitchbench_files::ShortF64(*correlation_length_m),
        MAX_GRID_POINTS
    )]
    TooLong {
        length_m: f64,
        correlation_length_m: f64,
        points: f64,
    },
}

/// The seeded soil-force fluctuation of a field (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Fluctuation {
    seed: u64,
    cv: f64,
    /// Drying (module docs): w_ref \[kg/kg\] and the exponent m.
    reference_moisture: f64,
    dry_exponent: f64,
    correlation_length_m: f64,
    spacing_m: f64,
    values: Arc<[f32]>,
}

impl Fluctuation {
    /// Generates the process over \[0, `length_m`\] (module docs). `cv` is the plough
    /// draught's coefficient of variation.
    pub fn new(
        seed: u64,
        cv: f64,
        correlation_length_m: f64,
        length_m: f64,
    ) -> Result<Fluctuation, FluctuationError> {
        if !(cv.is_finite() && (CV_RANGE.0..=CV_RANGE.1).contains(&cv)) {
            return Err(FluctuationError::Cv(cv));
        }
        let lc = correlation_length_m;
        if !(lc.is_finite()
            && (CORRELATION_LENGTH_RANGE_M.0..=CORRELATION_LENGTH_RANGE_M.1).contains(&lc))
        {
            return Err(FluctuationError::CorrelationLength(lc));
        }
        let length_m = if length_m.is_finite() {
            length_m.max(0.0)
        } else {
            0.0
        };
        let mut spacing_m = lc / POINTS_PER_CORRELATION_LENGTH;
        let max_intervals = (MAX_GRID_POINTS - 1) as f64;
        if length_m / spacing_m > max_intervals {
            spacing_m = length_m / max_intervals;
            if spacing_m > lc * MAX_SPACING_IN_CORRELATION_LENGTHS {
                return Err(FluctuationError::TooLong {
                    length_m,
                    correlation_length_m: lc,
                    points: (length_m * POINTS_PER_CORRELATION_LENGTH / lc).ceil() + 1.0,
                });
            }
        }
        let intervals = ((length_m / spacing_m).ceil() as usize).max(1);
        let mut normals = Normals::from_seed(seed);
        let phi = (-spacing_m / lc).exp();
        let gain = (1.0 - phi * phi).sqrt();
        let mut n = normals.normal();
        let mut values = Vec::with_capacity(intervals + 1);
        values.push(n as f32);
        for _ in 0..intervals {
            n = phi * n + gain * normals.normal();
            values.push(n as f32);
        }
        Ok(Fluctuation {
            seed,
            cv,
            reference_moisture: crate::soil::SoilState::loam().moisture,
            dry_exponent: DEFAULT_DRY_EXPONENT,
            correlation_length_m: lc,
            spacing_m,
            values: values.into(),
        })
    }

    /// The seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Coefficient of variation of the plough's soil draught (dimensionless).
    pub fn cv(&self) -> f64 {
        self.cv
    }

    /// This fluctuation with the drying rule `cv (w_ref / w)^m` (module docs). The caller
    /// checks the ranges (`reference_moisture` > 0, `dry_exponent` in
    /// [`DRY_EXPONENT_RANGE`]); values outside them are taken as no drying (m = 0).
    pub fn with_drying(mut self, reference_moisture: f64, dry_exponent: f64) -> Fluctuation {
        let ok = reference_moisture.is_finite()
            && reference_moisture > 0.0
            && dry_exponent.is_finite()
            && (DRY_EXPONENT_RANGE.0..=DRY_EXPONENT_RANGE.1).contains(&dry_exponent);
        self.reference_moisture = if ok { reference_moisture } else { 1.0 };
        self.dry_exponent = if ok { dry_exponent } else { 0.0 };
        self
    }

    /// The reference water content of `cv` \[kg/kg\].
    pub fn reference_moisture(&self) -> f64 {
        self.reference_moisture
    }

    /// The drying exponent m.
    pub fn dry_exponent(&self) -> f64 {
        self.dry_exponent
    }

    /// The factor on `cv` at the water content `moisture` \[kg/kg\]: `(w_ref / w)^m`, at most
    /// the one that takes `cv` to [`CV_RANGE`]'s upper end (1 for m = 0 or a water content
    /// that is no number or not above 0).
    pub fn drying_factor(&self, moisture: f64) -> f64 {
        if self.dry_exponent == 0.0 || !(moisture.is_finite() && moisture > 0.0) {
            return 1.0;
        }
        let f = (self.reference_moisture / moisture).powf(self.dry_exponent);
        if self.cv > 0.0 {
            f.min(CV_RANGE.1 / self.cv)
        } else {
            f
        }
    }

    /// Correlation length L_c \[m\].
    pub fn correlation_length_m(&self) -> f64 {
        self.correlation_length_m
    }

    /// Grid spacing \[m\].
    pub fn spacing_m(&self) -> f64 {
        self.spacing_m
    }

    /// Corner frequency of the draught spectrum at a ground speed \[Hz\]: v / (2 pi L_c).
    pub fn corner_frequency_hz(&self, ground_speed_mps: f64) -> f64 {
        ground_speed_mps / (std::f64::consts::TAU * self.correlation_length_m)
    }

    /// The unit-variance process at `distance_m` (linear between grid points; the end values
    /// beyond the grid; NaN is taken as 0).
    #[inline]
    pub fn noise(&self, distance_m: f64) -> f64 {
        let last = self.values.len() - 1;
        let u = distance_m / self.spacing_m;
        if u.is_nan() || u <= 0.0 {
            return f64::from(self.values[0]);
        }
        let i = u.floor();
        if i >= last as f64 {
            return f64::from(self.values[last]);
        }
        let k = i as usize;
        let t = u - i;
        let a = f64::from(self.values[k]);
        let b = f64::from(self.values[k + 1]);
        a + (b - a) * t
    }
}

/// Standard normal numbers (and raw words) from a ChaCha8 stream seeded by a `u64` (its
/// little-endian bytes, the rest zero): Box-Muller, both outputs used. Shared by the soil
/// fluctuation and the bench's seeded faults (`hitchbench_service::faults`).
#[derive(Debug, Clone)]
pub struct Normals {
    rng: ChaCha8Rng,
    spare: Option<f64>,
}

impl Normals {
    /// The stream of `seed`.
    pub fn from_seed(seed: u64) -> Self {
        let mut seed_bytes = [0u8; 32];
        seed_bytes[..8].copy_from_slice(&seed.to_le_bytes());
        Normals {
            rng: ChaCha8Rng::from_seed(seed_bytes),
            spare: None,
        }
    }

    /// The next raw 64-bit word.
    pub fn next_u64(&mut self) -> u64 {
        self.rng.next_u64()
    }

    /// Uniform in (0, 1] from the top 53 bits of one output.
    pub fn uniform(&mut self) -> f64 {
        ((self.rng.next_u64() >> 11) + 1) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// The next standard normal number.
    pub fn normal(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let r = (-2.0 * self.uniform().ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * self.uniform()).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
}

/// A stone in the soil (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stone {
    /// Where the stone begins along the field \[m\].
    pub at_m: f64,
    /// Its length along the travel \[m\] (> 0).
    pub length_m: f64,
    /// Peak horizontal force on a body passing it, opposing travel \[N\].
    pub peak_force_n: f64,
    /// Peak upward force on a body passing it \[N\].
    pub vertical_peak_force_n: f64,
}

impl Stone {
    /// (horizontal opposing travel, upward) force on a share tip at `x_m` \[N\].
    #[inline]
    pub fn force_n(&self, x_m: f64) -> [f64; 2] {
        let s = (x_m - self.at_m) / self.length_m;
        if !(s > 0.0 && s < 1.0) {
            return [0.0, 0.0];
        }
        let w = (std::f64::consts::PI * s).sin();
        [self.peak_force_n * w, self.vertical_peak_force_n * w]
    }
}

/// The stones of a field, sorted by `at_m`, for lookup by distance.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Stones {
    stones: Arc<[Stone]>,
    longest_m: f64,
}

impl Stones {
    /// The stones (any order; kept sorted by `at_m`).
    pub fn new(mut stones: Vec<Stone>) -> Stones {
        stones.sort_by(|a, b| a.at_m.total_cmp(&b.at_m));
        let longest_m = stones.iter().map(|s| s.length_m).fold(0.0, f64::max);
        Stones {
            stones: stones.into(),
            longest_m,
        }
    }

    /// The stones, sorted by `at_m`.
    pub fn as_slice(&self) -> &[Stone] {
        &self.stones
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.stones.is_empty()
    }

    /// Sum of the forces of the stones under a share tip at `x_m` (overlapping stones add)
    /// \[N\]: (horizontal opposing travel, upward).
    #[inline]
    pub fn force_n(&self, x_m: f64) -> [f64; 2] {
        let mut f = [0.0, 0.0];
        if self.stones.is_empty() || x_m.is_nan() {
            return f;
        }
        // Stones beginning at or before x, walked back while one may still reach x.
        let end = self.stones.partition_point(|s| s.at_m <= x_m);
        for s in self.stones[..end].iter().rev() {
            if s.at_m < x_m - self.longest_m {
                break;
            }
            let [h, v] = s.force_n(x_m);
            f[0] += h;
            f[1] += v;
        }
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stone(at_m: f64, length_m: f64, peak_force_n: f64) -> Stone {
        Stone {
            at_m,
            length_m,
            peak_force_n,
            vertical_peak_force_n: 0.5 * peak_force_n,
        }
    }

    #[test]
    fn stone_lookup_equals_the_sum_over_every_stone() {
        // Unsorted, overlapping, one long stone reaching past shorter later ones.
        let list = vec![
            stone(10.0, 0.5, 1000.0),
            stone(2.0, 9.0, 300.0),
            stone(10.2, 0.2, 700.0),
            stone(30.0, 1.0, 50.0),
        ];
        let stones = Stones::new(list.clone());
        for k in 0..4000 {
            let x = k as f64 * 0.01 - 1.0;
            let want = list.iter().fold([0.0, 0.0], |acc, s| {
                let [h, v] = s.force_n(x);
                [acc[0] + h, acc[1] + v]
            });
            let got = stones.force_n(x);
            assert!(
                (got[0] - want[0]).abs() < 1e-9 && (got[1] - want[1]).abs() < 1e-9,
                "{x}: {got:?} against {want:?}"
            );
        }
        assert_eq!(stones.force_n(f64::NAN), [0.0, 0.0]);
    }

    #[test]
    fn half_sine_peaks_at_the_stone_centre() {
        let s = stone(5.0, 0.4, 2000.0);
        assert_eq!(s.force_n(5.0), [0.0, 0.0]);
        assert_eq!(s.force_n(5.4), [0.0, 0.0]);
        let [h, v] = s.force_n(5.2);
        assert!((h - 2000.0).abs() < 1e-9 && (v - 1000.0).abs() < 1e-9);
        let [h, _] = s.force_n(5.1);
        assert!((h - 2000.0 * (std::f64::consts::PI / 4.0).sin()).abs() < 1e-9);
    }

    #[test]
    fn grid_interpolates_and_holds_the_ends() {
        let f = Fluctuation::new(9, 0.1, 1.0, 10.0).unwrap();
        let dx = f.spacing_m();
        assert_eq!(dx, 1.0 / POINTS_PER_CORRELATION_LENGTH);
        let (a, b) = (f.noise(3.0 * dx), f.noise(4.0 * dx));
        let mid = f.noise(3.5 * dx);
        assert!((mid - 0.5 * (a + b)).abs() < 1e-12);
        assert_eq!(f.noise(-5.0), f.noise(0.0));
        assert_eq!(f.noise(f64::NAN), f.noise(0.0));
        assert_eq!(f.noise(1e9), f.noise(10.0 + dx));
        assert!((f.corner_frequency_hz(1.8) - 1.8 / std::f64::consts::TAU).abs() < 1e-15);
        assert!(matches!(
            Fluctuation::new(1, -0.1, 1.0, 10.0),
            Err(FluctuationError::Cv(_))
        ));
        assert!(matches!(
            Fluctuation::new(1, 0.1, 0.0, 10.0),
            Err(FluctuationError::CorrelationLength(_))
        ));
    }
}
