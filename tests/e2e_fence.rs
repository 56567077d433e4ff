//! The geofence over real loopback UDP (SPEC 7): the bundled SITL fleet and
//! the daemon in this process, the fence read from TOML.
//!
//! The demo's sphere (radius 20 m, band out to 22 m) sits inside a
//! cylinder fence of radius 14 m: the band crosses the fence, the field
//! pushes the vehicles outward, and the safety layer keeps them inside:
//! the largest distance beyond the fence, over the whole run, is at most
//! the soft margin. One more vehicle is configured with an offset 40 m
//! north of where it really is, so the daemon sees it far beyond the hard
//! margin: once it is flying the field it gets the breach action (hold)
//! and stays held.
#![allow(clippy::unwrap_used)]

mod common_e2e;

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common_e2e::*;
use formationd::config::{Config, FleetOrigin};
use formationd::daemon::Daemon;
use formationd::field::Vec3;
use formationd::link::{RunOptions, Watch};
use formationd::vehicle::{FlightMode, Phase};
use formationd_sitl::{Fleet, FleetConfig, Personality};

/// Vehicles in the fenced formation; one more is the displaced one.
const N: usize = 4;
const FENCE: &str = r#"
[fence]
kind = "cylinder"
centre = { n = 0.0, e = 7.5 }
radius = 14.0
soft_margin = 1.0
hard_margin = 5.0
"#;

#[derive(Debug, Default)]
struct Seen {
    /// Largest distance beyond the fence of a vehicle flying the field, m.
    max_outside: f64,
    /// Field ticks measured.
    samples: u64,
    /// Largest distance from the fence centre reached, m (the band pulls).
    max_radius: f64,
    /// Daemon time the displaced vehicle was first seen holding.
    held_at: Option<Duration>,
    /// It left the holding phase after that.
    left_hold: bool,
    /// Its mode at the end.
    displaced_mode: Option<FlightMode>,
    breaches: u64,
    engaged_since: Option<Duration>,
}

struct FenceWatch {
    fence: formationd::safety::Fence,
    seen: Arc<Mutex<Seen>>,
    deadline: Duration,
}

impl Watch for FenceWatch {
    fn tick(&mut self, now: Duration, daemon: &Daemon) -> bool {
        let mut seen = self.seen.lock().unwrap();
        let vs = daemon.vehicles();
        for v in &vs[..N] {
            if v.engaged() {
                if let Some(p) = v.fleet_position(now) {
                    seen.max_outside = seen.max_outside.max(-self.fence.signed_distance(&p));
                    seen.max_radius = seen
                        .max_radius
                        .max((Vec3::new(p.x, p.y, 0.0) - Vec3::new(0.0, 7.5, 0.0)).norm());
                    seen.samples += 1;
                }
            }
        }
        if vs[..N].iter().all(|v| v.engaged()) {
            seen.engaged_since.get_or_insert(now);
        }
        let d = &vs[N];
        match (seen.held_at, d.phase()) {
            (None, Phase::Holding) => seen.held_at = Some(now),
            (Some(_), Phase::Holding) => {}
            (Some(_), _) => seen.left_hold = true,
            (None, _) => {}
        }
        seen.displaced_mode = d.mode();
        seen.breaches = daemon.stats().breaches;
        let flown = seen
            .engaged_since
            .is_some_and(|t| now - t >= Duration::from_secs(10));
        let held = seen
            .held_at
            .is_some_and(|t| now - t >= Duration::from_secs(5));
        now >= self.deadline || (flown && held)
    }
}

#[test]
fn the_fence_holds_a_band_that_crosses_it_and_a_breach_is_held() {
    let _serial = serial();
    let t0 = Instant::now();
    let (lat, lon, alt) = SITL_REFERENCE;
    let origin = FleetOrigin { lat, lon, alt };
    let (listen, send) = formationd::demo::free_bases(N + 1).unwrap();
    let mut config = formationd::demo::demo_config(N + 1, listen, send, origin).unwrap();
    // The fence and the centre over the middle of the first N vehicles,
    // through the configuration parser.
    let text = formationd::demo::DEMO_CONFIG.replace(
        "position = { n = 0.0, e = 17.5, alt = 30.0 }",
        "position = { n = 0.0, e = 7.5, alt = 30.0 }",
    ) + FENCE;
    let fenced = Config::parse(&text, Path::new("e2e_fence.toml")).unwrap();
    let fence = fenced.fence.clone().unwrap();
    config.fence = fenced.fence;
    config.centre = fenced.centre;
    // The displaced vehicle: its configured offset puts it 40 m north of
    // where it stands (the SITL spawns vehicle k at e = 5 (k - 1)).
    config.flight.as_mut().unwrap().vehicles[N].offset = Some(Vec3::new(40.0, 5.0 * N as f64, 0.0));

    let seen = Arc::new(Mutex::new(Seen::default()));
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let report = rt.block_on(async {
        let fleet = Fleet::spawn(FleetConfig {
            vehicles: N + 1,
            personality: Personality::Px4,
            listen_base: listen,
            send_base: send,
            ..FleetConfig::default()
        })
        .await
        .unwrap();
        let watch = FenceWatch {
            fence: fence.clone(),
            seen: seen.clone(),
            deadline: Duration::from_secs(26),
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
    let report = report.unwrap();
    let seen = seen.lock().unwrap();
    eprintln!(
        "{seen:?}\n{report:?}\ntest {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    println!(
        "largest distance beyond the fence: {:.3} m (soft margin {} m) over {} samples; farthest from the fence centre {:.2} m (radius 14 m)",
        seen.max_outside,
        fence.margins().soft,
        seen.samples,
        seen.max_radius
    );
    let engaged = seen
        .engaged_since
        .expect("the fenced vehicles never all engaged");
    assert!(seen.samples > 200, "{seen:?}");
    // The band pulled them out to the wall: the fence, not the field, held them.
    assert!(seen.max_radius > 13.0, "{seen:?}");
    assert!(
        seen.max_outside <= fence.margins().soft,
        "{:.3} m beyond the fence",
        seen.max_outside
    );
    let held = seen.held_at.expect("the displaced vehicle was never held");
    assert!(!seen.left_hold, "{seen:?}");
    assert_eq!(seen.displaced_mode, Some(FlightMode::Hold), "{seen:?}");
    assert_eq!(seen.breaches, 1, "{seen:?}");
    eprintln!(
        "fenced vehicles engaged at {:.1} s, displaced one held at {:.1} s",
        engaged.as_secs_f64(),
        held.as_secs_f64()
    );
    assert!(t0.elapsed() < Duration::from_secs(30));
}
