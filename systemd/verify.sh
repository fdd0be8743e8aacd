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
# systemd-time-wait-sync. The unit is checked and scored again with the [nmea] drop-in
# (nmea-socket.conf: Sockets= only, the same limit), and fishloc-nmea.socket verified.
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
# The chrony drop-in (fishloc's refclock socket handed to the fishloc group), where chrony is installed.
socket_dropin="$here/chrony-fishloc-socket.conf"
grep -q '^ExecStartPost=-+/bin/chgrp fishloc /run/chrony.fishloc.sock$' "$socket_dropin" ||
    fail "$socket_dropin does not hand /run/chrony.fishloc.sock to the fishloc group"
shipped=""
for dir in /lib/systemd/system /usr/lib/systemd/system; do
    [[ -f $dir/chrony.service ]] && shipped=$dir/chrony.service && break
done
if [[ -n $shipped ]]; then
    mkdir -p "$tmp/chrony/chrony.service.d"
    cp "$shipped" "$tmp/chrony/"
    cp "$socket_dropin" "$tmp/chrony/chrony.service.d/fishloc-socket.conf"
    complaints=$(systemd-analyze verify --man=no "$tmp/chrony/chrony.service" 2>&1 | grep -F fishloc-socket.conf || true)
    [[ -z $complaints ]] || fail "the drop-in for chrony.service: $complaints"
    echo "verify.sh: chrony.service with the socket drop-in loads cleanly"
else
    echo "verify.sh: no chrony.service on this machine: its socket drop-in not loaded"
fi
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
grep -q "^systemd/nmea-socket.conf -> /usr/share/fishloc/" <<<"$installed" ||
    fail "the package does not ship systemd/nmea-socket.conf"
grep -q "^systemd/fishloc-nmea.socket -> /usr/lib/systemd/system/fishloc-nmea.socket$" <<<"$installed" ||
    fail "the package does not install systemd/fishloc-nmea.socket under /usr/lib/systemd/system/"
grep -q "^systemd/chrony-fishloc-socket.conf -> /usr/lib/systemd/system/chrony.service.d/" <<<"$installed" ||
    fail "the package does not install the chrony socket drop-in"
! grep -q "systemd-time-wait-sync" <<<"$installed" ||
    fail "the package installs something for systemd-time-wait-sync, whose wait is infinite"
echo "verify.sh: ordering OK: After= time-set.target time-sync.target $mic, nothing pulled in but the device"
# `systemd-analyze verify` and the exposure score of one of the package's units, on a copy whose
# /usr/bin/fishloc is the built binary, with a drop-in beside it if one is named:
# check_unit <unit file> [<largest exposure> <drop-in>]
version=$(systemd-analyze --version | awk 'NR == 1 {print $2}')
check_unit() {
    local source="$1" max_exposure="${2:-${FISHLOC_MAX_EXPOSURE:-1.0}}" dropin="${3:-}"
    local name copy status output ours report score threshold
    name=$(basename "$source")
    copy="$tmp/$name"
    rm -rf "$copy.d"
    sed "s#/usr/bin/fishloc#$bin#g" "$source" >"$copy"
    if [[ -n $dropin ]]; then
        mkdir "$copy.d"
        cp "$dropin" "$copy.d/"
        name="$name with $(basename "$dropin")"
    fi
    grep -q "ExecStart=$bin " "$copy" || { echo "verify.sh: $name: ExecStart not rewritten" >&2; exit 1; }

    status=0
    output=$(systemd-analyze verify --man=no "$copy" 2>&1) || status=$?
    # Complaints about other units on this machine (e.g. a broken distribution unit) are not ours.
    ours=$(grep -F -e "$(basename "$source")" -e "${dropin:-$source}" <<<"$output" || true)
    if [[ $status -ne 0 || -n "$ours" ]]; then
        echo "$output" >&2
        echo "verify.sh: systemd/$name FAILED verification (exit $status)" >&2
        exit 1
    fi
    [[ -n "$output" ]] && echo "verify.sh: unrelated messages from systemd-analyze:"$'\n'"$output"
    echo "verify.sh: systemd/$name OK (checked against $bin)"

    if ((version < 250)); then
        echo "verify.sh: SKIPPED the exposure check of $name: systemd $version has no" \
            "'systemd-analyze security --offline' (needs 250)"
        return
    fi
    # --threshold counts tenths of the printed score.
    threshold=$(awk -v m="$max_exposure" 'BEGIN {printf "%d", m * 10 + 0.5}')
    status=0
    report=$(systemd-analyze security --offline=yes --no-pager --threshold="$threshold" "$copy" 2>&1) || status=$?
    score=$(sed -n "s/.*Overall exposure level for $(basename "$source"): \([0-9.]*\).*/\1/p" <<<"$report")
    [[ -n "$score" ]] || { echo "$report" >&2; echo "verify.sh: no exposure score for $name" >&2; exit 1; }
    echo "verify.sh: $name exposure $score (at most $max_exposure allowed); what is still open:"
    grep '✗' <<<"$report" | sed -E 's/ {2,}/  /g; s/^/  /'
    if [[ $status -ne 0 ]]; then
        echo "verify.sh: systemd/$name exposure $score is above $max_exposure: a hardening option was lost" >&2
        exit 1
    fi
}

check_unit "$unit"
# With [nmea] on (DEPLOY §8a): the drop-in only adds Sockets=, the sandbox stays as it is, and so
# does the limit. The socket unit itself: loads cleanly, is named by the drop-in, is not enabled
# by itself (no [Install]), and gives its descriptor the name the daemon looks for.
nmea_dropin="$here/nmea-socket.conf"
nmea_socket="$here/fishloc-nmea.socket"
grep -qx "Sockets=$(basename "$nmea_socket")" "$nmea_dropin" || fail "$nmea_dropin does not pass $(basename "$nmea_socket")"
[[ $(grep -Ec '^[A-Za-z]' "$nmea_dropin") -eq 1 ]] || fail "$nmea_dropin sets more than Sockets=: it must not open the sandbox"
! grep -q '^\[Install\]' "$nmea_socket" || fail "$nmea_socket has an [Install] section: only the drop-in pulls it in"
grep -qx 'FileDescriptorName=nmea' "$nmea_socket" && grep -qx 'Service=fishloc.service' "$nmea_socket" ||
    fail "$nmea_socket must name its descriptor nmea (src/bin/fishloc/run.rs) and belong to fishloc.service"
grep -Eqx 'ListenDatagram=127\.0\.0\.1:[0-9]+' "$nmea_socket" || fail "$nmea_socket must listen on a loopback UDP port"
check_unit "$unit" "${FISHLOC_MAX_EXPOSURE:-1.0}" "$nmea_dropin"
status=0
output=$(systemd-analyze verify --man=no "$nmea_socket" 2>&1) || status=$?
ours=$(grep -F "$(basename "$nmea_socket")" <<<"$output" || true)
[[ $status -eq 0 && -z $ours ]] || { echo "$output" >&2; fail "$(basename "$nmea_socket") FAILED verification (exit $status)"; }
echo "verify.sh: systemd/$(basename "$nmea_socket") OK"
# The transmitter's unit (package fishloc-transmitter): after time-sync.target without pulling it in.
transmitter="$here/fishloc-transmitter.service"
for key in Wants Requires Requisite BindsTo; do
    ! sed -n "s/^$key=//p" "$transmitter" | tr ' ' '\n' | grep -qxE 'time-s(et|ync)\.target' ||
        fail "fishloc-transmitter.service: $key= a time target: systemd.special(7) leaves that to its providers"
done
sed -n 's/^After=//p' "$transmitter" | tr ' ' '\n' | grep -qx time-sync.target ||
    fail "fishloc-transmitter.service is not ordered After=time-sync.target: it would play on an unsynchronised clock"
check_unit "$transmitter"
