#!/bin/sh
# Short CI smoke run of every fuzz target (~20 s each; FUZZ_SECONDS overrides). Skips, exit 0,
# when the nightly toolchain or cargo-fuzz is missing. Seeds the corpora first (seed.sh).
set -eu
here=$(cd "$(dirname "$0")" && pwd)
seconds=${FUZZ_SECONDS:-20}
if ! cargo +nightly --version >/dev/null 2>&1; then
    echo "fuzz/smoke.sh: SKIPPED: no nightly toolchain (rustup toolchain install nightly)"
    exit 0
fi
if ! cargo +nightly fuzz --version >/dev/null 2>&1; then
    echo "fuzz/smoke.sh: SKIPPED: cargo-fuzz not installed (cargo install cargo-fuzz --locked)"
    exit 0
fi
"$here/seed.sh"
cd "$here"
log=$(mktemp)
trap 'rm -f "$log"' EXIT
for target in $(cargo +nightly fuzz list); do
    echo "fuzz/smoke.sh: $target for ${seconds} s"
    if ! cargo +nightly fuzz run "$target" -- -max_total_time="$seconds" -timeout=10 -print_final_stats=1 \
        >"$log" 2>&1; then
        tail -n 40 "$log" >&2
        echo "fuzz/smoke.sh: $target failed; the input is in fuzz/artifacts/$target/" >&2
        exit 1
    fi
    grep -E '^stat::(number_of_executed_units|peak_rss_mb)' "$log"
done
echo "fuzz/smoke.sh: all targets ran clean"
