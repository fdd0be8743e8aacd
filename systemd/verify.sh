#!/usr/bin/env bash
# Checks systemd/fishloc.service with `systemd-analyze verify`. The unit names /usr/bin/fishloc,
# which is not installed on a development machine or in CI, so the check runs on a copy whose
# ExecStart / ExecStopPost point at a built binary (FISHLOC_BIN, default target/debug/fishloc,
# built when missing). Any complaint about the unit fails the check.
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
