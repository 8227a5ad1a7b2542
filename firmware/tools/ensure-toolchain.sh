#!/usr/bin/env bash
# Make sure the ARM cross toolchain and QEMU are there: install Debian's packages with apt when they are
# missing and this runs as root; otherwise say what is missing and how to install it. Exit 0 when both are
# usable afterwards, 1 if not (callers decide whether that is fatal: make firmware fails, .ci/run goes on).
set -u
PKGS="gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm"
have() { command -v arm-none-eabi-gcc >/dev/null 2>&1 && command -v qemu-system-arm >/dev/null 2>&1 \
         && [ -n "$(arm-none-eabi-gcc -print-file-name=libc_nano.a 2>/dev/null | grep /)" ]; }
if have; then
    exit 0
fi
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    echo "firmware: installing $PKGS with apt (about 1.5 min)" >&2
    if apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $PKGS >/dev/null; then
        have && exit 0
    fi
    echo "firmware: apt could not install $PKGS" >&2
    exit 1
fi
echo "firmware: arm-none-eabi-gcc/qemu-system-arm missing; install them: sudo apt-get install $PKGS" >&2
exit 1
