//! Range-checked command-line numbers: each flag's parser states its range,
//! so an absurd value (`--episodes 0`, `--rate 1e9`, `--n-envs 1e11`) is
//! a usage error naming the flag, not a panic or a huge allocation later.
//! For clap: `#[arg(long, value_parser = arg_range::real(1.0, 2000.0))]`.

/// Whether `v` is finite and within `lo..=hi`: the one range test of
/// flags (here) and of settings files (daemon, PPO).
pub fn within(v: f64, lo: f64, hi: f64) -> bool {
    v.is_finite() && (lo..=hi).contains(&v)
}

/// A parser of finite reals within `lo..=hi`.
pub fn real(lo: f64, hi: f64) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync {
    move |s: &str| {
        let v: f64 = s.trim().parse().map_err(|e| format!("`{s}`: {e}"))?;
        if within(v, lo, hi) {
            Ok(v)
        } else {
            Err(format!("{v} is outside {lo}..={hi}"))
        }
    }
}

/// A parser of integers within `lo..=hi` (written plainly, `1e6` is not
/// an integer).
pub fn count(lo: u64, hi: u64) -> impl Fn(&str) -> Result<u64, String> + Clone + Send + Sync {
    move |s: &str| {
        let v: u64 = s.trim().parse().map_err(|e| format!("`{s}`: {e}"))?;
        if (lo..=hi).contains(&v) {
            Ok(v)
        } else {
            Err(format!("{v} is outside {lo}..={hi}"))
        }
    }
}

/// [`count`] for `usize` flags.
pub fn size(lo: usize, hi: usize) -> impl Fn(&str) -> Result<usize, String> + Clone + Send + Sync {
    let inner = count(lo as u64, hi as u64);
    move |s: &str| inner(s).map(|v| v as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_outside_the_range_or_not_numbers_are_refused() {
        let rate = real(1.0, 2000.0);
        assert_eq!(rate("250"), Ok(250.0));
        for bad in ["0", "1e9", "nan", "inf", "-3", "fast"] {
            assert!(rate(bad).is_err(), "{bad}");
        }
        let episodes = size(1, 1_000_000);
        assert_eq!(episodes("1000"), Ok(1000));
        for bad in ["0", "1000001", "-1", "1e3", "99999999999999999999999"] {
            assert!(episodes(bad).is_err(), "{bad}");
        }
    }
}
