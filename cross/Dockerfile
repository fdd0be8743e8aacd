# cross-rs image for arm-unknown-linux-gnueabihf (Pi Zero W, ARMv6) with ALSA to link against.
# Used through cross/Cross.toml; cross passes CROSS_BASE_IMAGE (its own image for the target).
# NOT TESTED on the machine it was written on (no Docker there); see cross/Cross.toml.
ARG CROSS_BASE_IMAGE
FROM $CROSS_BASE_IMAGE

# The image's distribution (Ubuntu in current cross images) publishes armhf in its "ports" archive. Only
# `apt-get download` is used: nothing armhf is installed, the .debs are unpacked into /opt/armhf-sysroot.
# libasound there is ARMv7 code, which is fine because it is only linked dynamically: the Pi loads its own.
RUN set -eux; \
    . /etc/os-release; \
    sed -i 's/^deb \(http\|mirror\)/deb [arch=amd64] \1/' /etc/apt/sources.list; \
    echo "deb [arch=armhf] http://ports.ubuntu.com/ubuntu-ports ${VERSION_CODENAME} main" \
        > /etc/apt/sources.list.d/armhf-ports.list; \
    dpkg --add-architecture armhf; \
    apt-get update; \
    mkdir -p /tmp/alsa-debs /opt/armhf-sysroot; \
    cd /tmp/alsa-debs; \
    apt-get download libasound2:armhf libasound2-dev:armhf; \
    for deb in ./*.deb; do dpkg-deb -x "$deb" /opt/armhf-sysroot; done; \
    cd /; rm -rf /tmp/alsa-debs /var/lib/apt/lists/*; \
    test -e /opt/armhf-sysroot/usr/lib/arm-linux-gnueabihf/libasound.so; \
    test -e /opt/armhf-sysroot/usr/lib/arm-linux-gnueabihf/pkgconfig/alsa.pc

# alsa-sys asks pkg-config; the sysroot prefix turns alsa.pc's /usr/lib/... into the unpacked copy.
ENV PKG_CONFIG_ALLOW_CROSS=1 \
    PKG_CONFIG_SYSROOT_DIR=/opt/armhf-sysroot \
    PKG_CONFIG_LIBDIR=/opt/armhf-sysroot/usr/lib/arm-linux-gnueabihf/pkgconfig
# libasound's own dependencies (libm, libdl, librt, ...) may carry newer symbol versions than the toolchain's
# glibc; they are resolved on the Pi at run time, not here.
ENV CARGO_TARGET_ARM_UNKNOWN_LINUX_GNUEABIHF_RUSTFLAGS="-C link-arg=-Wl,--allow-shlib-undefined"
# `cross test` runs the tests under qemu-user in the container; let the guest's loader find libasound there.
ENV QEMU_SET_ENV=LD_LIBRARY_PATH=/opt/armhf-sysroot/usr/lib/arm-linux-gnueabihf
