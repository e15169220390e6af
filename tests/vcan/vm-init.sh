#!/bin/sh
# /init of the vcan VM's initramfs (see run-in-vm.sh).  Runs as PID 1 under busybox.
/bin/busybox --install -s /bin
export PATH=/bin

fail() {
    echo "$*" >/ctl/error 2>/dev/null
    echo "vm-init: $*" >/dev/console
    poweroff -f
}

mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev
for m in $(cat /modules.order); do
    insmod "/lib/modules/$m" || fail "insmod $m failed"
done
mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000 ctl /ctl || fail "no ctl share"

repo=$(sed -n 's/.*candrive\.repo=\([^ ]*\).*/\1/p' /proc/cmdline)
mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000,ro,cache=loose hostroot /lower ||
    fail "cannot mount the host root"
mount -t tmpfs -o mode=755 rw /rw
mkdir -p /rw/upper /rw/work
mount -t overlay -o lowerdir=/lower,upperdir=/rw/upper,workdir=/rw/work overlay /newroot ||
    fail "cannot mount the overlay"
mount -t proc proc /newroot/proc
mount -t sysfs sys /newroot/sys
mount -t devtmpfs dev /newroot/dev
mkdir -p /newroot/dev/pts /newroot/dev/shm
mount -t devpts devpts /newroot/dev/pts
mount -t tmpfs tmpfs /newroot/dev/shm
mount -t tmpfs -o mode=1777 tmpfs /newroot/tmp
mount -t tmpfs -o mode=755 tmpfs /newroot/run
# last, so that a repository under /tmp or /run is not hidden by those tmpfs mounts
mkdir -p "/newroot$repo"
mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000,cache=loose repo "/newroot$repo" ||
    fail "cannot mount the repository"

ip link set lo up
ip link add dev vcan0 type vcan || fail "cannot create vcan0"
ip link set up vcan0 || fail "cannot bring vcan0 up"

stty -onlcr </dev/console 2>/dev/null
cp /ctl/cmd /newroot/tmp/.vm-cmd
chroot /newroot /bin/sh /tmp/.vm-cmd </dev/null >/dev/console 2>&1 &
wait $!
rc=$?
sync
echo "$rc" >/ctl/status
sync
umount "/newroot$repo" 2>/dev/null
umount /ctl 2>/dev/null
# isa-debug-exit at 0xf4: QEMU exits at once, with no kernel "Power down" line.
printf '\000' | dd of=/dev/port bs=1 seek=244 count=1 2>/dev/null
poweroff -f
