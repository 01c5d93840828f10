#!/usr/bin/env bash
# Prepares the vcan test VM: fetches the stock Debian kernel package (the one linux-image-amd64
# depends on) with `apt-get download`, unpacks it with `dpkg -x` and builds an initramfs from
# busybox-static, tests/vm/init.sh and the kernel modules the guest needs (virtio + 9p to share
# the host's folders, can + vcan for the tests). Everything lands in tests/vm/cache/ (git-ignored).
#
# Idempotent and fast when cached: it only downloads when the package changed, and only rebuilds
# the initramfs when the package, init.sh, this script or busybox changed.
# Works as root and as a normal user (apt-get download needs no root; only `apt-get update`,
# tried when the download fails, does). Needs: apt-get, dpkg, cpio, gzip, busybox-static.
#
# Usage: tests/vm/fetch-kernel.sh [--force]
# Env:   HITCHBENCH_VM_CACHE   cache directory (default: tests/vm/cache)
#        HITCHBENCH_VM_KERNEL_PKG  kernel package to use instead of linux-image-amd64's dependency
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
cache="${HITCHBENCH_VM_CACHE:-$here/cache}"
force=0
[ "${1:-}" = "--force" ] && force=1

log() { echo "fetch-kernel: $*" >&2; }
die() { log "error: $*"; exit 1; }

# Modules in load order (there is no modules.dep, so dependencies come first). Required ones
# must exist in the package; optional ones are included when present and loaded best-effort.
required_modules=(virtio_ring virtio virtio_pci_legacy_dev virtio_pci_modern_dev virtio_pci
  netfs fscache 9pnet 9pnet_virtio 9p can can-raw can-bcm can-dev vcan)
optional_modules=(can-gw can-isotp can-j1939 vxcan)

busybox_bin=""
for b in /bin/busybox /usr/bin/busybox; do
  [ -x "$b" ] && { busybox_bin="$b"; break; }
done
[ -n "$busybox_bin" ] || die "busybox not found: install busybox-static (sudo apt-get install busybox-static)"
if command -v ldd >/dev/null && ldd "$busybox_bin" >/dev/null 2>&1; then
  die "$busybox_bin is dynamically linked: install busybox-static (sudo apt-get install busybox-static)"
fi
command -v cpio >/dev/null || die "cpio not found: install it (sudo apt-get install cpio)"
command -v dpkg >/dev/null || die "dpkg not found: this script needs a Debian-based host"

is_root=0
[ "$(id -u)" = 0 ] && is_root=1

apt_update() {
  if [ "$is_root" = 1 ]; then
    log "running apt-get update"
    apt-get update -qq >&2
  else
    die "$1; run 'sudo apt-get update' (or run tests/setup.sh as root) and retry"
  fi
}

kernel_pkg_name() {
  if [ -n "${HITCHBENCH_VM_KERNEL_PKG:-}" ]; then
    echo "$HITCHBENCH_VM_KERNEL_PKG"
    return
  fi
  apt-cache depends linux-image-amd64 2>/dev/null |
    awk '$1 == "Depends:" && $2 ~ /^linux-image-/ { print $2; exit }'
}

mkdir -p "$cache"
stamp="$cache/stamp"

pkg="$(kernel_pkg_name || true)"
inputs_hash() {
  # Everything the initramfs depends on besides the package itself.
  { cat "$here/init.sh" "$0"; sha256sum "$busybox_bin"; } | sha256sum | cut -d' ' -f1
}
want_stamp_for() { echo "$1 $(inputs_hash)"; }

if [ "$force" = 0 ] && [ -f "$stamp" ] && [ -f "$cache/vmlinuz" ] && [ -f "$cache/initramfs.cpio.gz" ]; then
  have_pkg="$(cut -d' ' -f1 "$stamp")"
  if [ -z "$pkg" ] || [ "$pkg" = "$have_pkg" ]; then
    if [ "$(cat "$stamp")" = "$(want_stamp_for "$have_pkg")" ]; then
      log "cached: $have_pkg ($cache)"
      exit 0
    fi
  fi
fi

if [ -z "$pkg" ]; then
  apt_update "apt-cache knows no linux-image-amd64"
  pkg="$(kernel_pkg_name || true)"
  [ -n "$pkg" ] || die "apt-cache depends linux-image-amd64 names no linux-image-* package"
fi

debdir="$cache/debs"
mkdir -p "$debdir"
download() {
  (cd "$debdir" && apt-get download -q "$pkg" >&2 2>"$cache/apt-download.log")
}
deb="$(ls "$debdir/${pkg}_"*.deb 2>/dev/null | head -1 || true)"
if [ -z "$deb" ]; then
  log "downloading $pkg"
  if ! download; then
    cat "$cache/apt-download.log" >&2 || true
    apt_update "apt-get download $pkg failed"
    # The index may now name a newer kernel package.
    pkg="$(kernel_pkg_name || true)"
    [ -n "$pkg" ] || die "apt-cache depends linux-image-amd64 names no linux-image-* package"
    log "downloading $pkg"
    download || { cat "$cache/apt-download.log" >&2; die "apt-get download $pkg failed"; }
  fi
  rm -f "$cache/apt-download.log"
  deb="$(ls -t "$debdir/${pkg}_"*.deb | head -1)"
fi

work="$(mktemp -d "$cache/build.XXXXXX")"
trap 'rm -rf "$work"' EXIT

log "unpacking $(basename "$deb")"
dpkg -x "$deb" "$work/pkg"
kver="$(ls "$work/pkg/lib/modules" | head -1)"
[ -n "$kver" ] || die "$deb has no lib/modules/<version>"
moddir="$work/pkg/lib/modules/$kver/kernel"
vmlinuz="$work/pkg/boot/vmlinuz-$kver"
[ -f "$vmlinuz" ] || die "$deb has no boot/vmlinuz-$kver"

rootfs="$work/rootfs"
mkdir -p "$rootfs"/{bin,dev,proc,sys,mnt/root,mnt/ctl,lib/modules,tmp}
cp "$busybox_bin" "$rootfs/bin/busybox"
cp "$here/init.sh" "$rootfs/init"
chmod 0755 "$rootfs/init" "$rootfs/bin/busybox"

# Copies one module (decompressing .ko.xz / .ko.zst / .ko.gz) to lib/modules/<name>.ko.
add_module() {
  local name="$1" found
  found="$(find "$moddir" \( -name "$name.ko" -o -name "$name.ko.xz" -o -name "$name.ko.zst" \
    -o -name "$name.ko.gz" \) -print -quit)"
  [ -n "$found" ] || return 1
  case "$found" in
    *.ko) cp "$found" "$rootfs/lib/modules/$name.ko" ;;
    *.xz) xz -dc "$found" >"$rootfs/lib/modules/$name.ko" ;;
    *.zst) zstd -qdc "$found" >"$rootfs/lib/modules/$name.ko" ;;
    *.gz) gzip -dc "$found" >"$rootfs/lib/modules/$name.ko" ;;
  esac
}
: >"$rootfs/lib/modules/load-order"
for m in "${required_modules[@]}"; do
  add_module "$m" || die "module $m not found in $deb"
  echo "$m required" >>"$rootfs/lib/modules/load-order"
done
for m in "${optional_modules[@]}"; do
  if add_module "$m"; then
    echo "$m optional" >>"$rootfs/lib/modules/load-order"
  else
    log "note: optional module $m not in $deb"
  fi
done

log "building initramfs for $kver"
(cd "$rootfs" && find . -print0 | LC_ALL=C sort -z |
  cpio --null -o -H newc -R 0:0 --quiet) | gzip -1 >"$work/initramfs.cpio.gz"

# The uncompressed ELF vmlinux boots through PVH (QEMU loads it directly): under TCG that skips
# the bzImage's self-decompression, several seconds per boot. bzImage stays the fallback.
extract_vmlinux() {
  local magics=($'\xfd7zXZ' $'\x28\xb5\x2f\xfd' $'\x1f\x8b\x08')
  local tools=("xz -dc" "zstd -qdc" "gzip -dc")
  local i off
  for i in 0 1 2; do
    command -v "${tools[$i]%% *}" >/dev/null || continue
    off="$(LC_ALL=C grep -abo -m1 "${magics[$i]}" "$vmlinuz" 2>/dev/null | head -1 | cut -d: -f1)"
    [ -n "$off" ] || continue
    tail -c +"$((off + 1))" "$vmlinuz" | ${tools[$i]} >"$work/vmlinux" 2>/dev/null || true
    if [ "$(head -c 4 "$work/vmlinux" | od -An -tx1 | tr -d ' \n')" = 7f454c46 ]; then
      return 0
    fi
  done
  return 1
}
rm -f "$cache/vmlinux"
if extract_vmlinux; then
  install -m 0644 "$work/vmlinux" "$cache/vmlinux"
else
  log "note: could not extract an ELF vmlinux from $(basename "$vmlinuz"); booting the bzImage (slower)"
fi
install -m 0644 "$vmlinuz" "$cache/vmlinuz"
mv "$work/initramfs.cpio.gz" "$cache/initramfs.cpio.gz"
echo "$kver" >"$cache/kernel-release"
# Drop older downloads of other kernel packages.
find "$debdir" -name '*.deb' ! -name "$(basename "$deb")" -delete
want_stamp_for "$pkg" >"$stamp"
log "ready: $pkg ($kver) in $cache"
