#!/usr/bin/env bash
# Set-up plus the main job on built-in defaults: demo weights, two simulated Piper arms, synthetic cameras.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
toolchain/install-deps.sh
cmake --preset release >/dev/null
cmake --build --preset release -j "${LEWAM_JOBS:-$(nproc)}" --target lewam-run demo-weights
exec build/release/bin/lewam-run "$@"
