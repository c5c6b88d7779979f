//! A transport delay between a motor command being computed and reaching
//! the motors (state estimate age, link, autopilot, ESC), for a plant that
//! holds one command per step.
//!
//! A delay of `d = (k + f)·dt` (whole steps `k`, fraction `f ∈ [0, 1)`)
//! means that over a step the command of `k + 1` steps ago acts for
//! `f·dt` and the command of `k` steps ago for the rest. The plant gets
//! their time-weighted mean `f·u[t−k−1] + (1 − f)·u[t−k]`: exact for the
//! thrust impulse the step delivers, and off in how it is spread over the
//! step by a term of order `f·dt/τ` through a motor lag `τ`.

use super::PlantError;

/// The delay line of one vehicle's commands (allocates only when built).
#[derive(Clone, Debug)]
pub struct CommandDelay {
    rotors: usize,
    /// Whole steps of delay.
    steps: usize,
    /// Fraction of the step the older command acts.
    fraction: f64,
    /// The last `capacity` commands, rotor-major rows, newest at `head`.
    history: Vec<f64>,
    capacity: usize,
    head: usize,
}

impl CommandDelay {
    /// A delay line for `rotors` motors and delays up to `max_s` (s) at
    /// step `dt` (s), set to no delay.
    pub fn new(rotors: usize, max_s: f64, dt: f64) -> Result<Self, PlantError> {
        if !(dt > 0.0 && dt.is_finite()) {
            return Err(PlantError::Config(format!(
                "command delay: step {dt} s must be positive"
            )));
        }
        if !(max_s >= 0.0 && max_s.is_finite()) {
            return Err(PlantError::Config(format!(
                "command delay: {max_s} s must be finite and not negative"
            )));
        }
        let capacity = (max_s / dt).floor() as usize + 2;
        Ok(CommandDelay {
            rotors,
            steps: 0,
            fraction: 0.0,
            history: vec![0.0; capacity * rotors],
            capacity,
            head: 0,
        })
    }

    /// The longest delay this line holds, s, at step `dt`.
    pub fn max_s(&self, dt: f64) -> f64 {
        (self.capacity - 2) as f64 * dt + dt * (1.0 - f64::EPSILON)
    }

    /// Sets the delay to `delay_s` (s, clamped to what the line holds) at
    /// step `dt`, and fills the line with `command`: as if it had been
    /// commanded for as long as the delay.
    pub fn reset(&mut self, delay_s: f64, dt: f64, command: &[f64]) {
        let d = (delay_s.max(0.0) / dt).min((self.capacity - 1) as f64 - 1e-9);
        self.steps = d.floor() as usize;
        self.fraction = d - self.steps as f64;
        self.refill(command);
    }

    /// Fills the line with `command`, keeping the delay.
    pub fn refill(&mut self, command: &[f64]) {
        for row in self.history.chunks_mut(self.rotors) {
            row.copy_from_slice(&command[..self.rotors]);
        }
        self.head = 0;
    }

    /// Takes this step's `command` and replaces it, in place, by what
    /// reaches the motors over the step.
    pub fn apply(&mut self, command: &mut [f64]) {
        if self.steps == 0 && self.fraction == 0.0 {
            return;
        }
        let n = self.rotors;
        self.head = (self.head + 1) % self.capacity;
        self.history[self.head * n..(self.head + 1) * n].copy_from_slice(&command[..n]);
        let at = |k: usize| (self.head + self.capacity - k) % self.capacity * n;
        let (newer, older) = (at(self.steps), at(self.steps + 1));
        let f = self.fraction;
        for (i, c) in command[..n].iter_mut().enumerate() {
            *c = f * self.history[older + i] + (1.0 - f) * self.history[newer + i];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A step command sequence through the line, rotor 0 only.
    fn run(delay_s: f64, dt: f64, commands: &[f64]) -> Vec<f64> {
        let mut d = CommandDelay::new(2, 0.03, dt).unwrap();
        d.reset(delay_s, dt, &[commands[0], -1.0]);
        commands
            .iter()
            .map(|&c| {
                let mut u = [c, -1.0];
                d.apply(&mut u);
                assert_eq!(u[1], -1.0, "rotor 1 held");
                u[0]
            })
            .collect()
    }

    #[test]
    fn no_delay_passes_the_command_through() {
        assert_eq!(run(0.0, 0.01, &[0.0, 1.0, 2.0, 3.0]), [0.0, 1.0, 2.0, 3.0]);
    }

    #[test]
    fn whole_steps_shift_and_fractions_blend_by_time() {
        let u = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(run(0.01, 0.01, &u), [0.0, 0.0, 1.0, 2.0, 3.0, 4.0]);
        assert_eq!(run(0.02, 0.01, &u), [0.0, 0.0, 0.0, 1.0, 2.0, 3.0]);
        // 4 ms of a 10 ms step: 0.4 of the previous command.
        let got = run(0.004, 0.01, &u);
        for (g, want) in got.iter().zip([0.0, 0.6, 1.6, 2.6, 3.6, 4.6]) {
            assert!((g - want).abs() < 1e-12, "{got:?}");
        }
        // 14 ms: 0.4 of two steps ago, 0.6 of one step ago.
        let got = run(0.014, 0.01, &u);
        for (g, want) in got.iter().zip([0.0, 0.0, 0.6, 1.6, 2.6, 3.6]) {
            assert!((g - want).abs() < 1e-12, "{got:?}");
        }
    }

    #[test]
    fn the_impulse_over_a_step_is_the_delayed_commands() {
        // Against the delayed piecewise-constant command integrated finely:
        // the impulse of each step equals the line's output times dt.
        let dt = 0.01;
        let delay = 0.0137;
        let u: Vec<f64> = (0..20).map(|k| ((k * 7919) % 13) as f64).collect();
        let got = run(delay, dt, &u);
        let sub = 10_000;
        for (k, g) in got.iter().enumerate().skip(3) {
            let mut impulse = 0.0;
            for j in 0..sub {
                let t = (k as f64 + (j as f64 + 0.5) / sub as f64) * dt - delay;
                impulse += u[(t / dt).floor() as usize] * dt / sub as f64;
            }
            assert!((impulse - g * dt).abs() < 1e-3 * dt, "step {k}");
        }
    }

    #[test]
    fn a_delay_past_the_line_is_clamped_and_bad_settings_refused() {
        let mut d = CommandDelay::new(1, 0.01, 0.01).unwrap();
        assert!(d.max_s(0.01) < 0.02 && d.max_s(0.01) > 0.0199);
        d.reset(1.0, 0.01, &[0.0]);
        let mut out = Vec::new();
        for c in [1.0, 2.0, 3.0, 4.0] {
            let mut u = [c];
            d.apply(&mut u);
            out.push(u[0]);
        }
        assert!(out.iter().all(|v| v.is_finite()));
        assert!(CommandDelay::new(1, -1.0, 0.01).is_err());
        assert!(CommandDelay::new(1, 0.01, 0.0).is_err());
        assert!(CommandDelay::new(1, f64::NAN, 0.01).is_err());
    }
}
