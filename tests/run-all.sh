#!/usr/bin/env bash
# The one test command: installs what the tests need, checks format, builds every target with
# clippy's lints as errors, runs every test. CI (.ci/run) calls exactly this.
set -euo pipefail
cd "$(dirname "$0")/.."

step() { printf '\n==> %s\n' "$*"; }

step "system tools of the fleet tests (ip, nft)"
# The fleet tests make network namespaces (iproute2) and lose packets with nftables; as root
# on Debian they are installed here, elsewhere those tests say they are skipped.
missing=()
command -v ip >/dev/null 2>&1 || missing+=(iproute2)
command -v nft >/dev/null 2>&1 || missing+=(nftables)
if [ "${#missing[@]}" -gt 0 ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
    else
        echo "not installed: ${missing[*]} (the network-namespace tests will be skipped)" >&2
    fi
fi

step "python test clients (.venv)"
if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r tests/python/requirements.txt
export RECKON_PYTHON="$PWD/.venv/bin/python"

step "node test clients (tests/node/node_modules)"
# Foxglove's own WebSocket client and ros2msg decoder, for the live view's test; the versions
# are pinned in tests/node/package-lock.json.
if ! command -v npm >/dev/null 2>&1; then
    echo "npm is missing: apt-get install nodejs npm (Node 20 or newer)" >&2
    exit 1
fi
(cd tests/node && npm ci --no-audit --no-fund --loglevel=error)

step "cargo fmt --check"
cargo fmt --all -- --check

# Lint while building: clippy-driver (what `cargo clippy` runs) compiles the workspace's own
# crates, code and lints, in the one release build the tests use; `cargo clippy` would add a
# second, check-only pass over every dependency (Zenoh, iceoryx2, ...), minutes on 2 cores.
# CLIPPY_ARGS is how cargo-clippy hands `-- -D warnings` to the driver.
step "cargo build --release, every target, clippy -D warnings"
driver="$(rustc --print sysroot)/bin/clippy-driver"
if [ ! -x "$driver" ]; then
    echo "clippy is not installed ($driver): rustup component add clippy" >&2
    exit 1
fi
export RUSTC_WORKSPACE_WRAPPER="$driver"
export CLIPPY_ARGS="-D__CLIPPY_HACKERY__warnings__CLIPPY_HACKERY__"
cargo build --release --workspace --all-targets --locked

step "cargo test --release"
cargo test --release --workspace --locked --no-fail-fast -- --test-threads 2
