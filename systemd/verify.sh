#!/usr/bin/env bash
# Checks systemd/fishloc.service with `systemd-analyze verify`. The unit names /usr/bin/fishloc,
# which is not installed on a development machine or in CI, so the check runs on a copy whose
# ExecStart / ExecStopPost point at a built binary (FISHLOC_BIN, default target/debug/fishloc,
# built when missing). Any complaint about the unit fails the check.
# Then `systemd-analyze security --offline=yes` (systemd >= 250) scores the same copy's exposure
# (0 = locked down, 10 = unprotected) and fails above FISHLOC_MAX_EXPOSURE (default 1.0; the unit
# scores 0.9 with systemd 252, and dropping any one protection worth more than 0.1 exceeds 1.0:
# see docs/RELIABILITY.md "Least privilege"). Older systemd skips this part, saying so.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
root=$(dirname "$here")
unit="$here/fishloc.service"
bin=${FISHLOC_BIN:-$root/target/debug/fishloc}

command -v systemd-analyze >/dev/null || { echo "verify.sh: systemd-analyze not found (apt-get install systemd)" >&2; exit 2; }
if [[ ! -x "$bin" ]]; then
    cargo build --manifest-path "$root/Cargo.toml" --bin fishloc
fi
bin=$(realpath "$bin")

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
sed "s#/usr/bin/fishloc#$bin#g" "$unit" >"$tmp/fishloc.service"
grep -q "ExecStart=$bin run" "$tmp/fishloc.service" || { echo "verify.sh: ExecStart not rewritten" >&2; exit 1; }

status=0
output=$(systemd-analyze verify --man=no "$tmp/fishloc.service" 2>&1) || status=$?
# Complaints about other units on this machine (e.g. a broken distribution unit) are not ours.
ours=$(grep -F "fishloc.service" <<<"$output" || true)
if [[ $status -ne 0 || -n "$ours" ]]; then
    echo "$output" >&2
    echo "verify.sh: systemd/fishloc.service FAILED verification (exit $status)" >&2
    exit 1
fi
[[ -n "$output" ]] && echo "verify.sh: unrelated messages from systemd-analyze:"$'\n'"$output"
echo "verify.sh: systemd/fishloc.service OK (checked against $bin)"

max_exposure=${FISHLOC_MAX_EXPOSURE:-1.0}
version=$(systemd-analyze --version | awk 'NR == 1 {print $2}')
if ((version < 250)); then
    echo "verify.sh: SKIPPED the exposure check: systemd $version has no 'systemd-analyze security --offline' (needs 250)"
    exit 0
fi
# --threshold counts tenths of the printed score.
threshold=$(awk -v m="$max_exposure" 'BEGIN {printf "%d", m * 10 + 0.5}')
status=0
report=$(systemd-analyze security --offline=yes --no-pager --threshold="$threshold" "$tmp/fishloc.service" 2>&1) || status=$?
score=$(sed -n 's/.*Overall exposure level for fishloc.service: \([0-9.]*\).*/\1/p' <<<"$report")
[[ -n "$score" ]] || { echo "$report" >&2; echo "verify.sh: no exposure score from systemd-analyze security" >&2; exit 1; }
echo "verify.sh: exposure $score (at most $max_exposure allowed); what is still open:"
grep '✗' <<<"$report" | sed -E 's/ {2,}/  /g; s/^/  /'
if [[ $status -ne 0 ]]; then
    echo "verify.sh: systemd/fishloc.service exposure $score is above $max_exposure: a hardening option was lost" >&2
    exit 1
fi
