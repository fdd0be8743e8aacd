#!/usr/bin/env bash
# Makes the robot's Debian package, target/deb/fishloc_<version>_armhf.deb, from the ARM build of
# cross/build-arm.sh (target/arm-gnu), and checks what is inside it: an ARMv6 binary of the robot's feature set
# (no bench-tool plots), the config as a conffile, the systemd unit, the maintainer scripts that create the
# fishloc user, man pages the binary wrote, and the dependency on libasound2 or trixie's libasound2t64.
# Then the transmitter's package (Pi 4), target/deb/fishloc-transmitter_<version>_armhf.deb, from the same
# binary with its own unit; and both packages' dependencies resolved against Debian bookworm's and trixie's armhf
# package indexes (cross/debian-release.sh fetches them: deb.debian.org must be reachable).
#
# Installs cargo-deb from crates.io if it is missing. Run cross/build-arm.sh first (or set
# FISHLOC_BUILD_ARM=1 to let this script run it). The systemd unit must be at systemd/fishloc.service;
# FISHLOC_PLACEHOLDER_UNIT=1 packages a stand-in unit when it is absent (for testing the packaging only:
# the package it makes must not be installed).
set -euo pipefail

fail() {
    echo "package-deb.sh: FAILED: $*" >&2
    exit 1
}
trap 'echo "package-deb.sh: FAILED at line $LINENO: $BASH_COMMAND" >&2' ERR

crate_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$crate_root"

target="arm-unknown-linux-gnueabihf"
export CARGO_TARGET_DIR="$crate_root/target/arm-gnu" # where build-arm.sh puts the glibc build
binary="$CARGO_TARGET_DIR/$target/release/fishloc"
out_dir="$crate_root/target/deb"
cargo_deb_version="3.8.0"
readelf=arm-linux-gnueabihf-readelf
started=$SECONDS

if [[ ${FISHLOC_BUILD_ARM:-0} == 1 ]]; then
    bash cross/build-arm.sh
fi
[[ -x $binary ]] || fail "no ARM binary at $binary: run 'bash cross/build-arm.sh' first"
command -v "$readelf" >/dev/null || fail "$readelf missing: run 'bash cross/build-arm.sh' first (it installs it)"

if ! cargo deb --version 2>/dev/null | grep -q "$cargo_deb_version"; then
    echo "installing cargo-deb $cargo_deb_version from crates.io"
    nice -n 10 cargo install cargo-deb --version "$cargo_deb_version" --locked
fi

placeholder=""
if [[ ! -f systemd/fishloc.service ]]; then
    [[ ${FISHLOC_PLACEHOLDER_UNIT:-0} == 1 ]] ||
        fail "systemd/fishloc.service is missing (FISHLOC_PLACEHOLDER_UNIT=1 packages a stand-in, for tests only)"
    echo "WARNING: systemd/fishloc.service is missing; packaging a placeholder unit (do not install this .deb)"
    mkdir -p systemd
    placeholder=systemd/fishloc.service
    trap 'rm -f "$placeholder"; rmdir --ignore-fail-on-non-empty systemd' EXIT
    cat >"$placeholder" <<'EOF'
# PLACEHOLDER written by cross/package-deb.sh: the real unit comes from the daemon work.
[Unit]
Description=fishloc robot fish localization daemon (placeholder)
After=time-set.target time-sync.target

[Service]
User=fishloc
ExecStart=/usr/bin/fishloc run --config /etc/fishloc/fishloc.toml

[Install]
WantedBy=multi-user.target
EOF
fi

# The man pages, rendered by the binary the package ships (its features decide which commands there are).
man_dir="$crate_root/target/man/robot"
rm -rf "$man_dir"
qemu-arm "$binary" man --out "$man_dir" || fail "the ARM binary could not write its man pages under qemu-arm"

version="$(cargo metadata --no-deps --format-version 1 | python3 -c \
    'import json, sys; print(next(p["version"] for p in json.load(sys.stdin)["packages"] if p["name"] == "fishloc"))')"
deb="$out_dir/fishloc_${version}_armhf.deb"
rm -f "$deb"
mkdir -p "$out_dir"
# --no-build: package exactly the binary that build-arm.sh built and tested under qemu.
cargo deb --no-build --target "$target" --output "$deb"
[[ -f $deb ]] || fail "cargo deb did not write $deb"

echo
echo "==== checking $deb ===="
info="$(dpkg-deb -I "$deb")"
contents="$(dpkg-deb -c "$deb")"
echo "$info" | sed -n '/Package:/,$p'
echo "$contents"

field() { dpkg-deb -f "$deb" "$1"; }
[[ $(field Architecture) == armhf ]] || fail "Architecture is '$(field Architecture)', not armhf"
[[ $(field Version) == "$version" ]] || fail "Version is '$(field Version)', not $version"
# Bookworm's libasound2 or trixie's libasound2t64 (the binary serves either time_t: src/robot/audio/alsa_time64.rs).
field Depends | grep -Eq '(^|, )libasound2 \(>= [0-9.]+\) \| libasound2t64( |,|$)' ||
    fail "Depends ($(field Depends)) lacks libasound2 | libasound2t64"
for page in fishloc fishloc-run fishloc-locate fishloc-status fishloc-fins-off; do
    echo "$contents" | grep -Eq " \./usr/share/man/man1/$page\.1\.gz\$" || fail "no man page $page(1) in the package"
done
! echo "$contents" | grep -q 'man1/fishloc-plot' || fail "the package has a man page for plot, which its binary lacks"
echo "$contents" | grep -Eq ' \./usr/bin/fishloc$' || fail "no /usr/bin/fishloc in the package"
echo "$contents" | grep -Eq ' \./etc/fishloc/fishloc\.toml$' || fail "no /etc/fishloc/fishloc.toml in the package"
echo "$contents" | grep -Eq ' \./(usr/)?lib/systemd/system/fishloc\.service$' || fail "no fishloc.service in the package"
# What the unit's Documentation=, After=, chrony's socket drop-in and [nmea] rely on (systemd/verify.sh).
for shipped in usr/share/doc/fishloc/DEPLOY.md usr/share/doc/fishloc/README.md \
    usr/lib/udev/rules.d/60-fishloc-microphone.rules \
    usr/lib/systemd/system/chrony.service.d/fishloc-socket.conf \
    usr/lib/systemd/system/fishloc-nmea.socket usr/share/fishloc/nmea-socket.conf; do
    echo "$contents" | grep -Eq " \./$shipped\$" || fail "no /$shipped in the package"
done
# Nothing for systemd-time-wait-sync: the package neither enables nor bounds it (systemd/fishloc.service).
! echo "$contents" | grep -q 'systemd-time-wait-sync' || fail "the package installs something for systemd-time-wait-sync"

control="$(mktemp -d)"
unpacked="$(mktemp -d)"
trap 'rm -rf "$control" "$unpacked"; [[ -z $placeholder ]] || { rm -f "$placeholder"; rmdir --ignore-fail-on-non-empty systemd; }' EXIT
dpkg-deb -e "$deb" "$control"
grep -qx /etc/fishloc/fishloc.toml "$control/conffiles" || fail "/etc/fishloc/fishloc.toml is not a conffile"
grep -q 'adduser --quiet --system --group --home /var/lib/fishloc' "$control/postinst" ||
    fail "postinst does not create the fishloc system user"
grep -q 'adduser --quiet fishloc audio' "$control/postinst" || fail "postinst does not add fishloc to audio"
grep -q 'adduser --quiet fishloc gpio' "$control/postinst" || fail "postinst does not add fishloc to gpio"
grep -q 'adduser --quiet fishloc i2c' "$control/postinst" || fail "postinst does not add fishloc to i2c"
grep -q '/var/lib/fishloc' "$control/postinst" || fail "postinst does not create /var/lib/fishloc"
grep -q 'systemctl\|deb-systemd' "$control/postinst" || fail "postinst does not enable the unit"
grep -q 'udevadm trigger --subsystem-match=sound' "$control/postinst" || fail "postinst does not apply the udev rule"
# [nmea]'s socket is pulled in by its drop-in (DEPLOY section 8a), never enabled by the package.
! grep -q 'fishloc-nmea' "$control/postinst" || fail "postinst enables fishloc-nmea.socket, which only [nmea] wants"
# cargo-deb replaces every #DEBHELPER# token, also one inside a comment: only whole-line tokens are allowed.
for script in cross/debian/*; do
    [[ $(grep -c DEBHELPER "$script") -eq $(grep -cx '#DEBHELPER#' "$script") ]] ||
        fail "$script mentions #DEBHELPER# outside its own line; cargo-deb would paste code there"
done
for script in "$control"/postinst "$control"/postrm "$control"/prerm; do
    [[ ! -f $script ]] || sh -n "$script" || fail "$(basename "$script") is not valid sh"
done

dpkg-deb -x "$deb" "$unpacked"
"$readelf" -h "$unpacked/usr/bin/fishloc" | grep -q 'Machine: *ARM$' || fail "packaged fishloc is not an ARM binary"
attributes="$("$readelf" -A "$unpacked/usr/bin/fishloc")"
echo "$attributes" | grep -Eq '^ *Tag_CPU_arch: v6(KZ)?$' || fail "packaged fishloc is not ARMv6"
! echo "$attributes" | grep -q 'Thumb-2' || fail "packaged fishloc contains Thumb-2 code"
cmp -s "$unpacked/etc/fishloc/fishloc.toml" config/fishloc.toml || fail "packaged config differs from config/fishloc.toml"
# It runs (plain qemu-arm: the Debian armhf loader and libasound are ARMv7 code), and it is the robot's build:
# without the `tools` feature there is no `plot` command.
usage="$(qemu-arm "$unpacked/usr/bin/fishloc" --help)" || fail "packaged fishloc does not run under qemu-arm"
! echo "$usage" | grep -Eq '^ +plot ' ||
    fail "packaged fishloc has the \`plot\` command: not built with --no-default-features --features robot"

echo
echo "==== the transmitter's package (Pi 4), from the same binary ===="
transmitter_deb="$out_dir/fishloc-transmitter_${version}_armhf.deb"
rm -f "$transmitter_deb"
cargo deb --no-build --target "$target" --variant transmitter --output "$transmitter_deb"
[[ -f $transmitter_deb ]] || fail "cargo deb did not write $transmitter_deb"
transmitter_contents="$(dpkg-deb -c "$transmitter_deb")"
echo "$transmitter_contents"
[[ $(dpkg-deb -f "$transmitter_deb" Package) == fishloc-transmitter ]] || fail "the transmitter's package is misnamed"
[[ $(dpkg-deb -f "$transmitter_deb" Conflicts) == fishloc && $(field Conflicts) == fishloc-transmitter ]] ||
    fail "the two packages must conflict (both own /usr/bin/fishloc)"
for shipped in usr/bin/fishloc etc/fishloc/fishloc.toml usr/share/man/man1/fishloc-transmit.1.gz \
    usr/share/doc/fishloc-transmitter/DEPLOY.md; do
    echo "$transmitter_contents" | grep -Eq " \./$shipped\$" || fail "no /$shipped in the transmitter's package"
done
echo "$transmitter_contents" | grep -Eq ' \./(usr/)?lib/systemd/system/fishloc-transmitter\.service$' ||
    fail "no fishloc-transmitter.service in the transmitter's package"
! echo "$transmitter_contents" | grep -Eq 'fishloc\.service$|udev' ||
    fail "the transmitter's package has the robot's unit or udev rule"
transmitter_control="$(mktemp -d)"
dpkg-deb -e "$transmitter_deb" "$transmitter_control"
grep -qx /etc/fishloc/fishloc.toml "$transmitter_control/conffiles" || fail "the transmitter's config is not a conffile"
grep -q 'adduser --quiet fishloc audio' "$transmitter_control/postinst" ||
    fail "the transmitter's postinst does not add fishloc to audio"
grep -q 'fishloc-transmitter.service' "$transmitter_control/postinst" ||
    fail "the transmitter's postinst does not enable its unit"
sh -n "$transmitter_control/postinst" || fail "the transmitter's postinst is not valid sh"
rm -rf "$transmitter_control"
dpkg-deb --fsys-tarfile "$transmitter_deb" | tar -xO ./usr/bin/fishloc | cmp -s - "$unpacked/usr/bin/fishloc" ||
    fail "the transmitter's package has another binary than the robot's"

# Both packages' dependencies resolve on each release Raspberry Pi OS is built on, from an empty system.
# shellcheck source=cross/debian-release.sh
source cross/debian-release.sh
for package in "$deb" "$transmitter_deb"; do
    for release in bookworm:libasound2 trixie:libasound2t64; do
        plan="$(debian_release_apt "${release%%:*}" install -s "$package")" ||
            fail "$(basename "$package"): its dependencies do not resolve on Debian ${release%%:*} armhf"
        grep -q "^Inst ${release#*:} " <<<"$plan" ||
            fail "$(basename "$package"): on ${release%%:*}, apt would not install ${release#*:}"
        echo "ok: $(basename "$package") on Debian ${release%%:*} armhf: apt resolves it from an empty system" \
            "($(grep -c '^Inst ' <<<"$plan") packages), with $(sed -n "s/^Inst ${release#*:} (\([^ ]*\) .*/${release#*:} \1/p" <<<"$plan")"
    done
done

echo
echo "package-deb.sh: ok: $deb ($(stat -c %s "$deb") bytes), $transmitter_deb ($(stat -c %s "$transmitter_deb") bytes)" \
    "in $((SECONDS - started)) s"
[[ -z $placeholder ]] || echo "WARNING: built with a PLACEHOLDER unit; do not install this package"
