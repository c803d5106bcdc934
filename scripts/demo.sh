#!/usr/bin/env bash
# Sets up a fresh machine (scripts/setup.sh) and runs the main job end to end on the embedded
# default: `audio2rig demo`, a small SYNTHETIC character, results under ./audio2rig-demo.
set -euo pipefail
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$repo"
bash scripts/setup.sh
cargo run --release --quiet --bin audio2rig -- demo --out "${1:-audio2rig-demo}"
