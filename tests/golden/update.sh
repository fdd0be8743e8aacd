#!/usr/bin/env bash
# Rebuilds the expected output of every recorded capture in tests/golden/ (gpsd style).
# Run it only when a change is meant to alter an output, and say why in the commit message.
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build --release --quiet
for wav in tests/golden/*.wav; do
    ./target/release/fishloc locate "$wav" > "${wav%.wav}.json"
    echo "rebuilt ${wav%.wav}.json"
done
