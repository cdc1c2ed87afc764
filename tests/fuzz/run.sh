#!/usr/bin/env bash
# Runs every fuzz target for RUNS executions (default 10^7), JOBS targets at a time (default
# 2; TARGETS overrides the list), and prints one line per target: executions, seconds, result.
# Crashes are kept in artifacts/<target>/. Without a sanitizer (`-s none`: the code is safe
# Rust; debug assertions catch overflows), which is several times faster than ASan. Needs
# cargo-fuzz (`cargo install cargo-fuzz --locked`).
set -euo pipefail
cd "$(dirname "$0")"
runs=${1:-10000000}
jobs=${JOBS:-2}
export RUSTC_BOOTSTRAP=1
read -r -a targets <<< "${TARGETS:-mcap_readers config_loaders oi_decoder ascii_parser bridge_inbound control_request}"
echo "fuzz: building ${#targets[@]} targets" >&2
cargo fuzz build -O --debug-assertions -s none
mkdir -p logs
run_one() {
  local target=$1 start end status
  start=$(date +%s)
  if cargo fuzz run -O --debug-assertions -s none "$target" "corpus/$target" -- \
      -runs="$runs" -max_len=8192 -rss_limit_mb=2048 -print_final_stats=1 > "logs/$target.log" 2>&1; then
    status="0 crashes"
  else
    status="FAILED (see logs/$target.log, artifacts/$target/)"
  fi
  end=$(date +%s)
  local done_runs
  done_runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "logs/$target.log" | grep -o '[0-9]*$' || echo "?")
  printf '%-16s %12s execs %6d s  %s\n' "$target" "$done_runs" "$((end - start))" "$status"
}
export -f run_one
export runs
printf '%s\n' "${targets[@]}" | xargs -P "$jobs" -I{} bash -c 'run_one {}'
