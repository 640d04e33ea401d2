#!/usr/bin/env bash
# A vehicle computer's root file system for the systemd guest (tools/vm.py, `run(..., vehicle=True)`):
# Debian 12 from Debian's packages (systemd as PID 1, systemd-networkd, can-utils) with the
# checkout installed at /opt/vtrack and its .venv made by `make` there with Debian's python3,
# as docs/bridge.md "On a vehicle computer" tells a user.
#
#   tools/vehicle-image.sh CHECKOUT OUT_DIR
#
# CHECKOUT's tracked files are copied to OUT_DIR/opt/vtrack; the venv is installed offline from
# wheels of its requirements.lock that the host's pip downloads first (the host's network and
# certificates; the image has neither).
set -euo pipefail
checkout="$(realpath "$1")"
here="$(dirname "$(realpath "$0")")"
out="$2"
wheels="$(mktemp -d)"
packages=systemd,systemd-sysv,udev,dbus,kmod,iproute2,can-utils,procps,python3,python3-venv,make,ca-certificates
# The checkout's tracked files (not its .venv, which links to the developer's python).
files="$(mktemp)"
trap 'rm -rf "$files" "$wheels"' EXIT
# The host's python must be a CPython of the image's minor version (3.11) on the same architecture.
python3 -m pip wheel --quiet --disable-pip-version-check -r "$checkout/requirements.lock" -w "$wheels"
git -C "$checkout" ls-files --cached --others --exclude-standard -z >"$files"
mmdebstrap --quiet --variant=minbase --include="$packages" \
    --customize-hook='mkdir -p "$1/opt/vtrack"' \
    --customize-hook="tar -C '$checkout' --null -T '$files' -cf - | tar -C \"\$1/opt/vtrack\" -xf -" \
    --customize-hook="mkdir -p \"\$1/tmp/wheels\" && mount --bind '$wheels' \"\$1/tmp/wheels\"" \
    --customize-hook='chroot "$1" env PIP_NO_INDEX=1 PIP_FIND_LINKS=/tmp/wheels make -C /opt/vtrack .venv/.installed PYTHON=/usr/bin/python3' \
    --customize-hook='umount "$1/tmp/wheels" && rmdir "$1/tmp/wheels"' \
    --customize-hook='echo vehicle >"$1/etc/hostname"' \
    --customize-hook="upload '$here/vehicle-guest-run.sh' /usr/local/sbin/vtrack-guest-run" \
    --customize-hook='chmod 755 "$1/usr/local/sbin/vtrack-guest-run"' \
    --customize-hook='rm -rf "$1/root/.cache"' \
    bookworm "$out" http://deb.debian.org/debian
