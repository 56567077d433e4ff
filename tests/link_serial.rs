//! A `serial` link: the daemon opens a serial device (here one end of a
//! pseudo-terminal pair, the other end played by a SITL vehicle model the
//! way a telemetry radio would carry it), handshakes and engages.
#![allow(clippy::unwrap_used)]

mod link_common;

use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use formationd::daemon::Daemon;
use formationd::link::{self, decode_datagram, RunOptions, Watch};
use formationd_sitl::{MavMessage, Personality};

struct UntilEngaged(Option<Duration>);

impl Watch for UntilEngaged {
    fn tick(&mut self, now: Duration, daemon: &Daemon) -> bool {
        if self.0.is_none() && daemon.vehicles()[0].engaged() {
            self.0 = Some(now);
        }
        match self.0 {
            Some(t) => now > t + Duration::from_secs(1),
            None => now > Duration::from_secs(25),
        }
    }
}

#[test]
fn a_serial_link_handshakes_and_engages() {
    let pty = nix::pty::openpty(None, None).unwrap();
    let slave_path = nix::unistd::ttyname(&pty.slave).unwrap();
    // The terminal must pass bytes through untouched.
    let mut t = nix::sys::termios::tcgetattr(&pty.master).unwrap();
    nix::sys::termios::cfmakeraw(&mut t);
    nix::sys::termios::tcsetattr(&pty.master, nix::sys::termios::SetArg::TCSANOW, &t).unwrap();
    let master = std::fs::File::from(pty.master);
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = stop.clone();
    // The autopilot end: bytes in, frames decoded (frames may be split
    // across reads, so accumulate), the vehicle model ticked, frames out.
    let mut writer = master.try_clone().unwrap();
    let (bytes_tx, bytes_rx) = std::sync::mpsc::channel::<Vec<u8>>();
    let mut reader = master;
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while let Ok(n) = reader.read(&mut buf) {
            if n == 0 || bytes_tx.send(buf[..n].to_vec()).is_err() {
                break;
            }
        }
    });
    let autopilot = std::thread::spawn(move || {
        let mut sim = link_common::sim_vehicle(Personality::Px4);
        let start = Instant::now();
        let mut pending: Vec<u8> = Vec::new();
        let mut setpoints = 0u64;
        let mut out = Vec::new();
        while !stop2.load(Ordering::Relaxed) && start.elapsed() < Duration::from_secs(40) {
            let now = start.elapsed();
            while let Ok(chunk) = bytes_rx.try_recv() {
                pending.extend_from_slice(&chunk);
            }
            // Decode whole frames. Bytes wait until at least one frame
            // decodes; a partial frame behind decoded ones is dropped (the
            // daemon repeats itself; the test needs most frames, not all).
            if !pending.is_empty() {
                let mut got = Vec::new();
                decode_datagram(&pending, |h, m| got.push((h, m)));
                if !got.is_empty() {
                    pending.clear();
                }
                for (h, m) in got {
                    if matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)) {
                        setpoints += 1;
                    }
                    sim.handle_message(now, &h, &m);
                }
                if pending.len() > 4096 {
                    pending.clear();
                }
            }
            sim.handle_tick(now);
            while let Some((h, m)) = sim.poll_transmit() {
                out.clear();
                mavlink::write_v2_msg(&mut out, h, &m).unwrap();
                if writer.write_all(&out).is_err() {
                    return (setpoints, sim.armed());
                }
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        (setpoints, sim.armed())
    });
    let config = link_common::one_vehicle(&format!("serial:{}:57600", slave_path.display()), "");
    let rt = link_common::runtime();
    let mut watch = UntilEngaged(None);
    let report = rt
        .block_on(link::run(
            &config,
            RunOptions::default(),
            std::future::pending(),
            &mut watch,
        ))
        .unwrap();
    stop.store(true, Ordering::Relaxed);
    drop(pty.slave);
    let (setpoints, armed) = autopilot.join().unwrap();
    assert!(
        watch.0.is_some(),
        "not engaged over the serial link: {report:?}"
    );
    assert!(armed);
    assert!(setpoints > 30, "{setpoints} setpoints");
}
