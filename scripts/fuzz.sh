#!/usr/bin/env bash
# Fuzzes every untrusted input (issue #12): cargo-fuzz targets in fuzz/,
# each run for RUNS executions (default 10^7), seeded from the repository's
# own airframes, bundles, nets and records. Needs the nightly toolchain and
# cargo-fuzz (`cargo install cargo-fuzz`). Writes fuzz/results.csv
# (target, executions, seconds, exec/s, result; or $RESULTS) and prints it; a crash
# leaves its input in fuzz/artifacts/TARGET/ and makes the script fail.
#
#   scripts/fuzz.sh                      # all targets, 10^7 runs each
#   RUNS=100000 scripts/fuzz.sh mcap_record signing_key
#   RESULTS=results-b.csv scripts/fuzz.sh thrusts_csv   # a second run beside the first
#
# No sanitizer: the code fuzzed is safe Rust, where a memory error shows as
# a panic anyway; AddressSanitizer would cost about 3x the executions.
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
RUNS=${RUNS:-10000000}
RESULTS=${RESULTS:-results.csv}
TARGETS=("$@")
if [ ${#TARGETS[@]} -eq 0 ]; then
  mapfile -t TARGETS < <(cargo +nightly fuzz list)
fi

# Seeds: real inputs of each kind, so the fuzzer starts from valid files.
seed() {
  local dir="seeds/$1"; shift
  mkdir -p "$dir"
  local k=0
  for f in "$@"; do
    [ -f "$f" ] && cp "$f" "$dir/$k-$(basename "$f")" && k=$((k + 1))
  done
  return 0
}
rm -rf seeds
seed airframe_toml ../params/airframes/*.toml
seed bundle_toml ../models/*/bundle.toml
seed onnx_net ../models/quad_x/controller.onnx
# A real flight record: one second of hover, when the release binary is built.
if [ -x ../target/release/wrenchpilot-sitl ]; then
  mkdir -p seeds/mcap_record
  ../target/release/wrenchpilot-sitl fly --duration 1 --record seeds/mcap_record/ >/dev/null 2>&1 || true
fi
seed thrusts_csv ../tests/fixtures/*.csv
seed signing_key /dev/null
mkdir -p seeds/initial_json seeds/mavlink_receive
echo '{"t":0,"position":[0,0,1],"velocity":[0,0,0],"quaternion":[1,0,0,0],"body_rates":[0,0,0]}' \
  > seeds/initial_json/rest.json
# A signed and an unsigned heartbeat (modes 1 and 7 of the target).
printf '\x02\xfd\x09\x00\x00\x00\x01\x01\x00\x00\x00\x00\x00\x00\x00\x02\x0c\x00\x03\x03\x00\x00' \
  > seeds/mavlink_receive/heartbeat
printf '\x07\xfd\x09\x01\x00\x00\x01\x01\x00\x00\x00\x00\x00\x00\x00\x02\x0c\x00\x03\x03\x00\x00\x01\x00\x00\x00\x00\x00\x01\x00\x00\x00\x00\x00\x00' \
  > seeds/mavlink_receive/signed

cargo +nightly fuzz build --release --sanitizer none
echo "target,executions,seconds,exec_per_s,result" > "$RESULTS"
status=0
for t in "${TARGETS[@]}"; do
  mkdir -p "corpus/$t"
  start=$(date +%s.%N)
  log="fuzz-$t.log"
  if cargo +nightly fuzz run --release --sanitizer none "$t" "corpus/$t" "seeds/$t" -- \
      -runs="$RUNS" -max_len=4096 -print_final_stats=1 -close_fd_mask=3 >"$log" 2>&1; then
    result=clean
  else
    result="FAILED (see fuzz/$log, fuzz/artifacts/$t/)"
    status=1
  fi
  secs=$(echo "$(date +%s.%N) - $start" | bc)
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' | tail -1)
  execs=${execs:-0}
  rate=$(echo "$execs / $secs" | bc)
  echo "$t,$execs,$secs,$rate,$result" | tee -a "$RESULTS"
done
column -s, -t "$RESULTS"
exit $status
