#!/bin/sh
# The vehicle guest's one boot job (tools/vehicle-image.sh installs it as /usr/local/sbin/vtrack-guest-run;
# the kernel command line's systemd.run= starts it under systemd): mount vng's --rwdir share (9p tag
# virtme.initmount0) at the host's path of it and run the host's script there (tools/vm.py).
for arg in $(cat /proc/cmdline); do
    case "$arg" in virtme_initmount0=*) share="/${arg#*=}" ;; esac
done
[ -n "${share:-}" ] || { echo "vtrack-guest-run: no virtme_initmount0= on the kernel command line" >&2; exit 1; }
mkdir -p "$share"
mount -t 9p -o trans=virtio,version=9p2000.L,msize=524288 virtme.initmount0 "$share" || exit 1
exec sh "$share/guest-script.sh"
