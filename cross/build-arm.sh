#!/usr/bin/env bash
# Robot builds without Docker (used by CI): builds fishloc for the Pi Zero W (ARMv6 ARM1176, hard float),
# runs the test suite under qemu-arm and checks the binary is ARMv6-clean.
#
# Runs as root on Debian 12 (bookworm) x86_64 that has only a Rust toolchain; installs what it lacks, so it is
# safe to run again (a second run skips the installs and rebuilds only what changed). Run it from anywhere; it
# works from the crate root so the tests find ../shared/reference (or $FISHLOC_REFERENCE_DIR).
#
# Stages (each with its own CARGO_TARGET_DIR under target/):
#   setup     apt: Debian's rustc-web/cargo-web/rust-web-src (one version; rustup cannot fetch ARM targets here),
#             qemu-user, binutils-arm-linux-gnueabihf, libasound2-dev:armhf; pip venv: ziglang, cargo-zigbuild
#   gnu-build arm-unknown-linux-gnueabihf.2.36 (glibc of Raspberry Pi OS bookworm), zig-linked, std rebuilt for
#             ARMv6 with -Zbuild-std, --features alsa, release profile            -> target/arm-gnu
#   gnu-test  the library's tests, the ALSA tests and the reference files under plain qemu-arm (the whole suite
#             runs in the musl stage), built with the arm-test profile (release without LTO,
#             16 codegen units: see Cargo.toml) in the same target dir, so build scripts are reused
#   gnu-check readelf -A on the release binary: Tag_CPU_arch v6/v6KZ, no Thumb-2, no NEON; glibc <= 2.36
#   musl      static arm-unknown-linux-musleabihf without ALSA (cpal cannot be static), tests (arm-test profile)
#             under qemu-arm -cpu arm1176 (the real Pi Zero CPU model), same readelf check  -> target/arm-musl
#
# Why zig: Debian's arm-linux-gnueabihf-gcc links ARMv7/Thumb-2 startup objects, which die with SIGILL on an
# ARM1176. Why plain qemu-arm for the glibc build: its loader and libasound are Debian armhf (ARMv7) code,
# so only the musl binary can run under the ARM1176 CPU model.
#
# Environment: FISHLOC_REFERENCE_DIR (reference WAVs), FISHLOC_CROSS_TOOLS (venv location,
# default /opt/fishloc-cross), FISHLOC_SKIP_MUSL=1 to stop after the glibc stages.
set -euo pipefail

fail() {
    echo "build-arm.sh: FAILED: $*" >&2
    exit 1
}
trap 'echo "build-arm.sh: FAILED at line $LINENO: $BASH_COMMAND" >&2' ERR

crate_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$crate_root"
[[ -f Cargo.toml ]] || fail "no Cargo.toml in $crate_root"
[[ $(id -u) -eq 0 ]] || fail "must run as root (it installs apt packages)"

tools_dir="${FISHLOC_CROSS_TOOLS:-/opt/fishloc-cross}"
venv="$tools_dir/venv"
# Versions this recipe was tested with; pip pins keep a CI run reproducible.
ziglang_version="0.15.2"
cargo_zigbuild_version="0.24.1"

gnu_target="arm-unknown-linux-gnueabihf"
gnu_zig_target="$gnu_target.2.36" # Raspberry Pi OS bookworm ships glibc 2.36
musl_target="arm-unknown-linux-musleabihf"

declare -a timings=()
stage_start=0
stage() {
    stage_name="$1"
    stage_start=$SECONDS
    echo
    echo "==== build-arm.sh: stage $stage_name ===="
}
stage_done() {
    local took=$((SECONDS - stage_start))
    timings+=("$(printf '%-10s %4d s' "$stage_name" "$took")")
    echo "==== stage $stage_name done in ${took} s ===="
}

# ---------------------------------------------------------------- setup
stage setup

apt_packages=(qemu-user binutils-arm-linux-gnueabihf pkg-config python3-venv)
missing=()
for pkg in "${apt_packages[@]}" libasound2-dev:armhf rustc-web cargo-web rust-web-src; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
if [[ ${#missing[@]} -gt 0 ]]; then
    echo "installing with apt-get: ${missing[*]}"
    dpkg --print-foreign-architectures | grep -qx armhf || dpkg --add-architecture armhf
    apt-get update -q
    # The three Rust packages must be one version: rust-web-src is the std source that -Zbuild-std compiles
    # with this rustc. The newest one is in bookworm-security.
    rust_version="$(apt-cache policy rustc-web | awk '/Candidate:/ {print $2}')"
    [[ -n $rust_version && $rust_version != "(none)" ]] || fail "apt has no rustc-web (is bookworm-security in sources?)"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
        "${apt_packages[@]}" libasound2-dev:armhf \
        "rustc-web=$rust_version" "cargo-web=$rust_version" "rust-web-src=$rust_version"
fi
for pkg in cargo-web rust-web-src; do
    [[ $(dpkg-query -W -f='${Version}' "$pkg") == "$(dpkg-query -W -f='${Version}' rustc-web)" ]] ||
        fail "$pkg and rustc-web differ in version; reinstall them together"
done

if [[ ! -x $venv/bin/cargo-zigbuild ]] || ! "$venv/bin/python" -m ziglang version >/dev/null 2>&1; then
    echo "installing ziglang and cargo-zigbuild into $venv"
    /usr/bin/python3 -m venv "$venv"
    "$venv/bin/pip" install -q --disable-pip-version-check \
        "ziglang==$ziglang_version" "cargo-zigbuild==$cargo_zigbuild_version"
fi

# Debian's toolchain, not rustup's proxies in ~/.cargo/bin: only it has the std source for -Zbuild-std.
# The venv comes first so cargo-zigbuild finds zig through its python (`python -m ziglang`).
export PATH="$venv/bin:/usr/bin:/bin:$PATH"
export RUSTC=/usr/bin/rustc RUSTDOC=/usr/bin/rustdoc CARGO=/usr/bin/cargo
unset RUSTUP_TOOLCHAIN RUSTFLAGS RUSTDOCFLAGS CARGO_BUILD_TARGET CARGO_TARGET_DIR
export RUSTC_BOOTSTRAP=1 # -Zbuild-std on a stable compiler
std_source="$("$RUSTC" --print sysroot)/lib/rustlib/src/rust/library"
[[ -d $std_source ]] || fail "no std source at $std_source (rust-web-src missing?)"
echo "rustc: $("$RUSTC" -V); cargo: $("$CARGO" -V); zig: $(python -m ziglang version); $(cargo-zigbuild -V)"
echo "qemu: $(qemu-arm --version | head -1)"

if [[ -z ${FISHLOC_REFERENCE_DIR:-} && ! -d ../shared/reference ]]; then
    echo "note: no reference WAVs (neither \$FISHLOC_REFERENCE_DIR nor ../shared/reference); their tests will skip" \
        "(and fail under CI=true)"
fi
stage_done

# shellcheck disable=SC2054 # one argument; the commas belong to cargo
build_std=(-Zbuild-std=std,panic_abort)
readelf=arm-linux-gnueabihf-readelf

# Fails unless the ELF file at $1 runs on an ARM1176: ARMv6 instruction set, no Thumb-2, VFPv2 without NEON.
check_armv6() {
    local binary="$1" attributes
    [[ -f $binary ]] || fail "no binary at $binary"
    attributes="$("$readelf" -A "$binary")"
    echo "$attributes" | grep -E 'Tag_CPU_arch|Tag_THUMB_ISA_use|Tag_FP_arch|Tag_Advanced_SIMD_arch' | sed 's/^/  /'
    echo "$attributes" | grep -Eq '^ *Tag_CPU_arch: v6(KZ)?$' ||
        fail "$binary: Tag_CPU_arch is not v6/v6KZ, it will not run on the Pi Zero's ARM1176"
    ! echo "$attributes" | grep -Eq 'Tag_THUMB_ISA_use: Thumb-2' ||
        fail "$binary: contains Thumb-2 code, which the ARM1176 cannot execute"
    ! echo "$attributes" | grep -Eq 'Tag_Advanced_SIMD_arch: NEON|Tag_FP_arch: VFPv[34]' ||
        fail "$binary: uses NEON or VFPv3+, which the ARM1176 lacks"
    echo "ok: $binary is ARMv6-clean"
}

# ---------------------------------------------------------------- glibc build, as installed on the robot
export PKG_CONFIG_ALLOW_CROSS=1
export PKG_CONFIG_LIBDIR=/usr/lib/arm-linux-gnueabihf/pkgconfig:/usr/share/pkgconfig
export CARGO_TARGET_ARM_UNKNOWN_LINUX_GNUEABIHF_RUNNER=qemu-arm
# Tests that run the fishloc binary itself start it through the same emulator (tests/common).
export FISHLOC_TEST_RUNNER=qemu-arm
gnu_args=(--locked --features alsa --target "$gnu_zig_target" "${build_std[@]}")

stage gnu-build
CARGO_TARGET_DIR=target/arm-gnu nice -n 10 cargo-zigbuild build --release "${gnu_args[@]}"
stage_done

stage gnu-test
# The whole suite runs once, in the musl stage on the ARM1176 model; here what only this build has: the
# library with ALSA compiled in, the cpal capture and playback paths, and the reference files.
CARGO_TARGET_DIR=target/arm-gnu nice -n 10 cargo-zigbuild test --profile arm-test "${gnu_args[@]}" --no-fail-fast \
    --lib --test alsa_capture --test alsa_playback --test reference ||
    fail "tests failed under qemu-arm ($gnu_target)"
stage_done

stage gnu-check
gnu_binary="target/arm-gnu/$gnu_target/release/fishloc"
check_armv6 "$gnu_binary"
newest_glibc="$("$readelf" -V "$gnu_binary" | grep -o 'GLIBC_2\.[0-9]*' | sort -t. -k2 -n -u | tail -1)"
echo "  newest glibc symbol version: $newest_glibc"
[[ ${newest_glibc#GLIBC_2.} -le 36 ]] || fail "$gnu_binary needs $newest_glibc; Raspberry Pi OS bookworm has 2.36"
# The alsa feature must have reached the build: alsa-sys found the armhf libasound and linked it.
# shellcheck disable=SC2012 # cargo names these dirs; newest first picks this build
alsa_build_output="$(ls -t target/arm-gnu/"$gnu_target"/release/build/alsa-sys-*/output 2>/dev/null | head -1)"
grep -qsx 'cargo:rustc-link-lib=asound' "$alsa_build_output" ||
    fail "alsa-sys did not link libasound for $gnu_target: was the alsa feature lost, or pkg-config not found it?"
# The linker keeps libasound.so.2 only once the binary calls into ALSA (the daemon's capture does).
echo "  shared libraries: $("$readelf" -d "$gnu_binary" | sed -n 's/.*Shared library: \[\(.*\)\]/\1/p' | tr '\n' ' ')"
stage_done
unset PKG_CONFIG_ALLOW_CROSS PKG_CONFIG_LIBDIR

# ---------------------------------------------------------------- static musl build, tested on the ARM1176 model
if [[ ${FISHLOC_SKIP_MUSL:-0} != 1 ]]; then
    stage musl
    # zig brings its own musl startup files; rustc's self-contained ones would clash with them.
    export CARGO_TARGET_ARM_UNKNOWN_LINUX_MUSLEABIHF_RUSTFLAGS="-C link-self-contained=no"
    export RUSTDOCFLAGS="-C link-self-contained=no"
    export CARGO_TARGET_ARM_UNKNOWN_LINUX_MUSLEABIHF_RUNNER="qemu-arm -cpu arm1176"
    export FISHLOC_TEST_RUNNER="qemu-arm -cpu arm1176"
    musl_args=(--profile arm-test --locked --target "$musl_target" "${build_std[@]}")
    # The test executables are this variant's only product: check each is ARMv6-clean and static, then run them.
    mapfile -t musl_executables < <(CARGO_TARGET_DIR=target/arm-musl nice -n 10 cargo-zigbuild test "${musl_args[@]}" \
        --no-run --message-format=json-render-diagnostics |
        python3 -c 'import json, sys
for line in sys.stdin:
    message = json.loads(line)
    if message.get("reason") == "compiler-artifact" and message.get("executable"):
        print(message["executable"])')
    [[ ${#musl_executables[@]} -gt 0 ]] || fail "no test executables were built for $musl_target"
    for executable in "${musl_executables[@]}"; do
        check_armv6 "$executable"
        ! "$readelf" -d "$executable" | grep -q NEEDED || fail "$executable is not static"
    done
    CARGO_TARGET_DIR=target/arm-musl nice -n 10 cargo-zigbuild test "${musl_args[@]}" --no-fail-fast ||
        fail "tests failed under qemu-arm -cpu arm1176 ($musl_target)"
    stage_done
fi

echo
echo "build-arm.sh: all stages passed"
printf '  %s\n' "${timings[@]}"
echo "  robot binary: $crate_root/$gnu_binary"
