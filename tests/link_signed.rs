//! MAVLink 2 signing on an autopilot link (`[[vehicle]] key_file`): every
//! frame the daemon sends is signed with the key, and frames from the
//! autopilot must be signed with it too; unsigned ones are dropped and
//! counted, so an autopilot that does not sign is never handshaken.
#![allow(clippy::unwrap_used)]

mod link_common;

use std::net::UdpSocket;
use std::os::unix::fs::PermissionsExt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use formationd::daemon::Daemon;
use formationd::link::{self, RunOptions, Watch};
use formationd::vehicle::LinkPhase;
use formationd_sitl::{MavMessage, Personality};
use mavlink::{MavlinkReader, SigningConfig, SigningData};

const KEY: [u8; 32] = [7u8; 32];

struct Until {
    deadline: Duration,
    engaged: bool,
    link: Option<LinkPhase>,
}

impl Watch for Until {
    fn tick(&mut self, now: Duration, daemon: &Daemon) -> bool {
        self.engaged |= daemon.vehicles()[0].engaged();
        self.link = Some(daemon.vehicles()[0].link());
        self.engaged || now > self.deadline
    }
}

/// A PX4 vehicle model behind a UDP socket; signs its frames when `sign`,
/// and counts the daemon's frames that pass its signature check and those
/// that do not.
fn autopilot(
    sock: UdpSocket,
    sign: bool,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<(u64, u64)> {
    std::thread::spawn(move || {
        sock.set_read_timeout(Some(Duration::from_millis(5)))
            .unwrap();
        let verify = SigningData::from_config(SigningConfig::new(KEY, 0, false, false));
        let ours = SigningData::from_config(SigningConfig::new(KEY, 1, true, false));
        let mut sim = link_common::sim_vehicle(Personality::Px4);
        let start = Instant::now();
        let (mut good, mut bad) = (0u64, 0u64);
        let mut peer = None;
        let mut buf = [0u8; 2048];
        let mut out = Vec::new();
        while !stop.load(Ordering::Relaxed) && start.elapsed() < Duration::from_secs(40) {
            let now = start.elapsed();
            if let Ok((n, from)) = sock.recv_from(&mut buf) {
                peer = Some(from);
                let mut r = MavlinkReader::new(&buf[..n]);
                match r.read_any_message_signed::<MavMessage>(Some(&verify)) {
                    Ok((h, m)) => {
                        good += 1;
                        sim.handle_message(now, &h, &m);
                    }
                    Err(_) => bad += 1,
                }
            }
            sim.handle_tick(now);
            while let Some((h, m)) = sim.poll_transmit() {
                out.clear();
                let signing = sign.then_some(&ours);
                mavlink::write_v2_msg_signed(&mut out, h, &m, signing).unwrap();
                if let Some(p) = peer {
                    let _ = sock.send_to(&out, p);
                }
            }
        }
        (good, bad)
    })
}

fn fly(sign: bool, deadline: Duration) -> (Until, (u64, u64), u64) {
    let dir = std::env::temp_dir().join(format!("formationd-signed-{}-{sign}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let key_file = dir.join("link.key");
    std::fs::write(
        &key_file,
        KEY.iter().map(|b| format!("{b:02x}")).collect::<String>(),
    )
    .unwrap();
    std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o600)).unwrap();
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = sock.local_addr().unwrap().port();
    let stop = Arc::new(AtomicBool::new(false));
    let ap = autopilot(sock, sign, stop.clone());
    let config = link_common::one_vehicle(
        &format!("udpout:127.0.0.1:{port}"),
        &format!(
            "key_file = \"{}\"
link_id = 3
",
            key_file.display()
        ),
    );
    let rt = link_common::runtime();
    let mut watch = Until {
        deadline,
        engaged: false,
        link: None,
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
    let counts = ap.join().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    (watch, counts, report.bad_frames)
}

#[test]
fn a_signed_autopilot_link_flies_and_every_frame_we_send_is_signed() {
    let (watch, (good, bad), bad_in) = fly(true, Duration::from_secs(25));
    assert!(watch.engaged, "not engaged over the signed link");
    assert!(good > 40, "{good} signed frames accepted by the autopilot");
    assert_eq!(bad, 0, "frames from the daemon failed the signature check");
    assert_eq!(bad_in, 0);
}

#[test]
fn an_autopilot_that_does_not_sign_is_never_handshaken() {
    let (watch, (good, bad), bad_in) = fly(false, Duration::from_secs(4));
    assert!(!watch.engaged);
    assert_eq!(watch.link, Some(LinkPhase::AwaitHeartbeat));
    // Our announcements went out signed; its unsigned answers were dropped.
    assert!(good > 0 && bad == 0, "{good} {bad}");
    assert!(bad_in > 10, "{bad_in} unsigned frames counted");
}
