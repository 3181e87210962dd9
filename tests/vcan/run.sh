#!/usr/bin/env bash
# Run the vcan-marked tests (or any command given) on a real SocketCAN vcan0 inside
# User-Mode Linux: this kernel has no CAN, the UML kernel does (docs/operation.md, "The vcan tests in User-Mode Linux").
# The guest mounts the host's root read-only, a work folder under /tmp and bench/results
# writable, so it runs this checkout's venv unchanged. The guest log is printed; the guest's
# exit status is the script's.
#
#   tests/vcan/run.sh                      # both guests below, one after the other (CI)
#   UML_INIT=shell tests/vcan/run.sh       # pytest -m vcan tests/vcan, this script's own PID 1
#   UML_INIT=systemd tests/vcan/run.sh     # systemd as PID 1 running the shipped units, and
#                                          # pytest tests/vcan/test_systemd_guest.py against them
#   tests/vcan/run.sh bench/echo_floor.py --interface socketcan --channel vcan0
#
# Which UML kernel:
#   1. Debian's own user-mode-linux, installed on the host, where it boots on this CPU and has
#      UML's seccomp mode (6.13+). It is tried once (a probe boot) and the verdict is kept in
#      the cache, per package version and CPU. One that boots but runs guest system calls
#      through ptrace only (bookworm's 6.1) is kept as the fallback should 2. fail: its guest
#      cannot keep the rig's real time (below, at has_seccomp).
#   2. Otherwise Debian sid's user-mode-linux, whatever version sid has now, made local in a
#      cache folder without touching the host's packages or /etc/apt: Debian's 6.1 (bookworm)
#      and 6.12 (trixie) kernels panic at their first user-space instruction on CPUs with
#      AVX-512/AMX ("ptrace set fp regs failed, errno = 14"), 7.x runs. sid's package needs a
#      newer glibc than bookworm's, so where the host's is too old, sid's libc6 is unpacked
#      next to it and linux.uml is pointed at it with patchelf.
# A second run reuses the cache and installs nothing. UML_REFRESH=1 (or a cached kernel more
# than 30 days old) looks for a newer sid kernel first; the old one stays if that fails.
#
# Exit status: the guest's own (a failing test fails the run); with both guests, the first
# non-zero one. SKIPPED with exit 0 only where no UML kernel can be installed at all (not
# Debian, not root with nothing installed or cached, no user-mode-linux package in the
# archive), with the reason. Any other failure (a download, a boot, vcan0 not made, no udev
# for the systemd guest) exits non-zero.
#
# Environment: UML_CMD + UML_MODULES use another UML kernel and its modules folder;
# UML_CACHE moves the cache; UML_CPU picks the host CPU (default: the first one allowed);
# UML_RT_PRIO=N runs the command in the guest under SCHED_FIFO priority N (default 50; 0: off);
# UML_SECCOMP=on|auto|off (default auto) is UML's seccomp= mode; UML_OPTS adds kernel options;
# UML_INIT=shell|systemd boots that one guest (with a command given: shell unless it says systemd);
# PYTHON names the guest's interpreter (default: this checkout's .venv).
set -u -o pipefail
export LC_ALL=C DEBIAN_FRONTEND=noninteractive

here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../.." && pwd)
python=${PYTHON:-$root/.venv/bin/python}
work=$(mktemp -d /tmp/ptdamp-uml.XXXXXX)
mkdir -p "$work/uml"             # uml_dir= must exist, or UML aborts with 134
if [ "$(id -u)" = 0 ]; then
    cache=${UML_CACHE:-/var/cache/ptdamp-uml}
else
    cache=${UML_CACHE:-${XDG_CACHE_HOME:-${HOME:-/nonexistent}/.cache}/ptdamp-uml}
fi
# one host CPU for the whole guest: unpinned, wake-ups that cross CPUs cost ~70 us here
cpu=${UML_CPU:-$(taskset -pc $$ 2>/dev/null | sed 's/.*: *//; s/[-,].*//')}
cpu=${cpu:-0}
rt_prio=${UML_RT_PRIO:-50}

now() { date +%s.%N; }
dt() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.1f s", b - a }'; }
say() { echo "vcan: $*"; }
skip() { say "SKIPPED: $*; no vcan test ran"; exit 0; }
fail() { say "FAILED: $*"; exit 1; }
is_root() { [ "$(id -u)" = 0 ]; }
t_start=$(now)

# --- host packages -------------------------------------------------------------------------
aptlog=$work/apt.log
# apt-get install as CI runs it (no terminal, no questions); on a machine whose package lists
# are stale or empty the first try fails, so update once and try again.
apt_install() {
    local opts=(-y -q --no-install-recommends -o DPkg::Lock::Timeout=300 -o Dpkg::Use-Pty=0)
    say "installing $* on the host (log: $aptlog)"
    { apt-get install "${opts[@]}" "$@" ||
      { apt-get update && apt-get install "${opts[@]}" "$@"; }; } </dev/null >>"$aptlog" 2>&1
}
# need CMD PACKAGE: have CMD, installing PACKAGE if root can; 1 where it cannot
need() {
    command -v "$1" >/dev/null 2>&1 && return 0
    is_root && command -v apt-get >/dev/null 2>&1 || return 1
    apt_install "$2" && command -v "$1" >/dev/null 2>&1
}
command -v apt-get >/dev/null 2>&1 && command -v dpkg >/dev/null 2>&1 ||
    skip "this is not a Debian system (no apt-get/dpkg): User-Mode Linux comes from Debian's user-mode-linux"
# insmod (kmod) loads the CAN modules in the guest; iproute2's ip makes vcan0 (busybox's
# cannot); can-utils (candump, cangen, cansend) is the observer and the garbage source the
# tests did not write; taskset/timeout/flock (util-linux, coreutils) are essential packages.
# The guest runs the host's root, so what is installed here is there.
for pair in insmod:kmod ip:iproute2 candump:can-utils taskset:util-linux flock:util-linux timeout:coreutils; do
    need "${pair%%:*}" "${pair#*:}" && continue
    is_root || skip "'${pair%%:*}' (Debian package ${pair#*:}) is missing and cannot be installed here (not root)"
    fail "apt-get install ${pair#*:} failed (log: $aptlog)"
done
ip -V 2>&1 | grep -q iproute2 || fail "'$(command -v ip)' is not iproute2's ip, which the guest needs for 'ip link add ... type vcan'"

mkdir -p "$cache" 2>/dev/null || skip "cannot create the cache folder $cache"
exec 9>"$cache/lock"
flock 9                          # two runs at once would unpack into the same cache

# --- probe: does a UML kernel run user space on this CPU? -----------------------------------
# probe NAME KERNEL: boot it with an init that only writes a file and powers off.
probe() {
    local init=$work/probe-$1.sh
    cat >"$init" <<PROBE
#!/bin/sh
mount -t proc proc /proc
mount -t tmpfs tmpfs /tmp
mkdir -p '$work'
mount -t hostfs -o '$work' hostfs '$work'
echo ok > '$work/probe-$1.ok'
echo 0 > /proc/exitcode
echo o > /proc/sysrq-trigger
sleep 30
PROBE
    chmod +x "$init"
    # (a kernel that panics dies of SIGABRT: the braces keep bash's "Aborted" off the output)
    { timeout -k 5 120 taskset -c "$cpu" $2 mem=128M root=/dev/root rootfstype=hostfs rootflags=/ ro \
        init="$init" con0=null,fd:1 con=null ssl=null quiet uml_dir="$work/uml" \
        </dev/null >"$work/probe-$1.log" 2>&1; } 2>/dev/null
    [ -f "$work/probe-$1.ok" ]
}
probe_reason() {
    if grep -q "ptrace set fp regs failed" "$work/probe-$1.log"; then
        echo "'ptrace set fp regs failed, errno = 14' on this CPU ($(grep -o -w -E 'avx512f|amx_tile' /proc/cpuinfo | sort -u | tr '\n' ' '| sed 's/ $//'))"
    else
        echo "no user space (console: $(grep -v '^$' "$work/probe-$1.log" | tail -n 3 | tr '\n' '|'))"
    fi
}
cpu_id=$(grep -m1 '^flags' /proc/cpuinfo | md5sum | cut -c1-12)   # the verdict is per CPU kind

# --- 1. Debian's own user-mode-linux --------------------------------------------------------
# uml_bin and moddir are what the rest of the script boots; kind says which kernel it is.
uml_bin='' moddir='' kind=''
debian_uml() {
    local ver verdict
    ver=$(dpkg-query -W -f '${Version}' user-mode-linux 2>/dev/null)
    [ -z "$ver" ] && ver=$(apt-cache policy user-mode-linux 2>/dev/null | sed -n 's/^ *Candidate: //p')
    if [ -z "$ver" ] || [ "$ver" = "(none)" ]; then
        is_root || return 1
        apt-get update </dev/null >>"$aptlog" 2>&1
        ver=$(apt-cache policy user-mode-linux 2>/dev/null | sed -n 's/^ *Candidate: //p')
        { [ -z "$ver" ] || [ "$ver" = "(none)" ]; } && { say "this release has no user-mode-linux package"; return 1; }
    fi
    verdict=$cache/verdict-debian-$ver-$cpu_id
    if [ -f "$verdict" ] && [ "$(cat "$verdict")" != boots ]; then
        say "Debian's user-mode-linux $ver does not boot on this CPU (tried before: $(cat "$verdict"))"
        return 1
    fi
    if [ "$(dpkg-query -W -f '${Status}' user-mode-linux 2>/dev/null)" != "install ok installed" ]; then
        is_root || return 1
        apt_install user-mode-linux || fail "apt-get install user-mode-linux failed (log: $aptlog)"
    fi
    command -v linux.uml >/dev/null 2>&1 || fail "user-mode-linux is installed but has no linux.uml"
    if [ ! -f "$verdict" ]; then
        if probe debian linux.uml; then echo boots >"$verdict"; else
            probe_reason debian >"$verdict"
            say "Debian's user-mode-linux $ver does not boot here: $(cat "$verdict")"
            return 1
        fi
    fi
    uml_bin=$(command -v linux.uml)
    moddir=/usr/lib/uml/modules/$("$uml_bin" --version)
    kind="Debian's user-mode-linux $ver"
}

# --- 2. sid's user-mode-linux, local in the cache -------------------------------------------
# A private apt configuration: sid from the same archive as the host's own sources, with the
# state, cache and sources under $cache/apt, so /etc/apt and the host's packages stay as they
# are. Only the host's proxy and date-check settings are carried over.
sid_apt() {
    local a=$cache/apt mirror keyring=
    mkdir -p "$a/state/lists/partial" "$a/cache/archives/partial" "$a/empty"
    : >"$a/state/status"           # nothing installed in this view: download resolves from scratch
    mirror=$(apt-get indextargets --format '$(REPO_URI)' 'Identifier: Packages' 'Origin: Debian' 'Label: Debian' 2>/dev/null | head -n 1)
    mirror=${mirror:-http://deb.debian.org/debian/}
    [ -f /usr/share/keyrings/debian-archive-keyring.gpg ] && keyring="[signed-by=/usr/share/keyrings/debian-archive-keyring.gpg] "
    echo "deb ${keyring}${mirror} sid main" >"$a/sources.list"
    {
        echo "Dir::State \"$a/state\"; Dir::State::status \"$a/state/status\"; Dir::Cache \"$a/cache\";"
        echo "Dir::Etc::main \"$a/empty/apt.conf\"; Dir::Etc::parts \"$a/empty\";"
        echo "Dir::Etc::sourcelist \"$a/sources.list\"; Dir::Etc::sourceparts \"$a/empty\";"
        echo "Dir::Etc::preferences \"$a/empty/preferences\"; Dir::Etc::preferencesparts \"$a/empty\";"
        echo "Acquire::Languages \"none\";"
        is_root && echo "APT::Sandbox::User \"root\";"   # _apt may not write into $cache
        apt-config dump 2>/dev/null | grep -E '^Acquire::([^ ]*::)?([Pp]roxy|Check-Valid-Until|Check-Date) '
    } >"$a/apt.conf"
    echo "$a/apt.conf"
}
sid_build() {                    # unpack sid's newest user-mode-linux into $cache/<version>
    local conf ver libc_need libc_host tmp dest ld kver
    conf=$(sid_apt)
    say "looking up sid's user-mode-linux (log: $aptlog)"
    APT_CONFIG=$conf apt-get update </dev/null >>"$aptlog" 2>&1 || { say "apt-get update for sid failed"; return 1; }
    ver=$(APT_CONFIG=$conf apt-cache show --no-all-versions user-mode-linux 2>/dev/null | sed -n 's/^Version: //p')
    [ -n "$ver" ] || { say "sid has no user-mode-linux for $(dpkg --print-architecture)"; return 2; }
    dest=$cache/$ver
    if [ -f "$dest/ready" ]; then touch "$dest/ready"; ln -sfn "$ver" "$cache/current"; return 0; fi
    libc_need=$(APT_CONFIG=$conf apt-cache show --no-all-versions user-mode-linux | sed -n 's/^Depends:.*libc6 (>= \([^)]*\)).*/\1/p')
    libc_host=$(dpkg-query -W -f '${Version}' libc6 2>/dev/null)
    tmp=$(mktemp -d "$cache/new.XXXXXX") && chmod 755 "$tmp"
    local pkgs=(user-mode-linux)
    # the host's glibc is too old for sid's linux.uml: bring sid's libc6 along, for it alone
    dpkg --compare-versions "${libc_host:-0}" ge "${libc_need:-0}" || pkgs+=(libc6)
    say "downloading sid's ${pkgs[*]} (user-mode-linux $ver; it needs libc6 >= ${libc_need:-?}, the host has ${libc_host:-none})"
    (cd "$tmp" && APT_CONFIG=$conf apt-get download "${pkgs[@]}") </dev/null >>"$aptlog" 2>&1 || { say "apt-get download failed"; rm -rf "$tmp"; return 1; }
    for deb in "$tmp"/*.deb; do dpkg-deb -x "$deb" "$tmp/root" || { rm -rf "$tmp"; return 1; }; done
    rm -f "$tmp"/*.deb
    cp "$tmp/root/usr/bin/linux.uml" "$tmp/linux.uml"
    if [ "${#pkgs[@]}" -gt 1 ]; then
        need patchelf patchelf || { say "patchelf is missing and cannot be installed (not root)"; rm -rf "$tmp"; return 2; }
        ld=$(find "$tmp/root" -name 'ld-linux*.so.*' -type f | head -n 1)
        [ -n "$ld" ] || { say "sid's libc6 has no dynamic loader"; rm -rf "$tmp"; return 1; }
        # paths as they will be after the rename below
        patchelf --set-interpreter "$dest/${ld#"$tmp/"}" --set-rpath "$dest/$(dirname "${ld#"$tmp/"}")" "$tmp/linux.uml" ||
            { rm -rf "$tmp"; return 1; }
    fi
    rm -rf "$dest" && mv "$tmp" "$dest"
    kver=$("$dest/linux.uml" --version 2>>"$aptlog") || { say "sid's linux.uml does not start on the host"; return 1; }
    [ -f "$dest/root/usr/lib/uml/modules/$kver/kernel/drivers/net/can/vcan.ko" ] ||
        { say "sid's user-mode-linux $ver has no vcan.ko for kernel $kver"; return 1; }
    if ! probe sid "$dest/linux.uml"; then say "sid's user-mode-linux $ver does not boot here either: $(probe_reason sid)"; return 1; fi
    touch "$dest/ready"
    ln -sfn "$ver" "$cache/current"
    for old in "$cache"/*; do           # keep only the kernel in use (current is a symlink)
        if [ -d "$old" ] && [ ! -L "$old" ] && [ -f "$old/ready" ] && [ "$old" != "$dest" ]; then rm -rf "$old"; fi
    done
    return 0
}
sid_uml() {
    local cur=$cache/current rc
    if [ ! -f "$cur/ready" ] || [ "${UML_REFRESH:-0}" = 1 ] || [ -n "$(find "$cur/ready" -mtime +30 2>/dev/null)" ]; then
        sid_build; rc=$?
        rm -rf "$cache/apt/state/lists" "$cache/apt/cache"   # ~160 MB of indexes; a refresh fetches them anew
        if [ "$rc" != 0 ]; then
            if [ -f "$cur/ready" ]; then say "keeping the cached $(readlink "$cur") (refresh failed, log: $aptlog)"
            else return "$rc"; fi
        fi
    fi
    uml_bin=$cur/linux.uml
    moddir=$cur/root/usr/lib/uml/modules/$("$uml_bin" --version)
    kind="sid's user-mode-linux $(readlink "$cur") (cached in $cache)"
}

# A kernel without UML's seccomp mode (before 6.13: bookworm's 6.1) runs every guest system call
# through ptrace. On an AMD EPYC host (2026-12-17), where bookworm's 6.1 boots, its guest could
# not keep real time at all: rig lateness p50 21-42 ms and every closed-loop run frozen, against
# p50 0.4-0.8 ms with sid's 7.2 under seccomp on the same host. So a ptrace-only Debian kernel is
# the fallback, used only where sid's cannot be made local.
has_seccomp() { "$1" --help 2>/dev/null | grep -q '^seccomp='; }
if [ -n "${UML_CMD:-}" ]; then
    uml_bin=$UML_CMD moddir=${UML_MODULES:?UML_CMD needs UML_MODULES, the modules folder of that kernel} kind="UML_CMD"
elif ! debian_uml || ! has_seccomp "$uml_bin"; then
    fallback=("$uml_bin" "$moddir" "$kind")
    [ -n "$uml_bin" ] && say "$kind has no seccomp mode (ptrace only, too slow for the rig's real time): trying sid's"
    sid_uml; sid_rc=$?
    case $sid_rc in
        0) ;;
        *) if [ -n "${fallback[0]}" ]; then
               uml_bin=${fallback[0]} moddir=${fallback[1]} kind="${fallback[2]} (ptrace only: sid's could not be made local, log: $aptlog)"
           elif [ "$sid_rc" = 2 ]; then
               skip "no User-Mode Linux kernel can be installed here: Debian's does not boot on this CPU or is missing, and sid's cannot be made local (log: $aptlog)"
           else fail "could not make sid's user-mode-linux local in $cache (log: $aptlog)"; fi ;;
    esac
fi
moddir=$(readlink -f "$moddir")    # the guest sees no symlink (current) that lives under /tmp
[ -d "$moddir/kernel" ] || fail "no modules folder $moddir/kernel for that kernel"
flock -u 9
t_kernel=$(now)

# --- udev for the systemd guest -------------------------------------------------------------
# The shipped ptdamp-sim.service is BindsTo= vcan0's device unit, and device units come from
# udev. A host without udev (a container image, like these machines) gets the archive's udev
# unpacked in the cache, never installed: installing it would upgrade the host's systemd with
# it. Its udevadm links no libsystemd-shared, so it runs beside the host's systemd; the guest
# lays it over /usr (tests/vcan/systemd-guest/pid1.sh). Sets udev_root (empty: the host has
# udev); 1 where it cannot be had.
udev_root=
udev_local() {
    local ver dest tmp d
    [ "$(dpkg-query -W -f '${Status}' udev 2>/dev/null)" = "install ok installed" ] && return 0
    [ "$(readlink -f /lib)" = /usr/lib ] && [ "$(readlink -f /bin)" = /usr/bin ] ||
        { say "udev would have to go into /lib and /bin, which this host has apart from /usr"; return 1; }
    ver=$(apt-cache policy udev 2>/dev/null | sed -n 's/^ *Candidate: //p')
    { [ -n "$ver" ] && [ "$ver" != "(none)" ]; } || { say "this host's archive has no udev package"; return 1; }
    dest=$cache/udev/$ver
    if [ ! -f "$dest/ready" ]; then
        say "unpacking udev $ver into $dest (log: $aptlog)"
        mkdir -p "$cache/udev" && tmp=$(mktemp -d "$cache/udev/new.XXXXXX") && chmod 755 "$tmp" || return 1
        (cd "$tmp" && apt-get download "udev=$ver") </dev/null >>"$aptlog" 2>&1 &&
            dpkg-deb -x "$tmp"/udev_*.deb "$tmp/root" || { rm -rf "$tmp"; return 1; }
        rm -f "$tmp"/*.deb
        # the package still ships /bin and /lib; this host (so the guest) has them under /usr
        for d in bin sbin lib; do
            [ -d "$tmp/root/$d" ] || continue
            mkdir -p "$tmp/root/usr/$d" && cp -a "$tmp/root/$d/." "$tmp/root/usr/$d/" && rm -rf "${tmp:?}/root/$d"
        done
        touch "$tmp/ready"
        rm -rf "$dest" && mv "$tmp" "$dest" || return 1
        for d in "$cache/udev/"*; do [ "$d" = "$dest" ] || rm -rf "$d"; done   # only the version in use
    fi
    udev_root=$dest/root
}

# --- the guests ------------------------------------------------------------------------------
# A tmpfs goes over the guest's /tmp (the host's root is read-only there), which would hide
# anything the guest needs from the host's /tmp: mount those back from the host.
expose=
for p in "$work" "$root" "$(dirname "$moddir")" "$(dirname "$python")" "$(dirname "$(readlink -f "$python")")"; do
    case $(readlink -f "$p") in /tmp|/tmp/*) expose="$expose '$(readlink -f "$p")'" ;; esac
done
# The checkout is read-only in the guest, except the benchmarks' output folder (gitignored).
mkdir -p "$root/bench/results" && expose="$expose '$root/bench/results'"
# UML 6.13+ can run guest processes under seccomp instead of ptrace: fewer host context
# switches per guest system call. Together with SCHED_FIFO it took the tests' rig lateness
# p50 from ~200 to ~130 us here; 'auto' falls back to ptrace where the host lacks seccomp.
# (It trusts guest user space, which here is this checkout's own tests.)
uml_opts=
"$uml_bin" --help 2>/dev/null | grep -q '^seccomp=' && uml_opts="seccomp=${UML_SECCOMP:-auto}"

# boot MODE [COMMAND...]: one guest, its logs and timings printed; returns the command's status.
#   shell:   this script's PID 1 makes vcan0 and runs the command (default: the vcan tests).
#   systemd: systemd is PID 1 and runs the shipped units (tests/vcan/systemd-guest/pid1.sh);
#            a test unit runs the command (default: tests/vcan/test_systemd_guest.py).
boot() {
    local mode=$1 gw=$work/$1 rt= limit=900 rc status t_boot t_end; shift
    mkdir -p "$gw"
    if [ $# -eq 0 ]; then
        case $mode in
            # -rP: the passes print their numbers too
            shell) set -- -m pytest -m vcan -p no:cacheprovider -q -rsP tests/vcan --ignore=tests/vcan/test_systemd_guest.py ;;
            systemd) set -- -m pytest -p no:cacheprovider -q -rsP tests/vcan/test_systemd_guest.py ;;
        esac
        # pyproject's addopts measure coverage, subprocesses included: tracing the service and
        # the rig would cost the real-time loop its timing, and .coverage cannot be written to
        # the read-only checkout. CI reports coverage from the host's run.
        "$python" -c "import pytest_cov" 2>/dev/null && set -- "$@" --no-cov
    fi
    # The guest has one CPU (HZ=100) for rig, service and kernel. Under SCHED_FIFO (inherited
    # by the service the tests start) the closed-loop tests' misses fell from 3-53 of 151 to
    # 0-2 here; UML_RT_PRIO=0 turns it off. Under systemd the units set their own priorities,
    # and a stuck guest is given up sooner: its tests take about a minute.
    case $mode in
        shell) [ "$rt_prio" != 0 ] && rt="chrt -f $rt_prio" ;;
        systemd) limit=300; udev_local || { say "FAILED: no udev for the systemd guest (log: $aptlog)"; return 1; } ;;
    esac
    {
        echo "cd '$root' || exit 2"
        echo "date +%s.%N > '$gw/t_ready'"
        # (coverage from a command given here goes to the guest's /tmp, not the read-only checkout)
        printf "export HOME=/tmp COVERAGE_FILE=/tmp/.coverage CI='%s'\n" "${CI:-}"
        printf "%s '%s'" "$rt" "$python"
        for a in "$@"; do printf " '%s'" "$(printf %s "$a" | sed "s/'/'\\\\''/g")"; done
        echo " > '$gw/guest.log' 2>&1"
        echo "echo \$? > '$gw/status'"
        echo "date +%s.%N > '$gw/t_done'"
    } > "$gw/cmd.sh"

    if [ "$mode" = systemd ]; then
        cat > "$gw/init.sh" <<INIT
#!/bin/sh
GUEST_DIR='$gw' MODDIR='$moddir' ROOT='$root' UDEV_ROOT='$udev_root' EXPOSE="$(eval "echo $expose")" exec /bin/sh '$here/systemd-guest/pid1.sh'
INIT
    else
        cat > "$gw/init.sh" <<INIT
#!/bin/sh
# PID 1 of the guest. Its stdout is the UML console ($gw/console.log).
export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t tmpfs tmpfs /dev/shm    # python-can and multiprocessing want it
mount -t tmpfs tmpfs /tmp
for p in $expose; do mkdir -p "\$p" && mount -t hostfs -o "\$p" hostfs "\$p"; done
date +%s.%N > '$gw/t_init'
echo '$(hostname 2>/dev/null || echo host)-uml' > /proc/sys/kernel/hostname
setup=$gw/guest-setup.log
for m in net/can/can.ko net/can/can-raw.ko drivers/net/can/dev/can-dev.ko drivers/net/can/vcan.ko; do
    insmod '$moddir'/kernel/\$m >> "\$setup" 2>&1
done
ip link set up lo >> "\$setup" 2>&1
ip link add dev vcan0 type vcan >> "\$setup" 2>&1 && ip link set up vcan0 >> "\$setup" 2>&1
if [ -e /sys/class/net/vcan0 ]; then
    sh '$gw/cmd.sh'
else
    echo "vcan0 could not be made in the guest" >> "\$setup"
    echo 3 > '$gw/status'
fi
cat '$gw/status' > /proc/exitcode
sync
# power-off is asynchronous, and PID 1 exiting first panics the guest (exit 134)
echo o > /proc/sysrq-trigger
sleep 30
INIT
    fi
    chmod +x "$gw/init.sh"

    say "booting $kind, kernel $(basename "$moddir"), on host CPU $cpu, $mode as PID 1${uml_opts:+, $uml_opts}${rt:+, command under $rt}; work folder $gw"
    t_boot=$(now)
    { timeout -k 10 "$limit" taskset -c "$cpu" $uml_bin mem=1536M root=/dev/root rootfstype=hostfs rootflags=/ ro \
        init="$gw/init.sh" con0=null,fd:1 con=null ssl=null quiet uml_dir="$work/uml" $uml_opts ${UML_OPTS:-} \
        < /dev/null > "$gw/console.log" 2>&1; } 2>/dev/null
    rc=$?
    t_end=$(now)
    [ -f "$gw/guest-setup.log" ] && grep -v "^$" "$gw/guest-setup.log"
    [ -f "$gw/guest.log" ] && cat "$gw/guest.log"
    if [ -f "$gw/t_ready" ] && [ -f "$gw/t_done" ]; then
        local start="kernel $(dt "$t_boot" "$(cat "$gw/t_init")"), modules + vcan0 $(dt "$(cat "$gw/t_init")" "$(cat "$gw/t_ready")")"
        [ "$mode" = systemd ] && start="kernel $(dt "$t_boot" "$(cat "$gw/t_init")"), PID 1's set-up $(dt "$(cat "$gw/t_init")" "$(cat "$gw/t_systemd")"), systemd until the test unit, after ptdamp's start, $(dt "$(cat "$gw/t_systemd")" "$(cat "$gw/t_ready")")"
        say "timings ($mode): boot $(dt "$t_boot" "$(cat "$gw/t_ready")") ($start)," \
            "command $(dt "$(cat "$gw/t_ready")" "$(cat "$gw/t_done")"), power-off $(dt "$(cat "$gw/t_done")" "$t_end")," \
            "guest $(dt "$t_boot" "$t_end")"
    else
        say "timings ($mode): guest $(dt "$t_boot" "$t_end")"
    fi
    if [ ! -f "$gw/status" ]; then
        say "the $mode guest did not run the command (linux.uml exit $rc); console:"; tail -n 30 "$gw/console.log"
        [ -f "$gw/journal.txt" ] && say "the $mode guest's journal: $gw/journal.txt"
        return 1
    fi
    status=$(cat "$gw/status")
    say "$mode guest: exit status $status (linux.uml exit $rc)"
    [ "$status" != 0 ] && [ -f "$gw/journal.txt" ] && say "the $mode guest's journal: $gw/journal.txt"
    return "$status"
}

# A command, or UML_INIT, boots one guest; with neither (as CI runs it) both run, the vcan
# tests under the shell init first, and the run fails if either part does.
if [ $# -gt 0 ] || [ -n "${UML_INIT:-}" ]; then
    case ${UML_INIT:=shell} in shell|systemd) ;; *) fail "UML_INIT must be shell or systemd, not '$UML_INIT'" ;; esac
    say "install/cache $(dt "$t_start" "$t_kernel")"
    boot "$UML_INIT" "$@"
    exit $?
fi
boot shell; s_shell=$?
t_shell=$(now)
boot systemd; s_systemd=$?
t_end=$(now)
say "parts: install/cache $(dt "$t_start" "$t_kernel"), vcan tests under the shell init $(dt "$t_kernel" "$t_shell") (status $s_shell)," \
    "systemd guest $(dt "$t_shell" "$t_end") (status $s_systemd), total $(dt "$t_start" "$t_end")"
[ "$s_shell" != 0 ] && exit "$s_shell"
exit "$s_systemd"
