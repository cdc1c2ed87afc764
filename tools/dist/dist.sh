#!/usr/bin/env bash
# Builds the robot's binaries with the `dist` profile (stripped, no line tables) and stages
# them with the unit, the configurations and an install script into
# OUT/reckon-<version>-<target>/ (OUT defaults to target/dist). Prints the staged size.
#
#   tools/dist/dist.sh [--out DIR] [--target TRIPLE] [--report FILE.md]
#
# Then on the robot: copy the directory over and run `sudo ./install.sh` inside it.
set -euo pipefail
cd "$(dirname "$0")/../.."

out=target/dist
target=""
report=""
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out="${2:?--out needs a directory}"; shift 2 ;;
    --target) target="${2:?--target needs a target triple}"; shift 2 ;;
    --report) report="${2:?--report needs a file}"; shift 2 ;;
    -h|--help) sed -n '2,9p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "dist.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done

version=$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -n1)
host=$(rustc -vV | sed -n 's/^host: //p')
triple=${target:-$host}
# What runs on the robot; the simulator, the benchmarks and the soak stay on the workstation.
bins=(reckon reckond reckon-serial-driver reckon-compass-driver reckon-odometry
      reckon-heading-controller reckon-logger reckon-bridge reckon-foxglove)

args=(--profile dist --locked)
for bin in "${bins[@]}"; do args+=(--bin "$bin"); done
[ -n "$target" ] && args+=(--target "$target")
echo "dist: building ${#bins[@]} binaries for $triple (cargo build ${args[*]})" >&2
cargo build "${args[@]}"
from=target/${target:+$target/}dist

stage="$out/reckon-$version-$triple"
rm -rf "$stage"
install -d "$stage/bin" "$stage/config" "$stage/systemd"
for bin in "${bins[@]}"; do install -m 0755 "$from/$bin" "$stage/bin/"; done
install -m 0644 config/robot.toml config/sim.toml "$stage/config/"
install -m 0644 daemon/reckond.service "$stage/systemd/"
install -m 0755 tools/dist/install.sh "$stage/install.sh"
install -m 0644 README.md "$stage/"

total=$(du -sb "$stage" | cut -f1)
echo "dist: staged $stage" >&2
du -b "$stage"/bin/* | sort -n | awk '{printf "  %8.1f MB  %s\n", $1/1e6, $2}' >&2
awk -v b="$total" 'BEGIN {printf "dist: total %.1f MB (%d bytes)\n", b/1e6, b}'

if [ -n "$report" ]; then
  {
    echo "Staged by \`tools/dist/dist.sh\` on $(date -u +%Y-%m-%d) for $triple (profile \`dist\`: no line tables,"
    echo "symbols stripped, thin LTO); the release profile's binaries with line tables were about 520 MB."
    echo
    echo "| file | size |"
    echo "|---|---|"
    for file in "$stage"/bin/*; do
      printf '| `bin/%s` | %.1f MB |\n' "$(basename "$file")" "$(echo "$(stat -c %s "$file") / 1000000" | bc -l)"
    done
    printf '| **staged total** (binaries, unit, configs, install script, README) | **%.1f MB** |\n' "$(echo "$total / 1000000" | bc -l)"
  } > "$report"
  echo "dist: wrote $report" >&2
fi
