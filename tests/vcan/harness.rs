//! The vcan test harness: runs each [`Case`] against a real Linux CAN stack.
//!
//! Where a case runs (decided per trial, see `tests/vm/README.md`):
//! 1. `HITCHBENCH_VCAN_INSIDE=1`: we already are inside the test VM (or the user says the host
//!    has CAN): run the case here, on a fresh vcan interface.
//! 2. The host kernel has CAN (an `AF_CAN` socket opens) and either a fresh vcan interface can be
//!    created (root / CAP_NET_ADMIN) or `vcan0` exists: run natively.
//! 3. Otherwise: re-execute this test binary inside the QEMU micro-VM (`tests/vm/run-in-vm.sh`,
//!    one VM boot per case) with `--exact <name>` and `HITCHBENCH_VCAN_INSIDE=1`, and report the
//!    inner result. A VM that cannot be prepared fails the case with the fix; nothing is skipped.
//!
//! `HITCHBENCH_VCAN_MODE=native|vm` forces a mode (for debugging the harness itself).

use std::ffi::OsStr;
use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc;
use std::thread;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail, ensure};
use libtest_mimic::{Arguments, Failed, Trial};

/// One vcan test case. `name` is the trial name (convention: `module::case_name`).
#[derive(Clone, Copy)]
pub struct Case {
    pub name: &'static str,
    pub run: fn(&Env) -> anyhow::Result<()>,
}

/// What a case gets: a fresh vcan interface that is up, the binaries and an empty work dir.
pub struct Env {
    /// A vcan interface that is up, fresh for this case (nobody else sends on it).
    pub iface: String,
    /// The `hitchbench` CLI built for this test run (`CARGO_BIN_EXE_hitchbench`).
    pub hitchbench: PathBuf,
    /// The venv Python with cantools, python-can and mcap (`HITCHBENCH_PYTHON` or `.venv`).
    pub python: PathBuf,
    /// An empty writable directory for this case (logs, captures); kept when the case fails.
    pub work_dir: PathBuf,
    /// Interfaces this case created (deleted when the case ends).
    created: Mutex<Vec<String>>,
}

/// Entry point of the `vcan` test target: one trial per case of every group.
pub fn main(groups: &[Vec<Case>]) {
    let args = Arguments::from_args();
    let cases: Vec<Case> = groups.iter().flatten().copied().collect();
    let mut seen = std::collections::HashSet::new();
    for case in &cases {
        if !seen.insert(case.name) {
            eprintln!(
                "vcan harness: two cases are named {:?}; names must be unique",
                case.name
            );
            std::process::exit(2);
        }
    }
    let trials = cases
        .into_iter()
        .map(|case| Trial::test(case.name, move || run_trial(case)))
        .collect();
    libtest_mimic::run(&args, trials).exit();
}

impl Env {
    /// A command for `program` with PATH including can-utils and iproute2, the work dir as
    /// current directory, stdin from /dev/null and `PYTHONDONTWRITEBYTECODE=1` (the VM's root is
    /// read-only).
    pub fn command(&self, program: impl AsRef<OsStr>) -> Command {
        let mut cmd = Command::new(program);
        cmd.current_dir(&self.work_dir)
            .env("PATH", tool_path())
            .env("PYTHONDONTWRITEBYTECODE", "1")
            .stdin(Stdio::null());
        cmd
    }

    /// Creates one more vcan interface named `name` and brings it up; it is deleted when the
    /// case ends. Natively, cases run in parallel: derive the name from [`Env::iface`] (see
    /// [`Env::fresh_iface_name`]) so that it is unique.
    pub fn add_vcan(&self, name: &str) -> anyhow::Result<()> {
        create_vcan(name)?;
        self.created
            .lock()
            .map_err(|_| anyhow!("vcan harness: interface list poisoned"))?
            .push(name.to_owned());
        Ok(())
    }

    /// A name for an extra interface that no parallel case uses: `<iface><tag>` (at most 15
    /// bytes, the kernel's limit; `tag` should be one or two characters).
    pub fn fresh_iface_name(&self, tag: &str) -> String {
        let mut name = format!("{}{}", self.iface, tag);
        name.truncate(15);
        name
    }

    /// Starts `candump -L <iface>[,filter...]` writing to `<work_dir>/<file_name>` and waits
    /// until its socket is bound, so frames sent afterwards are captured.
    pub fn candump(&self, filters: &[&str], file_name: &str) -> anyhow::Result<Candump> {
        self.candump_with(&["-L"], filters, file_name)
    }

    fn candump_with(
        &self,
        args: &[&str],
        filters: &[&str],
        file_name: &str,
    ) -> anyhow::Result<Candump> {
        let path = self.work_dir.join(file_name);
        let out = File::create(&path).with_context(|| format!("create {}", path.display()))?;
        let mut spec = self.iface.clone();
        for f in filters {
            spec.push(',');
            spec.push_str(f);
        }
        // Another process started just before (an ECU) may still be replacing its address-claim
        // filters with fewer receive filters: read the count once it held for 0.5 s (at most
        // 5 s), so that candump's own row is what raises it.
        let mut before = can_receivers(&self.iface);
        let settle = Instant::now() + Duration::from_secs(5);
        let mut stable_since = Instant::now();
        while Instant::now() < settle && stable_since.elapsed() < Duration::from_millis(500) {
            thread::sleep(Duration::from_millis(20));
            let now = can_receivers(&self.iface);
            if now != before {
                before = now;
                stable_since = Instant::now();
            }
        }
        let child = self
            .command("candump")
            .args(args)
            .arg(&spec)
            .stdout(out)
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| spawn_error("candump", e))?;
        let mut bg = Background::new("candump", child);
        // Bound once the interface has one receiver more, or once candump has written a frame
        // (another process may replace its filters meanwhile and take rows away: an ECU
        // started just before leaves its address-claim filters for fewer receive filters,
        // which held the count below `before + 1` for good).
        let deadline = Instant::now() + Duration::from_secs(60);
        while can_receivers(&self.iface) < before + 1
            && std::fs::metadata(&path).map_or(0, |m| m.len()) == 0
        {
            bg.check_running()?;
            ensure!(
                Instant::now() < deadline,
                "candump did not bind a CAN socket on {} within 60 s",
                self.iface
            );
            thread::sleep(Duration::from_millis(10));
        }
        Ok(Candump { bg, path })
    }

    /// [`Env::candump_counting_drops`] that keeps capturing while the interface is down and up
    /// again (`-D`; without it candump exits when the link goes down), for bus faults.
    pub fn candump_through_outages(
        &self,
        filters: &[&str],
        file_name: &str,
    ) -> anyhow::Result<Candump> {
        self.candump_with(&["-L", "-D", "-d", "-r", "4194304"], filters, file_name)
    }

    /// [`Env::candump`] with candump's drop monitor (`-d`: a `DROPCOUNT` line when its socket
    /// queue overflowed) and a 4 MiB receive buffer (`-r`), for captures in a starved VM.
    pub fn candump_counting_drops(
        &self,
        filters: &[&str],
        file_name: &str,
    ) -> anyhow::Result<Candump> {
        self.candump_with(&["-L", "-d", "-r", "4194304"], filters, file_name)
    }

    /// Runs `cmd` to completion, failing with its stderr when it exits unsuccessfully.
    pub fn run_ok(&self, cmd: &mut Command) -> anyhow::Result<std::process::Output> {
        let what = describe(cmd);
        let out = cmd
            .stdin(Stdio::null())
            .output()
            .map_err(|e| spawn_error(&what, e))?;
        ensure!(
            out.status.success(),
            "{what} failed ({}):\nstdout: {}\nstderr: {}",
            out.status,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        Ok(out)
    }
}

impl Drop for Env {
    fn drop(&mut self) {
        if let Ok(list) = self.created.get_mut() {
            for name in list.drain(..).rev() {
                delete_vcan(&name);
            }
        }
    }
}

/// `program arg...` for messages, long arguments (inline scripts) shortened.
pub fn describe(cmd: &Command) -> String {
    let mut s = cmd.get_program().to_string_lossy().into_owned();
    for a in cmd.get_args() {
        let a = a.to_string_lossy();
        let a = a.trim();
        s.push(' ');
        if a.chars().count() > 40 || a.contains('\n') {
            let head: String = a.chars().take(30).collect();
            s.push_str(&format!("{:?}...", head.replace('\n', " ")));
        } else {
            s.push_str(a);
        }
    }
    s
}

/// A spawn error naming the program and, when it is missing, the fix.
pub fn spawn_error(what: &str, e: std::io::Error) -> anyhow::Error {
    if e.kind() == std::io::ErrorKind::NotFound {
        anyhow!(
            "cannot run `{what}`: program not found (run `bash tests/setup.sh`, which installs \
             can-utils, iproute2 and the venv at .venv; or set HITCHBENCH_PYTHON)"
        )
    } else {
        anyhow!("cannot run `{what}`: {e}")
    }
}

/// A child process killed (SIGKILL) when dropped, so a failing case leaves nothing behind.
pub struct Background {
    what: String,
    child: Option<Child>,
}

impl Background {
    pub fn new(what: impl Into<String>, child: Child) -> Self {
        Self {
            what: what.into(),
            child: Some(child),
        }
    }

    /// Fails when the process already exited (with its stderr if piped).
    pub fn check_running(&mut self) -> anyhow::Result<()> {
        let child = self.child.as_mut().context("process already reaped")?;
        if let Some(status) = child.try_wait()? {
            let mut err = String::new();
            if let Some(mut e) = child.stderr.take() {
                let _ = e.read_to_string(&mut err);
            }
            bail!("{} exited early ({status}): {err}", self.what);
        }
        Ok(())
    }

    /// Sends `signal` (e.g. `libc::SIGINT`) without waiting.
    pub fn signal(&mut self, signal: libc::c_int) -> anyhow::Result<()> {
        let child = self.child.as_mut().context("process already reaped")?;
        let pid = libc::pid_t::try_from(child.id()).context("pid out of range")?;
        // SAFETY: kill(2) on our own child's pid, which we have not reaped yet.
        if unsafe { libc::kill(pid, signal) } != 0 {
            bail!("kill({pid}, {signal}): {}", std::io::Error::last_os_error());
        }
        Ok(())
    }

    /// Sends SIGINT (programs like candump flush and exit cleanly) and waits up to `timeout`,
    /// then SIGKILL.
    pub fn interrupt_and_wait(
        &mut self,
        timeout: Duration,
    ) -> anyhow::Result<std::process::ExitStatus> {
        let mut child = self.child.take().context("process already reaped")?;
        let pid = libc::pid_t::try_from(child.id()).context("pid out of range")?;
        // SAFETY: kill(2) on our own child's pid, which we have not reaped yet.
        unsafe { libc::kill(pid, libc::SIGINT) };
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = child.try_wait()? {
                return Ok(status);
            }
            if Instant::now() >= deadline {
                let _ = child.kill();
                let status = child.wait()?;
                bail!(
                    "{} did not exit within {timeout:?} of SIGINT ({status})",
                    self.what
                );
            }
            thread::sleep(Duration::from_millis(10));
        }
    }

    /// Waits for the exit within `timeout` (killing it otherwise) and collects its piped stdout
    /// and stderr.
    pub fn wait_with_output(&mut self, timeout: Duration) -> anyhow::Result<TextOutput> {
        let child = self.child.as_mut().context("process already reaped")?;
        let readers = [
            child.stdout.take().map(read_all_boxed),
            child.stderr.take().map(read_all_boxed),
        ];
        let status = self.wait_timeout(timeout)?;
        let [stdout, stderr] = readers.map(|r| r.and_then(|h| h.join().ok()).unwrap_or_default());
        Ok(TextOutput {
            status,
            stdout,
            stderr,
        })
    }

    /// Waits for a normal exit within `timeout` (killing it otherwise).
    pub fn wait_timeout(&mut self, timeout: Duration) -> anyhow::Result<std::process::ExitStatus> {
        let mut child = self.child.take().context("process already reaped")?;
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = child.try_wait()? {
                return Ok(status);
            }
            if Instant::now() >= deadline {
                let _ = child.kill();
                let _ = child.wait();
                bail!("{} did not exit within {timeout:?}", self.what);
            }
            thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Background {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Exit status and text output of a [`Background`] process.
#[derive(Debug)]
pub struct TextOutput {
    pub status: std::process::ExitStatus,
    pub stdout: String,
    pub stderr: String,
}

fn read_all_boxed(r: impl Read + Send + 'static) -> thread::JoinHandle<String> {
    thread::spawn(move || {
        let mut s = String::new();
        let _ = BufReader::new(r).read_to_string(&mut s);
        s
    })
}

/// A running `candump -L` (see [`Env::candump`]).
pub struct Candump {
    bg: Background,
    path: PathBuf,
}

/// One line of `candump -L`: `(1700000000.123456) vcan0 0CFE48F0#C40940E20100FA15`.
#[derive(Debug, Clone, PartialEq)]
pub struct LogLine {
    pub timestamp_s: f64,
    pub iface: String,
    /// The frame exactly as candump printed it (`ID#DATA`, `ID#R`, `ID##FDATA`).
    pub frame: String,
}

impl Candump {
    /// The lines captured so far.
    pub fn lines(&self) -> anyhow::Result<Vec<LogLine>> {
        let text = std::fs::read_to_string(&self.path)
            .with_context(|| format!("read {}", self.path.display()))?;
        text.lines().map(parse_log_line).collect()
    }

    /// Waits until at least `n` lines were captured (or fails after `timeout` with what there is).
    pub fn wait_for_lines(&mut self, n: usize, timeout: Duration) -> anyhow::Result<Vec<LogLine>> {
        let deadline = Instant::now() + timeout;
        loop {
            let lines = self.lines()?;
            if lines.len() >= n {
                return Ok(lines);
            }
            if Instant::now() >= deadline {
                bail!(
                    "candump captured {} of {n} expected frames within {timeout:?}: {lines:?}",
                    lines.len()
                );
            }
            self.bg.check_running()?;
            thread::sleep(Duration::from_millis(20));
        }
    }

    /// Stops candump (SIGINT) and returns every captured line.
    pub fn stop(mut self) -> anyhow::Result<Vec<LogLine>> {
        self.bg.interrupt_and_wait(Duration::from_secs(5))?;
        self.lines()
    }

    /// [`Candump::stop`] for [`Env::candump_counting_drops`]: the frames and the frames it
    /// dropped (the largest "total drops" of its `DROPCOUNT` lines, which are not frames).
    pub fn stop_counting_drops(mut self) -> anyhow::Result<(Vec<LogLine>, u64)> {
        self.bg.interrupt_and_wait(Duration::from_secs(5))?;
        let text = std::fs::read_to_string(&self.path)
            .with_context(|| format!("read {}", self.path.display()))?;
        let mut drops = 0;
        let mut lines = Vec::new();
        for l in text.lines() {
            if let Some(rest) = l.strip_prefix("DROPCOUNT:") {
                // "DROPCOUNT: dropped N CAN frames on 'vcan0' socket (total drops M)"
                let total = rest
                    .rsplit_once("total drops ")
                    .and_then(|(_, t)| t.trim_end_matches(')').trim().parse::<u64>().ok())
                    .with_context(|| format!("candump drop line {l:?}"))?;
                drops = drops.max(total);
            } else {
                lines.push(parse_log_line(l)?);
            }
        }
        Ok((lines, drops))
    }

    /// The capture file in the work dir.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// Parses one `candump -L` line.
pub fn parse_log_line(line: &str) -> anyhow::Result<LogLine> {
    let mut parts = line.split_whitespace();
    let (Some(ts), Some(iface), Some(frame), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        bail!("not a candump -L line (expected '(sec.usec) iface ID#DATA'): {line:?}");
    };
    let timestamp_s = ts
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .and_then(|t| t.parse::<f64>().ok())
        .with_context(|| format!("bad timestamp in candump -L line {line:?}"))?;
    Ok(LogLine {
        timestamp_s,
        iface: iface.to_owned(),
        frame: frame.to_owned(),
    })
}

/// Source address (low byte of the 29-bit id) and PGN (PDU2, or PDU1 with the destination
/// dropped) of a candump `ID#DATA` frame.
pub fn sa_pgn(frame: &str) -> Option<(u8, u32)> {
    let (id, _) = frame.split_once('#')?;
    let id = u32::from_str_radix(id, 16).ok()?;
    let pf = (id >> 16) & 0xFF;
    let pgn = if pf < 240 {
        (id >> 8) & 0x3FF00
    } else {
        (id >> 8) & 0x3FFFF
    };
    Some(((id & 0xFF) as u8, pgn))
}

/// Counts the CAN receivers bound to `iface` (rows of /proc/net/can/rcvlist_*).
pub fn can_receivers(iface: &str) -> usize {
    let Ok(dir) = std::fs::read_dir("/proc/net/can") else {
        return 0;
    };
    dir.flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("rcvlist_"))
        .filter_map(|e| std::fs::read_to_string(e.path()).ok())
        .map(|text| {
            text.lines()
                .filter(|l| l.split_whitespace().next() == Some(iface))
                .count()
        })
        .sum()
}

/// Waits until `iface` has at least `n` CAN receivers (a process bound its socket), failing
/// when `bg` exits first or after `timeout`.
pub fn wait_for_receivers(
    iface: &str,
    n: usize,
    timeout: Duration,
    bg: &mut Background,
) -> anyhow::Result<()> {
    let deadline = Instant::now() + timeout;
    while can_receivers(iface) < n {
        bg.check_running()?;
        ensure!(
            Instant::now() < deadline,
            "{} did not bind a CAN socket on {iface} within {timeout:?}",
            bg.what
        );
        thread::sleep(Duration::from_millis(10));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Trial execution

fn run_trial(case: Case) -> Result<(), Failed> {
    let forced = std::env::var("HITCHBENCH_VCAN_MODE").unwrap_or_default();
    if std::env::var("HITCHBENCH_VCAN_INSIDE").as_deref() == Ok("1") || forced == "native" {
        let iface = match NativeIface::acquire() {
            Ok(i) => i,
            Err(e) => return Err(format!("vcan harness (native mode): {e:#}").into()),
        };
        return run_native(case, iface).map_err(|e| Failed::from(format!("{e:#}")));
    }
    let mut why_not_native = String::from("HITCHBENCH_VCAN_MODE=vm");
    if forced != "vm" {
        match kernel_has_can() {
            Ok(()) => match NativeIface::acquire() {
                Ok(iface) => {
                    return run_native(case, iface).map_err(|e| Failed::from(format!("{e:#}")));
                }
                Err(e) => why_not_native = format!("no usable vcan interface: {e:#}"),
            },
            Err(e) => why_not_native = e,
        }
    }
    run_in_vm(case, &why_not_native).map_err(|e| Failed::from(format!("{e:#}")))
}

/// Opens (and closes) an `AF_CAN` raw socket: the kernel has CAN, or says why not.
fn kernel_has_can() -> Result<(), String> {
    // SAFETY: plain socket(2)/close(2) calls with constant arguments.
    let fd = unsafe {
        libc::socket(
            libc::AF_CAN,
            libc::SOCK_RAW | libc::SOCK_CLOEXEC,
            libc::CAN_RAW,
        )
    };
    if fd < 0 {
        return Err(format!(
            "host kernel has no CAN (socket(AF_CAN): {})",
            std::io::Error::last_os_error()
        ));
    }
    // SAFETY: fd is a socket we own.
    unsafe { libc::close(fd) };
    Ok(())
}

/// The case's interface when running natively: a fresh one (deleted afterwards), or the
/// existing `vcan0` shared through a lock file when we may not create interfaces.
enum NativeIface {
    Fresh(String),
    Shared(String, #[allow(dead_code)] File),
}

impl NativeIface {
    fn acquire() -> Result<Self> {
        static COUNTER: AtomicU32 = AtomicU32::new(0);
        let name = format!(
            "hb{}x{}",
            std::process::id() % 10_000_000,
            COUNTER.fetch_add(1, Ordering::Relaxed) % 1000
        );
        let fresh_err = match create_vcan(&name) {
            Ok(()) => return Ok(Self::Fresh(name)),
            Err(e) => e,
        };
        if Path::new("/sys/class/net/vcan0").exists() {
            let lock_path = std::env::temp_dir().join("hitchbench-vcan0.lock");
            let lock = File::create(&lock_path)
                .with_context(|| format!("create lock file {}", lock_path.display()))?;
            lock.lock()
                .with_context(|| format!("lock {}", lock_path.display()))?;
            ensure!(
                iface_is_up("vcan0"),
                "vcan0 exists but is down (sudo ip link set vcan0 up); and a fresh interface \
                 cannot be created: {fresh_err:#}"
            );
            return Ok(Self::Shared("vcan0".into(), lock));
        }
        Err(fresh_err.context("and there is no vcan0 (sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set vcan0 up)"))
    }

    fn name(&self) -> &str {
        match self {
            Self::Fresh(n) | Self::Shared(n, _) => n,
        }
    }
}

impl Drop for NativeIface {
    fn drop(&mut self) {
        if let Self::Fresh(name) = self {
            delete_vcan(name);
        }
    }
}

fn iface_is_up(name: &str) -> bool {
    std::fs::read_to_string(format!("/sys/class/net/{name}/flags"))
        .ok()
        .and_then(|f| u32::from_str_radix(f.trim().trim_start_matches("0x"), 16).ok())
        .is_some_and(|flags| flags & 1 != 0)
}

/// iproute2's `ip` (busybox's cannot create vcan).
fn ip_program() -> PathBuf {
    ["/usr/sbin/ip", "/sbin/ip", "/usr/bin/ip", "/bin/ip"]
        .iter()
        .map(PathBuf::from)
        .find(|p| p.exists())
        .unwrap_or_else(|| PathBuf::from("ip"))
}

fn create_vcan(name: &str) -> Result<()> {
    ensure!(
        !name.is_empty() && name.len() <= 15,
        "interface name {name:?} must be 1 to 15 bytes"
    );
    let ip = ip_program();
    let run = |args: &[&str]| -> Result<()> {
        let out = Command::new(&ip)
            .args(args)
            .stdin(Stdio::null())
            .output()
            .with_context(|| format!("run {} (iproute2)", ip.display()))?;
        let stderr = String::from_utf8_lossy(&out.stderr);
        let hint = if stderr.contains("Operation not permitted") {
            " (creating interfaces needs root or CAP_NET_ADMIN; or run the vcan tests in the \
             test VM: HITCHBENCH_VCAN_MODE=vm)"
        } else if stderr.contains("Unknown device type") {
            " (the vcan module is missing: sudo modprobe vcan)"
        } else {
            ""
        };
        ensure!(
            out.status.success(),
            "`ip {}` failed: {}{hint}",
            args.join(" "),
            stderr.trim()
        );
        Ok(())
    };
    run(&["link", "add", "dev", name, "type", "vcan"])?;
    if let Err(e) = run(&["link", "set", name, "up"]) {
        delete_vcan(name);
        return Err(e);
    }
    Ok(())
}

fn delete_vcan(name: &str) {
    let _ = Command::new(ip_program())
        .args(["link", "delete", "dev", name])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
}

fn tool_path() -> String {
    let mut path = std::env::var("PATH").unwrap_or_default();
    for dir in ["/usr/local/bin", "/usr/bin", "/bin", "/usr/sbin", "/sbin"] {
        if !path.split(':').any(|p| p == dir) {
            if !path.is_empty() {
                path.push(':');
            }
            path.push_str(dir);
        }
    }
    path
}

fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn python_path() -> PathBuf {
    std::env::var_os("HITCHBENCH_PYTHON")
        .filter(|p| !p.is_empty())
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join(".venv/bin/python"))
}

fn env_secs(var: &str, default_s: u64) -> u64 {
    std::env::var(var)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default_s)
}

/// The watchdog's default for a case: 120 s, except the standard suite's cases
/// (`scenario::standard_suite_*`: a whole shipped scenario of 60-110 s simulated in lockstep,
/// 20-110 s of wall time in the TCG VM depending on the load), 420 s.
fn default_case_timeout_s(name: &str) -> u64 {
    if name.starts_with("scenario::standard_suite_") {
        420
    } else {
        120
    }
}

/// Runs the case here, with a watchdog: a case that hangs past `HITCHBENCH_VCAN_CASE_TIMEOUT_S`
/// (default [`default_case_timeout_s`]) ends the process with a message naming it.
fn run_native(case: Case, iface: NativeIface) -> Result<()> {
    let (work_dir, owned_tmp) = match std::env::var_os("HITCHBENCH_VCAN_WORK_DIR") {
        Some(dir) if !dir.is_empty() => (PathBuf::from(dir), None),
        _ => {
            let tmp = tempfile::Builder::new()
                .prefix("hitchbench-vcan-")
                .tempdir()
                .context("create the case's work dir")?;
            (tmp.path().to_path_buf(), Some(tmp))
        }
    };
    std::fs::create_dir_all(&work_dir)
        .with_context(|| format!("create work dir {}", work_dir.display()))?;
    let env = Env {
        iface: iface.name().to_owned(),
        hitchbench: PathBuf::from(env!("CARGO_BIN_EXE_hitchbench")),
        python: python_path(),
        work_dir: work_dir.clone(),
        created: Mutex::new(Vec::new()),
    };

    let timeout = Duration::from_secs(env_secs(
        "HITCHBENCH_VCAN_CASE_TIMEOUT_S",
        default_case_timeout_s(case.name),
    ));
    let (done_tx, done_rx) = mpsc::channel::<()>();
    let name = case.name;
    let watchdog = thread::spawn(move || {
        if let Err(mpsc::RecvTimeoutError::Timeout) = done_rx.recv_timeout(timeout) {
            eprintln!("vcan harness: case {name} still running after {timeout:?}: aborting");
            std::process::exit(101);
        }
    });
    let result = (case.run)(&env);
    let _ = done_tx.send(());
    let _ = watchdog.join();
    drop(env);
    let iface_name = iface.name().to_owned();
    drop(iface);

    match result {
        Ok(()) => Ok(()),
        Err(e) => {
            let kept = owned_tmp.map_or(work_dir, |tmp| tmp.keep());
            Err(anyhow!(
                "{e:#}\n(case {name} on {}; work dir kept: {})",
                iface_name,
                kept.display()
            ))
        }
    }
}

/// The case's own lines of the inner libtest-mimic run's stdout, without its framing
/// (`running 1 test`, `test NAME ... ` before the case's first line, `ok`, `test result:`).
fn case_output<'a>(out: &'a str, case: &str) -> Vec<&'a str> {
    let prefix = format!("test {case} ... ");
    out.lines()
        .map(|l| l.strip_prefix(prefix.as_str()).unwrap_or(l))
        .filter(|l| {
            let t = l.trim();
            !(t.is_empty()
                || t == "ok"
                || t.starts_with("running ")
                || t.starts_with("test result:"))
        })
        .collect()
}

/// Re-executes this binary in the test VM for this one case.
fn run_in_vm(case: Case, why_not_native: &str) -> Result<()> {
    let script = repo_root().join("tests/vm/run-in-vm.sh");
    ensure!(script.exists(), "{} is missing", script.display());
    let exe = std::env::current_exe().context("locate the test binary")?;
    let work = tempfile::Builder::new()
        .prefix("hitchbench-vcan-vm-")
        .tempdir()
        .context("create the case's work dir")?;
    // The VM's boot and shutdown on top of the case's own watchdog.
    let vm_timeout_s = env_secs(
        "HITCHBENCH_VCAN_VM_TIMEOUT_S",
        240.max(default_case_timeout_s(case.name) + 60),
    );

    let started = Instant::now();
    let mut child = Command::new("bash")
        .arg(&script)
        .arg("--work")
        .arg(work.path())
        .arg("--timeout")
        .arg(vm_timeout_s.to_string())
        .arg("--")
        .arg(&exe)
        .args([
            "--exact",
            case.name,
            "--test-threads",
            "1",
            "--color",
            "never",
        ])
        .env("HITCHBENCH_VCAN_INSIDE", "1")
        .env("HITCHBENCH_VCAN_WORK_DIR", work.path())
        .env("HITCHBENCH_PYTHON", python_path())
        .env_remove("HITCHBENCH_VCAN_MODE")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("spawn {}", script.display()))?;
    // Read both pipes concurrently so neither fills up.
    let stderr = child.stderr.take().context("stderr pipe")?;
    let err_reader = thread::spawn(move || {
        let mut s = String::new();
        let _ = BufReader::new(stderr).read_to_string(&mut s);
        s
    });
    let mut out = String::new();
    if let Some(stdout) = child.stdout.take() {
        for line in BufReader::new(stdout).lines() {
            let line = line.unwrap_or_default();
            out.push_str(&line);
            out.push('\n');
        }
    }
    let status = child.wait().context("wait for run-in-vm.sh")?;
    let err = err_reader.join().unwrap_or_default();
    let elapsed = started.elapsed();

    let transcript = format!(
        "--- VM stdout ---\n{}--- VM stderr ---\n{}",
        out,
        if err.is_empty() {
            "(empty)\n".to_owned()
        } else {
            err.clone()
        }
    );
    let summary = format!(
        "vcan harness: {} ran in the test VM ({why_not_native}) in {:.1} s",
        case.name,
        elapsed.as_secs_f64()
    );
    match status.code() {
        Some(0) => {
            ensure!(
                out.contains("test result: ok. 1 passed"),
                "{summary}, but the inner run did not report exactly one passed test (is {:?} \
                 a trial of {}?)\n{transcript}",
                case.name,
                exe.display()
            );
            // The case's own output (figures it reports, e.g. replay timing), without the
            // inner libtest's framing; shown like any test output (nextest --no-capture).
            for line in case_output(&out, case.name) {
                println!("  [vm] {line}");
            }
            println!("{summary}");
            Ok(())
        }
        Some(124) => bail!(
            "{summary}: VM TIMEOUT after {vm_timeout_s} s (HITCHBENCH_VCAN_VM_TIMEOUT_S)\n{transcript}"
        ),
        Some(125) => bail!(
            "vcan harness: {} needs the test VM ({why_not_native}), but the VM could not run. Fix: run `bash tests/setup.sh` (installs \
             qemu-system-x86, busybox-static, cpio, iproute2, can-utils and fetches the VM kernel \
             into tests/vm/cache), or run natively on a kernel with CAN (`sudo modprobe vcan`).\n\
             {transcript}",
            case.name
        ),
        _ => {
            let kept = work.keep();
            bail!(
                "{summary}: FAILED ({status}); work dir kept: {}\n{transcript}",
                kept.display()
            )
        }
    }
}
