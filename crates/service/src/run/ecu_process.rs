//! The emulated ECU as its own operating-system process on the bus (`--ecu-process`): the
//! bench starts `hitchbench ecu --operator-stdin` on the run's interface, with the run's ECU
//! configuration and signal map, and carries out the timeline's ECU entries on it: an operator
//! entry is a line on the child's standard input (its HMI), a kill is SIGKILL (the process and
//! its state are gone, its socket closed by the kernel), a start spawns a new process with the
//! operator's settings so far, which claims its address again (J1939-81) before it answers.
//! At the end of the run the child's standard input is closed and it stops cleanly.
//!
//! Each spawn, kill and exit is recorded in `/run/events` (`info`), with the process id and
//! exit status, so a recording shows which process answered when.

use std::path::PathBuf;
use std::process::Stdio;
use std::time::{Duration, SystemTime};

use hitchbench_ecu::{EcuConfig, OperatorSettings};
use hitchbench_record::{EventKind, RunEvent};
use tokio::io::{AsyncBufReadExt as _, AsyncWriteExt as _, BufReader};
use tokio::process::{Child, ChildStdin, Command};

use super::{ServiceError, unix_ns};
use crate::config::CanFiles;
use crate::recording::RunChannels;
use crate::run::driver::EcuCommand;

/// How long a new ECU process may take to claim its address and say `ready`.
const READY_TIMEOUT: Duration = Duration::from_secs(20);
/// How long it may take to stop after its standard input closes.
const STOP_TIMEOUT: Duration = Duration::from_secs(5);

/// What the child process is started with.
pub(crate) struct EcuProcess {
    /// The `hitchbench` executable.
    pub exe: PathBuf,
    pub iface: String,
    /// `lockstep` or `realtime` (`hitchbench ecu --clock`).
    pub clock: &'static str,
    pub config: EcuConfig,
    pub can: CanFiles,
    pub allow_tx: bool,
    pub ch: RunChannels,
}

enum Next {
    Command(Option<EcuCommand>),
    Exited(String),
}

/// A running child.
pub(crate) struct Running {
    child: Child,
    stdin: ChildStdin,
    pid: u32,
    /// The configuration file it was started with (removed when dropped).
    _config_file: tempfile::NamedTempFile,
}

impl EcuProcess {
    /// Starts a child with `operator` as its initial settings and waits until it has claimed
    /// its address (its `ready` line).
    pub async fn spawn(&self, operator: OperatorSettings) -> Result<Running, ServiceError> {
        let io = |what: &'static str| move |source| ServiceError::Io { what, source };
        let mut config = self.config;
        config.operator = operator;
        let mut file = tempfile::Builder::new()
            .prefix("hitchbench-ecu-")
            .suffix(".toml")
            .tempfile()
            .map_err(io("creating the ECU process's configuration file"))?;
        std::io::Write::write_all(file.as_file_mut(), config.to_toml_string().as_bytes())
            .map_err(io("writing the ECU process's configuration file"))?;
        let mut cmd = Command::new(&self.exe);
        cmd.arg("ecu")
            .args([
                "--iface",
                &self.iface,
                "--clock",
                self.clock,
                "--operator-stdin",
            ])
            .arg("--config")
            .arg(file.path());
        if let Some(m) = &self.can.map {
            cmd.arg("--map").arg(m);
        }
        if let Some(d) = &self.can.dbc {
            cmd.arg("--dbc").arg(d);
        }
        if self.allow_tx {
            cmd.arg("--allow-tx");
        }
        if std::env::var_os("RUST_LOG").is_none() {
            cmd.env("RUST_LOG", "warn");
        }
        cmd.stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .kill_on_drop(true);
        let mut child = cmd.spawn().map_err(|source| ServiceError::EcuProcess {
            detail: format!("cannot start {} ecu: {source}", self.exe.display()),
        })?;
        let pid = child.id().unwrap_or(0);
        let (Some(stdin), Some(stdout)) = (child.stdin.take(), child.stdout.take()) else {
            return Err(ServiceError::EcuProcess {
                detail: "the ECU process's standard input or output is not piped".into(),
            });
        };
        let started = std::time::Instant::now();
        let mut lines = BufReader::new(stdout).lines();
        let ready = tokio::time::timeout(READY_TIMEOUT, async {
            while let Some(line) = lines.next_line().await? {
                if line.starts_with("ready ") {
                    return Ok(Some(line));
                }
            }
            Ok::<_, std::io::Error>(None)
        })
        .await;
        let fail = |why: String| ServiceError::EcuProcess {
            detail: format!("ECU process {pid} on {}: {why}", self.iface),
        };
        match ready {
            Ok(Ok(Some(_))) => {}
            Ok(Ok(None)) => {
                let status = child
                    .wait()
                    .await
                    .map_err(io("waiting for the ECU process"))?;
                return Err(fail(format!(
                    "exited ({status}) before it claimed its address (its log is above)"
                )));
            }
            Ok(Err(e)) => return Err(fail(format!("reading its output: {e}"))),
            Err(_) => {
                let _ = child.kill().await;
                return Err(fail(format!(
                    "not ready within {} s (no `ready` line)",
                    READY_TIMEOUT.as_secs()
                )));
            }
        }
        // Keep reading (and dropping) its output, so that it never blocks on a full pipe.
        tokio::spawn(async move { while let Ok(Some(_)) = lines.next_line().await {} });
        self.event(format!(
            "ECU process {pid} started ({} ecu --iface {} --clock {}); it claimed its address after {:.3} s",
            self.exe.display(),
            self.iface,
            self.clock,
            started.elapsed().as_secs_f64()
        ));
        Ok(Running {
            child,
            stdin,
            pid,
            _config_file: file,
        })
    }

    fn event(&self, detail: String) {
        tracing::info!("{detail}");
        self.ch.event(
            unix_ns(SystemTime::now()),
            RunEvent::new(EventKind::Info, detail),
        );
    }

    /// Carries out the timeline's commands on the child until `stop` turns true or the
    /// commands end; then stops the child cleanly (standard input closed), killing it if it
    /// does not stop within [`STOP_TIMEOUT`].
    ///
    /// `kills_done` counts the kills carried out (the child reaped, or none left to kill), for
    /// a lockstep loop that must not tick before the killed child is gone.
    pub async fn run(
        self,
        first: Option<Running>,
        mut operator: OperatorSettings,
        mut stop: tokio::sync::watch::Receiver<bool>,
        mut commands: tokio::sync::mpsc::UnboundedReceiver<EcuCommand>,
        kills_done: Option<tokio::sync::watch::Sender<u64>>,
    ) -> Result<(), ServiceError> {
        let mut current = first;
        loop {
            let exited = async {
                match current.as_mut() {
                    Some(r) => r.child.wait().await,
                    None => std::future::pending().await,
                }
            };
            let next = tokio::select! {
                biased;
                _ = stop.changed() => Next::Command(None),
                c = commands.recv() => Next::Command(c),
                status = exited => Next::Exited(status.map_or_else(|e| e.to_string(), |s| s.to_string())),
            };
            let cmd = match next {
                Next::Command(c) => c,
                Next::Exited(status) => {
                    let pid = current.take().map_or(0, |r| r.pid);
                    self.event(format!("ECU process {pid} exited by itself ({status})"));
                    continue;
                }
            };
            match cmd {
                None => break,
                Some(EcuCommand::Operator(o)) => {
                    operator = o;
                    if let Some(r) = current.as_mut() {
                        let mut c = self.config;
                        c.operator = o;
                        let line = format!("{}\n", c.operator_line());
                        // A child that has just died takes no settings: its exit is reported.
                        if let Err(e) = r.stdin.write_all(line.as_bytes()).await {
                            tracing::warn!(pid = r.pid, error = %e, "operator line not written");
                        } else {
                            let _ = r.stdin.flush().await;
                        }
                    }
                }
                Some(EcuCommand::Kill) => {
                    if let Some(mut r) = current.take() {
                        let _ = r.child.start_kill();
                        let status = r
                            .child
                            .wait()
                            .await
                            .map_or_else(|e| e.to_string(), |s| s.to_string());
                        self.event(format!(
                            "ECU process {} killed with SIGKILL ({status})",
                            r.pid
                        ));
                    }
                    if let Some(done) = &kills_done {
                        done.send_modify(|n| *n += 1);
                    }
                }
                Some(EcuCommand::Start) => {
                    if current.is_none() {
                        current = Some(self.spawn(operator).await?);
                    }
                }
            }
        }
        if let Some(mut r) = current.take() {
            drop(r.stdin);
            let status = match tokio::time::timeout(STOP_TIMEOUT, r.child.wait()).await {
                Ok(s) => s.map_or_else(|e| e.to_string(), |s| s.to_string()),
                Err(_) => {
                    let _ = r.child.kill().await;
                    format!(
                        "killed: not stopped {} s after its input closed",
                        STOP_TIMEOUT.as_secs()
                    )
                }
            };
            self.event(format!(
                "ECU process {} stopped at the end of the run ({status})",
                r.pid
            ));
        }
        Ok(())
    }
}
