#!/bin/busybox sh
# /init of the vcan test VM's initramfs (built by fetch-kernel.sh, run by run-in-vm.sh).
# Loads the modules, mounts the host's root (read-only) and the control and work shares, creates
# vcan0 with iproute2's ip, chroots into the host root and runs the command run-in-vm.sh wrote to
# the control share, with stdout on ttyS1 and stderr on ttyS2. The exit status goes to the console
# (ttyS0) as a marker line and to the control share; then the VM powers off.
/bin/busybox mount -t devtmpfs devtmpfs /dev
exec </dev/console >/dev/console 2>&1
/bin/busybox --install -s /bin
export PATH=/bin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
# Keep the console quiet: kernel messages below "error" stay in dmesg.
echo 3 >/proc/sys/kernel/printk

nonce=unknown
die() {
  echo "hitchbench-vm: init: $*"
  echo "HITCHBENCH_VM_EXIT $nonce 125"
  sync
  poweroff -f
}

while read -r m kind; do
  if ! insmod "/lib/modules/$m.ko"; then
    [ "$kind" = required ] && die "insmod $m failed"
    echo "hitchbench-vm: init: optional module $m did not load"
  fi
done </lib/modules/load-order

p9="trans=virtio,version=9p2000.L,msize=512000"
mount -t 9p -o "$p9" hb_ctl /mnt/ctl ||
  die "cannot mount the control share"
[ -f /mnt/ctl/vm.conf ] || die "no vm.conf in the control share"
. /mnt/ctl/vm.conf
nonce="$HB_NONCE"

r=/mnt/root
mount -t 9p -o "$p9,ro,cache=loose" hb_root "$r" || die "cannot mount the host root"
mount -t proc proc "$r/proc" || die "mount proc"
mount -t sysfs sysfs "$r/sys" || die "mount sys"
mount -t devtmpfs devtmpfs "$r/dev" || die "mount dev"
mkdir -p "$r/dev/pts" "$r/dev/shm" 2>/dev/null
mount -t devpts devpts "$r/dev/pts" 2>/dev/null
mount -t tmpfs -o mode=1777 tmpfs "$r/dev/shm" 2>/dev/null
mount -t tmpfs -o mode=1777 tmpfs "$r/tmp" || die "mount /tmp"
mount -t tmpfs -o mode=0755 tmpfs "$r/run" || die "mount /run"
mkdir -p "$r/run/hitchbench-vm"
mount -o bind /mnt/ctl "$r/run/hitchbench-vm" || die "cannot mount the control share in the chroot"
i=0
while [ "$i" -lt "${HB_RO_COUNT:-0}" ]; do
  eval "d=\$HB_RO_$i"
  mkdir -p "$r$d" 2>/dev/null
  mount -t 9p -o "$p9,ro,cache=loose" "hb_ro$i" "$r$d" || die "cannot mount the read-only share at $d"
  i=$((i + 1))
done
if [ -n "$HB_WORK" ]; then
  mkdir -p "$r$HB_WORK" 2>/dev/null
  mount -t 9p -o "$p9,cache=mmap" hb_work "$r$HB_WORK" || die "cannot mount the work share at $HB_WORK"
fi

ip=/usr/sbin/ip
[ -x "$r$ip" ] || ip=/sbin/ip
{
  echo "link set lo up"
  if [ -n "$HB_IFACE" ]; then
    echo "link add dev $HB_IFACE type vcan"
    echo "link set $HB_IFACE up"
  fi
} >/tmp/ip.batch
chroot "$r" "$ip" -batch - </tmp/ip.batch || die "ip -batch failed: $(cat /tmp/ip.batch)"

# Byte-exact output channels: no CR/LF translation, no echo.
stty -F /dev/ttyS1 raw -echo 115200 2>/dev/null
stty -F /dev/ttyS2 raw -echo 115200 2>/dev/null
echo "HITCHBENCH_VM_START $nonce"
chroot "$r" /usr/bin/env -i /bin/sh /run/hitchbench-vm/cmd.sh </dev/null >/dev/ttyS1 2>/dev/ttyS2
rc=$?
echo "$rc" >/mnt/ctl/status
sync
echo "HITCHBENCH_VM_EXIT $nonce $rc"
poweroff -f
