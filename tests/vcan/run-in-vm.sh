#!/usr/bin/env bash
# Run a command inside a small QEMU VM whose stock Debian kernel gives it a real vcan0.
#
#   tests/vcan/run-in-vm.sh [--prepare] [--systemd] CMD [ARG...]
#
# The guest has no network card (-nic none).  It sees the host's root filesystem
# read-only with a RAM overlay on top, and this repository read-write at the same path,
# so CMD runs with the host's Python environment (call the venv's python directly:
# pyenv shims are very slow under emulation).  Inside, the modules can, can_raw and vcan
# are loaded and vcan0 is created and up before CMD runs in the repository.
#
# CMD's output goes to this script's stdout, and its exit status is this script's.
# If the VM itself fails (no kernel, QEMU error, a guest that never reports a status,
# a timeout), the script says so on stderr and exits 86, which no test run uses.
#
# --prepare only installs what is missing and builds the cache (kernel, initramfs).
#
# --systemd (or CANDRIVE_VM_SYSTEMD=1) boots the robot computer instead: systemd as PID 1
# (the host's /lib/systemd/systemd, switched to from the initramfs, on the same overlay
# root) and two emulated SJA1000 CAN controllers (QEMU kvaser_pci) on one virtual CAN bus,
# can0 and can1, DOWN and with no bitrate set.  There is no vcan0.  Units the tests do not
# need and that are slow under TCG are masked (the host image's enabled services and
# timers, gettys, systemd-tmpfiles-setup, ldconfig, hwdb).  CMD runs as a oneshot unit
# (candrive-vm-cmd.service) after multi-user.target; its output and exit status come
# back as in the vcan mode, and the guest uptime when it started is reported on stderr.
#
# Environment:
#   CANDRIVE_VM_CACHE    cache folder (default ${XDG_CACHE_HOME:-~/.cache}/candrive-vm)
#   CANDRIVE_VM_ACCEL    kvm | tcg (default: kvm only when kvm_intel or kvm_amd is loaded
#                        and a 20 s probe boot succeeds, else tcg)
#   CANDRIVE_VM_TRY_KVM  set: probe KVM even without kvm_intel/kvm_amd (tests the fallback)
#   CANDRIVE_VM_CPUS     guest vCPUs (default 2: the daemon and the plant run side by side)
#   CANDRIVE_VM_MEM      guest memory (default 2G)
#   CANDRIVE_VM_TIMEOUT  seconds before the VM is killed (default 1800)
#   CANDRIVE_VM_QEMU     the QEMU binary (default qemu-system-x86_64)
#   CANDRIVE_VM_NICE     the niceness adjustment QEMU runs at (default -10: the guest is
#                        the robot computer, ahead of the host's other work)
#   CANDRIVE_VM_ENV      extra variable names to pass into the guest (space-separated)
set -euo pipefail

VM_FAILED=86
die() {
    echo "run-in-vm: VM failure: $*" >&2
    exit "$VM_FAILED"
}
say() { echo "run-in-vm: $*" >&2; }

prepare_only=0
systemd_mode=0
[[ ${CANDRIVE_VM_SYSTEMD:-0} == 1 ]] && systemd_mode=1
while [[ $# -gt 0 ]]; do
    case $1 in
    --prepare) prepare_only=1 ;;
    --systemd) systemd_mode=1 ;;
    *) break ;;
    esac
    shift
done
if [[ $prepare_only == 0 && $# -eq 0 ]]; then
    echo "usage: $0 [--prepare] [--systemd] CMD [ARG...]" >&2
    exit 2
fi

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd -P)"
repo="$(cd "$here/../.." && pwd -P)"
cache="${CANDRIVE_VM_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/candrive-vm}"
qemu="${CANDRIVE_VM_QEMU:-qemu-system-x86_64}"
mkdir -p "$cache"

# ---------------------------------------------------------------- 1. packages from apt
as_root() {
    if [[ $(id -u) == 0 ]]; then "$@"; elif command -v sudo >/dev/null; then sudo "$@"; else
        die "need root (or sudo) to install: $*"
    fi
}
missing=()
[[ -n ${CANDRIVE_VM_QEMU:-} ]] || command -v qemu-system-x86_64 >/dev/null || missing+=(qemu-system-x86)
dpkg -s busybox-static >/dev/null 2>&1 || missing+=(busybox-static)
command -v modinfo >/dev/null || missing+=(kmod)
command -v cansend >/dev/null || missing+=(can-utils)
command -v ip >/dev/null || missing+=(iproute2)
if [[ $systemd_mode == 1 ]]; then # the robot computer: systemd (networkd is in it), udev, tc
    [[ -x /lib/systemd/systemd ]] || missing+=(systemd)
    command -v udevadm >/dev/null || missing+=(udev)
    command -v tc >/dev/null || missing+=(iproute2)
fi
if ((${#missing[@]})); then
    say "installing from apt: ${missing[*]}"
    as_root apt-get update -qq || die "apt-get update failed"
    as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        "${missing[@]}" >/dev/null || die "apt-get install ${missing[*]} failed"
fi
busybox=/bin/busybox
dpkg -s busybox-static >/dev/null 2>&1 || die "busybox-static is not installed"

# ---------------------------------------------------------------- the kernel
kver=$(apt-cache depends linux-image-amd64 2>/dev/null | sed -n 's/^ *Depends: linux-image-\(.*\)$/\1/p' | head -1)
if [[ -z $kver ]]; then
    as_root apt-get update -qq || die "apt-get update failed"
    kver=$(apt-cache depends linux-image-amd64 | sed -n 's/^ *Depends: linux-image-\(.*\)$/\1/p' | head -1)
fi
[[ -n $kver ]] || die "apt knows no linux-image-amd64"
kdir="$cache/$kver"
if [[ ! -s $kdir/vmlinux ]]; then
    say "fetching linux-image-$kver"
    tmp=$(mktemp -d)
    trap 'rm -rf "$tmp"' EXIT
    (cd "$tmp" && apt-get download -q "linux-image-$kver" >/dev/null 2>&1) ||
        die "apt-get download linux-image-$kver failed"
    rm -rf "$kdir.part" && mkdir -p "$kdir.part"
    dpkg -x "$tmp"/linux-image-*.deb "$kdir.part/root" || die "dpkg -x failed"
    # PVH boots the uncompressed ELF: cut the XZ payload out of vmlinuz.
    python3 - "$kdir.part/root/boot/vmlinuz-$kver" "$kdir.part/vmlinux" <<'EOF' || die "cannot extract vmlinux from vmlinuz"
import lzma, sys
data = open(sys.argv[1], "rb").read()
at = data.find(b"\xfd7zXZ\x00")
if at < 0:
    sys.exit("no XZ payload in " + sys.argv[1])
d = lzma.LZMADecompressor(format=lzma.FORMAT_XZ)
elf = d.decompress(data[at:])
if elf[:4] != b"\x7fELF":
    sys.exit("the XZ payload is not an ELF file")
open(sys.argv[2], "wb").write(elf)
EOF
    rm -rf "$kdir" && mv "$kdir.part" "$kdir"
    rm -rf "$tmp"
    trap - EXIT
fi
moddir="$kdir/root/lib/modules/$kver"

# ---------------------------------------------------------------- 2. the initramfs
# The modules, in dependency order (modinfo's "depends", resolved depth first).
# kvaser_pci (an SJA1000 on PCI) and the qdiscs are for the --systemd machine; loading
# them in the vcan mode costs nothing (there is no such PCI device there).
want=(virtio_pci 9pnet_virtio 9p overlay can can_raw can_bcm vcan can_dev sja1000 kvaser_pci sch_tbf sch_plug)
declare -A seen=()
order=()
modpath() { find "$moddir/kernel" -name "$1.ko" -o -name "${1//_/-}.ko" | head -1; }
visit() {
    local m=${1//-/_} p dep
    [[ -n ${seen[$m]:-} ]] && return
    seen[$m]=1
    p=$(modpath "$1")
    [[ -n $p ]] || die "module $1 not found in $moddir"
    for dep in $(modinfo -F depends "$p" | tr ',' ' '); do visit "$dep"; done
    order+=("$p")
}
for m in "${want[@]}"; do visit "$m"; done

initramfs="$kdir/initramfs.cpio.gz"
init_src="$here/vm-init.sh"
stamp=$( (cat "$init_src" "$busybox" && echo "${want[*]}") | sha256sum | cut -c1-16)
if [[ ! -s $initramfs || "$(cat "$kdir/initramfs.stamp" 2>/dev/null)" != "$stamp" ]]; then
    ird=$(mktemp -d)
    mkdir -p "$ird"/{bin,dev,proc,sys,lib/modules,lower,rw,newroot,ctl}
    cp "$busybox" "$ird/bin/busybox"
    ln -s busybox "$ird/bin/sh"
    cp "$init_src" "$ird/init"
    chmod 755 "$ird/init"
    : >"$ird/modules.order"
    for p in "${order[@]}"; do
        cp "$p" "$ird/lib/modules/"
        basename "$p" >>"$ird/modules.order"
    done
    (cd "$ird" && find . | "$busybox" cpio -o -H newc 2>/dev/null | gzip -1) >"$initramfs.part"
    mv "$initramfs.part" "$initramfs"
    echo "$stamp" >"$kdir/initramfs.stamp"
    rm -rf "$ird"
fi

[[ $prepare_only == 1 ]] && {
    say "ready: kernel $kver in $kdir"
    exit 0
}

# ---------------------------------------------------------------- 3. boot
accel="${CANDRIVE_VM_ACCEL:-}"
if [[ -z $accel ]]; then
    accel=tcg
    if [[ -w /dev/kvm ]] && [[ -d /sys/module/kvm_intel || -d /sys/module/kvm_amd ||
        -n ${CANDRIVE_VM_TRY_KVM:-} ]]; then
        accel=kvm
    fi
fi
accel_for() {
    case $1 in
    kvm) accel_args=(-accel kvm -cpu host) ;;
    tcg) accel_args=(-accel tcg,thread=multi -cpu "${CANDRIVE_VM_CPU:-max}") ;;
    *) die "CANDRIVE_VM_ACCEL must be kvm or tcg, not $1" ;;
    esac
}
accel_for "$accel"

ctl=$(mktemp -d)
trap 'rm -rf "$ctl"' EXIT
# The command, as a script the guest runs in the repository.
{
    echo "cd $(printf '%q' "$repo") || exit 1"
    # The guest's console is a tty whatever the host's stdout is: colour only for a tty.
    [[ -t 1 ]] && echo "export TERM=$(printf '%q' "${TERM:-dumb}")" || echo "export TERM=dumb"
    for v in PATH HOME LANG LC_ALL VIRTUAL_ENV PYTHONPATH PYTHONHASHSEED CI \
        HYPOTHESIS_PROFILE ${CANDRIVE_VM_ENV:-}; do
        [[ -n ${!v+x} ]] && echo "export $v=$(printf '%q' "${!v}")"
    done
    if [[ $systemd_mode == 1 ]]; then
        echo "export CANDRIVE_IN_VM=1 CANDRIVE_VM_SYSTEMD=1 CANDRIVE_REQUIRE_SYSTEMD_VM=1"
    else
        echo "export CANDRIVE_IN_VM=1 CANDRIVE_REQUIRE_VCAN=1"
    fi
    printf 'exec'
    printf ' %q' "$@"
    echo
} >"$ctl/cmd"

mode_args=()
mode_append="candrive.mode=vcan"
if [[ $systemd_mode == 1 ]]; then
    mode_args=(-object can-bus,id=cb0 -device kvaser_pci,canbus=cb0 -device kvaser_pci,canbus=cb0)
    # no status lines over CMD's output (systemd logs to the journal)
    mode_append="candrive.mode=systemd systemd.show_status=0"
fi

boot() { # boot() TIMEOUT_S: run the guest once with $ctl/cmd; sets qrc
    local limit=$1
    # no_timer_check: under TCG on a loaded host the kernel's early IO-APIC timer check
    # can miss its ticks and panic ("IO-APIC + timer doesn't work!"); skip it, as
    # virtual machines commonly do
    rm -f "$ctl/status" "$ctl/error" "$ctl/started"
    set +e
    # nice: the emulated robot computer gets the host's CPU before the host's other work
    # (a TCG guest left 0.6 of a core beside a CPU load runs some 30 times slower than a
    # robot computer, and no timing in it means anything); without the privilege to raise
    # a priority, nice says so and QEMU runs at the caller's
    timeout --foreground -k 10 "$limit" \
        nice -n "${CANDRIVE_VM_NICE:--10}" \
        "$qemu" -M pc "${accel_args[@]}" \
        -smp "${CANDRIVE_VM_CPUS:-2}" -m "${CANDRIVE_VM_MEM:-2G}" \
        -nodefaults -no-user-config -display none -no-reboot \
        -bios /usr/share/qemu/qboot.rom \
        -kernel "$kdir/vmlinux" -initrd "$initramfs" \
        -append "console=ttyS0 quiet loglevel=1 panic=-1 no_timer_check rdinit=/init candrive.repo=$repo $mode_append" \
        -chardev stdio,id=con,signal=on -serial chardev:con \
        -nic none "${mode_args[@]}" \
        -device isa-debug-exit,iobase=0xf4,iosize=0x04 \
        -fsdev local,id=hostroot,path=/,security_model=none,readonly=on,multidevs=remap \
        -device virtio-9p-pci,fsdev=hostroot,mount_tag=hostroot \
        -fsdev local,id=repo,path="$repo",security_model=none,multidevs=remap \
        -device virtio-9p-pci,fsdev=repo,mount_tag=repo \
        -fsdev local,id=ctl,path="$ctl",security_model=none \
        -device virtio-9p-pci,fsdev=ctl,mount_tag=ctl \
        </dev/null
    qrc=$?
    set -e
}

# KVM chosen by itself: prove it boots (some hosts have a /dev/kvm that hangs a stock
# kernel) with a short probe, else fall back to TCG.
if [[ $accel == kvm && -z ${CANDRIVE_VM_ACCEL:-} ]]; then
    mv "$ctl/cmd" "$ctl/cmd.real"
    echo "exit 0" >"$ctl/cmd"
    # the probe boots the quick busybox guest, whatever the mode
    saved_append=$mode_append saved_args=("${mode_args[@]}")
    mode_append="candrive.mode=vcan" mode_args=()
    boot 20 >/dev/null 2>&1
    mode_append=$saved_append mode_args=("${saved_args[@]}")
    if [[ $qrc != 1 || ! -s $ctl/status ]]; then
        say "KVM did not boot the guest (QEMU exit $qrc); using TCG"
        accel=tcg
        accel_for tcg
    fi
    mv "$ctl/cmd.real" "$ctl/cmd"
fi

start=$(date +%s.%N)
boot "${CANDRIVE_VM_TIMEOUT:-1800}"
elapsed=$(python3 -c "import sys; print(f'{float(sys.argv[2]) - float(sys.argv[1]):.1f}')" "$start" "$(date +%s.%N)")

# isa-debug-exit makes QEMU exit with (value << 1) | 1; the guest writes 0, so 1.
if [[ $qrc == 1 && -s $ctl/status ]]; then
    rc=$(cat "$ctl/status")
    [[ -s $ctl/started ]] && say "systemd started CMD at guest uptime $(cut -d' ' -f1 "$ctl/started") s"
    say "guest exit status $rc; VM boot to exit ${elapsed} s ($accel)"
    exit "$rc"
fi
if [[ $qrc == 124 || $qrc == 137 ]]; then
    die "timed out after ${CANDRIVE_VM_TIMEOUT:-1800} s"
fi
[[ -s $ctl/error ]] && say "guest: $(cat "$ctl/error")"
die "QEMU exited $qrc without a status from the guest after ${elapsed} s ($accel)"
