//! A `tcpout` link: the daemon connects to an autopilot that serves MAVLink
//! over TCP (here a SITL vehicle model behind a loopback TCP listener, the
//! way ArduPilot SITL serves port 5760), handshakes, engages and flies.
#![allow(clippy::unwrap_used)]

mod link_common;

use std::io::Write as _;
use std::net::TcpListener;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use formationd::daemon::Daemon;
use formationd::link::{self, RunOptions, Watch};
use formationd_sitl::{MavMessage, Personality};
use mavlink::MavlinkReader;

struct UntilEngaged {
    deadline: Duration,
    engaged_at: Option<Duration>,
}

impl Watch for UntilEngaged {
    fn tick(&mut self, now: Duration, daemon: &Daemon) -> bool {
        if self.engaged_at.is_none() && daemon.vehicles()[0].engaged() {
            self.engaged_at = Some(now);
        }
        // Two more seconds of the field's setpoints once engaged.
        match self.engaged_at {
            Some(t) => now > t + Duration::from_secs(2),
            None => now > self.deadline,
        }
    }
}

#[test]
fn a_tcpout_link_handshakes_engages_and_flies() {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = stop.clone();
    let autopilot = std::thread::spawn(move || {
        let (stream, _) = listener.accept().unwrap();
        stream
            .set_read_timeout(Some(Duration::from_millis(5)))
            .unwrap();
        let mut out = stream.try_clone().unwrap();
        let mut reader = MavlinkReader::new(stream);
        let mut sim = link_common::sim_vehicle(Personality::ArduPilot);
        let start = Instant::now();
        let mut setpoints = 0u64;
        let mut buf = Vec::new();
        while !stop2.load(Ordering::Relaxed) && start.elapsed() < Duration::from_secs(40) {
            let now = start.elapsed();
            match reader.read_any_message::<MavMessage>() {
                Ok((h, m)) => {
                    if matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)) {
                        setpoints += 1;
                    }
                    sim.handle_message(now, &h, &m);
                }
                Err(mavlink::error::MessageReadError::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(mavlink::error::MessageReadError::Io(_)) => break,
                Err(_) => {}
            }
            sim.handle_tick(now);
            while let Some((h, m)) = sim.poll_transmit() {
                buf.clear();
                mavlink::write_v2_msg(&mut buf, h, &m).unwrap();
                if out.write_all(&buf).is_err() {
                    return (setpoints, sim.armed(), sim.local_position());
                }
            }
        }
        (setpoints, sim.armed(), sim.local_position())
    });
    let config = link_common::one_vehicle(&format!("tcpout:127.0.0.1:{port}"), "");
    let rt = link_common::runtime();
    let mut watch = UntilEngaged {
        deadline: Duration::from_secs(25),
        engaged_at: None,
    };
    let report = rt
        .block_on(link::run(
            &config,
            RunOptions::default(),
            std::future::pending(),
            &mut watch,
        ))
        .unwrap();
    stop.store(true, Ordering::Relaxed);
    let (setpoints, armed, pos) = autopilot.join().unwrap();
    assert!(
        watch.engaged_at.is_some(),
        "not engaged over TCP within 25 s: {report:?}"
    );
    // About 20 Hz for the 2 s after engaging.
    assert!(
        setpoints > 25,
        "{setpoints} setpoints reached the autopilot"
    );
    assert!(armed);
    // It took off through GUIDED + NAV_TAKEOFF to 5 m.
    assert!(-pos[2] > 4.0, "{pos:?}");
    assert_eq!(report.bad_frames, 0);
}
