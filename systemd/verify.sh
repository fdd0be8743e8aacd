#!/usr/bin/env bash
# Checks systemd/fishloc.service with `systemd-analyze verify`. The unit names /usr/bin/fishloc,
# which is not installed on a development machine or in CI, so the check runs on a copy whose
# ExecStart / ExecStopPost point at a built binary (FISHLOC_BIN, default target/debug/fishloc,
# built when missing). Any complaint about the unit fails the check.
# Then `systemd-analyze security --offline=yes` (systemd >= 250) scores the same copy's exposure
# (0 = locked down, 10 = unprotected) and fails above FISHLOC_MAX_EXPOSURE (default 1.0; the unit
# scores 0.9 with systemd 252, and dropping any one protection worth more than 0.1 exceeds 1.0:
# see docs/RELIABILITY.md "Least privilege"). Older systemd skips this part, saying so.
# Before both, the unit's ordering (see its [Unit] comments): after time-set.target and
# time-sync.target without pulling either in, nothing on sound.target, and after the microphone's
# device unit that systemd/60-fishloc-microphone.rules names; this machine's chrony-wait (the
# bounded wait the unit's comments point to) bounded; every file the unit's Documentation= and the
# rule stand for shipped by the package (Cargo.toml's deb assets), and nothing for
# systemd-time-wait-sync.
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

fail() {
    echo "verify.sh: systemd/fishloc.service: $*" >&2
    exit 1
}
# Every value of a [Unit] key, one per line (a key may repeat and hold several units).
values() { sed -n "s/^$1=//p" "$unit" | tr ' ' '\n' | sed '/^$/d'; }
for target in time-set.target time-sync.target; do
    values After | grep -qx "$target" || fail "not ordered After=$target"
done
for key in Wants Requires Requisite BindsTo; do
    for target in time-set.target time-sync.target sound.target; do
        ! values "$key" | grep -qx "$target" ||
            fail "$key=$target: systemd.special(7) leaves pulling $target in to its providers"
    done
done
! values After | grep -qx sound.target || fail "After=sound.target does not wait for the I2S card"
rule="$here/60-fishloc-microphone.rules"
alias=$(sed -n 's/.*ENV{SYSTEMD_ALIAS}+="\([^"]*\)".*/\1/p' "$rule")
[[ -n $alias ]] || fail "$rule names no SYSTEMD_ALIAS"
grep -q 'KERNEL=="controlC\*"' "$rule" && grep -q 'TAG+="systemd"' "$rule" ||
    fail "$rule must tag the card's control device (controlC*) for systemd"
mic="$(systemd-escape --path "$alias").device"
values Wants | grep -qxF "$mic" && values After | grep -qxF "$mic" ||
    fail "not Wants= and After= $mic, the microphone's device unit that $rule names"
# The wait the unit's comments point to, where one is wanted: chrony-wait, bounded by its own
# timeout as this machine's chrony ships it. (systemd-time-wait-sync waits forever: never used.)
for dir in /lib/systemd/system /usr/lib/systemd/system; do
    [[ -f $dir/chrony-wait.service ]] || continue
    bound=$(sed -n 's/^TimeoutStartSec=//p' "$dir/chrony-wait.service" | tail -n 1)
    [[ -n $bound && $bound != infinity && $bound != 0 ]] ||
        fail "$dir/chrony-wait.service does not bound its wait (TimeoutStartSec=${bound:-unset}), as the unit's comments say"
    echo "verify.sh: chrony-wait.service waits at most TimeoutStartSec=$bound"
    break
done
# What the package installs (destinations of [package.metadata.deb] assets), one path a line.
installed=$(python3 -c '
import sys, tomllib
deb = tomllib.load(open(sys.argv[1], "rb"))["package"]["metadata"]["deb"]
for source, dest, mode in deb["assets"]:
    print(source + " -> /" + dest)' "$root/Cargo.toml")
for doc in $(values Documentation | sed -n 's#^file://##p'); do
    grep -q " -> $doc\$" <<<"$installed" || fail "Documentation= names $doc, which the package does not ship"
done
grep -q "^systemd/60-fishloc-microphone.rules -> /usr/lib/udev/rules.d/" <<<"$installed" ||
    fail "the package does not install $rule under /usr/lib/udev/rules.d/"
! grep -q "systemd-time-wait-sync" <<<"$installed" ||
    fail "the package installs something for systemd-time-wait-sync, whose wait is infinite"
echo "verify.sh: ordering OK: After= time-set.target time-sync.target $mic, nothing pulled in but the device"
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
