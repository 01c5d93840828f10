//! vcan cases of the CAN layer (issue 3): hitchbench's SocketCAN backend and `can monitor`
//! against can-utils and python-can through a real kernel CAN stack.

use std::process::Stdio;
use std::time::Duration;

use anyhow::{Context, Result, bail, ensure};
use hitchbench_can::bus::{InterfaceKind, SocketCanBus, SocketCanOptions};
use hitchbench_can::{Bus, BusEvent, Database, Frame, IdFilter, Pgn};

use crate::harness::{Background, Case, Env, spawn_error, wait_for_receivers};

pub fn cases() -> Vec<Case> {
    vec![
        Case {
            name: "can_layer::hitchbench_frames_captured_by_candump",
            run: hitchbench_frames_captured_by_candump,
        },
        Case {
            name: "can_layer::cansend_frames_decoded_by_can_monitor",
            run: cansend_frames_decoded_by_can_monitor,
        },
        Case {
            name: "can_layer::python_can_frames_received_and_decoded",
            run: python_can_frames_received_and_decoded,
        },
        Case {
            name: "can_layer::filters_drop_other_pgns",
            run: filters_drop_other_pgns,
        },
        Case {
            name: "can_layer::error_frame_arrives_as_event",
            run: error_frame_arrives_as_event,
        },
        Case {
            name: "can_layer::missing_interface_gives_clear_error",
            run: missing_interface_gives_clear_error,
        },
        Case {
            name: "can_layer::interface_down_up_reported",
            run: interface_down_up_reported,
        },
        Case {
            name: "can_layer::a_send_that_takes_the_socket_error_still_reports_down_and_up",
            run: send_takes_the_socket_error,
        },
        Case {
            name: "can_layer::receive_flood_no_socket_drops",
            run: receive_flood_no_socket_drops,
        },
        Case {
            name: "can_layer::send_flood_loses_nothing",
            run: send_flood_loses_nothing,
        },
        Case {
            name: "can_layer::can_monitor_table_and_sigint",
            run: can_monitor_table_and_sigint,
        },
    ]
}

fn rt() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("tokio runtime")
}

const RHS: &str = "0CFE45F0#64479BC486FFFFFF";
const WBSD: &str = "0CFE48F0#C40940E20100FA15";

async fn next_frame(bus: &SocketCanBus, t: Duration) -> Result<(Frame, std::time::SystemTime)> {
    match tokio::time::timeout(t, bus.recv())
        .await
        .context("timed out waiting for a frame")??
    {
        BusEvent::Frame { frame, timestamp } => Ok((frame, timestamp)),
        other => bail!("expected a frame, got {other:?}"),
    }
}

fn hitchbench_frames_captured_by_candump(env: &Env) -> Result<()> {
    let sent = vec![
        RHS,
        WBSD,
        "18EAFF26#00EE00",
        "123#DEADBEEF",
        "0CFE4280#3CFF",
    ];
    let dump = env.candump(&[], "candump.log")?;
    env.run_ok(
        env.command(&env.hitchbench)
            .args(["can", "send", "--iface", &env.iface])
            .args(&sent),
    )?;
    let mut dump = dump;
    let lines = dump.wait_for_lines(sent.len(), Duration::from_secs(20))?;
    let got: Vec<&str> = lines.iter().map(|l| l.frame.as_str()).collect();
    ensure!(
        got == sent,
        "candump captured {got:?}, hitchbench sent {sent:?}"
    );
    Ok(())
}

fn cansend_frames_decoded_by_can_monitor(env: &Env) -> Result<()> {
    let before = crate::harness::can_receivers(&env.iface);
    let child = env
        .command(&env.hitchbench)
        .args(["can", "monitor", "--iface", &env.iface, "--count", "2"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| spawn_error("hitchbench can monitor", e))?;
    let mut bg = Background::new("hitchbench can monitor", child);
    wait_for_receivers(&env.iface, before + 1, Duration::from_secs(20), &mut bg)?;
    env.run_ok(env.command("cansend").args([&env.iface, RHS]))?;
    env.run_ok(env.command("cansend").args([&env.iface, WBSD]))?;
    let out = bg.wait_with_output(Duration::from_secs(30))?;
    ensure!(out.status.success(), "monitor failed: {}", out.stderr);
    let lines: Vec<&str> = out.stdout.lines().collect();
    ensure!(lines.len() == 2, "expected 2 lines, got {:?}", out.stdout);
    let l0 = lines[0];
    for want in [
        "0CFE45F0#64479BC486FFFFFF",
        "PGN 65093 SA F0",
        "RearHitchStatus",
        "RearHitchPosition=40 %",
        "RearHitchInWorkIndication=1",
        "RearDraft=25000 N",
        "RearHitchExitReasonCode=n/a",
    ] {
        ensure!(l0.contains(want), "line {l0:?} lacks {want:?}");
    }
    for want in [
        "PGN 65096 SA F0",
        "WheelBasedMachineSpeed=2.5 m/s",
        "WheelBasedMachineDistance=123.456 m",
        "MaximumTimeOfTractorPower=250 min",
    ] {
        ensure!(
            lines[1].contains(want),
            "line {:?} lacks {want:?}",
            lines[1]
        );
    }
    Ok(())
}

fn python_can_frames_received_and_decoded(env: &Env) -> Result<()> {
    let rt = rt()?;
    rt.block_on(async {
        let bus = SocketCanBus::open(&env.iface, &SocketCanOptions::default())?;
        let script = format!(
            "import can\nb = can.Bus(interface='socketcan', channel='{}')\n\
             b.send(can.Message(arbitration_id=0x18FE4822, is_extended_id=True, data=bytes.fromhex('C40940E20100FA15')))\nb.shutdown()\n",
            env.iface
        );
        env.run_ok(env.command(&env.python).args(["-c", &script]))?;
        let (f, ts) = next_frame(&bus, Duration::from_secs(20)).await?;
        ensure!(f.to_candump() == "18FE4822#C40940E20100FA15", "got {f:?}");
        let age = std::time::SystemTime::now().duration_since(ts).unwrap_or_default();
        ensure!(age < Duration::from_secs(30), "kernel timestamp {ts:?} not recent");
        // Other priority and source: still the WBSD message by PGN.
        let db = Database::isobus();
        let m = db.message_for(&f).context("WBSD not matched by PGN")?;
        ensure!(m.name == "WheelBasedSpeedDistance");
        let v: Vec<Option<f64>> = m.decode(&f).map(|(_, v)| v.value()).collect();
        ensure!(v[0] == Some(2.5) && v[2] == Some(250.0), "decoded {v:?}");
        Ok(())
    })
}

fn filters_drop_other_pgns(env: &Env) -> Result<()> {
    let rt = rt()?;
    rt.block_on(async {
        let opts = SocketCanOptions {
            filters: vec![IdFilter::pgn(Pgn::new(65096))],
            ..Default::default()
        };
        let bus = SocketCanBus::open(&env.iface, &opts)?;
        // TxPolicy: a vcan is detected as virtual, so transmission is allowed without --allow-tx.
        ensure!(
            bus.kind() == InterfaceKind::Virtual,
            "{} not detected as virtual",
            env.iface
        );
        ensure!(bus.tx_policy().is_allowed());
        for f in [
            RHS,
            "123#00",
            "18FE4801#0100000000000000",
            "0CFE49F0#0000000000000000",
            WBSD,
        ] {
            env.run_ok(env.command("cansend").args([&env.iface, f]))?;
        }
        let (a, _) = next_frame(&bus, Duration::from_secs(20)).await?;
        let (b, _) = next_frame(&bus, Duration::from_secs(20)).await?;
        ensure!(
            a.id() == 0x18FE_4801 && b.id() == 0x0CFE_48F0,
            "got {a:?} {b:?}"
        );
        ensure!(
            tokio::time::timeout(Duration::from_millis(500), bus.recv())
                .await
                .is_err(),
            "a filtered frame got through"
        );
        Ok(())
    })
}

fn error_frame_arrives_as_event(env: &Env) -> Result<()> {
    // vcan has no controller, so no real bus errors. A frame with CAN_ERR_FLAG written to the
    // raw socket (cansend's 8-digit id with bit 29 set) is looped back by vcan and delivered to
    // sockets whose error mask matches its class: here CAN_ERR_BUSOFF (0x40).
    let rt = rt()?;
    rt.block_on(async {
        let bus = SocketCanBus::open(&env.iface, &SocketCanOptions::default())?;
        env.run_ok(
            env.command("cansend")
                .args([&env.iface, "20000040#0000000000000000"]),
        )?;
        let ev = tokio::time::timeout(Duration::from_secs(20), bus.recv())
            .await
            .context("no event")??;
        match ev {
            BusEvent::Error(e) => {
                ensure!(e.class == 0x40, "class {:#x}", e.class);
                ensure!(
                    e.description.to_lowercase().contains("bus"),
                    "description {:?}",
                    e.description
                );
            }
            other => bail!("expected an error event, got {other:?}"),
        }
        ensure!(bus.stats().errors_rx == 1);
        Ok(())
    })
}

fn missing_interface_gives_clear_error(env: &Env) -> Result<()> {
    let out = env
        .command(&env.hitchbench)
        .args(["can", "monitor", "--iface", "hbmissing0"])
        .output()?;
    ensure!(
        !out.status.success(),
        "monitor on a missing interface succeeded"
    );
    let err = String::from_utf8_lossy(&out.stderr);
    ensure!(
        err.contains("hbmissing0")
            && err.contains("no such interface")
            && err.contains("ip link add dev hbmissing0 type vcan"),
        "stderr: {err}"
    );
    Ok(())
}

fn interface_down_up_reported(env: &Env) -> Result<()> {
    let rt = rt()?;
    rt.block_on(async {
        let bus = SocketCanBus::open(&env.iface, &SocketCanOptions::default())?;
        env.run_ok(env.command("ip").args(["link", "set", "down", &env.iface]))?;
        down_then_up_then_a_frame(env, &bus, "no down event").await
    })
}

/// With the interface just set down: `recv` reports the down; after `ip link set up` it
/// reports the up, and the next event is the frame cansend puts on the bus (no second, stale
/// down in between).
async fn down_then_up_then_a_frame(env: &Env, bus: &SocketCanBus, no_down: &str) -> Result<()> {
    let ev = tokio::time::timeout(Duration::from_secs(20), bus.recv())
        .await
        .with_context(|| no_down.to_string())??;
    ensure!(matches!(ev, BusEvent::InterfaceDown { .. }), "got {ev:?}");
    env.run_ok(env.command("ip").args(["link", "set", "up", &env.iface]))?;
    let ev = tokio::time::timeout(Duration::from_secs(20), bus.recv())
        .await
        .context("no up event")??;
    ensure!(ev == BusEvent::InterfaceUp, "got {ev:?}");
    env.run_ok(env.command("cansend").args([&env.iface, WBSD]))?;
    let (f, _) = next_frame(bus, Duration::from_secs(20)).await?;
    ensure!(
        f.id() == 0x0CFE_48F0,
        "expected the cansend frame, got {f:?}"
    );
    Ok(())
}

/// The kernel keeps one socket error (ENETDOWN from raw.c `raw_notify`) and the first system
/// call that looks takes it; `write(2)` looks (`sock_alloc_send_skb`). A send between the
/// down and the next receive must not hide the outage from the receiver: `recv` still reports
/// down, then up, and the frame after it arrives with no second (stale) down.
fn send_takes_the_socket_error(env: &Env) -> Result<()> {
    let rt = rt()?;
    rt.block_on(async {
        let bus = SocketCanBus::open(&env.iface, &SocketCanOptions::default())?;
        env.run_ok(env.command("ip").args(["link", "set", "down", &env.iface]))?;
        let frame = Frame::extended(0x0CFE_48F0, &[1, 2, 3, 4, 5, 6, 7, 8]).context("frame")?;
        for _ in 0..3 {
            match bus.send(&frame).await {
                Err(hitchbench_can::BusError::InterfaceDown { .. }) => {}
                other => bail!("send on a down interface gave {other:?}"),
            }
        }
        down_then_up_then_a_frame(
            env,
            &bus,
            "no down event after the sends took the socket error",
        )
        .await?;
        ensure!(
            bus.stats().tx_failed == 3,
            "tx_failed {}",
            bus.stats().tx_failed
        );
        Ok(())
    })
}

fn receive_flood_no_socket_drops(env: &Env) -> Result<()> {
    const N: u64 = 20_000;
    let rt = rt()?;
    rt.block_on(async {
        let bus = SocketCanBus::open(&env.iface, &SocketCanOptions { rcvbuf_bytes: 8 << 20, ..Default::default() })?;
        // candump with a 16 MiB receive buffer (-r, SO_RCVBUFFORCE as root) so the reference
        // capture itself does not drop; -d would report its drops.
        let log_path = env.work_dir.join("flood.log");
        let log = std::fs::File::create(&log_path)?;
        let before = crate::harness::can_receivers(&env.iface);
        let child = env
            .command("candump")
            .args(["-L", "-r", "16777216", &env.iface])
            .stdout(log)
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| spawn_error("candump", e))?;
        let mut dump = Background::new("candump", child);
        wait_for_receivers(&env.iface, before + 1, Duration::from_secs(20), &mut dump)?;
        let t0 = std::time::Instant::now();
        let cangen = env
            .command("cangen")
            .args([&env.iface, "-g", "0", "-n", &N.to_string(), "-e", "-L", "8", "-I", "i", "-D", "i"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| spawn_error("cangen", e))?;
        let mut generator = Background::new("cangen", cangen);
        let mut got = 0u64;
        loop {
            match tokio::time::timeout(Duration::from_secs(3), bus.recv()).await {
                Ok(Ok(BusEvent::Frame { .. })) => got += 1,
                Ok(Ok(_)) => {}
                Ok(Err(e)) => return Err(e.into()),
                Err(_) => break, // idle: flood over
            }
        }
        let secs = t0.elapsed().as_secs_f64() - 3.0;
        let gen_status = generator.wait_timeout(Duration::from_secs(30))?;
        ensure!(gen_status.success(), "cangen failed: {gen_status}");
        dump.interrupt_and_wait(Duration::from_secs(10))?;
        let captured = std::fs::read_to_string(&log_path)?.lines().filter(|l| l.contains('#')).count() as u64;
        let st = bus.stats();
        println!(
            "flood: cangen sent {N}, candump captured {captured}, hitchbench received {got} ({:.1} % of candump), \
             socket drops (SO_RXQ_OVFL) {}, rcvbuf {:?} B, ~{:.0} frames/s",
            100.0 * got as f64 / captured.max(1) as f64,
            st.socket_drops,
            bus.rcvbuf_bytes(),
            got as f64 / secs.max(1e-3)
        );
        ensure!(st.socket_drops == 0, "{} frames dropped at hitchbench's socket", st.socket_drops);
        ensure!(got as f64 >= 0.99 * captured as f64, "received {got} < 99 % of candump's {captured}");
        // candump (printing each frame) is the slower reader under TCG; hold hitchbench to the
        // generator's count too.
        ensure!(got as f64 >= 0.99 * N as f64, "received {got} < 99 % of the {N} frames cangen sent");
        Ok(())
    })
}

/// hitchbench's sender as fast as it can (ENOBUFS retried, never dropped) into a second
/// hitchbench socket: every frame arrives, in order, and no socket drops.
fn send_flood_loses_nothing(env: &Env) -> Result<()> {
    const N: u32 = 10_000;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    rt.block_on(async {
        let rx = SocketCanBus::open(&env.iface, &SocketCanOptions { rcvbuf_bytes: 8 << 20, ..Default::default() })?;
        let tx = SocketCanBus::open(&env.iface, &SocketCanOptions::default())?;
        let reader = tokio::spawn(async move {
            let mut next = 0u32;
            while next < N {
                match tokio::time::timeout(Duration::from_secs(10), rx.recv()).await {
                    Ok(Ok(BusEvent::Frame { frame, .. })) => {
                        let k = u32::from_le_bytes([frame.data()[0], frame.data()[1], frame.data()[2], frame.data()[3]]);
                        if k != next {
                            bail!("frame {k} arrived where {next} was expected");
                        }
                        next += 1;
                    }
                    Ok(Ok(_)) => {}
                    Ok(Err(e)) => return Err(e.into()),
                    Err(_) => bail!("only {next} of {N} frames arrived"),
                }
            }
            Ok(rx.stats())
        });
        let t0 = std::time::Instant::now();
        for k in 0..N {
            let b = k.to_le_bytes();
            let f = Frame::extended(0x0CFF_11F0, &[b[0], b[1], b[2], b[3], 0, 0, 0, 0]).context("frame")?;
            tx.send(&f).await?;
        }
        let secs = t0.elapsed().as_secs_f64();
        let st = reader.await.context("reader task")??;
        println!(
            "send flood: {N} frames in {secs:.2} s ({:.0} frames/s), ENOBUFS retries {}, receiver drops {}",
            f64::from(N) / secs,
            tx.stats().tx_retries,
            st.socket_drops
        );
        ensure!(tx.stats().frames_tx == u64::from(N));
        ensure!(st.socket_drops == 0, "receiver dropped {}", st.socket_drops);
        Ok(())
    })
}

/// `can monitor --table` shows the latest value per signal and exits cleanly on SIGINT.
fn can_monitor_table_and_sigint(env: &Env) -> Result<()> {
    let before = crate::harness::can_receivers(&env.iface);
    let out_path = env.work_dir.join("table.txt");
    let child = env
        .command(&env.hitchbench)
        .args(["can", "monitor", "--iface", &env.iface, "--table"])
        .stdout(std::fs::File::create(&out_path)?)
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| spawn_error("hitchbench can monitor --table", e))?;
    let mut bg = Background::new("hitchbench can monitor --table", child);
    wait_for_receivers(&env.iface, before + 1, Duration::from_secs(20), &mut bg)?;
    env.run_ok(
        env.command("cansend")
            .args([&env.iface, "0CFE45F0#50479BC486FFFFFF"]),
    )?;
    env.run_ok(env.command("cansend").args([&env.iface, RHS]))?;
    std::thread::sleep(Duration::from_millis(500));
    let status = bg.interrupt_and_wait(Duration::from_secs(10))?;
    ensure!(status.success(), "monitor exited with {status} on SIGINT");
    let text = std::fs::read_to_string(&out_path)?;
    let last = text.rsplit("\x1b[2J\x1b[H").next().unwrap_or_default();
    let row = last
        .lines()
        .find(|l| l.starts_with("RearHitchStatus.RearHitchPosition (SA F0)"))
        .with_context(|| format!("no hitch position row in {last:?}"))?;
    ensure!(row.contains("40 %"), "latest value not shown: {row:?}");
    ensure!(
        last.contains("RearHitchStatus.RearHitchExitReasonCode (SA F0)") && last.contains("n/a"),
        "{last}"
    );
    Ok(())
}
