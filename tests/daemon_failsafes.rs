//! Handshake, freshness, link loss, peers and the moving centre (SPEC 3.1,
//! 3.3, 3.4, 1.7), proved in virtual time against the SITL vehicle models.
#![allow(clippy::unwrap_used)]

mod harness;

use std::time::Duration;

use formationd::config::{CentreMotion, WaypointStart};
use formationd::field::Vec3;
use formationd::peerwire::{self, PeerMessage};
use formationd::vehicle::{Engage, FlightMode, LinkPhase, Phase, Vehicle};
use formationd_sitl::{MavMessage, Personality};
use harness::{core, formation, sim, vehicle_config, Harness};

fn secs(s: u64) -> Duration {
    Duration::from_secs(s)
}

#[test]
fn nothing_is_sent_on_a_udpin_link_before_the_autopilot_heartbeat() {
    let mut v = Vehicle::new(formationd::vehicle::VehicleConfig {
        announce: false,
        ..vehicle_config(1, Engage::Auto)
    });
    v.start_auto(Duration::ZERO);
    for k in 0..100 {
        v.handle_tick(
            Duration::from_millis(50 * k),
            Some(Vec3::new(1.0, 0.0, 0.0)),
        );
    }
    assert!(v.poll_transmit().is_none());
    assert_eq!(v.link(), LinkPhase::AwaitHeartbeat);
    // The first autopilot heartbeat opens the link: our heartbeat and the
    // stream requests follow.
    let mut s = sim(Personality::Px4, 1);
    let now = Duration::from_secs(5);
    s.handle_tick(now);
    s.handle_tick(now + Duration::from_secs(1));
    while let Some((h, m)) = s.poll_transmit() {
        if matches!(m, MavMessage::HEARTBEAT(_)) {
            v.handle_message(now, &h, &m);
        }
    }
    assert_eq!(v.link(), LinkPhase::Handshake);
    v.handle_tick(now, None);
    let mut kinds = Vec::new();
    while let Some((h, m)) = v.poll_transmit() {
        assert_eq!(h.component_id, 191);
        kinds.push(m);
    }
    assert!(kinds.iter().any(|m| matches!(m, MavMessage::HEARTBEAT(hb) if hb.mavtype == mavlink::dialects::common::MavType::MAV_TYPE_ONBOARD_CONTROLLER)));
    assert!(kinds.iter().any(|m| matches!(m, MavMessage::COMMAND_LONG(c) if c.command == mavlink::dialects::common::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL && c.param1 == 32.0 && c.param2 == 50_000.0)));
}

#[test]
fn a_system_id_mismatch_is_refused_and_nothing_is_commanded() {
    let mut h = Harness::new(1, Personality::Px4, Engage::Auto);
    // The vehicle on the link is system 7, the configuration says 1.
    h.sims[0] = sim(Personality::Px4, 7);
    h.keep_log = true;
    h.daemon.start_auto(Duration::ZERO);
    h.run_for(secs(10));
    let v = &h.daemon.vehicles()[0];
    assert_eq!(v.link(), LinkPhase::Mismatch(7));
    assert!(!h.sims[0].armed());
    // Only the announcement heartbeats before the mismatch was found.
    assert!(h
        .from_daemon
        .iter()
        .all(|(_, _, m)| matches!(m, MavMessage::HEARTBEAT(_))));
    assert_eq!(v.counters().setpoints, 0);
}

#[test]
fn stale_position_gives_zero_then_hold_and_fresh_data_resumes_only_the_stream() {
    let mut h = Harness::new(1, Personality::Px4, Engage::Auto);
    h.keep_log = true;
    h.daemon.start_auto(Duration::ZERO);
    assert!(h.run_until(secs(40), |h| h.all_engaged()));
    // Positions stop arriving; heartbeats go on.
    h.filter =
        Box::new(|_, to_daemon, m| !(to_daemon && matches!(m, MavMessage::LOCAL_POSITION_NED(_))));
    let mark = h.from_daemon.len();
    h.run_for(Duration::from_millis(1500));
    // Zero velocity after position_timeout, before hold_after.
    let sps: Vec<_> = h.from_daemon[mark..]
        .iter()
        .filter_map(|(_, t, m)| match m {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => Some((*t, sp.vx, sp.vy, sp.vz)),
            _ => None,
        })
        .collect();
    let t_stale = h.now - Duration::from_millis(1500) + Duration::from_millis(600);
    assert!(
        sps.iter()
            .filter(|s| s.0 > t_stale)
            .all(|s| (s.1, s.2, s.3) == (0.0, 0.0, 0.0)),
        "{sps:?}"
    );
    assert_eq!(h.daemon.vehicles()[0].phase(), &Phase::Field);
    // After hold_after (2 s) the daemon commands hold.
    assert!(h.run_until(secs(2), |h| h.daemon.vehicles()[0].phase()
        == &Phase::Holding));
    assert!(h.run_until(secs(2), |h| h.daemon.vehicles()[0].mode()
        == Some(FlightMode::Hold)));
    // Data returns: setpoints flow again, the mode stays hold.
    h.filter = Box::new(|_, _, _| true);
    let before = h.daemon.vehicles()[0].counters().setpoints;
    h.run_for(secs(5));
    assert!(h.daemon.vehicles()[0].counters().setpoints > before + 80);
    assert_eq!(h.daemon.vehicles()[0].mode(), Some(FlightMode::Hold));
    assert_eq!(h.daemon.vehicles()[0].phase(), &Phase::Holding);
}

#[test]
fn link_loss_makes_an_obstacle_then_the_link_is_handshaken_again() {
    let mut h = Harness::new(3, Personality::Px4, Engage::Auto);
    h.keep_log = true;
    h.daemon.start_auto(Duration::ZERO);
    assert!(h.run_until(secs(60), |h| h.all_engaged()));
    let last = h.daemon.vehicles()[1].last_fleet_position().unwrap().1;
    h.cut[1] = true;
    assert!(h.run_until(secs(3), |h| h.daemon.vehicles()[1].link()
        == LinkPhase::Lost));
    let sent_before = h.daemon.vehicles()[1].counters().setpoints;
    h.run_for(secs(3));
    // No setpoints while lost.
    assert_eq!(h.daemon.vehicles()[1].counters().setpoints, sent_before);
    // The others keep clear of its last position, with the collision
    // radius of an obstacle (dr_avoid at least).
    for k in [0usize, 2] {
        let p = h.daemon.vehicles()[k].fleet_position(h.now).unwrap();
        assert!(
            (p - last).norm() >= formation().dr_avoid,
            "vehicle {k} at {p:?}, obstacle at {last:?}"
        );
    }
    // It comes back: heartbeat first, then streams requested again, then Up.
    h.cut[1] = false;
    let mark = h.from_daemon.len();
    assert!(h.run_until(secs(5), |h| h.daemon.vehicles()[1].link() == LinkPhase::Up));
    let again: Vec<_> = h.from_daemon[mark..]
        .iter()
        .filter(|(i, _, _)| *i == 1)
        .collect();
    assert!(again.iter().any(|(_, _, m)| matches!(m, MavMessage::COMMAND_LONG(c) if c.command == mavlink::dialects::common::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL)));
    assert!(again.iter().any(|(_, _, m)| matches!(m, MavMessage::COMMAND_LONG(c) if c.command == mavlink::dialects::common::MavCmd::MAV_CMD_REQUEST_MESSAGE)));
}

#[test]
fn a_silent_peer_becomes_an_obstacle_then_is_forgotten() {
    let mut h = Harness::new(1, Personality::Px4, Engage::Auto);
    h.daemon.start_auto(Duration::ZERO);
    assert!(h.run_until(secs(40), |h| h.all_engaged()));
    let own = h.daemon.vehicles()[0].fleet_position(h.now).unwrap();
    // A peer (system 9) 10 m away, heard for 2 s.
    let peer = own + Vec3::new(10.0, 0.0, 0.0);
    for k in 0..40u32 {
        h.run_for(Duration::from_millis(50));
        let bytes = peerwire::encode(
            &PeerMessage {
                sysid: 9,
                time_boot_ms: 1000 + 50 * k,
                pos: peer,
                vel: Vec3::zeros(),
            },
            k as u8,
            None,
            Duration::from_secs(1_800_000_000),
        )
        .unwrap();
        let now = h.now;
        h.daemon
            .handle_peer_datagram(now, Duration::from_secs(1_800_000_000) + now, &bytes);
    }
    let snap = h.daemon.peers().clone().snapshot(h.now);
    assert_eq!(snap.active.len(), 1);
    // Silent for more than peer_timeout: an obstacle, not a team member.
    h.run_for(Duration::from_millis(1500));
    let snap = h.daemon.peers().clone().snapshot(h.now);
    assert!(snap.active.is_empty());
    assert_eq!(snap.obstacles.len(), 1);
    assert!(snap.obstacles[0].radius >= formation().dr_avoid);
    // After peer_forget (30 s), gone.
    h.run_for(secs(30));
    let snap = h.daemon.peers().clone().snapshot(h.now);
    assert!(snap.active.is_empty() && snap.obstacles.is_empty());
}

fn moving(feedforward: bool) -> (Harness, Vec3) {
    let start = Vec3::new(0.0, 7.5, -30.0);
    let centre = CentreMotion::Waypoints {
        points: vec![
            start,
            start + Vec3::new(60.0, 0.0, 0.0),
            start + Vec3::new(60.0, 40.0, 0.0),
        ],
        speed: 1.0,
        looped: false,
        start: WaypointStart::WhenFormed,
    };
    let h = Harness::with(
        4,
        Personality::Px4,
        Engage::Auto,
        core(formation(), centre, feedforward),
    );
    (h, start)
}

/// Run the moving-centre case; the largest excursion from the band while the
/// centre moves (weighted-distance metres).
fn moving_lag(feedforward: bool) -> f64 {
    let (mut h, _) = moving(feedforward);
    h.daemon.start_auto(Duration::ZERO);
    assert!(
        h.run_until(secs(90), |h| h.daemon.formed_at().is_some()),
        "never formed"
    );
    let f = formation();
    let mut worst = 0.0f64;
    // 100 s of path at 1 m/s.
    for _ in 0..(110_000 / 50) {
        h.run_for(Duration::from_millis(50));
        let (c, _) = h.daemon.centre(h.now, Duration::ZERO);
        worst = worst.max(h.max_excursion(&f, c));
    }
    let (c, v) = h.daemon.centre(h.now, Duration::ZERO);
    assert_eq!(
        v,
        Vec3::zeros(),
        "the centre should have stopped at the end"
    );
    assert!((c - Vec3::new(60.0, 47.5, -30.0)).norm() < 1e-9);
    worst
}

#[test]
fn waypoint_centre_with_feedforward_stays_within_half_a_metre_of_the_band() {
    // Bound asserted: 0.5 m (a quarter of the 2 m half-width), with the
    // SITL's first-order lag and 1 m/s centre speed. Without feedforward the
    // lag is reported (see the next test).
    let lag_on = moving_lag(true);
    println!("waypoint centre at 1 m/s: largest excursion {lag_on:.3} m with feedforward");
    assert!(lag_on <= 0.5, "{lag_on}");
}

#[test]
fn waypoint_centre_without_feedforward_lags() {
    let lag_off = moving_lag(false);
    println!("waypoint centre at 1 m/s: largest excursion {lag_off:.3} m without feedforward");
    assert!(lag_off > 0.5, "{lag_off}");
}

#[test]
fn dry_run_computes_but_sends_no_setpoint_and_changes_no_mode() {
    let mut h = Harness::new(2, Personality::Px4, Engage::Auto);
    for i in 0..2 {
        let cfg = formationd::vehicle::VehicleConfig {
            dry_run: true,
            ..vehicle_config(i as u8 + 1, Engage::Auto)
        };
        *h.daemon.vehicle_mut(i).unwrap() = Vehicle::new(cfg);
    }
    h.keep_log = true;
    h.daemon.start_auto(Duration::ZERO);
    h.run_for(secs(20));
    // It reads: positions arrive (interval requests and heartbeats are sent).
    assert!(h
        .daemon
        .vehicles()
        .iter()
        .all(|v| v.link() == LinkPhase::Up));
    assert!(h
        .daemon
        .vehicles()
        .iter()
        .all(|v| v.counters().setpoints > 0));
    // It computed setpoints, but none went out, nor any mode or arm command.
    for (_, _, m) in &h.from_daemon {
        match m {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(_) => {
                panic!("a setpoint was sent in a dry run")
            }
            MavMessage::COMMAND_LONG(c) => assert!(
                !matches!(
                    c.command,
                    mavlink::dialects::common::MavCmd::MAV_CMD_DO_SET_MODE
                        | mavlink::dialects::common::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
                        | mavlink::dialects::common::MavCmd::MAV_CMD_NAV_TAKEOFF
                ),
                "{c:?}"
            ),
            _ => {}
        }
    }
    assert!(h.sims.iter().all(|s| !s.armed() && s.landed()));
}

#[test]
fn shutdown_holds_engaged_vehicles_but_not_released_ones() {
    let mut h = Harness::new(2, Personality::ArduPilot, Engage::Auto);
    h.daemon.start_auto(Duration::ZERO);
    assert!(h.run_until(secs(60), |h| h.all_engaged()));
    // Vehicle 2 is taken over by its pilot (LOITER).
    harness::pilot_command(
        &mut h,
        1,
        mavlink::dialects::common::MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert!(h.run_until(secs(5), |h| h.daemon.vehicles()[1].released()));
    let now = h.now;
    assert_eq!(h.daemon.begin_shutdown(now), 1);
    assert!(h.run_until(secs(3), |h| h.daemon.shutdown_settled()));
    h.run_for(secs(2));
    assert_eq!(h.daemon.vehicles()[0].mode(), Some(FlightMode::Hold));
    assert_eq!(h.sims[0].mode().name(Personality::ArduPilot), "BRAKE");
    // The released vehicle keeps the pilot's mode.
    assert_eq!(h.sims[1].mode().name(Personality::ArduPilot), "LOITER");
}

#[test]
fn a_stray_heartbeat_from_another_system_does_not_lock_the_vehicle_out() {
    let mut h = Harness::new(1, Personality::Px4, Engage::Auto);
    // First the link carries system 7 (a stray), then the configured one.
    let mut stray = sim(Personality::Px4, 7);
    let now = h.now;
    stray.handle_tick(now);
    stray.handle_tick(now + secs(1));
    while let Some((hh, m)) = stray.poll_transmit() {
        if matches!(m, MavMessage::HEARTBEAT(_)) {
            h.daemon.handle_vehicle_message(now, 0, &hh, &m);
        }
    }
    assert_eq!(h.daemon.vehicles()[0].link(), LinkPhase::Mismatch(7));
    h.daemon.start_auto(Duration::ZERO);
    assert!(h.run_until(secs(40), |h| h.all_engaged()));
}

#[test]
fn a_followed_target_moves_the_centre_with_its_global_position() {
    use formationd::field::Vec3;
    let offset = Vec3::new(0.0, 0.0, -25.0);
    let centre = CentreMotion::Follow { sysid: 9, offset };
    let mut h = Harness::with(
        1,
        Personality::Px4,
        Engage::Auto,
        core(formation(), centre, true),
    );
    // The target: another simulated vehicle, 40 m north of the reference,
    // flying north at 2 m/s; its GLOBAL_POSITION_INT reaches the daemon on
    // vehicle 1's link.
    let target_cfg = formationd_sitl::VehicleConfig::new(
        Personality::Px4,
        9,
        formationd_sitl::GeoPoint {
            lat_deg: harness::REFERENCE.0,
            lon_deg: harness::REFERENCE.1,
            alt_m: harness::REFERENCE.2,
        },
        (40.0, 0.0),
    );
    let mut target = formationd_sitl::SimVehicle::new(target_cfg);
    let mut t = Duration::ZERO;
    let mut last = None;
    for _ in 0..60 {
        t += Duration::from_millis(100);
        target.handle_tick(t);
        while let Some((hh, m)) = target.poll_transmit() {
            if let MavMessage::GLOBAL_POSITION_INT(g) = &m {
                let mut g = g.clone();
                g.vx = 200; // 2 m/s north, in cm/s
                last = Some(g.clone());
                h.daemon
                    .handle_vehicle_message(t, 0, &hh, &MavMessage::GLOBAL_POSITION_INT(g));
            }
        }
    }
    assert!(last.is_some(), "the target sent no GLOBAL_POSITION_INT");
    let (c, c_dot) = h.daemon.centre(t, Duration::ZERO);
    // The target stands 40 m north of the fleet origin on the ground.
    assert!(
        (c - (Vec3::new(40.0, 0.0, 0.0) + offset)).norm() < 0.05,
        "{c:?}"
    );
    assert!(
        (c_dot - Vec3::new(2.0, 0.0, 0.0)).norm() < 1e-9,
        "{c_dot:?}"
    );
}
