//! A vehicle killed mid-flight (SPEC 3.3, 3.4): the bundled SITL fleet and
//! the daemon in this process over real loopback UDP (the SITL's
//! `FleetHandle::kill` lets the test kill exactly when the formation has
//! formed), the operator's view through the control socket from another
//! thread.
//!
//! After the kill the daemon marks the vehicle's link lost (the control
//! socket says so), drops it from the team, keeps it as an obstacle at its
//! last known position, and the live vehicles form again: `formed: true`
//! with every live vehicle in the band, none ever closer than `dr_avoid` to
//! the dead one's last position nor to each other.
#![allow(clippy::unwrap_used)]

mod common_e2e;

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common_e2e::*;
use formationd::config::FleetOrigin;
use formationd::daemon::Daemon;
use formationd::link::{RunOptions, Watch};
use formationd::vehicle::LinkPhase;
use formationd_sitl::{Fleet, FleetConfig, FleetHandle, Personality};
use nalgebra::Vector3;

const N: usize = 6;
const KILLED: u8 = 3;
/// How long "formed" must last before it counts (and the kill happens).
const HOLD: Duration = Duration::from_millis(500);

#[derive(Debug, Default)]
struct Seen {
    /// Daemon time of the kill, and of the link marked lost.
    killed_at: Option<Duration>,
    lost_at: Option<Duration>,
    /// The dead vehicle's last known fleet-frame position.
    last_pos: Option<Vector3<f64>>,
    /// Smallest distance of a live vehicle to that position after the kill.
    min_to_dead: Option<f64>,
    /// Smallest distance between two live vehicles after the kill.
    min_pair_live: Option<f64>,
    /// Re-formed: daemon time and the live team at that tick.
    reformed_at: Option<Duration>,
    reformed_team: usize,
    /// Every live vehicle in the band at the re-formed tick.
    reformed_in_band: bool,
    /// The dead one's link phase at the end.
    dead_link: Option<LinkPhase>,
}

struct KillWatch<'a> {
    fleet: &'a FleetHandle,
    seen: Arc<Mutex<Seen>>,
    formed_since: Option<Duration>,
    reformed_since: Option<Duration>,
    deadline: Duration,
}

impl Watch for KillWatch<'_> {
    fn tick(&mut self, now: Duration, daemon: &Daemon) -> bool {
        let mut seen = self.seen.lock().unwrap();
        let dead = &daemon.vehicles()[usize::from(KILLED) - 1];
        seen.dead_link = Some(dead.link());
        if now > self.deadline {
            return true;
        }
        let Some(killed_at) = seen.killed_at else {
            // Kill once the whole fleet has stayed formed for 0.5 s.
            if daemon.formed() {
                let since = *self.formed_since.get_or_insert(now);
                if now - since >= HOLD {
                    assert!(self.fleet.kill(KILLED));
                    seen.killed_at = Some(now);
                }
            } else {
                self.formed_since = None;
            }
            return false;
        };
        let _ = killed_at;
        if seen.lost_at.is_none() {
            if dead.link() == LinkPhase::Lost {
                seen.lost_at = Some(now);
                seen.last_pos = dead.last_fleet_position().map(|(_, p)| p);
            } else {
                return false;
            }
        }
        let last = seen.last_pos.unwrap();
        let live: Vec<Vector3<f64>> = daemon
            .vehicles()
            .iter()
            .filter(|v| v.sysid() != KILLED)
            .filter_map(|v| v.fleet_position(now))
            .collect();
        for p in &live {
            let d = (p - last).norm();
            seen.min_to_dead = Some(seen.min_to_dead.map_or(d, |m: f64| m.min(d)));
        }
        for (k, a) in live.iter().enumerate() {
            for b in &live[k + 1..] {
                let d = (a - b).norm();
                seen.min_pair_live = Some(seen.min_pair_live.map_or(d, |m: f64| m.min(d)));
            }
        }
        if daemon.formed() && live.len() == N - 1 {
            let since = *self.reformed_since.get_or_insert(now);
            if seen.reformed_at.is_none() && now - since >= HOLD {
                let (c, _) = daemon.centre(now, Duration::ZERO);
                let f = formationd::demo::demo_config(1, 1, 3, origin())
                    .unwrap()
                    .formation;
                seen.reformed_at = Some(now);
                seen.reformed_team = live.len();
                seen.reformed_in_band = live
                    .iter()
                    .all(|p| f.shape.in_band(f.shape.weighted_distance(&(p - c))));
            }
        } else {
            self.reformed_since = None;
        }
        // Keep flying a little after re-forming, so the control-socket
        // thread (polling at 10 Hz) sees it too.
        seen.reformed_at.is_some_and(|t| now - t >= HOLD)
    }
}

fn origin() -> FleetOrigin {
    let (lat, lon, alt) = SITL_REFERENCE;
    FleetOrigin { lat, lon, alt }
}

#[test]
fn killed_vehicle_is_an_obstacle_and_the_rest_form_again() {
    let _serial = serial();
    let t0 = Instant::now();
    let dir = TempDir::new("kill");
    let sock = dir.path().join("ctl.sock");
    let ports = Ports::find(N, 0);
    let mut config = formationd::demo::demo_config(N, ports.listen, ports.send, origin()).unwrap();
    config.flight.as_mut().unwrap().daemon.control_socket = Some(sock.clone());
    let dr_avoid = config.formation.dr_avoid;

    // The operator's view: poll `status` on the control socket.
    let done = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let ctl_seen = Arc::new(Mutex::new((false, false)));
    let poller = {
        let (done, ctl_seen, sock) = (done.clone(), ctl_seen.clone(), sock.clone());
        std::thread::spawn(move || {
            let dead = format!("v{KILLED} ");
            while !done.load(std::sync::atomic::Ordering::SeqCst) {
                if let Some(s) = ctl(&sock, "status").as_deref().and_then(parse_status) {
                    let lost = s
                        .vehicles
                        .iter()
                        .any(|v| format!("{} ", v.name) == dead && v.link == "Lost");
                    let mut seen = ctl_seen.lock().unwrap();
                    seen.0 |= lost;
                    // Formed while the dead one is shown lost: the re-formed team.
                    seen.1 |= lost && s.formed;
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        })
    };

    let seen = Arc::new(Mutex::new(Seen::default()));
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let report = rt.block_on(async {
        let fleet = Fleet::spawn(FleetConfig {
            vehicles: N,
            personality: Personality::Px4,
            listen_base: ports.listen,
            send_base: ports.send,
            ..FleetConfig::default()
        })
        .await
        .unwrap();
        let watch = KillWatch {
            fleet: &fleet,
            seen: seen.clone(),
            formed_since: None,
            reformed_since: None,
            deadline: Duration::from_secs(28),
        };
        let report = formationd::link::run(
            &config,
            RunOptions::default(),
            std::future::pending::<()>(),
            watch,
        )
        .await;
        let _ = fleet.shutdown().await;
        report
    });
    done.store(true, std::sync::atomic::Ordering::SeqCst);
    poller.join().unwrap();
    let report = report.unwrap();
    let seen = seen.lock().unwrap();
    let ctl_seen = *ctl_seen.lock().unwrap();
    eprintln!(
        "{seen:?}\nctl: {ctl_seen:?}\n{report:?}\ntest {:.1} s",
        t0.elapsed().as_secs_f64()
    );

    let killed_at = seen
        .killed_at
        .expect("the fleet never formed, so nothing was killed");
    let lost_at = seen
        .lost_at
        .expect("the dead vehicle's link was never marked lost");
    // link_timeout is 1.5 s: lost within it plus a few ticks.
    assert!(
        lost_at - killed_at < Duration::from_millis(2500),
        "{seen:?}"
    );
    assert_eq!(seen.dead_link, Some(LinkPhase::Lost), "{seen:?}");
    assert!(
        ctl_seen.0,
        "ctl status never showed v{KILLED} with link Lost"
    );
    let reformed = seen
        .reformed_at
        .expect("the live vehicles did not form again");
    assert_eq!(seen.reformed_team, N - 1);
    assert!(seen.reformed_in_band, "{seen:?}");
    assert!(
        ctl_seen.1,
        "ctl status never said formed: true with v{KILLED} lost"
    );
    let to_dead = seen.min_to_dead.unwrap();
    assert!(
        to_dead >= dr_avoid,
        "a live vehicle came {to_dead:.2} m from the dead one's last position (dr_avoid {dr_avoid})"
    );
    let pair = seen.min_pair_live.unwrap();
    assert!(pair >= dr_avoid, "live vehicles {pair:.2} m apart");
    eprintln!(
        "killed at {:.1} s, lost at {:.1} s, formed again at {:.1} s",
        killed_at.as_secs_f64(),
        lost_at.as_secs_f64(),
        reformed.as_secs_f64()
    );
    assert!(t0.elapsed() < Duration::from_secs(30));
}
