#!/usr/bin/env bash
# Runs one command inside a throw-away QEMU micro-VM whose stock Debian kernel has SocketCAN.
#
#   tests/vm/run-in-vm.sh [options] -- CMD [ARGS...]
#
# The guest chroots into the host's root (shared read-only over virtio 9p), so host-built binaries,
# can-utils and the Python venv work unchanged at the same paths. /tmp, /run and /dev/shm are
# fresh tmpfs; --work DIR is shared read-write at the same path. vcan0 exists and is up. CMD runs
# as root in the caller's working directory with the caller's PATH, HOME, HITCHBENCH_*, CARGO_*,
# RUST_* and a few more variables (see pass_env below), stdin /dev/null. CMD's stdout and stderr
# come back on this script's stdout and stderr (each on its own serial port, no kernel messages);
# the script exits with CMD's exit status.
#
# Options:
#   --work DIR        share DIR read-write at the same path (created if missing)
#   --ro DIR          share DIR read-only at the same path (repeatable). Needed only for paths
#                     under /tmp, /run or /dev/shm, which are fresh tmpfs in the guest; the
#                     working directory and CMD's top folder there are shared automatically.
#   --timeout SECS    kill the VM after SECS seconds (default 300, env HITCHBENCH_VM_TIMEOUT_S)
#   --mem MIB         guest memory (default 1536)
#   --smp N           guest CPUs (default 2)
#   --iface NAME      name of the vcan interface init creates (default vcan0; "" for none)
#   --env NAME[=VAL]  pass one more environment variable (repeatable)
#   --keep-console    print where the guest's console log is kept
#   --verbose         print boot timing and the console log on stderr
#
# Exit status: CMD's status; 124 when the timeout killed the VM; 125 when the VM could not be
# prepared or did not report a status (the console log is printed then).
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
cache="${HITCHBENCH_VM_CACHE:-$here/cache}"
work=""
timeout_s="${HITCHBENCH_VM_TIMEOUT_S:-300}"
mem_mib=1536
smp=2
iface=vcan0
verbose=0
keep_console=0
extra_env=()
ro_dirs=()

say() { echo "run-in-vm: $*" >&2; }
fail_prep() { say "error: $*"; exit 125; }

while [ $# -gt 0 ]; do
  case "$1" in
    --work) work="$2"; shift 2 ;;
    --ro) ro_dirs+=("$2"); shift 2 ;;
    --timeout) timeout_s="$2"; shift 2 ;;
    --mem) mem_mib="$2"; shift 2 ;;
    --smp) smp="$2"; shift 2 ;;
    --iface) iface="$2"; shift 2 ;;
    --env) extra_env+=("$2"); shift 2 ;;
    --verbose) verbose=1; shift ;;
    --keep-console) keep_console=1; shift ;;
    --) shift; break ;;
    -h|--help) sed -n '2,/^set -euo/p' "$0" | sed -e '$d' -e 's/^# \{0,1\}//'; exit 0 ;;
    *) fail_prep "unknown option $1 (usage: run-in-vm.sh [--work DIR] [--timeout SECS] -- CMD ARGS...)" ;;
  esac
done
[ $# -gt 0 ] || fail_prep "no command given (usage: run-in-vm.sh [--work DIR] -- CMD ARGS...)"
case "$timeout_s" in ''|*[!0-9]*) fail_prep "--timeout needs whole seconds, got '$timeout_s'" ;; esac

qemu="$(command -v qemu-system-x86_64 || true)"
[ -n "$qemu" ] || fail_prep "qemu-system-x86_64 not found: run tests/setup.sh (installs qemu-system-x86)"
[ -f "$cache/vmlinuz" ] && [ -f "$cache/initramfs.cpio.gz" ] ||
  fail_prep "no VM kernel in $cache: run tests/setup.sh (or tests/vm/fetch-kernel.sh)"
# The ELF vmlinux (PVH boot) when fetch-kernel.sh could extract it: boots faster than bzImage.
kernel="$cache/vmlinuz"
[ -f "$cache/vmlinux" ] && kernel="$cache/vmlinux"
[ -x /usr/sbin/ip ] || [ -x /sbin/ip ] || fail_prep "iproute2's ip not found: run tests/setup.sh"

cwd="$(pwd -P)"
if [ -n "$work" ]; then
  mkdir -p "$work"
  work="$(cd "$work" && pwd -P)"
fi

# Paths under the guest's tmpfs mounts are hidden by them: share their top folder read-only.
masked_top() {
  case "$1" in
    /tmp/*|/run/*|/dev/shm/*) ;;
    *) return 1 ;;
  esac
  local prefix rest
  case "$1" in
    /dev/shm/*) prefix=/dev/shm; rest="${1#/dev/shm/}" ;;
    /tmp/*) prefix=/tmp; rest="${1#/tmp/}" ;;
    /run/*) prefix=/run; rest="${1#/run/}" ;;
  esac
  echo "$prefix/${rest%%/*}"
}
under() { [ "$1" = "$2" ] || case "$1" in "$2"/*) true ;; *) false ;; esac; }
auto_share() {
  local path="$1" top
  top="$(masked_top "$path")" || return 0
  [ -n "$work" ] && under "$path" "$work" && return 0
  [ -d "$top" ] || fail_prep "$path is in $(dirname "$top"), which is a fresh tmpfs in the guest: move it into a folder there or pass --work/--ro"
  ro_dirs+=("$top")
}
auto_share "$cwd"
cmd_path="$(command -v -- "$1" || true)"
case "$cmd_path" in /*) auto_share "$(readlink -f -- "$cmd_path")" ;; esac
ro_real=()
for d in "${ro_dirs[@]+"${ro_dirs[@]}"}"; do
  [ -d "$d" ] || fail_prep "--ro $d: no such directory"
  ro_real+=("$(cd "$d" && pwd -P)")
done

ctl="$(mktemp -d "${TMPDIR:-/tmp}/hitchbench-vm.XXXXXX")"
qemu_pid=""
relay_pids=""
cleanup() {
  [ -n "$qemu_pid" ] && kill -9 "$qemu_pid" 2>/dev/null || true
  # shellcheck disable=SC2086
  [ -n "$relay_pids" ] && kill $relay_pids 2>/dev/null || true
  if [ "$keep_console" = 1 ]; then
    say "console log kept in $ctl/console.log"
  else
    rm -rf "$ctl"
  fi
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# POSIX-sh single quoting (the guest runs cmd.sh with the host's /bin/sh, maybe dash).
q() { printf "'%s'" "$(printf '%s' "$1" | sed "s/'/'\\\\''/g")"; }

nonce="$(od -An -N8 -tx1 /dev/urandom | tr -d ' \n')"
{
  echo "HB_NONCE=$(q "$nonce")"
  echo "HB_WORK=$(q "$work")"
  echo "HB_IFACE=$(q "$iface")"
  echo "HB_RO_COUNT=${#ro_real[@]}"
  i=0
  for d in "${ro_real[@]+"${ro_real[@]}"}"; do
    echo "HB_RO_$i=$(q "$d")"
    i=$((i + 1))
  done
} >"$ctl/vm.conf"

{
  echo "# generated by run-in-vm.sh"
  # Variables the tests and tools rely on; the rest of the host environment stays out.
  while IFS= read -r name; do
    case "$name" in
      PATH|HOME|USER|LOGNAME|LANG|LANGUAGE|LC_*|TZ|TERM|NO_COLOR|CLICOLOR*|HITCHBENCH_*|CARGO_*|RUST_*|RUSTFLAGS|NEXTEST_*|PYTHON*|VIRTUAL_ENV)
        echo "export $name=$(q "${!name}")" ;;
    esac
  done < <(compgen -e)
  for kv in "${extra_env[@]+"${extra_env[@]}"}"; do
    case "$kv" in
      *=*) echo "export ${kv%%=*}=$(q "${kv#*=}")" ;;
      *) [ -n "${!kv+x}" ] && echo "export $kv=$(q "${!kv}")" ;;
    esac
  done
  echo "export PYTHONDONTWRITEBYTECODE=1"
  echo "export TMPDIR=/tmp"
  echo "export HITCHBENCH_IN_VM=1"
  echo "cd $(q "$cwd") || { echo \"run-in-vm: cannot cd to $cwd in the guest (under /tmp? use --work)\" >&2; exit 126; }"
  printf 'exec'
  for a in "$@"; do printf ' %s' "$(q "$a")"; done
  echo
} >"$ctl/cmd.sh"

fsdev_common="security_model=none,multidevs=remap"
args=(
  -accel tcg -cpu Nehalem -smp "$smp" -m "$mem_mib"
  -nographic -no-reboot -nodefaults -monitor none
  -kernel "$kernel" -initrd "$cache/initramfs.cpio.gz"
  -append "console=ttyS0 quiet loglevel=3 panic=-1 mitigations=off"
  -chardev "file,id=con,path=$ctl/console.log"
  -chardev "file,id=out,path=$ctl/stdout.fifo"
  -chardev "file,id=err,path=$ctl/stderr.fifo"
  -serial chardev:con -serial chardev:out -serial chardev:err
  -fsdev "local,id=fs_root,path=/,readonly=on,$fsdev_common"
  -device virtio-9p-pci,fsdev=fs_root,mount_tag=hb_root
  -fsdev "local,id=fs_ctl,path=$ctl,$fsdev_common"
  -device virtio-9p-pci,fsdev=fs_ctl,mount_tag=hb_ctl
)
i=0
for d in "${ro_real[@]+"${ro_real[@]}"}"; do
  args+=(-fsdev "local,id=fs_ro$i,path=$d,readonly=on,$fsdev_common"
    -device "virtio-9p-pci,fsdev=fs_ro$i,mount_tag=hb_ro$i")
  i=$((i + 1))
done
if [ -n "$work" ]; then
  args+=(-fsdev "local,id=fs_work,path=$work,$fsdev_common"
    -device virtio-9p-pci,fsdev=fs_work,mount_tag=hb_work)
fi

# The guest's stdout and stderr ports write into FIFOs that cat relays to our stdout and stderr
# (works whatever they are: terminal, pipe, file or socket). fds 5 and 6 hold write ends open so
# that no open() blocks; closing them after QEMU exits lets the relays see EOF.
mkfifo "$ctl/stdout.fifo" "$ctl/stderr.fifo"
exec 5<>"$ctl/stdout.fifo" 6<>"$ctl/stderr.fifo"
cat "$ctl/stdout.fifo" 5>&- 6>&- &
relay_pids="$!"
cat "$ctl/stderr.fifo" >&2 5>&- 6>&- &
relay_pids="$relay_pids $!"

# A TCG boot very rarely stalls before the guest's init runs (seen once: 240 s at "Booting
# from ROM.." on a loaded host, against ~6 s normally). Nothing of CMD has run then, so a boot
# that shows no HITCHBENCH_VM_START within boot_timeout_s is killed and started once more,
# within the same overall --timeout.
boot_timeout_s="${HITCHBENCH_VM_BOOT_TIMEOUT_S:-90}"
boot_failed=0
deadline=$(($(date +%s) + timeout_s))
attempt=1
while :; do
  start_ns="$(date +%s%N)"
  ${HITCHBENCH_VM_NICE:+nice -n "$HITCHBENCH_VM_NICE"} "$qemu" "${args[@]}" </dev/null 5>&- 6>&- &
  qemu_pid=$!
  timed_out=0
  boot_stuck=0
  boot_deadline=$(($(date +%s) + boot_timeout_s))
  booted_ns=""
  done_ns=""
  while kill -0 "$qemu_pid" 2>/dev/null; do
    if [ -z "$booted_ns" ] && grep -q "HITCHBENCH_VM_START" "$ctl/console.log" 2>/dev/null; then
      booted_ns="$(date +%s%N)"
    fi
    if [ "$verbose" = 1 ] && [ -z "$done_ns" ] && grep -q "HITCHBENCH_VM_EXIT" "$ctl/console.log" 2>/dev/null; then
      done_ns="$(date +%s%N)"
    fi
    now="$(date +%s)"
    if [ -z "$booted_ns" ] && [ "$now" -ge "$boot_deadline" ] && [ "$now" -lt "$deadline" ]; then
      boot_stuck=1
      kill -9 "$qemu_pid" 2>/dev/null || true
      break
    fi
    if [ "$now" -ge "$deadline" ]; then
      timed_out=1
      kill -9 "$qemu_pid" 2>/dev/null || true
      break
    fi
    sleep 0.1
  done
  if [ "$boot_stuck" = 1 ]; then
    wait "$qemu_pid" 2>/dev/null || true
    if [ "$attempt" -lt 2 ]; then
      say "warning: the guest did not reach its init within ${boot_timeout_s} s (a stalled boot); starting it once more"
      attempt=2
      : >"$ctl/console.log"
      continue
    fi
    timed_out=1
    boot_failed=1
  fi
  break
done
wait "$qemu_pid" 2>/dev/null && qemu_rc=0 || qemu_rc=$?
qemu_pid=""
exec 5>&- 6>&-
# shellcheck disable=SC2086
wait $relay_pids 2>/dev/null || true
relay_pids=""
end_ns="$(date +%s%N)"

console="$ctl/console.log"
show_console() {
  say "guest console log:"
  # Without SeaBIOS' terminal escapes.
  sed -e 's/\x1b\[[0-9;?]*[A-Za-z]//g' -e 's/\x1bc//g' -e 's/^/  | /' "$console" >&2 2>/dev/null || true
}
if [ "$verbose" = 1 ]; then
  say "VM ran $(((end_ns - start_ns) / 1000000)) ms (qemu exit $qemu_rc)"
  if [ -n "$booted_ns" ]; then
    say "  boot to command: $(((booted_ns - start_ns) / 1000000)) ms"
    [ -n "$done_ns" ] && say "  command: $(((done_ns - booted_ns) / 1000000)) ms, power-off: $(((end_ns - done_ns) / 1000000)) ms"
  fi
  show_console
fi

if [ "$timed_out" = 1 ]; then
  if [ "$boot_failed" = 1 ]; then
    say "error: timeout: the guest did not reach its init within ${boot_timeout_s} s, twice (HITCHBENCH_VM_BOOT_TIMEOUT_S; command: $*)"
  else
    say "error: timeout: the VM ran longer than ${timeout_s} s and was killed (command: $*)"
  fi
  [ "$verbose" = 1 ] || show_console
  exit 124
fi

rc=""
if [ -f "$ctl/status" ]; then
  rc="$(tr -dc '0-9' <"$ctl/status")"
fi
if [ -z "$rc" ] && [ -f "$console" ]; then
  rc="$(sed -n "s/.*HITCHBENCH_VM_EXIT $nonce \([0-9]\{1,3\}\).*/\1/p" "$console" | tail -1)"
fi
if [ -z "$rc" ]; then
  say "error: the VM stopped without reporting the command's exit status (qemu exit $qemu_rc)"
  [ "$verbose" = 1 ] || show_console
  exit 125
fi
if grep -q "^hitchbench-vm: init:" "$console" 2>/dev/null; then
  grep "^hitchbench-vm: init:" "$console" | sed 's/^hitchbench-vm: init:/run-in-vm: guest init:/' >&2
fi
exit "$rc"
