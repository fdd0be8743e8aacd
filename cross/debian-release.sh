# Debian releases' armhf packages, for checking the robot's package against each release Raspberry Pi OS is
# built on (bookworm, trixie). Sourced by build-arm.sh and package-deb.sh after they set $crate_root.
#
# Each release gets a private apt root under target/releases/<release>: Debian's armhf package index (signed:
# the archive keys of the host's debian-archive-keyring), an empty dpkg status, nothing of the host's apt state.
# Note: Debian's armhf is ARMv7; Raspberry Pi OS's archive for the Pi Zero is ARMv6 with the same package names
# and versions from the same sources. What this checks is dependencies and library ABIs, not the CPU (the musl
# stage of build-arm.sh runs on the ARM1176 model for that).

# Runs apt-get on <release>'s armhf index (fetched once): debian_release_apt <release> <apt-get arguments...>
debian_release_apt() {
    local release="$1" root
    shift
    root="$crate_root/target/releases/$release"
    local options=(-q -o "Dir=$root" -o "Dir::State::status=$root/var/lib/dpkg/status"
        -o Dir::Etc::TrustedParts=/etc/apt/trusted.gpg.d -o APT::Architecture=armhf -o APT::Architectures::=armhf
        -o Debug::NoLocking=1 -o APT::Sandbox::User=root)
    if [[ ! -f $root/index-fetched ]]; then
        mkdir -p "$root/etc/apt/preferences.d" "$root/var/lib/apt/lists/partial" "$root/var/cache/apt/archives/partial" \
            "$root/var/lib/dpkg"
        : >"$root/var/lib/dpkg/status"
        echo "deb [arch=armhf] http://deb.debian.org/debian $release main" >"$root/etc/apt/sources.list"
        apt-get "${options[@]}" update >/dev/null || { echo "cannot fetch Debian $release's armhf index" >&2; return 1; }
        touch "$root/index-fetched"
    fi
    apt-get "${options[@]}" "$@"
}

# Unpacks <release>'s armhf <packages...> into target/releases/<release>/sysroot (once) and sets
# debian_release_runner to a qemu-arm command line that runs an armhf program on that release's own dynamic
# loader and libraries, not the host's: debian_release_sysroot <release> <packages...>
debian_release_sysroot() {
    local release="$1" root sysroot deb
    shift
    root="$crate_root/target/releases/$release"
    sysroot="$root/sysroot"
    if [[ ! -f $root/sysroot-unpacked ]]; then
        rm -rf "$root/debs" "$sysroot"
        mkdir -p "$root/debs" "$sysroot"
        (cd "$root/debs" && debian_release_apt "$release" download "$@" >/dev/null) ||
            { echo "cannot download $* for $release" >&2; return 1; }
        for deb in "$root"/debs/*.deb; do
            dpkg-deb -x "$deb" "$sysroot"
        done
        touch "$root/sysroot-unpacked"
    fi
    local loader
    loader="$(find "$sysroot" -name 'ld-linux-armhf.so.3' -print -quit)"
    [[ -n $loader ]] || { echo "no ld-linux-armhf.so.3 in $release's libc6" >&2; return 1; }
    debian_release_runner="qemu-arm $loader --library-path $sysroot/usr/lib/arm-linux-gnueabihf:$sysroot/lib/arm-linux-gnueabihf"
}
