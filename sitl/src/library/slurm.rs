//! Building a library on Slurm, the scheduler research clusters run. Each
//! entry is an independent, idempotent job (`library train-entry`), so the
//! whole library is one job array:
//!
//! ```text
//! DIR/slurm/jobs.tsv         one line per entry still to train: its
//!                            airframe file and entry directory (absolute)
//! DIR/slurm/JOB_TASK.log     each array task's output
//! ```
//!
//! [`build_library_slurm`] samples the airframes as [`build_library`]
//! does, writes the jobs file, submits the array script
//! (`scripts/slurm/library-entry.sbatch`) with `sbatch --wait`, watches the
//! entries finish, and then gathers the finished entries into the index
//! exactly as a local build writes it. It resumes like a local build: an
//! entry already finished with the same settings is not submitted again.
//! The library directory must be on a file system every node sees.
//!
//! [`build_library`]: super::build_library

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use super::build::{
    BuildError, BuildSettings, LIBRARY_FORMAT_VERSION, LibraryIndex, PlannedEntry, io_error,
    plan_library, write_index,
};
use super::entry::{EntryRecord, finished_entry};
use super::sampling::SamplingConfig;

/// The jobs file, under the library directory.
pub const JOBS_FILE: &str = "slurm/jobs.tsv";

/// How the array is submitted.
#[derive(Clone, Debug)]
pub struct SlurmOptions {
    /// The `sbatch` program.
    pub sbatch: PathBuf,
    /// The job-array script (`scripts/slurm/library-entry.sbatch`).
    pub script: PathBuf,
    /// The `wrenchpilot-sitl` binary the jobs run (where every node finds
    /// it); passed to the script as `WRENCHPILOT_SITL`.
    pub binary: PathBuf,
    /// More `sbatch` arguments (partition, account, time, CPUs), before the
    /// script.
    pub sbatch_args: Vec<String>,
    /// How often the entries are looked at while the array runs.
    pub poll: Duration,
}

/// What the Slurm build reports while it works.
pub enum SlurmProgress<'a> {
    /// The array was submitted: its job id and task count.
    Submitted(&'a str, usize),
    /// Entries finished so far, of all entries of the library.
    Finished(usize, usize),
}

/// The `train-entry` flags that make a job train with `settings`.
fn entry_flags(settings: &BuildSettings) -> Result<Vec<String>, BuildError> {
    let e = &settings.entry;
    let consecutive = e.seeds.iter().enumerate().all(|(i, &s)| s == i as u64);
    if !consecutive {
        return Err(BuildError::Slurm(format!(
            "seeds {:?}: a job trains seeds 0..N only",
            e.seeds
        )));
    }
    Ok(vec![
        "--seeds".into(),
        e.seeds.len().to_string(),
        "--max-steps".into(),
        e.max_steps.to_string(),
        "--target-success".into(),
        e.target_success.to_string(),
        "--past-goal-steps".into(),
        e.past_goal_steps.to_string(),
        "--n-envs".into(),
        e.n_envs.to_string(),
        "--alloc-samples".into(),
        e.alloc_samples.to_string(),
    ])
}

fn finished(
    planned: &PlannedEntry,
    settings: &BuildSettings,
) -> Result<Option<EntryRecord>, BuildError> {
    finished_entry(&planned.airframe, &planned.dir, &settings.entry).map_err(|source| {
        BuildError::Entry {
            name: planned.name.clone(),
            source: Box::new(source),
        }
    })
}

/// A path as one field of the jobs file.
fn jobs_field(path: &Path) -> Result<&str, BuildError> {
    path.to_str()
        .filter(|s| !s.contains(['\t', '\n']))
        .ok_or_else(|| {
            BuildError::Slurm(format!(
                "{}: a jobs-file path must be UTF-8 without tabs or newlines",
                path.display()
            ))
        })
}

fn absolute(path: &Path) -> Result<PathBuf, BuildError> {
    std::path::absolute(path).map_err(|e| io_error(path, &e))
}

/// Builds (or resumes) the library in `dir` as one Slurm job array.
pub fn build_library_slurm(
    config: &SamplingConfig,
    settings: &BuildSettings,
    dir: &Path,
    options: &SlurmOptions,
    mut progress: impl FnMut(SlurmProgress),
) -> Result<LibraryIndex, BuildError> {
    let flags = entry_flags(settings)?;
    let dir = absolute(dir)?;
    let plan = plan_library(config, settings, &dir)?;
    let mut pending = Vec::new();
    for p in &plan.entries {
        if finished(p, settings)?.is_none() {
            pending.push(p);
        }
    }
    let total = plan.entries.len();
    // The array's job id and its log directory, once submitted.
    let mut submitted: Option<(String, PathBuf)> = None;
    if !pending.is_empty() {
        let jobs = dir.join(JOBS_FILE);
        let slurm_dir = dir.join("slurm");
        std::fs::create_dir_all(&slurm_dir).map_err(|e| io_error(&slurm_dir, &e))?;
        let mut text = String::new();
        for p in &pending {
            text.push_str(&format!(
                "{}\t{}\n",
                jobs_field(&p.airframe)?,
                jobs_field(&p.dir)?
            ));
        }
        std::fs::write(&jobs, text).map_err(|e| io_error(&jobs, &e))?;
        let mut cmd = Command::new(&options.sbatch);
        cmd.arg("--parsable")
            .arg("--wait")
            .arg(format!("--array=0-{}", pending.len() - 1))
            .arg(format!("--output={}/%A_%a.log", slurm_dir.display()))
            .args(&options.sbatch_args)
            .arg(absolute(&options.script)?)
            .arg(&jobs)
            .args(&flags)
            .env("WRENCHPILOT_SITL", absolute(&options.binary)?)
            .stdin(Stdio::null())
            .stdout(Stdio::piped());
        tracing::info!(?cmd, "submitting the library's job array");
        let mut child = cmd.spawn().map_err(|e| {
            BuildError::Slurm(format!("cannot run {}: {e}", options.sbatch.display()))
        })?;
        // `--parsable` prints "JOBID[;CLUSTER]" once the array is queued;
        // `--wait` then holds until every task has ended.
        let mut line = String::new();
        if let Some(out) = child.stdout.take() {
            let _ = BufReader::new(out).read_line(&mut line);
        }
        let job = line.trim().split(';').next().unwrap_or("").to_string();
        if !job.is_empty() {
            progress(SlurmProgress::Submitted(&job, pending.len()));
            submitted = Some((job.clone(), slurm_dir.clone()));
        }
        let status = loop {
            if let Some(status) = child.try_wait().map_err(|e| {
                BuildError::Slurm(format!("waiting for {}: {e}", options.sbatch.display()))
            })? {
                break status;
            }
            let done = plan
                .entries
                .iter()
                .filter(|p| matches!(finished(p, settings), Ok(Some(_))))
                .count();
            progress(SlurmProgress::Finished(done, total));
            std::thread::sleep(options.poll);
        };
        if job.is_empty() {
            return Err(BuildError::Slurm(format!(
                "{} submitted nothing (exit {status})",
                options.sbatch.display()
            )));
        }
        if !status.success() {
            tracing::warn!(%status, job, "the job array ended with a failed task");
        }
    }
    // Gather, in plan order, what is finished.
    let mut index = LibraryIndex {
        format_version: LIBRARY_FORMAT_VERSION,
        settings: settings.clone(),
        entries: Vec::new(),
        rejected: plan.rejected.clone(),
    };
    let mut missing = Vec::new();
    for p in &plan.entries {
        match finished(p, settings)? {
            Some(record) => index.entries.push(p.row(&record)),
            None => missing.push(p.name.clone()),
        }
    }
    progress(SlurmProgress::Finished(index.entries.len(), total));
    write_index(&dir, &index)?;
    if !missing.is_empty() {
        let logs = pending
            .iter()
            .position(|p| p.name == missing[0])
            .zip(submitted.as_ref())
            .map_or(String::new(), |(k, (job, logs))| {
                format!(" (the first one's log: {}/{job}_{k}.log)", logs.display())
            });
        return Err(BuildError::Slurm(format!(
            "{} of {total} entries did not finish: {}{logs}; the index holds the others, \
             and running the build again submits only the missing ones",
            missing.len(),
            missing.join(", ")
        )));
    }
    Ok(index)
}
