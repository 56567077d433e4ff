//! The auto engage sequence and mode ownership (SPEC 3.2) in virtual time,
//! against the SITL vehicle models.
#![allow(clippy::unwrap_used)]

mod harness;

use std::time::Duration;

use formationd::vehicle::{Engage, FlightMode, Phase};
use formationd_sitl::{MavMessage, Personality};
use harness::{pilot_command, Harness};
use mavlink::dialects::common::{MavCmd, MavResult};

fn secs(s: u64) -> Duration {
    Duration::from_secs(s)
}

fn in_field(h: &Harness) -> bool {
    h.daemon
        .vehicles()
        .iter()
        .all(|v| v.phase() == &Phase::Field)
}

#[test]
fn px4_auto_sequence_streams_arms_switches_and_climbs() {
    let mut h = Harness::new(1, Personality::Px4, Engage::Auto);
    h.keep_log = true;
    h.daemon.start_auto(Duration::ZERO);
    assert!(
        h.run_until(secs(30), in_field),
        "{:?}",
        h.daemon.vehicles()[0].phase()
    );
    // Zero-velocity setpoints for 1.5 s came before the arm command.
    let log = &h.from_daemon;
    let arm_at = log
        .iter()
        .find(|(_, _, m)| matches!(m, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM))
        .map(|(_, t, _)| *t)
        .unwrap();
    let first_sp = log
        .iter()
        .find(|(_, _, m)| matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)))
        .map(|(_, t, _)| *t)
        .unwrap();
    assert!(
        arm_at - first_sp >= Duration::from_millis(1450),
        "{first_sp:?} {arm_at:?}"
    );
    for (_, t, m) in log {
        if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) = m {
            if *t < arm_at {
                assert_eq!((sp.vx, sp.vy, sp.vz), (0.0, 0.0, 0.0));
            }
            assert_eq!(sp.type_mask.bits(), 3527);
        }
    }
    // OFFBOARD after arming; never NAV_TAKEOFF on PX4 (it takes AMSL).
    assert!(!log.iter().any(|(_, _, m)| matches!(m, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_NAV_TAKEOFF)));
    assert!(h.sims[0].armed());
    assert_eq!(h.daemon.vehicles()[0].mode(), Some(FlightMode::Offboard));
    assert!(
        -h.sims[0].local_position()[2] >= 4.5,
        "{:?}",
        h.sims[0].local_position()
    );
}

#[test]
fn ardupilot_auto_sequence_guided_arm_takeoff_then_field() {
    let mut h = Harness::new(1, Personality::ArduPilot, Engage::Auto);
    h.keep_log = true;
    h.daemon.start_auto(Duration::ZERO);
    assert!(
        h.run_until(secs(30), in_field),
        "{:?}",
        h.daemon.vehicles()[0].phase()
    );
    let order: Vec<MavCmd> = h
        .from_daemon
        .iter()
        .filter_map(|(_, _, m)| match m {
            MavMessage::COMMAND_LONG(c)
                if matches!(
                    c.command,
                    MavCmd::MAV_CMD_DO_SET_MODE
                        | MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
                        | MavCmd::MAV_CMD_NAV_TAKEOFF
                ) =>
            {
                Some(c.command)
            }
            _ => None,
        })
        .collect();
    assert_eq!(
        order,
        vec![
            MavCmd::MAV_CMD_DO_SET_MODE,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavCmd::MAV_CMD_NAV_TAKEOFF
        ]
    );
    // The take-off altitude is relative, in param7.
    let to = h.from_daemon.iter().find_map(|(_, _, m)| match m {
        MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_NAV_TAKEOFF => Some(c.param7),
        _ => None,
    });
    assert_eq!(to, Some(5.0));
    // Within 10 % of it before the field took over.
    assert!(-h.sims[0].local_position()[2] >= 4.5);
}

#[test]
fn a_refused_arm_is_retried_with_back_off_and_then_succeeds() {
    let mut h = Harness::new(1, Personality::Px4, Engage::Auto);
    h.keep_log = true;
    let mut refusals = 2;
    h.filter = Box::new(move |_, to_daemon, m| {
        if let (true, MavMessage::COMMAND_ACK(a)) = (to_daemon, m) {
            if a.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM && refusals > 0 {
                refusals -= 1;
                a.result = MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
            }
        }
        true
    });
    h.daemon.start_auto(Duration::ZERO);
    assert!(
        h.run_until(secs(40), in_field),
        "{:?}",
        h.daemon.vehicles()[0].phase()
    );
    assert_eq!(h.daemon.vehicles()[0].counters().refusals, 2);
    let arms: Vec<Duration> = h
        .from_daemon
        .iter()
        .filter(|(_, _, m)| matches!(m, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM))
        .map(|(_, t, _)| *t)
        .collect();
    assert!(arms.len() >= 3, "{arms:?}");
    // Back-off grows.
    assert!(arms[2] - arms[1] > arms[1] - arms[0], "{arms:?}");
}

#[test]
fn lost_acks_are_resent_until_answered() {
    let mut h = Harness::new(1, Personality::ArduPilot, Engage::Auto);
    h.keep_log = true;
    let mut dropped = 0;
    h.filter = Box::new(move |_, to_daemon, m| {
        if let (true, MavMessage::COMMAND_ACK(a)) = (to_daemon, &*m) {
            if a.command == MavCmd::MAV_CMD_DO_SET_MODE && dropped < 2 {
                dropped += 1;
                return false;
            }
        }
        true
    });
    h.daemon.start_auto(Duration::ZERO);
    assert!(
        h.run_until(secs(40), in_field),
        "{:?}",
        h.daemon.vehicles()[0].phase()
    );
    let modes = h
        .from_daemon
        .iter()
        .filter(|(_, _, m)| matches!(m, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_DO_SET_MODE))
        .count();
    assert!(modes >= 3, "set-mode sent {modes} times");
}

#[test]
fn a_refusal_that_persists_leaves_the_vehicle_on_the_ground_with_the_reason() {
    let mut h = Harness::new(1, Personality::Px4, Engage::Auto);
    // The vehicle refuses to arm: the arm command never reaches it as such
    // (it is swapped for one the SITL does not know), and its answer comes
    // back as a denial of the arm.
    h.filter = Box::new(|_, to_daemon, m| {
        match m {
            MavMessage::COMMAND_LONG(c)
                if !to_daemon && c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM =>
            {
                c.command = MavCmd::MAV_CMD_DO_SET_SERVO;
            }
            MavMessage::COMMAND_ACK(a)
                if to_daemon && a.command == MavCmd::MAV_CMD_DO_SET_SERVO =>
            {
                a.command = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM;
                a.result = MavResult::MAV_RESULT_DENIED;
            }
            _ => {}
        }
        true
    });
    h.daemon.start_auto(Duration::ZERO);
    let failed = h.run_until(secs(60), |h| {
        matches!(h.daemon.vehicles()[0].phase(), Phase::Failed(_))
    });
    assert!(failed, "{:?}", h.daemon.vehicles()[0].phase());
    match h.daemon.vehicles()[0].phase() {
        Phase::Failed(why) => assert!(
            why.contains("refused arming") && why.contains("denied"),
            "{why}"
        ),
        _ => unreachable!(),
    }
    assert!(!h.sims[0].armed());
    assert!(h.sims[0].landed());
}

#[test]
fn manual_engage_never_arms_and_engages_when_the_pilot_switches() {
    let mut h = Harness::new(1, Personality::Px4, Engage::Manual);
    h.keep_log = true;
    h.daemon.start_auto(Duration::ZERO);
    h.run_for(secs(10));
    assert!(!h.sims[0].armed());
    assert!(!h.from_daemon.iter().any(|(_, _, m)| matches!(m, MavMessage::COMMAND_LONG(c) if matches!(c.command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM | MavCmd::MAV_CMD_DO_SET_MODE))));
    // Streaming all along, so the pilot can switch to OFFBOARD.
    assert!(h.daemon.vehicles()[0].counters().setpoints > 150);
    pilot_command(
        &mut h,
        0,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    pilot_command(
        &mut h,
        0,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert!(h.run_until(secs(5), |h| h.daemon.vehicles()[0].engaged()));
}

#[test]
fn pilot_override_releases_and_only_resume_re_engages() {
    let mut h = Harness::new(2, Personality::Px4, Engage::Auto);
    h.keep_log = true;
    h.daemon.start_auto(Duration::ZERO);
    assert!(h.run_until(secs(40), |h| h.all_engaged()));
    // The pilot switches vehicle 1 to AUTO.LOITER.
    pilot_command(
        &mut h,
        0,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 4.0, 3.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert!(h.run_until(secs(5), |h| h.daemon.vehicles()[0].released()));
    let mark = h.from_daemon.len();
    h.run_for(secs(20));
    // No mode command for it while released; it is still shared as a team member.
    assert!(!h.from_daemon[mark..].iter().any(|(i, _, m)| *i == 0
        && matches!(m, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_DO_SET_MODE)));
    assert!(h.daemon.vehicles()[0].released());
    assert_eq!(h.sims[0].mode().name(Personality::Px4), "AUTO.LOITER");
    assert!(
        h.daemon.vehicles()[1].engaged(),
        "the other vehicle stays engaged"
    );
    // An operator resume re-engages it.
    h.daemon
        .operator(h.now, Some(0), formationd::vehicle::Operator::Resume);
    assert!(h.run_until(secs(5), |h| h.daemon.vehicles()[0].engaged()));
}

#[test]
fn autopilot_offboard_loss_failsafe_is_a_release_too() {
    let mut h = Harness::new(1, Personality::Px4, Engage::Auto);
    h.daemon.start_auto(Duration::ZERO);
    assert!(h.run_until(secs(40), |h| h.all_engaged()));
    // Setpoints stop reaching the vehicle (but telemetry flows): after
    // COM_OF_LOSS_T PX4 falls back to AUTO.LOITER on its own.
    h.filter = Box::new(|_, to_daemon, m| {
        to_daemon || !matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_))
    });
    assert!(h.run_until(secs(10), |h| h.daemon.vehicles()[0].released()));
    // Even when the stream is back the daemon does not switch it back.
    h.filter = Box::new(|_, _, _| true);
    h.run_for(secs(10));
    assert!(h.daemon.vehicles()[0].released());
    assert_ne!(h.daemon.vehicles()[0].mode(), Some(FlightMode::Offboard));
}

#[test]
fn shutdown_during_the_engage_sequence_stops_it_before_arming() {
    let mut h = Harness::new(1, Personality::Px4, Engage::Auto);
    h.keep_log = true;
    h.daemon.start_auto(Duration::ZERO);
    // In the 1.5 s pre-stream, before the arm command.
    assert!(h.run_until(secs(10), |h| matches!(
        h.daemon.vehicles()[0].phase(),
        Phase::Auto(formationd::vehicle::AutoStep::Prestream(_))
    )));
    let now = h.now;
    h.daemon.begin_shutdown(now);
    h.run_for(secs(10));
    assert!(!h.sims[0].armed(), "armed after the shutdown began");
    assert!(!h.from_daemon.iter().any(|(_, _, m)| matches!(m, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM)));
    assert!(matches!(h.daemon.vehicles()[0].phase(), Phase::Failed(_)));
}

#[test]
fn a_vehicle_already_armed_is_not_taken_over_by_auto_engage() {
    let mut h = Harness::new(1, Personality::Px4, Engage::Auto);
    h.keep_log = true;
    // Armed by its pilot before the daemon starts its sequence.
    h.run_for(secs(1));
    pilot_command(
        &mut h,
        0,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    h.run_for(secs(3));
    assert!(h.daemon.vehicles()[0].armed());
    h.daemon.start_auto(h.now);
    h.run_for(secs(10));
    assert!(
        h.daemon.vehicles()[0].released(),
        "{:?}",
        h.daemon.vehicles()[0].phase()
    );
    assert!(!h.from_daemon.iter().any(|(_, _, m)| matches!(m, MavMessage::COMMAND_LONG(c) if matches!(c.command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM | MavCmd::MAV_CMD_DO_SET_MODE))));
}

#[test]
fn a_pilot_switching_modes_mid_sequence_releases_the_vehicle() {
    let mut h = Harness::new(1, Personality::ArduPilot, Engage::Auto);
    h.keep_log = true;
    // Arm acks never arrive, so the sequence waits at the arm step.
    h.filter = Box::new(|_, to_daemon, m| {
        !(to_daemon
            && matches!(m, MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM))
    });
    h.daemon.start_auto(Duration::ZERO);
    assert!(h.run_until(secs(20), |h| matches!(
        h.daemon.vehicles()[0].phase(),
        Phase::Auto(formationd::vehicle::AutoStep::Arm)
    )));
    // The pilot takes it: LOITER.
    pilot_command(
        &mut h,
        0,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert!(h.run_until(secs(5), |h| h.daemon.vehicles()[0].released()));
    let mark = h.from_daemon.len();
    h.run_for(secs(10));
    assert!(!h.from_daemon[mark..].iter().any(|(_, _, m)| matches!(m, MavMessage::COMMAND_LONG(c) if matches!(c.command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM | MavCmd::MAV_CMD_DO_SET_MODE | MavCmd::MAV_CMD_NAV_TAKEOFF))));
}

#[test]
fn a_held_vehicle_gets_zero_velocity_not_the_field() {
    let mut h = Harness::new(2, Personality::Px4, Engage::Auto);
    h.keep_log = true;
    h.daemon.start_auto(Duration::ZERO);
    assert!(h.run_until(secs(40), |h| h.all_engaged()));
    let now = h.now;
    h.daemon
        .operator(now, Some(0), formationd::vehicle::Operator::Hold);
    let mark = h.from_daemon.len();
    h.run_for(secs(3));
    let sps: Vec<_> = h.from_daemon[mark..]
        .iter()
        .filter_map(|(i, _, m)| match m {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) if *i == 0 => Some((sp.vx, sp.vy, sp.vz)),
            _ => None,
        })
        .collect();
    assert!(!sps.is_empty());
    assert!(sps.iter().all(|v| *v == (0.0, 0.0, 0.0)), "{sps:?}");
    assert_eq!(h.daemon.vehicles()[0].mode(), Some(FlightMode::Hold));
}
