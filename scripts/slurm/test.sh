#!/usr/bin/env bash
# End-to-end test of `library build --slurm` on a real, one-machine Slurm
# cluster (scripts/slurm/local-cluster.sh; as root, on Debian or Ubuntu):
# builds a tiny library (one quad, one hex, a small budget) as a job array,
# checks its index against a local build of the same settings, checks that a
# second submission trains nothing, and stops the cluster. About 2 minutes
# after the build. Not part of the test command (it needs root and packages).
set -euo pipefail
cd "$(dirname "$0")/../.."
scripts/slurm/local-cluster.sh start
export SLURM_CONF=${WRENCHPILOT_SLURM_DIR:-/tmp/wrenchpilot-slurm}/slurm.conf
trap 'scripts/slurm/local-cluster.sh stop' EXIT
cargo build --release -p wrenchpilot-sitl
bin=target/release/wrenchpilot-sitl
work=$(mktemp -d)
small=(--families quad,hex --count 1 --neighbours 0 --seeds 1 --max-steps 40000
    --n-envs 64 --alloc-samples 2000)

echo "== build on slurm"
"$bin" library build --slurm "${small[@]}" --sbatch-args "--cpus-per-task=1 --mem=1G" \
    --out "$work/slurm"
test "$(grep -c '^\[\[entries\]\]' "$work/slurm/library.toml")" = 2
test "$(wc -l <"$work/slurm/slurm/jobs.tsv")" = 2
for log in "$work"/slurm/slurm/*.log; do
    grep -q "entry.toml" "$log" || { echo "no entry written in $log" >&2; cat "$log"; exit 1; }
done

echo "== the same library built here"
"$bin" library build "${small[@]}" --out "$work/local"
diff "$work/slurm/library.toml" "$work/local/library.toml"
for e in "$work"/local/entries/*/; do
    name=$(basename "$e")
    # The same training, to the interaction; only the wall time differs.
    diff <(grep -v '^wall_s' "$work/slurm/entries/$name/entry.toml") \
        <(grep -v '^wall_s' "$e/entry.toml")
done

echo "== resubmitting trains nothing"
before=$(squeue -h | wc -l)
"$bin" library build --slurm "${small[@]}" --sbatch /bin/false --out "$work/slurm"
test "$(squeue -h | wc -l)" = "$before"

rm -rf "$work"
echo "slurm end-to-end test passed"
