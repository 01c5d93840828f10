#!/usr/bin/env bash
# Installs what the test suite needs, idempotently: Debian packages (as root), the Python venv
# with the independent peers (cantools, python-can, mcap), and the test VM's kernel.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/.." && pwd)"

need_pkgs=()
for p in qemu-system-x86 busybox-static cpio can-utils iproute2 chromium; do
  dpkg -s "$p" >/dev/null 2>&1 || need_pkgs+=("$p")
done
if [ ${#need_pkgs[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "setup: installing ${need_pkgs[*]}" >&2
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_pkgs[@]}" >/dev/null
  else
    echo "setup: missing Debian packages: ${need_pkgs[*]} (run: sudo apt-get install ${need_pkgs[*]})" >&2
    exit 1
  fi
fi

venv="$root/.venv"
if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c 'import cantools, can, mcap, jsonschema, websockets' 2>/dev/null; then
  echo "setup: creating Python venv with the test peers in $venv" >&2
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q --disable-pip-version-check -r "$here/requirements.txt"
fi

if [ -x "$here/vm/fetch-kernel.sh" ]; then
  "$here/vm/fetch-kernel.sh"
fi
