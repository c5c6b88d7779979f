//! The reward of the paper (eqs. 12–13): exponential kernels
//! `r_k = Σ_i Σ_j a_j exp(−b_j h_i²)` on the position error, velocity, body
//! rates, thrust deviation from hover, up-alignment and forward-alignment,
//! combined as
//!
//! `r = r_p (r_forw + r_v + r_Ω) + r_p + r_v + r_up + r_a_abs`.
//!
//! The weights live in `params/reward.toml` ([`RewardTable`]): one
//! [`RewardWeights`] per setting, `paper` and `position-only`. A term with no
//! kernels is zero, so the position-only setting (the paper's library
//! setting, §IV-A) is the same formula with only `position` kernels: `r = r_p`.
//!
//! Inputs ([`RewardInputs`]): `h_p = p − p_ref` (m), `h_v = v` (m/s),
//! `h_Ω = ω` (rad/s), `h_up = 1 − (R e₃)_z`, `h_forw = 1 − (R e₁)_x`, and
//! `h_a_abs,i = (u_i − û_i) / (u_max,i − u_min,i)`: the deviation of each
//! commanded thrust from its hover value as a fraction of the rotor's range
//! (normalized so one set of weights serves every airframe; the paper does
//! not state its unit).

use std::path::Path;

use serde::{Deserialize, Serialize};

/// One exponential kernel `a · exp(−b h²)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Kernel {
    /// Magnitude.
    pub a: f64,
    /// Width: `1/b` is the squared scale of `h` (in `h`'s unit²) at which the
    /// kernel falls to `a/e`.
    pub b: f64,
}

impl Kernel {
    #[inline]
    fn eval(&self, h: f64) -> f64 {
        self.a * (-self.b * h * h).exp()
    }
}

/// `Σ_i Σ_j a_j exp(−b_j h_i²)`.
#[inline]
fn kernel_sum(kernels: &[Kernel], h: &[f64]) -> f64 {
    h.iter()
        .map(|&x| kernels.iter().map(|k| k.eval(x)).sum::<f64>())
        .sum()
}

/// Kernel weights of one reward setting.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardWeights {
    /// On each component of the position error.
    #[serde(default)]
    pub position: Vec<Kernel>,
    /// On each velocity component.
    #[serde(default)]
    pub velocity: Vec<Kernel>,
    /// On each body rate.
    #[serde(default)]
    pub body_rates: Vec<Kernel>,
    /// On `h_up`.
    #[serde(default)]
    pub up: Vec<Kernel>,
    /// On `h_forw`.
    #[serde(default)]
    pub forward: Vec<Kernel>,
    /// On each rotor's normalized thrust deviation from hover.
    #[serde(default)]
    pub thrust: Vec<Kernel>,
    /// Subtracted on the step an episode crashes (≥ 0).
    #[serde(default)]
    pub crash_penalty: f64,
    /// Subtracted each step times `Σ_i |y_i − clamp(y_i, 0, 1)|`, the
    /// allocation net's thrusts beyond their bounds as fractions of each
    /// rotor's range (≥ 0; 0, the default, is off). Training clamps those
    /// thrusts where the daemon's guard replaces them by the QP's: this is
    /// the price of asking a wrench outside the admissible set. Not in the
    /// paper.
    #[serde(default)]
    pub saturation_penalty: f64,
}

/// The quantities the reward is computed from, for one vehicle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RewardInputs<'a> {
    /// `p − p_ref`, m, world.
    pub position_error: [f64; 3],
    /// m/s, world.
    pub velocity: [f64; 3],
    /// rad/s, body.
    pub body_rates: [f64; 3],
    /// Attitude `[w, x, y, z]`, unit, body → world.
    pub attitude: [f64; 4],
    /// `(u_i − û_i) / range_i` per rotor.
    pub thrust_deviation: &'a [f64],
}

/// The individual terms, for logging and tests.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RewardTerms {
    /// `r_p`.
    pub position: f64,
    /// `r_v`.
    pub velocity: f64,
    /// `r_Ω`.
    pub body_rates: f64,
    /// `r_up`.
    pub up: f64,
    /// `r_forw`.
    pub forward: f64,
    /// `r_a_abs`.
    pub thrust: f64,
}

impl RewardTerms {
    /// `r_p (r_forw + r_v + r_Ω) + r_p + r_v + r_up + r_a_abs`.
    pub fn total(&self) -> f64 {
        self.position * (self.forward + self.velocity + self.body_rates)
            + self.position
            + self.velocity
            + self.up
            + self.thrust
    }
}

/// `h_up = 1 − (R e₃)_z` and `h_forw = 1 − (R e₁)_x` of `[w, x, y, z]`.
pub fn alignment(q: &[f64; 4]) -> (f64, f64) {
    let [_, x, y, z] = *q;
    let r33 = 1.0 - 2.0 * (x * x + y * y);
    let r11 = 1.0 - 2.0 * (y * y + z * z);
    (1.0 - r33, 1.0 - r11)
}

impl RewardWeights {
    /// The terms of the reward for `inputs`.
    pub fn terms(&self, inputs: &RewardInputs<'_>) -> RewardTerms {
        let (h_up, h_forw) = alignment(&inputs.attitude);
        RewardTerms {
            position: kernel_sum(&self.position, &inputs.position_error),
            velocity: kernel_sum(&self.velocity, &inputs.velocity),
            body_rates: kernel_sum(&self.body_rates, &inputs.body_rates),
            up: kernel_sum(&self.up, &[h_up]),
            forward: kernel_sum(&self.forward, &[h_forw]),
            thrust: kernel_sum(&self.thrust, inputs.thrust_deviation),
        }
    }

    /// The reward for `inputs` (eq. 13).
    pub fn reward(&self, inputs: &RewardInputs<'_>) -> f64 {
        self.terms(inputs).total()
    }

    /// Whether this setting uses the thrust term (the env then computes
    /// thrust deviations).
    pub fn uses_thrust(&self) -> bool {
        !self.thrust.is_empty()
    }

    /// Refuses negative or non-finite weights, naming the term.
    pub fn validate(&self, setting: &str) -> Result<(), String> {
        let terms = [
            ("position", &self.position),
            ("velocity", &self.velocity),
            ("body_rates", &self.body_rates),
            ("up", &self.up),
            ("forward", &self.forward),
            ("thrust", &self.thrust),
        ];
        for (name, kernels) in terms {
            for (j, k) in kernels.iter().enumerate() {
                if !(k.a.is_finite() && k.b.is_finite() && k.b >= 0.0) {
                    return Err(format!(
                        "[{setting}] {name}[{j}] = {{ a = {}, b = {} }}: a must be finite and b ≥ 0",
                        k.a, k.b
                    ));
                }
            }
        }
        if !(self.crash_penalty.is_finite() && self.crash_penalty >= 0.0) {
            return Err(format!(
                "[{setting}] crash_penalty = {} must be ≥ 0",
                self.crash_penalty
            ));
        }
        if !(self.saturation_penalty.is_finite() && self.saturation_penalty >= 0.0) {
            return Err(format!(
                "[{setting}] saturation_penalty = {} must be ≥ 0",
                self.saturation_penalty
            ));
        }
        if self.position.is_empty() {
            return Err(format!("[{setting}] needs at least one position kernel"));
        }
        Ok(())
    }
}

/// Which reward setting to train with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RewardKind {
    /// All terms (eq. 13).
    Paper,
    /// Position terms only (the library's low-fidelity setting).
    PositionOnly,
}

impl RewardKind {
    /// `paper` or `position-only`.
    pub fn name(self) -> &'static str {
        match self {
            RewardKind::Paper => "paper",
            RewardKind::PositionOnly => "position-only",
        }
    }
}

impl std::str::FromStr for RewardKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "paper" => Ok(RewardKind::Paper),
            "position-only" => Ok(RewardKind::PositionOnly),
            other => Err(format!(
                "unknown reward `{other}` (expected paper or position-only)"
            )),
        }
    }
}

/// `params/reward.toml`: both settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RewardTable {
    /// The full reward.
    pub paper: RewardWeights,
    /// Position terms only.
    pub position_only: RewardWeights,
}

/// The text of the shipped `params/reward.toml`.
const SHIPPED_REWARD_TOML: &str = include_str!("../../../params/reward.toml");

impl RewardTable {
    /// Reads and validates a reward file; errors name the file and the term.
    pub fn load(path: &Path) -> Result<Self, String> {
        let text =
            wrenchpilot::files::read_bounded_string(path, wrenchpilot::files::TEXT_FILE_LIMIT)
                .map_err(|e| format!("{}: cannot read: {e}", path.display()))?;
        RewardTable::parse(&text, path)
    }

    /// Parses and validates a reward table's text; `path` names it in errors.
    fn parse(text: &str, path: &Path) -> Result<Self, String> {
        let table: RewardTable = toml::from_str(text).map_err(|e| {
            format!(
                "{}: {}",
                path.display(),
                e.to_string().lines().next().unwrap_or_default()
            )
        })?;
        table
            .paper
            .validate("paper")
            .and_then(|_| table.position_only.validate("position_only"))
            .map_err(|e| format!("{}: {e}", path.display()))?;
        Ok(table)
    }

    /// The shipped `params/reward.toml`, embedded in the binary at build
    /// time (so an installed binary needs no checkout).
    pub fn shipped() -> Result<Self, String> {
        RewardTable::parse(
            SHIPPED_REWARD_TOML,
            Path::new("params/reward.toml (built in)"),
        )
    }

    /// The weights of one setting.
    pub fn get(&self, kind: RewardKind) -> &RewardWeights {
        match kind {
            RewardKind::Paper => &self.paper,
            RewardKind::PositionOnly => &self.position_only,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k(a: f64, b: f64) -> Kernel {
        Kernel { a, b }
    }

    #[test]
    fn hand_computed_values_on_constructed_states() {
        let w = RewardWeights {
            position: vec![k(1.0, 2.0)],
            velocity: vec![k(0.5, 1.0)],
            body_rates: vec![k(0.25, 4.0)],
            up: vec![k(0.3, 1.0)],
            forward: vec![k(0.2, 1.0)],
            thrust: vec![k(0.1, 10.0)],
            crash_penalty: 0.0,
            saturation_penalty: 0.0,
        };
        // Hovering exactly at the target, level, at hover thrust: every
        // kernel at its peak. r_p = 3, r_v = 1.5, r_Ω = 0.75, r_up = 0.3,
        // r_forw = 0.2, r_a = 0.4 (4 rotors):
        // r = 3 (0.2 + 1.5 + 0.75) + 3 + 1.5 + 0.3 + 0.4 = 12.55.
        let zero = [0.0; 4];
        let at_target = RewardInputs {
            position_error: [0.0; 3],
            velocity: [0.0; 3],
            body_rates: [0.0; 3],
            attitude: [1.0, 0.0, 0.0, 0.0],
            thrust_deviation: &zero,
        };
        assert!((w.reward(&at_target) - 12.55).abs() < 1e-12);
        // 1 m east, rolled 90° (body z along world −y: h_up = 1, body x still
        // along world x: h_forw = 0), moving 1 m/s up, rotor 1 0.1 above hover.
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let dev = [0.1, 0.0, 0.0, 0.0];
        let inputs = RewardInputs {
            position_error: [1.0, 0.0, 0.0],
            velocity: [0.0, 0.0, 1.0],
            body_rates: [0.0; 3],
            attitude: [s, s, 0.0, 0.0],
            thrust_deviation: &dev,
        };
        let rp = (-2.0f64).exp() + 2.0;
        let rv = 0.5 * (-1.0f64).exp() + 1.0;
        let rw = 0.75;
        let rup = 0.3 * (-1.0f64).exp();
        let rf = 0.2;
        let ra = 0.1 * (-0.1f64).exp() + 0.3;
        let expect = rp * (rf + rv + rw) + rp + rv + rup + ra;
        let t = w.terms(&inputs);
        assert!((t.up - rup).abs() < 1e-12, "{t:?}");
        assert!((w.reward(&inputs) - expect).abs() < 1e-12);
        // Position-only: only r_p.
        let p = RewardWeights {
            position: vec![k(1.0, 2.0)],
            velocity: vec![],
            body_rates: vec![],
            up: vec![],
            forward: vec![],
            thrust: vec![],
            crash_penalty: 0.0,
            saturation_penalty: 0.0,
        };
        assert!((p.reward(&inputs) - rp).abs() < 1e-12);
    }

    #[test]
    fn alignment_of_yaw_and_flip() {
        let (up, forw) = alignment(&[1.0, 0.0, 0.0, 0.0]);
        assert_eq!((up, forw), (0.0, 0.0));
        // Yaw 90°: up stays aligned, body x along world y.
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let (up, forw) = alignment(&[s, 0.0, 0.0, s]);
        assert!(up.abs() < 1e-12 && (forw - 1.0).abs() < 1e-12);
        // Upside down about x: h_up = 2.
        let (up, _) = alignment(&[0.0, 1.0, 0.0, 0.0]);
        assert!((up - 2.0).abs() < 1e-12);
    }

    #[test]
    fn shipped_table_loads_and_bad_weights_are_named() {
        let t = RewardTable::shipped().unwrap();
        assert!(t.position_only.velocity.is_empty());
        let mut bad = t.paper.clone();
        bad.velocity[0].b = -1.0;
        let err = bad.validate("paper").unwrap_err();
        assert!(err.contains("velocity[0]"), "{err}");
    }
}
