//! The safety layer as the daemon wires it (SPEC 7, 3.2), in virtual time
//! against the SITL vehicle models: the acceleration limit between
//! setpoints, the minimum altitude, the battery health gate, the breach
//! action (held until resume), the start-up failsafe parameter reads, and
//! peers that must not reach the field.
#![allow(clippy::unwrap_used)]

mod harness;

use std::collections::BTreeSet;
use std::time::Duration;

use formationd::config::CentreMotion;
use formationd::daemon::{CoreConfig, CoreSafety};
use formationd::field::Vec3;
use formationd::peerwire::{self, PeerMessage, PeerPolicy, Signer};
use formationd::safety::{BreachAction, Fence, FenceShape, HealthProblem, Limits, Margins};
use formationd::vehicle::{AutoStep, Engage, Operator, Phase, VehicleSafety};
use formationd_sitl::{MavMessage, Mode, Personality};
use harness::{core, formation, Harness, REFERENCE, TICK};

fn secs(s: u64) -> Duration {
    Duration::from_secs(s)
}

fn demo_core(n: usize) -> CoreConfig {
    let centre = CentreMotion::Static(Vec3::new(0.0, 2.5 * (n as f64 - 1.0), -30.0));
    core(formation(), centre, false)
}

fn with_limits(mut c: CoreConfig, limits: Limits) -> CoreConfig {
    c.safety.limits = limits;
    c
}

fn harness(n: usize, core: CoreConfig, safety: VehicleSafety) -> Harness {
    Harness::with_safety(
        n,
        Personality::Px4,
        Engage::Auto,
        core,
        safety,
        PeerPolicy::default(),
        None,
    )
}

/// The setpoints sent to each vehicle while it flies the field, in order.
fn field_setpoints(h: &mut Harness, seconds: u64) -> Vec<Vec<Vec3>> {
    let n = h.sims.len();
    let mut out = vec![Vec::new(); n];
    let mut seen: Vec<u64> = h
        .daemon
        .vehicles()
        .iter()
        .map(|v| v.counters().setpoints)
        .collect();
    let end = h.now + secs(seconds);
    h.run_until(secs(seconds + 1), |h| {
        for (i, v) in h.daemon.vehicles().iter().enumerate() {
            if v.counters().setpoints != seen[i] {
                seen[i] = v.counters().setpoints;
                assert_eq!(v.phase(), &Phase::Field, "vehicle {i} left the field");
                out[i].push(v.last_setpoint().unwrap());
            }
        }
        h.now >= end
    });
    out
}

fn largest_step(sps: &[Vec<Vec3>]) -> f64 {
    sps.iter()
        .flat_map(|s| s.windows(2).map(|w| (w[1] - w[0]).norm()))
        .fold(0.0, f64::max)
}

#[test]
fn consecutive_setpoints_change_by_at_most_a_max_dt() {
    let a_max = 1.0;
    let limits = |a_max| Limits {
        v_max_h: 5.0,
        v_max_up: 5.0,
        v_max_down: 5.0,
        a_max,
        min_alt: None,
        dt_max: 0.5,
    };
    let mut h = harness(
        4,
        with_limits(demo_core(4), limits(a_max)),
        VehicleSafety::default(),
    );
    h.daemon.start_auto(Duration::ZERO);
    assert!(h.run_until(secs(60), |h| h.all_engaged()));
    let sps = field_setpoints(&mut h, 20);
    assert!(
        sps.iter().all(|s| s.len() > 350),
        "{:?}",
        sps.iter().map(Vec::len).collect::<Vec<_>>()
    );
    let step = largest_step(&sps);
    let bound = a_max * TICK.as_secs_f64();
    println!("largest setpoint change per tick: {step:.4} m/s (bound {bound:.4})");
    assert!(step <= bound + 1e-9, "{step} > {bound}");
    // The same flight with a lax limit changes faster: the limit is what
    // held the steps above.
    let mut lax = harness(
        4,
        with_limits(demo_core(4), limits(100.0)),
        VehicleSafety::default(),
    );
    lax.daemon.start_auto(Duration::ZERO);
    assert!(lax.run_until(secs(60), |h| h.all_engaged()));
    let step_lax = largest_step(&field_setpoints(&mut lax, 20));
    assert!(step_lax > 2.0 * bound, "{step_lax}");
}

/// Runs the low formation and returns (setpoints checked below `min_alt`,
/// how many of them descended, lowest altitude of an engaged vehicle).
fn low_formation(min_alt: Option<f64>, floor: f64) -> (usize, usize, f64) {
    // The sphere reaches below the ground: the field sends the vehicles
    // that took off inside it downwards.
    let centre = CentreMotion::Static(Vec3::new(0.0, 5.0, -10.0));
    let limits = Limits {
        min_alt,
        ..CoreSafety::for_formation(&formation()).limits
    };
    let mut h = harness(
        3,
        with_limits(core(formation(), centre, false), limits),
        VehicleSafety::default(),
    );
    h.daemon.start_auto(Duration::ZERO);
    assert!(h.run_until(secs(60), |h| h.all_engaged()));
    let mut seen: Vec<u64> = h
        .daemon
        .vehicles()
        .iter()
        .map(|v| v.counters().setpoints)
        .collect();
    let (mut below, mut descending, mut lowest) = (0, 0, f64::INFINITY);
    let end = h.now + secs(30);
    h.run_until(secs(31), |h| {
        for (i, v) in h.daemon.vehicles().iter().enumerate() {
            if v.counters().setpoints == seen[i] {
                continue;
            }
            seen[i] = v.counters().setpoints;
            // The daemon ticked in this step, after this step's messages:
            // this is the position that setpoint was computed from.
            let Some(p) = v.fleet_position(h.now) else {
                continue;
            };
            if v.phase() == &Phase::Field {
                lowest = lowest.min(-p.z);
            }
            if -p.z < floor && v.phase() == &Phase::Field {
                below += 1;
                if v.last_setpoint().unwrap().z > 0.0 {
                    descending += 1;
                }
            }
        }
        h.now >= end
    });
    (below, descending, lowest)
}

#[test]
fn no_descending_setpoint_below_the_minimum_altitude() {
    let min_alt = 8.0;
    let (below, descending, lowest) = low_formation(Some(min_alt), min_alt);
    println!("{below} setpoints below min_alt {min_alt} m, {descending} descending; lowest {lowest:.2} m");
    assert!(below > 100, "the scenario must fly below min_alt: {below}");
    assert_eq!(descending, 0);
    // Without the minimum the same field does descend there.
    let (below_free, descending_free, lowest_free) = low_formation(None, min_alt);
    assert!(
        below_free > 0 && descending_free > 0,
        "{below_free} {descending_free}"
    );
    assert!(lowest_free < lowest, "{lowest_free} vs {lowest}");
}

#[test]
fn a_low_battery_keeps_the_vehicle_on_the_ground_with_the_reason() {
    let safety = VehicleSafety {
        battery_min: Some(30),
        ..VehicleSafety::default()
    };
    let mut h = harness(2, demo_core(2), safety);
    // Vehicle 0 reports 12 %, vehicle 1 the SITL's 100 %.
    h.filter = Box::new(|i, to_daemon, m| {
        if let (0, true, MavMessage::SYS_STATUS(s)) = (i, to_daemon, m) {
            s.battery_remaining = 12;
        }
        true
    });
    h.daemon.start_auto(Duration::ZERO);
    assert!(h.run_until(secs(40), |h| h.daemon.vehicles()[1].engaged()));
    h.run_for(secs(10));
    let low = &h.daemon.vehicles()[0];
    assert_eq!(low.phase(), &Phase::Auto(AutoStep::WaitHealthy));
    assert!(!h.sims[0].armed() && h.sims[0].landed());
    assert_eq!(
        low.health_problems(),
        Some(
            &[HealthProblem::BatteryLow {
                remaining: 12,
                min: 30
            }][..]
        )
    );
    assert!(h.daemon.vehicles()[1].engaged());
    assert_eq!(h.daemon.vehicles()[1].health_problems(), Some(&[][..]));
    // A charged battery (the filter gone) lets it engage.
    h.filter = Box::new(|_, _, _| true);
    assert!(h.run_until(secs(40), |h| h.daemon.vehicles()[0].engaged()));
}

fn fenced_core(n: usize, radius: f64) -> CoreConfig {
    let mut c = demo_core(n);
    c.safety.fence = Some(
        Fence::new(
            FenceShape::Cylinder {
                n: 0.0,
                e: 2.5 * (n as f64 - 1.0),
                radius,
            },
            f64::NEG_INFINITY,
            f64::INFINITY,
            Margins::default(),
        )
        .unwrap(),
    );
    c
}

/// A SITL vehicle spawned `north` metres north of the line.
fn displaced_sim(sysid: u8, north: f64) -> formationd_sitl::SimVehicle {
    let r = formationd_sitl::GeoPoint {
        lat_deg: REFERENCE.0,
        lon_deg: REFERENCE.1,
        alt_m: REFERENCE.2,
    };
    let cfg = formationd_sitl::VehicleConfig::new(
        Personality::Px4,
        sysid,
        r,
        (north, 5.0 * (sysid as f64 - 1.0)),
    );
    formationd_sitl::SimVehicle::new(cfg)
}

#[test]
fn a_vehicle_beyond_the_hard_margin_is_held_until_resume() {
    for (action, mode) in [
        (BreachAction::Hold, Mode::Hold),
        (BreachAction::Land, Mode::Land),
        (BreachAction::Rtl, Mode::Return),
    ] {
        let safety = VehicleSafety {
            breach_action: action,
            ..VehicleSafety::default()
        };
        // Fence radius 30 m around the centre; vehicle 2 starts 40 m north,
        // 10 m outside (hard margin 5 m).
        let mut h = harness(2, fenced_core(2, 30.0), safety);
        h.sims[1] = displaced_sim(2, 40.0);
        h.daemon.start_auto(Duration::ZERO);
        assert!(h.run_until(secs(40), |h| h.daemon.vehicles()[0].engaged()));
        let expected = match action {
            BreachAction::Hold => Phase::Holding,
            BreachAction::Land => Phase::Landing,
            BreachAction::Rtl => Phase::Returning,
        };
        assert!(
            h.run_until(secs(20), |h| h.daemon.vehicles()[1].phase() == &expected),
            "{action:?}: {:?}",
            h.daemon.vehicles()[1].phase()
        );
        assert!(
            h.run_until(secs(3), |h| h.sims[1].mode() == mode),
            "{action:?}"
        );
        assert_eq!(h.daemon.stats().breaches, 1);
        assert_eq!(h.daemon.vehicles()[1].counters().breaches, 1);
        // It stays there; the other one flies on.
        h.run_for(secs(15));
        assert_eq!(h.daemon.vehicles()[1].phase(), &expected, "{action:?}");
        assert_eq!(h.sims[1].mode(), mode, "{action:?}");
        assert!(h.daemon.vehicles()[0].engaged());
        assert_eq!(h.daemon.stats().breaches, 1, "edge-triggered");
        if action != BreachAction::Hold {
            continue;
        }
        // An operator resume re-engages it, and the way back brings it
        // within the margins without a second breach action.
        h.daemon.operator(h.now, Some(1), Operator::Resume);
        assert!(h.run_until(secs(5), |h| h.daemon.vehicles()[1].engaged()));
        let fence = h.daemon.vehicles()[1].fleet_position(h.now).unwrap();
        assert!(fence.x > 30.0, "still outside when resumed: {fence:?}");
        assert!(h.run_until(secs(60), |h| {
            h.daemon.vehicles()[1]
                .fleet_position(h.now)
                .is_some_and(|p| (p - Vec3::new(0.0, 2.5, p.z)).norm() < 31.0)
        }));
        assert!(h.daemon.vehicles()[1].engaged());
        assert_eq!(h.daemon.stats().breaches, 1);
    }
}

#[test]
fn the_failsafe_parameters_are_read_and_assessed_at_start_up() {
    for personality in [Personality::Px4, Personality::ArduPilot] {
        let mut h = Harness::with_safety(
            1,
            personality,
            Engage::Manual,
            demo_core(1),
            VehicleSafety {
                v_max: 5.0,
                ..VehicleSafety::default()
            },
            PeerPolicy::default(),
            None,
        );
        h.keep_log = true;
        assert!(h.run_until(secs(10), |h| h.daemon.vehicles()[0].failsafe().is_some()));
        let r = h.daemon.vehicles()[0].failsafe().unwrap().clone();
        let names: BTreeSet<String> = h
            .from_daemon
            .iter()
            .filter_map(|(_, _, m)| match m {
                MavMessage::PARAM_REQUEST_READ(p) => Some(
                    p.param_id
                        .to_str()
                        .unwrap()
                        .trim_end_matches('\0')
                        .to_string(),
                ),
                _ => None,
            })
            .collect();
        match personality {
            Personality::Px4 => {
                assert_eq!(
                    names,
                    BTreeSet::from(["COM_OBL_RC_ACT".into(), "COM_OF_LOSS_T".into()])
                );
                // The SITL's defaults: 1 s, then Position mode (no action).
                assert_eq!(r.after_s, Some(1.0));
                assert!(r.no_action, "{r:?}");
                assert!(
                    r.warnings.iter().any(|w| w.contains("COM_OBL_RC_ACT = 0")),
                    "{r:?}"
                );
                assert_eq!(r.drift_m, Some(5.0));
            }
            Personality::ArduPilot => {
                assert_eq!(names, BTreeSet::from(["GUID_TIMEOUT".into()]));
                assert_eq!(r.after_s, Some(3.0));
                assert!(!r.warnings.is_empty(), "{r:?}");
            }
        }
        // Once answered, no more requests.
        let asked = names.len();
        let count = |h: &Harness| {
            h.from_daemon
                .iter()
                .filter(|(_, _, m)| matches!(m, MavMessage::PARAM_REQUEST_READ(_)))
                .count()
        };
        let before = count(&h);
        h.run_for(secs(5));
        assert_eq!(count(&h), before);
        assert!(before >= asked);
    }
}

#[test]
fn unanswered_failsafe_parameters_are_asked_a_bounded_number_of_times() {
    let mut h = Harness::new(1, Personality::Px4, Engage::Manual);
    h.keep_log = true;
    h.filter = Box::new(|_, to_daemon, m| !(to_daemon && matches!(m, MavMessage::PARAM_VALUE(_))));
    assert!(h.run_until(secs(20), |h| h.daemon.vehicles()[0].failsafe().is_some()));
    let r = h.daemon.vehicles()[0].failsafe().unwrap();
    assert!(r.no_action && r.after_s.is_none(), "{r:?}");
    h.run_for(secs(10));
    let asked = h
        .from_daemon
        .iter()
        .filter(|(_, _, m)| matches!(m, MavMessage::PARAM_REQUEST_READ(_)))
        .count();
    assert_eq!(asked, 2 * formationd::vehicle::MAX_PARAM_REQUESTS as usize);
}

const KEY: [u8; 32] = [9; 32];

/// Makes one datagram per tick (or none) from the forging signer (another
/// key), the genuine one (the fleet key), the tick's wall-clock time, a
/// sequence number and where the fake peer is.
type Inject = dyn Fn(&mut Signer, &mut Signer, Duration, u8, Vec3) -> Option<Vec<u8>>;

/// The daemon's commands over a flight in which `inject` datagrams arrive
/// every tick.
fn commands_with_peer(inject: &Inject) -> Vec<(usize, Duration, String)> {
    let roster: BTreeSet<u8> = BTreeSet::from([1, 2, 3, 7]);
    let mut c = demo_core(3);
    c.peers.roster = Some(roster.clone());
    let mut h = Harness::with_safety(
        3,
        Personality::Px4,
        Engage::Auto,
        c,
        VehicleSafety::default(),
        PeerPolicy {
            key: Some(KEY),
            roster: Some(roster),
        },
        Some(Signer::new(KEY, 1)),
    );
    h.keep_log = true;
    h.daemon.start_auto(Duration::ZERO);
    let mut forger = Signer::new([3; 32], 2);
    let mut genuine = Signer::new(KEY, 2);
    let mut seq = 0u8;
    while h.now < secs(45) {
        h.run_for(TICK);
        // A "peer" a metre from vehicle 1: accepted, it would repel it.
        let at = h.daemon.vehicles()[0]
            .fleet_position(h.now)
            .map(|p| p + Vec3::new(1.0, 0.0, 0.0));
        if let Some(at) = at {
            seq = seq.wrapping_add(1);
            let unix = h.unix();
            if let Some(bytes) = inject(&mut forger, &mut genuine, unix, seq, at) {
                let now = h.now;
                h.daemon.handle_peer_datagram(now, unix, &bytes);
            }
        }
    }
    assert!(h.all_engaged());
    h.from_daemon
        .iter()
        .map(|(i, t, m)| (*i, *t, format!("{m:?}")))
        .collect()
}

fn peer(sysid: u8, seq: u8, at: Vec3, signer: Option<&mut Signer>, unix: Duration) -> Vec<u8> {
    let msg = PeerMessage {
        sysid,
        time_boot_ms: seq as u32 * 50,
        pos: at,
        vel: Vec3::zeros(),
    };
    peerwire::encode(&msg, seq, signer, unix).unwrap()
}

#[test]
fn forged_unsigned_and_off_roster_peers_do_not_touch_the_field() {
    let clean = commands_with_peer(&|_, _, _, _, _| None);
    let forged = commands_with_peer(&|f, _, unix, seq, at| Some(peer(7, seq, at, Some(f), unix)));
    let unsigned = commands_with_peer(&|_, _, unix, seq, at| Some(peer(7, seq, at, None, unix)));
    let off_roster =
        commands_with_peer(&|_, g, unix, seq, at| Some(peer(42, seq, at, Some(g), unix)));
    assert!(clean.len() > 1000);
    assert!(
        clean == forged,
        "a peer signed with another key changed the commands"
    );
    assert!(clean == unsigned, "an unsigned peer changed the commands");
    assert!(
        clean == off_roster,
        "an off-roster peer changed the commands"
    );
    // The genuine peer (right key, on the roster) does change them: the
    // comparison can fail.
    let genuine = commands_with_peer(&|_, g, unix, seq, at| Some(peer(7, seq, at, Some(g), unix)));
    assert!(clean != genuine);
}

#[test]
fn without_a_safety_block_the_limits_follow_v_max() {
    let f = formation();
    let l = CoreSafety::for_formation(&f).limits;
    assert_eq!(
        (l.v_max_h, l.v_max_up, l.v_max_down),
        (f.v_max, f.v_max, f.v_max)
    );
    assert_eq!(l.min_alt, None);
    assert!(CoreSafety::for_formation(&f).fence.is_none());
}
