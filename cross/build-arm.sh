#!/usr/bin/env bash
# Robot builds without Docker (used by CI): builds fishloc for the Pi Zero W (ARMv6 ARM1176, hard float),
# runs the core's and the edges' tests under qemu-arm and checks the binary is ARMv6-clean.
#
# Runs as root on Debian 12 (bookworm) x86_64 that has only a Rust toolchain; installs what it lacks, so it is
# safe to run again (a second run skips the installs and rebuilds only what changed). Run it from anywhere; it
# works from the crate root so the tests find ../shared/reference (or $FISHLOC_REFERENCE_DIR).
#
# Stages (each with its own CARGO_TARGET_DIR under target/):
#   setup     apt: Debian's rustc-web/cargo-web/rust-web-src (one version; rustup cannot fetch ARM targets here),
#             qemu-user, binutils-arm-linux-gnueabihf, libasound2-dev:armhf; pip venv: ziglang, cargo-zigbuild
#   gnu-build arm-unknown-linux-gnueabihf.2.36 (glibc of Raspberry Pi OS bookworm), zig-linked, std rebuilt for
#             ARMv6 with -Zbuild-std, the robot's features (--no-default-features --features robot: no plots,
#             no font), release profile: the binary the .deb ships, built together with the ALSA tests that
#             run it (one build: see the stage)                                     -> target/arm-gnu
#   gnu-test  what only this build has, under plain qemu-arm: cpal's capture and playback through ALSA
#             (tests/alsa_*.rs), on the host's bookworm glibc and libasound2 (32-bit time_t)
#   gnu-trixie the same tests and the binary on Debian trixie's own loader, glibc and libasound2t64 (64-bit
#             time_t: see src/robot/audio/alsa_time64.rs), unpacked from its armhf archive (cross/debian-release.sh)
#   gnu-check readelf -A on the release binary: Tag_CPU_arch v6/v6KZ, no Thumb-2, no NEON; glibc <= 2.36; no
#             ALSA call that carries a time imported (the binary defines the two cpal makes)
#   musl      static arm-unknown-linux-musleabihf, the robot's features less alsa (cpal cannot be static),
#             arm-test profile (release without LTO, 16 codegen units: see Cargo.toml), under qemu-arm
#             -cpu arm1176 (the real Pi Zero CPU model), same readelf check         -> target/arm-musl
#             The core's and the edges' tests ($musl_tests below): the library's unit tests, the reference
#             files, the golden captures, the fuzz regressions (32-bit sizes) and the small integration tests
#             of the edges. The evaluation- and soak-sized tests (daemon_sim, crash_safety, solver_props) run
#             on the host only (.ci/run): under qemu they cost minutes each, and what they add over the
#             library's tests is more cycles of the same code, not other ARM code paths.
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

# Wall and CPU time of each stage (the CPU time does not grow when other work shares the cores).
ticks_per_s=$(getconf CLK_TCK)
cpu_so_far() { # sets cpu_s: CPU seconds of the finished child processes; no $(...): a subshell has none
    local stat
    read -ra stat </proc/$$/stat
    cpu_s=$(((stat[15] + stat[16]) / ticks_per_s)) # cutime + cstime
}
declare -a timings=()
stage_start=0
stage_cpu=0
stage() {
    stage_name="$1"
    stage_start=$SECONDS
    cpu_so_far
    stage_cpu=$cpu_s
    echo
    echo "==== build-arm.sh: stage $stage_name ===="
}
stage_done() {
    local took=$((SECONDS - stage_start))
    cpu_so_far
    timings+=("$(printf '%-10s %5d s, CPU %5d s' "$stage_name" "$took" $((cpu_s - stage_cpu)))")
    echo "==== stage $stage_name done in ${took} s (CPU $((cpu_s - stage_cpu)) s) ===="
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

# With `test`, which only the test builds use: cargo adds it to a test build's std by itself, and a std of other
# crates has other hashes, so every crate was built twice for glibc (for the release binary, then for its tests).
# Asked for always, std stays one build and the glibc tests reuse all but the ~20 crates whose features the
# dev-dependencies change.
# shellcheck disable=SC2054 # one argument; the commas belong to cargo
build_std=(-Zbuild-std=std,panic_abort,test)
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
gnu_args=(--locked --no-default-features --features robot --target "$gnu_zig_target" "${build_std[@]}")

# The library's tests run on the ARM1176 model in the musl stage; here only what needs ALSA. A test build
# builds the binary too (the tests run it) with the dev-dependencies' features unified into ~20 crates, so a
# separate `cargo build` of the binary first meant those crates, the library and an LTO link twice (cold:
# 589 + 557 s of CPU for the two stages). The binary the .deb ships is this build's: the one the tests ran.
gnu_tests=(--test alsa_capture --test alsa_playback)

stage gnu-build
CARGO_TARGET_DIR=target/arm-gnu nice -n 10 cargo-zigbuild test --release "${gnu_args[@]}" "${gnu_tests[@]}" --no-run
stage_done

stage gnu-test
CARGO_TARGET_DIR=target/arm-gnu nice -n 10 cargo-zigbuild test --release "${gnu_args[@]}" "${gnu_tests[@]}" \
    --no-fail-fast || fail "tests failed under qemu-arm ($gnu_target)"
stage_done

gnu_binary="target/arm-gnu/$gnu_target/release/fishloc"

stage gnu-trixie
# shellcheck source=cross/debian-release.sh
source cross/debian-release.sh
debian_release_sysroot trixie libc6 libasound2t64 libgcc-s1
trixie_alsa="$($debian_release_runner --list "$gnu_binary" | awk '$1 == "libasound.so.2" {print $3}')"
[[ $trixie_alsa == "$crate_root"/target/releases/trixie/* ]] || fail "trixie's loader took libasound from $trixie_alsa"
echo "  on trixie: $($debian_release_runner "$gnu_binary" --version), libasound from $trixie_alsa"
CARGO_TARGET_ARM_UNKNOWN_LINUX_GNUEABIHF_RUNNER="$debian_release_runner" FISHLOC_TEST_RUNNER="$debian_release_runner" \
    CARGO_TARGET_DIR=target/arm-gnu nice -n 10 cargo-zigbuild test --release "${gnu_args[@]}" "${gnu_tests[@]}" \
    --no-fail-fast || fail "tests failed on trixie's glibc and libasound2t64 ($gnu_target)"
stage_done

stage gnu-check
check_armv6 "$gnu_binary"
newest_glibc="$("$readelf" -V "$gnu_binary" | grep -o 'GLIBC_2\.[0-9]*' | sort -t. -k2 -n -u | tail -1)"
echo "  newest glibc symbol version: $newest_glibc"
[[ ${newest_glibc#GLIBC_2.} -le 36 ]] || fail "$gnu_binary needs $newest_glibc; Raspberry Pi OS bookworm has 2.36"
# The alsa feature must have reached the build: alsa-sys found the armhf libasound and linked it.
# shellcheck disable=SC2012 # cargo names these dirs; newest first picks this build
alsa_build_output="$(ls -t target/arm-gnu/"$gnu_target"/release/build/alsa-sys-*/output 2>/dev/null | head -1)"
grep -qsx 'cargo:rustc-link-lib=asound' "$alsa_build_output" ||
    fail "alsa-sys did not link libasound for $gnu_target: was the alsa feature lost, or pkg-config not found it?"
# A libasound of either time_t serves the binary only while it imports no ALSA call that carries a time: the
# two cpal makes are defined in the binary (src/robot/audio/alsa_time64.rs) and reach the library through
# dlsym; the *_tstamp_mode/type setters take plain ints.
alsa_time_calls="$("$readelf" --dyn-syms -W "$gnu_binary" | awk '$7 == "UND" {print $8}' | sed 's/@.*//' |
    grep -E '^snd_.*(tstamp|timestamp|timespec)' | grep -vxE 'snd_pcm_sw_params_set_tstamp_(mode|type)' || true)"
[[ -z $alsa_time_calls ]] ||
    fail "$gnu_binary imports ALSA calls that carry a time (see src/robot/audio/alsa_time64.rs): $alsa_time_calls"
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
    # shellcheck disable=SC2054 # one argument; the comma belongs to cargo
    musl_args=(--profile arm-test --locked --no-default-features --features gpio,depth,systemd --target "$musl_target"
        "${build_std[@]}")
    musl_tests=(--lib --test reference --test golden --test fuzz_regressions --test daemon_notify --test daemon_faults
        --test bad_input)
    # The test executables are this variant's only product: check each is ARMv6-clean and static, then run them.
    mapfile -t musl_executables < <(CARGO_TARGET_DIR=target/arm-musl nice -n 10 cargo-zigbuild test "${musl_args[@]}" \
        "${musl_tests[@]}" --no-run --message-format=json-render-diagnostics |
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
    CARGO_TARGET_DIR=target/arm-musl nice -n 10 cargo-zigbuild test "${musl_args[@]}" "${musl_tests[@]}" --no-fail-fast ||
        fail "tests failed under qemu-arm -cpu arm1176 ($musl_target)"
    stage_done
fi

echo
echo "build-arm.sh: all stages passed"
printf '  %s\n' "${timings[@]}"
echo "  robot binary: $crate_root/$gnu_binary"
