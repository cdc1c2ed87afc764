#!/usr/bin/env bash
# The one test command: installs what the tests need, checks format and lints, builds every
# binary, runs every test. CI (.ci/run) calls exactly this.
set -euo pipefail
cd "$(dirname "$0")/.."

step() { printf '\n==> %s\n' "$*"; }

step "python test clients (.venv)"
if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r tests/python/requirements.txt
export RECKON_PYTHON="$PWD/.venv/bin/python"

step "cargo fmt --check"
cargo fmt --all -- --check

step "cargo clippy -D warnings"
cargo clippy --release --workspace --all-targets --locked -- -D warnings

step "cargo build --release (every binary)"
cargo build --release --workspace --locked

step "cargo test --release"
cargo test --release --workspace --locked --no-fail-fast -- --test-threads 2
