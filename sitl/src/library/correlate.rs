//! The paper's Table I: does a similarity measure predict how much a
//! jump-start saves? Entries of the library are retrained, each from other
//! entries of its rotor count, and the interactions each needs to reach a
//! goal are compared with its own from-scratch training (its entry's
//! learning curve); the Spearman correlation of each measure with the
//! interactions saved, and its p-value, are reported per rotor count and
//! goal level.

use std::path::{Path, PathBuf};

use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use wrenchpilot::Airframe;
use wrenchpilot::policy::{AllocationKind, NetAllocator};

use super::build::{IndexRow, LIBRARY_FILE, LibraryIndex};
use super::entry::{ENTRY_FILE, EntryRecord, EntrySettings, det_success_curve, run_options};
use super::reward_measure::{RewardMeasureSettings, m_r};
use super::select::{SelectError, best_seed, entry_checkpoint, library_reward, read_toml};
use super::similarity::{m_c, m_wd};
use crate::env::FrozenAllocation;
use crate::train::ppo::{PpoConfig, checkpoint, setup, train};

/// Goal levels of the deterministic success at which savings are read.
pub const GOALS: [f64; 4] = [0.5, 0.7, 0.9, 0.95];

/// Shuffles of the permutation test behind each p-value.
pub const PERMUTATIONS: usize = 10_000;

/// One retraining: `target` initialized from `source`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct PairRun {
    /// The entry retrained.
    pub target: String,
    /// The entry it started from.
    pub source: String,
    /// Rotor count.
    pub rotors: usize,
    /// `m_c`, `m_wd`, `m_r` of the pair.
    pub m_c: f64,
    /// See above.
    pub m_wd: f64,
    /// See above.
    pub m_r: f64,
    /// Interactions saved against the target's scratch run, per goal of
    /// [`GOALS`] (NaN where either did not reach it).
    pub saved: Vec<f64>,
}

/// One row of `correlation.csv`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct CorrelationRow {
    /// `c`, `wd` or `r`.
    pub measure: &'static str,
    /// Rotor count.
    pub rotors: usize,
    /// Goal level (deterministic success).
    pub goal: f64,
    /// |Spearman ρ| of the measure and the interactions saved.
    pub abs_rho: f64,
    /// ρ itself: a useful measure has m_r positive (a higher return saves
    /// more) and m_c, m_wd negative (a nearer airframe saves more).
    pub rho: f64,
    /// Two-sided permutation p-value.
    pub p_value: f64,
    /// Pairs it is over.
    pub pairs: usize,
}

/// Average ranks (1-based) of `x`, ties sharing their mean rank.
pub fn ranks(x: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..x.len()).collect();
    idx.sort_by(|&a, &b| x[a].total_cmp(&x[b]));
    let mut r = vec![0.0; x.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && x[idx[j + 1]] == x[idx[i]] {
            j += 1;
        }
        let mean = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            r[k] = mean;
        }
        i = j + 1;
    }
    r
}

fn pearson(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    sab / (saa * sbb).sqrt()
}

/// Spearman's ρ of `a` and `b`.
pub fn spearman(a: &[f64], b: &[f64]) -> f64 {
    pearson(&ranks(a), &ranks(b))
}

/// ρ and its two-sided permutation p-value: the fraction of `shuffles`
/// seeded reorderings of `b` whose |ρ| is at least the observed one (with
/// the observed counted once, so it is never 0).
pub fn spearman_test(a: &[f64], b: &[f64], shuffles: usize, seed: u64) -> (f64, f64) {
    let rho = spearman(a, b);
    let (ra, mut rb) = (ranks(a), ranks(b));
    let mut rng = StdRng::seed_from_u64(seed);
    let mut at_least = 1usize;
    for _ in 0..shuffles {
        rb.shuffle(&mut rng);
        if pearson(&ra, &rb).abs() >= rho.abs() - 1e-12 {
            at_least += 1;
        }
    }
    (rho, at_least as f64 / (shuffles + 1) as f64)
}

/// Interactions at which a learning curve (`learning_curve.csv`) first
/// shows a deterministic success of at least `goal`.
fn first_reached(curve: &[(f64, f64)], goal: f64) -> f64 {
    curve
        .iter()
        .find(|(_, s)| *s >= goal)
        .map_or(f64::NAN, |(n, _)| *n)
}

fn read_curve(path: &Path) -> Result<Vec<(f64, f64)>, SelectError> {
    let text = wrenchpilot::files::read_bounded_string(path, wrenchpilot::files::TEXT_FILE_LIMIT)
        .map_err(|e| SelectError::File {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name);
    let (Some(n), Some(d)) = (col("env_steps"), col("det_success")) else {
        return Err(SelectError::File {
            path: path.to_path_buf(),
            message: "no env_steps and det_success columns".into(),
        });
    };
    Ok(lines
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((f.get(n)?.parse().ok()?, f.get(d)?.parse().ok()?))
        })
        .filter(|(_, s): &(f64, f64)| s.is_finite())
        .collect())
}

/// Interactions saved at `goal`: the scratch run's interactions to it less
/// the jump-started run's. A jump-started run that never reached it is
/// counted at its whole budget `max_steps` (censored: it saved at most
/// that), so the pairs that transfer worst stay in the ranking instead of
/// dropping out of it; NaN only where the scratch run never reached it.
fn saved_at(scratch: &[(f64, f64)], run: &[(f64, f64)], goal: f64, max_steps: f64) -> f64 {
    let reached = first_reached(run, goal);
    first_reached(scratch, goal) - if reached.is_nan() { max_steps } else { reached }
}

/// What [`correlate_runs`] reports while it works.
pub enum CorrelateProgress<'a> {
    /// Pair `k` of `total` (target, source) is about to be retrained.
    Run(usize, usize, &'a str, &'a str),
    /// A pair finished.
    Done(&'a PairRun),
}

/// Retrains up to `pairs_per_target` (target, source) pairs per learned
/// entry of the library (sources drawn at random among the other learned
/// entries of its rotor count, `seed`), each with the library's training
/// settings (its interaction budget replaced by `max_steps` when given)
/// from the source's checkpoint; returns every pair with its three
/// measures and interactions saved.
pub fn correlate_runs(
    library: &Path,
    pairs_per_target: usize,
    seed: u64,
    max_steps: Option<u64>,
    out: &Path,
    mut progress: impl FnMut(CorrelateProgress),
) -> Result<Vec<PairRun>, SelectError> {
    let index: LibraryIndex = read_toml(&library.join(LIBRARY_FILE))?;
    let mut settings: EntrySettings = index.settings.entry.clone();
    if let Some(m) = max_steps {
        settings.max_steps = m;
    }
    let learned: Vec<&IndexRow> = index
        .entries
        .iter()
        .filter(|r| r.status == "learned")
        .collect();
    let mut rng = StdRng::seed_from_u64(seed);
    let mut plan = Vec::new();
    for t in &learned {
        let mut others: Vec<&IndexRow> = learned
            .iter()
            .copied()
            .filter(|s| s.rotors == t.rotors && s.name != t.name)
            .collect();
        others.shuffle(&mut rng);
        for s in others.into_iter().take(pairs_per_target) {
            plan.push((*t, s));
        }
    }
    let reward = library_reward()?;
    let mut runs = Vec::new();
    for (k, (t, s)) in plan.iter().enumerate() {
        progress(CorrelateProgress::Run(k, plan.len(), &t.name, &s.name));
        let err = |message: String| SelectError::Entry {
            entry: t.name.clone(),
            message,
        };
        let tdir = library.join("entries").join(&t.name);
        let t_af_path = tdir.join("airframe.toml");
        let t_af = Airframe::load(&t_af_path).map_err(|e| err(e.to_string()))?;
        let s_af = Airframe::load(&library.join("entries").join(&s.name).join("airframe.toml"))
            .map_err(|e| err(e.to_string()))?;
        // Scratch: the target's own entry training (its best seed).
        let record: EntryRecord = read_toml(&tdir.join(ENTRY_FILE))?;
        let t_seed = best_seed(&record).ok_or_else(|| err("no seed reached the goal".into()))?;
        let scratch = read_curve(&tdir.join(format!("seed-{t_seed}/learning_curve.csv")))?;
        // The measures.
        let source_ck = entry_checkpoint(library, &s.name)?;
        let alloc_dir = tdir.join("alloc");
        let net = NetAllocator::load(&alloc_dir, AllocationKind::Unconstrained, &t_af)
            .map_err(|e| err(e.to_string()))?;
        let alloc = FrozenAllocation::from_onnx(net.net()).map_err(|e| err(e.to_string()))?;
        let (learner, _) =
            checkpoint::load(&source_ck, &PpoConfig::default()).map_err(|e| err(e.to_string()))?;
        let r = m_r(
            &learner,
            &t_af,
            alloc,
            reward.clone(),
            &RewardMeasureSettings::default(),
        )
        .map_err(|e| err(e.to_string()))?;
        let c = m_c(&t_af, &s_af).map_err(|e| err(e.to_string()))?;
        let wd = m_wd(&t_af, &s_af, 1).map_err(|e| err(e.to_string()))?;
        // The retraining, seeded per pair.
        let run_seed: u64 = rng.random();
        let mut opts = run_options(
            &t_af_path,
            out.join(format!("{}-from-{}", t.name, s.name)),
            &alloc_dir,
            run_seed,
            &settings,
        );
        opts.init_from = Some(source_ck);
        // A measuring run stops at its goal (entries train past theirs).
        opts.past_goal_steps = 0;
        let mut st = setup(&opts).map_err(|e| err(e.to_string()))?;
        train(&mut st, &opts, |_| {}).map_err(|e| err(e.to_string()))?;
        let curve = det_success_curve(&st.ppo.learner.curve);
        let budget = settings.max_steps as f64;
        let saved = GOALS
            .iter()
            .map(|&g| saved_at(&scratch, &curve, g, budget))
            .collect();
        let run = PairRun {
            target: t.name.clone(),
            source: s.name.clone(),
            rotors: t.rotors,
            m_c: c,
            m_wd: wd,
            m_r: r.mean_return,
            saved,
        };
        progress(CorrelateProgress::Done(&run));
        runs.push(run);
    }
    Ok(runs)
}

/// The rows of `correlation.csv`: per measure, rotor count and goal, |ρ|
/// of the measure against the interactions saved over the pairs where
/// both runs reached the goal.
pub fn correlation_rows(runs: &[PairRun]) -> Vec<CorrelationRow> {
    let mut rows = Vec::new();
    let mut rotor_counts: Vec<usize> = runs.iter().map(|r| r.rotors).collect();
    rotor_counts.sort_unstable();
    rotor_counts.dedup();
    for (measure, get) in [
        ("c", (|r: &PairRun| r.m_c) as fn(&PairRun) -> f64),
        ("wd", |r: &PairRun| r.m_wd),
        ("r", |r: &PairRun| r.m_r),
    ] {
        for &rotors in &rotor_counts {
            for (g, &goal) in GOALS.iter().enumerate() {
                let (xs, ys): (Vec<f64>, Vec<f64>) = runs
                    .iter()
                    .filter(|r| r.rotors == rotors && r.saved[g].is_finite())
                    .map(|r| (get(r), r.saved[g]))
                    .unzip();
                if xs.len() < 3 {
                    continue;
                }
                let (rho, p) = spearman_test(&xs, &ys, PERMUTATIONS, 0x007A_B1E1);
                rows.push(CorrelationRow {
                    measure,
                    rotors,
                    goal,
                    abs_rho: rho.abs(),
                    rho,
                    p_value: p,
                    pairs: xs.len(),
                });
            }
        }
    }
    rows
}

/// Writes `pairs.csv` and `correlation.csv` to `out`.
pub fn write_correlation(
    out: &Path,
    runs: &[PairRun],
    rows: &[CorrelationRow],
) -> std::io::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out)?;
    let mut text = String::from("target,source,rotors,m_c,m_wd,m_r");
    for g in GOALS {
        text.push_str(&format!(",saved_at_{g}"));
    }
    text.push('\n');
    for r in runs {
        text.push_str(&format!(
            "{},{},{},{},{},{}",
            r.target, r.source, r.rotors, r.m_c, r.m_wd, r.m_r
        ));
        for s in &r.saved {
            text.push_str(&format!(",{s}"));
        }
        text.push('\n');
    }
    let pairs = out.join("pairs.csv");
    std::fs::write(&pairs, text)?;
    let mut text = String::from("measure,rotors,goal,abs_rho,p_value,rho,pairs\n");
    for r in rows {
        text.push_str(&format!(
            "{},{},{},{:.4},{:.4},{:.4},{}\n",
            r.measure, r.rotors, r.goal, r.abs_rho, r.p_value, r.rho, r.pairs
        ));
    }
    let corr = out.join("correlation.csv");
    std::fs::write(&corr, text)?;
    Ok(vec![pairs, corr])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_carry_the_sign_and_skip_pairs_without_a_saving() {
        // Eight quad pairs: saving grows with m_r, shrinks with m_c; m_wd
        // is unrelated (alternating). At goal 0.95 two pairs have no
        // saving (the scratch run never got there) and are left out.
        let runs: Vec<PairRun> = (0..8)
            .map(|i| PairRun {
                target: format!("t{i}"),
                source: format!("s{i}"),
                rotors: 4,
                m_c: 10.0 - i as f64,
                m_wd: if i % 2 == 0 { 1.0 } else { 2.0 } + 0.01 * i as f64,
                m_r: 100.0 * i as f64,
                saved: vec![
                    i as f64,
                    i as f64,
                    i as f64,
                    if i < 2 { f64::NAN } else { i as f64 },
                ],
            })
            .collect();
        let rows = correlation_rows(&runs);
        assert_eq!(rows.len(), 3 * GOALS.len());
        let row = |m: &str, g: f64| rows.iter().find(|r| r.measure == m && r.goal == g).unwrap();
        assert!((row("r", 0.5).rho - 1.0).abs() < 1e-12);
        assert!(row("r", 0.5).p_value < 0.001);
        assert!((row("c", 0.5).rho + 1.0).abs() < 1e-12);
        assert_eq!(row("c", 0.5).abs_rho, 1.0);
        assert!(row("wd", 0.5).p_value > 0.05, "{:?}", row("wd", 0.5));
        assert_eq!(row("r", 0.95).pairs, 6);
        assert_eq!(row("r", 0.5).pairs, 8);
        let dir = std::env::temp_dir().join(format!("wp-corr-{}", std::process::id()));
        write_correlation(&dir, &runs, &rows).unwrap();
        let csv = std::fs::read_to_string(dir.join("correlation.csv")).unwrap();
        assert!(
            csv.starts_with("measure,rotors,goal,abs_rho,p_value,"),
            "{csv}"
        );
        assert_eq!(csv.lines().count(), 1 + rows.len());
        let pairs = std::fs::read_to_string(dir.join("pairs.csv")).unwrap();
        assert_eq!(pairs.lines().count(), 9);
        assert!(pairs.lines().nth(1).unwrap().ends_with(",NaN"), "{pairs}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_run_that_never_reaches_the_goal_is_counted_at_its_budget() {
        let scratch = [(1e6, 0.2), (2e6, 0.6), (3e6, 0.96)];
        let fast = [(0.5e6, 0.7), (1e6, 0.97)];
        let never = [(1e6, 0.3), (4e6, 0.5)];
        assert_eq!(saved_at(&scratch, &fast, 0.95, 5e6), 2e6);
        assert_eq!(saved_at(&scratch, &fast, 0.5, 5e6), 2e6 - 0.5e6);
        // Censored at the 5 M budget: saved −2 M, not dropped.
        assert_eq!(saved_at(&scratch, &never, 0.95, 5e6), 3e6 - 5e6);
        // A scratch run that never got there says nothing.
        assert!(saved_at(&never, &fast, 0.95, 5e6).is_nan());
    }

    #[test]
    fn ranks_share_ties_and_spearman_matches_known_values() {
        assert_eq!(ranks(&[10.0, 30.0, 20.0, 20.0]), vec![1.0, 4.0, 2.5, 2.5]);
        // A monotone relation is ±1 whatever its shape.
        let a = [1.0, 2.0, 3.0, 4.0, 5.0];
        let b = [1.0, 8.0, 27.0, 64.0, 125.0];
        assert!((spearman(&a, &b) - 1.0).abs() < 1e-12);
        let rev: Vec<f64> = b.iter().rev().copied().collect();
        assert!((spearman(&a, &rev) + 1.0).abs() < 1e-12);
        // Without ties ρ = 1 − 6 Σd² / (n (n² − 1)): d = (1, −1, 0, 0, 0)
        // gives 1 − 12/120 = 0.9.
        let c = [2.0, 1.0, 3.0, 4.0, 5.0];
        assert!((spearman(&a, &c) - 0.9).abs() < 1e-12);
    }

    #[test]
    fn the_permutation_p_value_is_small_for_a_strong_relation_and_not_for_noise() {
        let a: Vec<f64> = (0..20).map(|i| i as f64).collect();
        let strong: Vec<f64> = a.iter().map(|x| x * x).collect();
        let (rho, p) = spearman_test(&a, &strong, 2000, 1);
        assert!((rho - 1.0).abs() < 1e-12);
        // Only the identity order (and none of 2000 shuffles) reaches 1.
        assert!(p < 0.002, "{p}");
        let mut rng = StdRng::seed_from_u64(9);
        let noise: Vec<f64> = (0..20).map(|_| rng.random::<f64>()).collect();
        let (_, p) = spearman_test(&a, &noise, 2000, 1);
        assert!(p > 0.01, "{p}");
    }
}
