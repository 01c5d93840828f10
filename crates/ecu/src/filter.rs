//! First-order low-pass filter with exact (zero-order-hold) discretisation.

use std::f64::consts::TAU;

/// First-order low-pass `tau dy/dt = u - y`, discretised exactly for an input held constant
/// over the step (zero-order hold):
///
/// `y[k+1] = y[k] + (1 - exp(-dt / tau)) (u[k] - y[k])`, `tau = 1 / (2 pi f_c)`.
///
/// The step response therefore equals `1 - exp(-t / tau)` at every sample, whatever `dt`.
/// The exponential moving average of the learned draft reference is the same recursion with
/// its own time constant. The first sample initialises the output (no start-up transient).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LowPass {
    y: Option<f64>,
}

impl LowPass {
    /// Time constant of a cut-off frequency [Hz -> s].
    pub fn tau_of_cutoff_s(cutoff_hz: f64) -> f64 {
        1.0 / (TAU * cutoff_hz)
    }

    /// Advance by `dt_s` with input `u` held over the step, time constant `tau_s`.
    pub fn update(&mut self, u: f64, dt_s: f64, tau_s: f64) -> f64 {
        let y = match self.y {
            None => u,
            Some(y) => y + (1.0 - (-dt_s / tau_s).exp()) * (u - y),
        };
        self.y = Some(y);
        y
    }

    /// The current output, if initialised.
    pub fn value(&self) -> Option<f64> {
        self.y
    }

    /// Forget the state; the next sample initialises it again.
    pub fn reset(&mut self) {
        self.y = None;
    }

    /// Set the output.
    pub fn set(&mut self, y: f64) {
        self.y = Some(y);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_response_is_exact_at_any_step_size() {
        let fc = 2.0;
        let tau = LowPass::tau_of_cutoff_s(fc);
        for dt in [0.001, 0.01, 0.05, 0.1] {
            let mut f = LowPass::default();
            f.set(0.0);
            let mut t = 0.0;
            for _ in 0..200 {
                let y = f.update(1.0, dt, tau);
                t += dt;
                let exact = 1.0 - (-TAU * fc * t).exp();
                assert!((y - exact).abs() < 1e-12, "dt {dt} t {t}: {y} vs {exact}");
            }
        }
    }

    #[test]
    fn first_sample_initialises() {
        let mut f = LowPass::default();
        assert_eq!(f.value(), None);
        assert_eq!(f.update(5.0, 0.01, 1.0), 5.0);
        f.reset();
        assert_eq!(f.value(), None);
    }
}
