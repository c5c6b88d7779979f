//! `library build --slurm` (issue #13 §2) against a stand-in `sbatch` that
//! runs the shipped array script's tasks one after another, as Slurm would
//! with one CPU: the jobs file, the script, the flags it passes to
//! `train-entry` and the gathering are the real ones. A run on a real
//! one-machine Slurm cluster is `scripts/slurm/test.sh` (root, packages).

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use wrenchpilot_sitl::library::{
    BuildSettings, EntrySettings, JOBS_FILE, LIBRARY_FILE, SamplingConfig, SlurmOptions,
    SlurmProgress, build_library, build_library_slurm,
};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A stand-in `sbatch`: takes `--array=0-N`, `--output=PATTERN` (`%A` the
/// job id, `%a` the task), prints the job id as `--parsable` does, runs
/// every task of the array with `SLURM_ARRAY_TASK_ID` set, and exits with
/// the highest task exit code, as `--wait` does. `--fail-task=K` (not a
/// real sbatch flag) runs task K with a binary that fails.
fn fake_sbatch(dir: &Path) -> PathBuf {
    let path = dir.join("sbatch");
    std::fs::write(
        &path,
        r#"#!/bin/bash
set -u
array= output= script= fail=
while [ $# -gt 0 ]; do
    case $1 in
    --array=*) array=${1#--array=} ;;
    --fail-task=*) fail=${1#--fail-task=} ;;
    --output=*) output=${1#--output=} ;;
    --*) ;;
    *) script=$1; shift; break ;;
    esac
    shift
done
job=4242
echo "$job"
worst=0
last=${array#0-}
for k in $(seq 0 "$last"); do
    log=${output//%A/$job}
    log=${log//%a/$k}
    bin=$WRENCHPILOT_SITL
    if [ "$fail" = "$k" ]; then bin=/bin/false; fi
    SLURM_ARRAY_TASK_ID=$k SLURM_CPUS_PER_TASK=1 WRENCHPILOT_SITL=$bin \
        bash "$script" "$@" >"$log" 2>&1
    rc=$?
    [ $rc -gt $worst ] && worst=$rc
done
exit $worst
"#,
    )
    .unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
    path
}

fn settings() -> BuildSettings {
    BuildSettings {
        families: vec!["quad".into(), "hex".into()],
        count: 1,
        neighbours: 1,
        sampling_seed: 1,
        entry: EntrySettings {
            seeds: vec![0],
            max_steps: 20_000,
            target_success: 0.95,
            past_goal_steps: 0,
            n_envs: 16,
            alloc_samples: 2_000,
        },
    }
}

fn options(dir: &Path) -> SlurmOptions {
    SlurmOptions {
        sbatch: fake_sbatch(dir),
        script: root().join("scripts/slurm/library-entry.sbatch"),
        binary: PathBuf::from(env!("CARGO_BIN_EXE_wrenchpilot-sitl")),
        sbatch_args: vec!["--cpus-per-task=1".into()],
        poll: Duration::from_millis(100),
    }
}

#[test]
fn a_library_built_as_a_job_array_is_the_library_built_here() {
    let tmp = std::env::temp_dir().join(format!("wp-slurm-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).unwrap();
    let config = SamplingConfig::load(&root().join("params/sampling.toml"), &root()).unwrap();
    let s = settings();
    let opts = options(&tmp);

    let mut submitted = Vec::new();
    let index = build_library_slurm(&config, &s, &tmp.join("slurm"), &opts, |p| {
        if let SlurmProgress::Submitted(job, tasks) = p {
            submitted.push((job.to_string(), tasks));
        }
    })
    .unwrap();
    assert_eq!(submitted, vec![("4242".to_string(), 4)]);
    assert_eq!(index.entries.len(), 4);
    let jobs = std::fs::read_to_string(tmp.join("slurm").join(JOBS_FILE)).unwrap();
    assert_eq!(jobs.lines().count(), 4);
    assert!(
        jobs.lines()
            .all(|l| l.split('\t').count() == 2 && l.starts_with('/'))
    );
    for k in 0..4 {
        let log = std::fs::read_to_string(tmp.join(format!("slurm/slurm/4242_{k}.log"))).unwrap();
        assert!(log.contains("entry.toml"), "task {k}: {log}");
    }

    // The same library built here, entry for entry (the wall time apart).
    let local = build_library(&config, &s, &tmp.join("local"), |_| {}).unwrap();
    assert_eq!(local.entries, index.entries);
    let text = |p: PathBuf| {
        std::fs::read_to_string(p)
            .unwrap()
            .lines()
            .filter(|l| !l.starts_with("wall_s"))
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert_eq!(
        text(tmp.join("slurm").join(LIBRARY_FILE)),
        text(tmp.join("local").join(LIBRARY_FILE))
    );
    for row in &index.entries {
        let e = |lib: &str| {
            tmp.join(lib)
                .join("entries")
                .join(&row.name)
                .join("entry.toml")
        };
        assert_eq!(text(e("slurm")), text(e("local")), "{}", row.name);
    }

    // Finished: a second build submits nothing (an sbatch that fails would
    // be an error).
    let idle = SlurmOptions {
        sbatch: PathBuf::from("/bin/false"),
        ..opts.clone()
    };
    let again = build_library_slurm(&config, &s, &tmp.join("slurm"), &idle, |p| {
        assert!(!matches!(p, SlurmProgress::Submitted(..)));
    })
    .unwrap();
    assert_eq!(again, index);
    let _ = std::fs::remove_dir_all(&tmp);
}

#[test]
fn a_failed_task_is_named_and_only_it_is_submitted_again() {
    let tmp = std::env::temp_dir().join(format!("wp-slurm-fail-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).unwrap();
    let config = SamplingConfig::load(&root().join("params/sampling.toml"), &root()).unwrap();
    let s = BuildSettings {
        families: vec!["quad".into()],
        neighbours: 0,
        count: 2,
        ..settings()
    };
    let opts = options(&tmp);
    let failing = SlurmOptions {
        sbatch_args: vec!["--fail-task=1".into()],
        ..opts.clone()
    };
    let lib = tmp.join("lib");
    let e = build_library_slurm(&config, &s, &lib, &failing, |_| {}).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("1 of 2 entries did not finish: quad_s1_001"),
        "{msg}"
    );
    assert!(msg.contains("4242_1.log"), "{msg}");
    // The index holds the entry that finished.
    let index: wrenchpilot_sitl::library::LibraryIndex =
        toml::from_str(&std::fs::read_to_string(lib.join(LIBRARY_FILE)).unwrap()).unwrap();
    assert_eq!(index.entries.len(), 1);
    assert_eq!(index.entries[0].name, "quad_s1_000");
    // Run again: one task, the missing entry.
    let mut tasks = 0;
    let index = build_library_slurm(&config, &s, &lib, &opts, |p| {
        if let SlurmProgress::Submitted(_, n) = p {
            tasks = n;
        }
    })
    .unwrap();
    assert_eq!(tasks, 1);
    assert_eq!(index.entries.len(), 2);
    let jobs = std::fs::read_to_string(lib.join(JOBS_FILE)).unwrap();
    assert!(jobs.contains("quad_s1_001") && !jobs.contains("quad_s1_000"));
    let _ = std::fs::remove_dir_all(&tmp);
}
