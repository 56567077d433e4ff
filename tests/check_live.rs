//! `formationd check --live` against the bundled SITL fleet over loopback:
//! it reports each vehicle and its failsafe parameters and commands nothing.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use formationd::config::Config;
use formationd_sitl::{Fleet, FleetConfig, Personality};

fn probe(personality: Personality) -> (String, bool) {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let (listen, send) = formationd::demo::free_bases(2).unwrap();
        let fleet = Fleet::spawn(FleetConfig {
            vehicles: 2,
            personality,
            listen_base: listen,
            send_base: send,
            ..FleetConfig::default()
        })
        .await
        .unwrap();
        let text = format!(
            "[formation]\nr_star = 20\ndr_in = 2\ndr_out = 2\ndr_avoid = 3\nr_spacing = \"auto\"\nv_max = 5\n\
             [daemon]\nengage = \"auto\"\n\
             [fleet_origin]\nlat = 47.397742\nlon = 8.545594\nalt = 488\n\
             [[vehicle]]\nsysid = 1\nconnection = \"udpout:127.0.0.1:{listen}\"\nlocal_port = {send}\n\
             [[vehicle]]\nsysid = 3\nconnection = \"udpout:127.0.0.1:{}\"\nlocal_port = {}\n",
            listen + 1,
            send + 1
        );
        let config = Config::parse(&text, Path::new("live.toml")).unwrap();
        let out = formationd::live::probe(&config).await.unwrap();
        let s1 = fleet.snapshot(1).await.unwrap();
        let s2 = fleet.snapshot(2).await.unwrap();
        let untouched = !s1.armed && !s2.armed && s1.mode == s2.mode;
        let _ = fleet.shutdown().await;
        (out, untouched)
    })
}

#[test]
fn check_live_reports_px4_vehicles_and_their_offboard_loss_failsafe() {
    let (out, untouched) = probe(Personality::Px4);
    assert!(
        out.contains(
            "v1 (configured system 1):\n  PX4 system 1 component 1, mode AUTO.LOITER, disarmed"
        ),
        "{out}"
    );
    assert!(
        out.contains("GPS origin: lat 47.3977420 lon 8.5455940"),
        "{out}"
    );
    assert!(out.contains("COM_OF_LOSS_T = 1"), "{out}");
    assert!(out.contains("COM_OBL_RC_ACT = 0"), "{out}");
    // What the vehicle does when the daemon dies, in words, with a warning:
    // Position mode (0) needs a pilot on RC.
    assert!(out.contains("if the daemon dies: after 1.0 s, "), "{out}");
    assert!(out.contains("warning: "), "{out}");
    // The second entry says system 3 but the vehicle is system 2.
    assert!(
        out.contains("PX4 system 2 component 1 (MISMATCH with the configuration)"),
        "{out}"
    );
    assert!(untouched, "check --live must command nothing");
}

#[test]
fn check_live_reports_ardupilot_guided_timeout() {
    let (out, untouched) = probe(Personality::ArduPilot);
    assert!(out.contains("ArduPilot system 1 component 1"), "{out}");
    assert!(out.contains("GUID_TIMEOUT = 3"), "{out}");
    assert!(out.contains("if the daemon dies: after 3.0 s, "), "{out}");
    assert!(untouched);
}
