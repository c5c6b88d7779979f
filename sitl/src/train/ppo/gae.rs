//! Generalized advantage estimation (Schulman et al. 2016) over a rollout
//! stored time-major: entry `t·N + e` is environment `e` at step `t`.
//!
//! `δ_t = r_t + γ V(s_{t+1}) (1 − end_t) − V(s_t)`,
//! `A_t = δ_t + γ λ (1 − end_t) A_{t+1}`, returns `A_t + V(s_t)`.
//!
//! `end_t` marks any episode end. A timeout is not terminal for the value:
//! the caller adds `γ V(s_final)` to that step's reward before calling (the
//! usual bootstrap of truncated episodes), so both kinds of end cut the
//! recursion here.

/// Fills `advantages` and `returns` (`T × N`) from `rewards`, `values` and
/// `ends` (`T × N`) and the values of the observations after the last step
/// (`N`).
#[allow(clippy::too_many_arguments)]
pub fn gae(
    n_envs: usize,
    rewards: &[f32],
    values: &[f32],
    ends: &[bool],
    last_values: &[f32],
    gamma: f64,
    lambda: f64,
    advantages: &mut [f32],
    returns: &mut [f32],
) {
    let t_len = rewards.len() / n_envs;
    assert_eq!(values.len(), rewards.len());
    assert_eq!(ends.len(), rewards.len());
    assert_eq!(last_values.len(), n_envs);
    for e in 0..n_envs {
        let mut next_adv = 0.0f64;
        let mut next_value = last_values[e] as f64;
        for t in (0..t_len).rev() {
            let k = t * n_envs + e;
            let live = if ends[k] { 0.0 } else { 1.0 };
            let delta = rewards[k] as f64 + gamma * next_value * live - values[k] as f64;
            let adv = delta + gamma * lambda * live * next_adv;
            advantages[k] = adv as f32;
            returns[k] = (adv + values[k] as f64) as f32;
            next_adv = adv;
            next_value = values[k] as f64;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `A_t = Σ_{l ≥ 0} (γλ)^l δ_{t+l}` within the episode, by direct sums.
    #[test]
    fn matches_the_direct_sum_of_discounted_deltas() {
        let (n, t_len) = (3usize, 7usize);
        let (gamma, lambda) = (0.97, 0.9);
        let r: Vec<f32> = (0..n * t_len)
            .map(|k| ((k * 7 % 11) as f32) * 0.3 - 1.0)
            .collect();
        let v: Vec<f32> = (0..n * t_len)
            .map(|k| ((k * 5 % 13) as f32) * 0.2)
            .collect();
        let ends: Vec<bool> = (0..n * t_len).map(|k| k % 9 == 4).collect();
        let last = [0.5f32, -0.3, 1.1];
        let (mut adv, mut ret) = (vec![0.0; n * t_len], vec![0.0; n * t_len]);
        gae(n, &r, &v, &ends, &last, gamma, lambda, &mut adv, &mut ret);
        for e in 0..n {
            let value_next = |t: usize| {
                if t + 1 < t_len {
                    v[(t + 1) * n + e] as f64
                } else {
                    last[e] as f64
                }
            };
            let delta = |t: usize| {
                let k = t * n + e;
                let live = if ends[k] { 0.0 } else { 1.0 };
                r[k] as f64 + gamma * value_next(t) * live - v[k] as f64
            };
            for t in 0..t_len {
                let mut a = 0.0;
                let mut w = 1.0;
                for l in t..t_len {
                    a += w * delta(l);
                    if ends[l * n + e] {
                        break;
                    }
                    w *= gamma * lambda;
                }
                let k = t * n + e;
                assert!(
                    (adv[k] as f64 - a).abs() < 1e-5,
                    "env {e} t {t}: {} vs {a}",
                    adv[k]
                );
                assert!((ret[k] as f64 - (a + v[k] as f64)).abs() < 1e-5);
            }
        }
    }
}
