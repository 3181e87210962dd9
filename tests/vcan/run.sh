#!/usr/bin/env bash
# Run the vcan-marked tests (or any command given) on a real SocketCAN vcan0 inside
# User-Mode Linux: this kernel has no CAN, the UML kernel does (shared/design/vcan-uml.md).
# The guest mounts the host's root read-only and one work folder writable, so it runs this
# checkout's venv unchanged.
#
#   tests/vcan/run.sh                      # pytest -m vcan tests/vcan
#   tests/vcan/run.sh bench/rig_roundtrip.py --interface socketcan --channel vcan0
#
# Where UML cannot be installed, or cannot run on this CPU, it says so and exits 0 with the
# tests reported as SKIPPED, never as passed. Inside, a failing test fails the run (the
# guest's exit status is ours); any other failure to boot fails too.
#
# UML_CMD and UML_MODULES name another UML kernel and its modules folder, for a machine where
# Debian's does not boot: Debian's 6.1 (bookworm) and 6.12 (trixie) UML kernels both panic
# at their first user-space instruction on CPUs with AVX-512/AMX ("ptrace set fp regs
# failed, errno = 14"), which is what the development machines of 2026-12 have.
set -u
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../.." && pwd)
python=${PYTHON:-$root/.venv/bin/python}
work=$(mktemp -d /tmp/ptdamp-uml.XXXXXX)
mkdir -p "$work/uml"

uml_cmd=${UML_CMD:-linux.uml}
if [ -z "${UML_CMD:-}" ] && ! command -v linux.uml >/dev/null 2>&1 && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "vcan: installing user-mode-linux (log: $work/apt.log)"
    { apt-get install -y --no-install-recommends user-mode-linux kmod ||
      { apt-get update && apt-get install -y --no-install-recommends user-mode-linux kmod; }; } >"$work/apt.log" 2>&1
fi
if [ -z "${UML_CMD:-}" ] && ! command -v linux.uml >/dev/null 2>&1; then
    echo "vcan: SKIPPED: User-Mode Linux is not available here (needs root and Debian's user-mode-linux); no vcan test ran"
    exit 0
fi
moddir=${UML_MODULES:-$(find /usr/lib/uml/modules -mindepth 1 -maxdepth 1 -type d | head -n 1)}
if [ -z "$moddir" ]; then
    echo "vcan: SKIPPED: user-mode-linux has no modules folder under /usr/lib/uml/modules; no vcan test ran"
    exit 0
fi

if [ $# -eq 0 ]; then
    set -- -m pytest -m vcan -p no:cacheprovider -q -rs tests/vcan
fi
{
    echo "cd '$root'"
    printf "'%s'" "$python"
    for a in "$@"; do printf " '%s'" "$a"; done
    echo " > '$work/guest.log' 2>&1"
    echo "echo \$? > '$work/status'"
} > "$work/cmd.sh"

cat > "$work/init.sh" <<INIT
#!/bin/sh
# PID 1 of the guest
export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t tmpfs tmpfs /dev/shm
mount -t tmpfs tmpfs /tmp
mkdir -p '$work'
mount -t hostfs -o '$work' hostfs '$work'
for m in net/can/can.ko net/can/can-raw.ko drivers/net/can/dev/can-dev.ko drivers/net/can/vcan.ko; do
    insmod '$moddir'/kernel/\$m >> '$work/guest-setup.log' 2>&1
done
ip link set up lo
ip link add dev vcan0 type vcan && ip link set up vcan0 >> '$work/guest-setup.log' 2>&1
HOME=/tmp CI=\${CI:-} sh '$work/cmd.sh'
cat '$work/status' > /proc/exitcode
sync
echo o > /proc/sysrq-trigger
sleep 30
INIT
chmod +x "$work/init.sh"

echo "vcan: booting User-Mode Linux ($(basename "$moddir")), work folder $work"
timeout 900 $uml_cmd mem=1536M root=/dev/root rootfstype=hostfs rootflags=/ ro init="$work/init.sh" \
    con0=null,fd:1 con=null ssl=null quiet uml_dir="$work/uml" < /dev/null > "$work/console.log" 2>&1
rc=$?
[ -f "$work/guest-setup.log" ] && grep -v "^$" "$work/guest-setup.log"
if [ -f "$work/guest.log" ]; then cat "$work/guest.log"; fi
if [ ! -f "$work/status" ]; then
    if grep -q "ptrace set fp regs failed" "$work/console.log"; then
        echo "vcan: SKIPPED: this UML kernel cannot run user space on this CPU ($(grep -o -w -E 'avx512f|amx_tile' /proc/cpuinfo | sort -u | tr '\n' ' ')): 'userspace - ptrace set fp regs failed, errno = 14', then 'Attempted to kill init'; no vcan test ran"
        exit 0
    fi
    echo "vcan: the guest did not run the command (exit $rc); console:"; tail -n 30 "$work/console.log"
    exit 1
fi
echo "vcan: guest exit status $(cat "$work/status") (linux.uml exit $rc)"
exit "$(cat "$work/status")"
