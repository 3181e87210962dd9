#!/bin/sh
# PID 1 of tests/vcan/run.sh's systemd guest until it execs systemd (docs/operation.md, "The
# units under systemd in User-Mode Linux"). run.sh's init.sh sets GUEST_DIR (this boot's work
# folder, writable on the host), MODDIR (the kernel's modules), ROOT (the checkout), EXPOSE
# (host folders under /tmp to mount back) and UDEV_ROOT (an unpacked udev, or empty). The
# guest runs over the host's root, read-only; this script makes writable only what the
# deployment writes, and writes it as the README's install steps do, so the shipped units run
# unchanged.
export PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
log=$GUEST_DIR/guest-setup.log
step() { "$@" >>"$log" 2>&1 || echo "pid1: '$*' failed" >>"$log"; }

mount -t proc proc /proc
mount -t sysfs sys /sys
# systemd mounts /run itself unless it is there: it must be, to hold the units below first
mount -t tmpfs -o mode=755,nosuid,nodev tmpfs /run
mount -t tmpfs -o mode=1777 tmpfs /tmp
for p in $EXPOSE; do mkdir -p "$p" && mount -t hostfs -o "$p" hostfs "$p"; done
date +%s.%N >"$GUEST_DIR/t_init"
for m in net/can/can.ko net/can/can-raw.ko drivers/net/can/dev/can-dev.ko drivers/net/can/vcan.ko fs/overlayfs/overlay.ko; do
    step insmod "$MODDIR/kernel/$m"
done

# /etc (the user, the config, the units), /var (StateDirectory=, PrivateTmp='s /var/tmp, the
# journal) and /opt (the venv) as overlays: the host's files below, the guest's writes in a
# tmpfs above, gone at power-off. The host's /etc is never written.
ov=/run/ptdamp-guest/overlay
for d in /etc /var /opt; do
    mkdir -p "$ov$d/upper" "$ov$d/work"
    step mount -t overlay overlay -o "lowerdir=$d,upperdir=$ov$d/upper,workdir=$ov$d/work" "$d"
done

# --- the README's "Deploying on a rig PC" and docs/operation.md's development box ----------
step useradd --system --no-create-home ptdamp
# The checkout's .venv cannot be the unit's interpreter: it points into /root/.pyenv, which
# ProtectHome=yes hides from the service. So /opt/ptdamp/venv is what the README makes, a venv
# of the system python3; instead of pip (no network in the guest, and slow) it reaches the
# checkout's installed packages, ptdamp included, through a .pth file.
step python3 -m venv --without-pip /opt/ptdamp/venv
site=$(echo /opt/ptdamp/venv/lib/python3*/site-packages)
echo "import site; site.addsitedir('$(echo "$ROOT"/.venv/lib/python3*/site-packages)')" >"$site/ptdamp-checkout.pth"
sed "1s|.*|#!/opt/ptdamp/venv/bin/python3|" "$ROOT/.venv/bin/ptdamp" >/opt/ptdamp/venv/bin/ptdamp
chmod 755 /opt/ptdamp/venv/bin/ptdamp
step cp -r "$ROOT/README.md" "$ROOT/docs" /opt/ptdamp/
install -d /etc/ptdamp
sed -e 's/^interface = "udp_multicast"/interface = "socketcan"/' -e 's/^channel = "239.74.163.2"/channel = "vcan0"/' \
    "$ROOT/configs/rig.toml" >/etc/ptdamp/rig.toml
cp /etc/ptdamp/rig.toml /etc/ptdamp/sim.toml
chmod 644 /etc/ptdamp/*.toml
cp "$ROOT/systemd/ptdamp.service" "$ROOT/systemd/ptdamp-sim.service" /etc/systemd/system/
mkdir -p /etc/systemd/network
cp "$ROOT/systemd/80-vcan0.netdev" "$ROOT/systemd/80-vcan0.network" /etc/systemd/network/

# --- the guest's own units, in /run: the target and the test unit ---------------------------
mkdir -p /run/systemd/system
cp "$ROOT/tests/vcan/systemd-guest/ptdamp-guest.target" "$ROOT/tests/vcan/systemd-guest/ptdamp-guest-test.service" \
    /run/systemd/system/
ln -s "$GUEST_DIR/cmd.sh" /run/ptdamp-guest/cmd.sh
ln -s "$GUEST_DIR" /run/ptdamp-guest/host
touch /run/ptdamp-guest/systemd-guest     # tests/vcan/test_systemd_guest.py runs only where this is
# The shipped ptdamp-sim.service is BindsTo= vcan0's device unit, and device units come from
# udev, as does the "initialized" networkd waits for before it configures a link. Where the
# host has no udev, run.sh unpacked the archive's into UDEV_ROOT: laid over /usr here, it is
# installed in the guest only. (With /sys read-only instead, as in a container, systemd knows
# there is no udev: networkd raises vcan0 at once, but every device unit fails, and so does
# the simulator's start, 'dependency'.)
[ -n "$UDEV_ROOT" ] && step mount -t overlay overlay -o "lowerdir=$UDEV_ROOT/usr:/usr" /usr
date +%s.%N >"$GUEST_DIR/t_systemd"
exec /lib/systemd/systemd --unit=ptdamp-guest.target
