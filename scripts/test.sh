#!/usr/bin/env bash
# Sets up a fresh machine (scripts/setup.sh) and runs every check and test: formatting, lints,
# the Rust workspace's tests, and the Maya hooks' Python tests. CI runs exactly this.
set -euo pipefail
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$repo"
bash scripts/setup.sh

echo "== cargo fmt --check"
cargo fmt --all -- --check
echo "== cargo clippy"
cargo clippy --workspace --all-targets -- -D warnings
echo "== cargo test"
cargo test --workspace
if [ -d maya-hooks/tests ]; then
  echo "== ruff + pytest (maya-hooks)"
  python3 -m ruff check maya-hooks
  python3 -m pytest -q maya-hooks/tests
fi
