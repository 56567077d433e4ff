//! Sans-IO tests of the simulated vehicles and their personalities, driven
//! by a fake clock: every test runs simulated seconds in microseconds.
#![allow(clippy::unwrap_used)]

use std::time::Duration;

use formationd_sitl::geo::{self, GeoPoint};
use formationd_sitl::vehicle::{
    msg_id, Mode, Personality, SimVehicle, VehicleConfig, FORCE_DISARM_MAGIC,
};
use formationd_sitl::MavMessage;
use mavlink::dialects::common::{
    MavCmd, MavFrame, MavLandedState, MavModeFlag, MavParamType, MavResult, PositionTargetTypemask,
    COMMAND_LONG_DATA, PARAM_REQUEST_LIST_DATA, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::MavHeader;
use proptest::prelude::*;

const REF: GeoPoint = GeoPoint {
    lat_deg: 47.397_742,
    lon_deg: 8.545_594,
    alt_m: 488.0,
};
/// Velocity only (SPEC 3: the daemon's mask).
const VEL_ONLY: u16 = 3527;
/// Velocity with yaw (common SDK mask).
const VEL_YAW: u16 = 2503;

fn gcs() -> MavHeader {
    MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    }
}

/// A vehicle, a fake clock, and everything it sent.
struct Sim {
    v: SimVehicle,
    now: Duration,
    sent: Vec<(Duration, MavMessage)>,
}

impl Sim {
    fn new(p: Personality) -> Self {
        Self::with(VehicleConfig::new(p, 1, REF, (0.0, 0.0)))
    }

    fn with(cfg: VehicleConfig) -> Self {
        Self {
            v: SimVehicle::new(cfg),
            now: Duration::ZERO,
            sent: Vec::new(),
        }
    }

    fn drain(&mut self) {
        while let Some((h, m)) = self.v.poll_transmit() {
            assert_eq!(h.system_id, u32::from(self.v.system_id()));
            assert_eq!(h.component_id, 1);
            self.sent.push((self.now, m));
        }
    }

    /// Advance the fake clock to `t`, ticking at every deadline.
    fn run_to(&mut self, t: Duration) {
        loop {
            let d = self.v.next_deadline();
            if d > t {
                break;
            }
            self.now = self.now.max(d);
            self.v.handle_tick(self.now);
            self.drain();
        }
        self.now = t;
        self.v.handle_tick(t);
        self.drain();
    }

    fn run_for(&mut self, secs: f64) {
        let t = self.now + Duration::from_secs_f64(secs);
        self.run_to(t);
    }

    fn send(&mut self, m: MavMessage) {
        self.v.handle_message(self.now, &gcs(), &m);
        self.drain();
    }

    /// Send a command and return the results of the ACKs it produced.
    fn command(&mut self, command: MavCmd, params: [f32; 7]) -> Vec<MavResult> {
        let before = self.sent.len();
        self.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: params[0],
            param2: params[1],
            param3: params[2],
            param4: params[3],
            param5: params[4],
            param6: params[5],
            param7: params[6],
            command,
            target_system: self.v.system_id(),
            target_component: 1,
            confirmation: 0,
        }));
        self.sent[before..]
            .iter()
            .filter_map(|(_, m)| match m {
                MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
                _ => None,
            })
            .collect()
    }

    fn ack(&mut self, command: MavCmd, params: [f32; 7]) -> MavResult {
        let acks = self.command(command, params);
        assert_eq!(
            acks.len(),
            1,
            "exactly one COMMAND_ACK for {command:?}, got {acks:?}"
        );
        acks[0]
    }

    fn arm(&mut self) -> MavResult {
        self.ack(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    }

    fn set_mode_px4(&mut self, main: u32, sub: u32) -> MavResult {
        self.ack(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, main as f32, sub as f32, 0.0, 0.0, 0.0, 0.0],
        )
    }

    fn set_mode_ap(&mut self, number: u32) -> MavResult {
        self.ack(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, number as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    }

    fn setpoint(&mut self, mask: u16, pos: [f32; 3], vel: [f32; 3], yaw: f32) {
        self.send(setpoint_msg(self.v.system_id(), mask, pos, vel, yaw));
    }

    fn velocity(&mut self, vel: [f32; 3]) {
        self.setpoint(VEL_ONLY, [0.0; 3], vel, 0.0);
    }

    /// Stream a velocity setpoint at 20 Hz for `secs`.
    fn stream_velocity(&mut self, vel: [f32; 3], secs: f64) {
        let n = (secs * 20.0).round() as usize;
        for _ in 0..n {
            self.velocity(vel);
            self.run_for(0.05);
        }
    }

    fn texts(&self) -> Vec<String> {
        self.sent
            .iter()
            .filter_map(|(_, m)| match m {
                MavMessage::STATUSTEXT(s) => Some(s.text.to_str().unwrap_or("").to_string()),
                _ => None,
            })
            .collect()
    }

    fn count_since(&self, t0: Duration, id: u32) -> usize {
        use mavlink::Message;
        self.sent
            .iter()
            .filter(|(t, m)| *t >= t0 && m.message_id() == id)
            .count()
    }
}

fn setpoint_msg(target: u8, mask: u16, pos: [f32; 3], vel: [f32; 3], yaw: f32) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        x: pos[0],
        y: pos[1],
        z: pos[2],
        vx: vel[0],
        vy: vel[1],
        vz: vel[2],
        yaw,
        type_mask: PositionTargetTypemask::from_bits_retain(mask),
        target_system: target,
        target_component: 1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        ..Default::default()
    })
}

fn px4_custom(main: u32, sub: u32) -> u32 {
    (main << 16) | (sub << 24)
}

/// A PX4 vehicle armed in OFFBOARD and hovering at about `alt` metres.
fn px4_airborne(alt: f64) -> Sim {
    let mut s = Sim::new(Personality::Px4);
    s.stream_velocity([0.0; 3], 0.5);
    assert_eq!(s.arm(), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(s.set_mode_px4(6, 0), MavResult::MAV_RESULT_ACCEPTED);
    while -s.v.local_position()[2] < alt {
        s.stream_velocity([0.0, 0.0, -2.0], 0.05);
        assert!(s.now < Duration::from_secs(60), "never reached {alt} m");
    }
    s.stream_velocity([0.0; 3], 2.0);
    s
}

/// An ArduPilot vehicle in GUIDED, armed, after a take-off to `alt` metres.
fn ap_airborne(alt: f32) -> Sim {
    let mut s = Sim::new(Personality::ArduPilot);
    assert_eq!(s.set_mode_ap(4), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(s.arm(), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(
        s.ack(
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, alt]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    s.run_for(15.0);
    s
}

#[test]
fn heartbeats_carry_each_autopilots_encodings() {
    for (p, autopilot, mode) in [
        (Personality::Px4, 12u32, px4_custom(4, 3)),
        (Personality::ArduPilot, 3, 0),
    ] {
        let mut s = Sim::new(p);
        s.run_for(3.5);
        let hbs: Vec<_> = s
            .sent
            .iter()
            .filter_map(|(_, m)| match m {
                MavMessage::HEARTBEAT(h) => Some(h.clone()),
                _ => None,
            })
            .collect();
        assert!(
            (3..=4).contains(&hbs.len()),
            "1 Hz heartbeat, got {}",
            hbs.len()
        );
        for h in &hbs {
            assert_eq!(h.autopilot as u32, autopilot);
            assert_eq!(h.custom_mode, mode);
            assert!(h
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED));
            assert!(!h
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
        }
    }
}

#[test]
fn mode_encodings_round_trip() {
    for p in [Personality::Px4, Personality::ArduPilot] {
        for m in [
            Mode::Manual,
            Mode::AltHold,
            Mode::Position,
            Mode::Offboard,
            Mode::Takeoff,
            Mode::Hold,
            Mode::Return,
            Mode::Land,
            Mode::Brake,
        ] {
            if let Some(c) = m.custom_mode(p) {
                assert_eq!(Mode::from_custom_mode(p, c), Some(m), "{p:?} {m:?}");
            }
        }
    }
    assert_eq!(Mode::Offboard.custom_mode(Personality::Px4), Some(6 << 16));
    assert_eq!(
        Mode::Land.custom_mode(Personality::Px4),
        Some(px4_custom(4, 6))
    );
    assert_eq!(
        Mode::Return.custom_mode(Personality::Px4),
        Some(px4_custom(4, 5))
    );
    assert_eq!(
        Mode::Takeoff.custom_mode(Personality::Px4),
        Some(px4_custom(4, 2))
    );
    assert_eq!(Mode::Offboard.custom_mode(Personality::ArduPilot), Some(4));
    assert_eq!(Mode::Hold.custom_mode(Personality::ArduPilot), Some(5));
    assert_eq!(Mode::Return.custom_mode(Personality::ArduPilot), Some(6));
    assert_eq!(Mode::Land.custom_mode(Personality::ArduPilot), Some(9));
    assert_eq!(Mode::Brake.custom_mode(Personality::ArduPilot), Some(17));
}

#[test]
fn arming_sets_the_flag_and_disarm_in_flight_needs_force() {
    let mut s = px4_airborne(5.0);
    assert!(s.v.armed());
    s.run_for(1.1);
    let armed_hb = s.sent.iter().rev().find_map(|(_, m)| match m {
        MavMessage::HEARTBEAT(h) => Some(h.base_mode),
        _ => None,
    });
    assert!(armed_hb
        .unwrap()
        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
    let r = s.ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7]);
    assert_ne!(
        r,
        MavResult::MAV_RESULT_ACCEPTED,
        "disarm in flight must be refused"
    );
    assert!(s.v.armed());
    let r = s.ack(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [0.0, FORCE_DISARM_MAGIC, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
    assert!(!s.v.armed());
    // Motors off: it comes down and stays on the ground.
    s.run_for(10.0);
    assert!(s.v.landed());
    assert_eq!(s.v.local_position()[2], 0.0);

    // On the ground a plain disarm works.
    let mut s = Sim::new(Personality::ArduPilot);
    assert_eq!(s.arm(), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(
        s.ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert!(!s.v.armed());
}

#[test]
fn px4_refuses_offboard_without_a_stream_and_accepts_with_one() {
    let mut s = Sim::new(Personality::Px4);
    s.run_for(1.0);
    assert_eq!(
        s.set_mode_px4(6, 0),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    assert_eq!(s.v.mode(), Mode::Hold);
    assert!(
        s.texts().iter().any(|t| t.contains("Offboard")),
        "{:?}",
        s.texts()
    );

    // Two setpoints are not enough.
    s.velocity([0.0; 3]);
    s.run_for(0.1);
    s.velocity([0.0; 3]);
    assert_eq!(
        s.set_mode_px4(6, 0),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );

    // Three, but spread over more than a second, are not either.
    let mut s = Sim::new(Personality::Px4);
    for _ in 0..3 {
        s.velocity([0.0; 3]);
        s.run_for(0.6);
    }
    assert_eq!(
        s.set_mode_px4(6, 0),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );

    // Three within a second are.
    let mut s = Sim::new(Personality::Px4);
    for _ in 0..3 {
        s.velocity([0.0; 3]);
        s.run_for(0.1);
    }
    assert_eq!(s.set_mode_px4(6, 0), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(s.v.mode(), Mode::Offboard);
    assert_eq!(s.v.custom_mode(), 6 << 16);
}

#[test]
fn px4_takes_off_in_offboard_and_flies_the_commanded_velocity() {
    let mut s = px4_airborne(5.0);
    assert!(!s.v.landed());
    let p0 = s.v.local_position();
    s.stream_velocity([2.0, -1.0, 0.0], 5.0);
    let p1 = s.v.local_position();
    let v = s.v.velocity();
    assert!(
        (v[0] - 2.0).abs() < 0.05 && (v[1] + 1.0).abs() < 0.05,
        "velocity {v:?}"
    );
    assert!(p1[0] - p0[0] > 7.0, "moved north {}", p1[0] - p0[0]);
    assert!(p1[1] - p0[1] < -3.5, "moved west {}", p1[1] - p0[1]);
    assert!((p1[2] - p0[2]).abs() < 0.2, "held altitude");
}

#[test]
fn px4_offboard_loss_falls_back_to_hold_after_com_of_loss_t() {
    for loss_t in [1.0f32, 2.5] {
        let mut s = Sim::new(Personality::Px4);
        s.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: loss_t,
            target_system: 1,
            target_component: 1,
            param_id: "COM_OF_LOSS_T".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }));
        assert_eq!(s.v.param("COM_OF_LOSS_T"), Some(f64::from(loss_t)));
        s.stream_velocity([0.0, 0.0, -1.0], 0.5);
        assert_eq!(s.arm(), MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(s.set_mode_px4(6, 0), MavResult::MAV_RESULT_ACCEPTED);
        s.stream_velocity([0.0, 0.0, -1.0], 3.0);
        let last = s.now - Duration::from_millis(50);
        // Silence: still OFFBOARD just before the timeout, Hold just after.
        s.run_to(last + Duration::from_secs_f64(f64::from(loss_t) - 0.05));
        assert_eq!(s.v.mode(), Mode::Offboard, "loss_t {loss_t}");
        s.run_to(last + Duration::from_secs_f64(f64::from(loss_t) + 0.05));
        assert_eq!(s.v.mode(), Mode::Hold, "loss_t {loss_t}");
        assert!(
            s.texts().iter().any(|t| t.contains("Failsafe")),
            "{:?}",
            s.texts()
        );
        // Hold: it stops and stays in the air.
        s.run_for(5.0);
        let v = s.v.velocity();
        assert!(v.iter().all(|c| c.abs() < 0.05), "holding, v = {v:?}");
        assert!(!s.v.landed());
    }
}

#[test]
fn px4_offboard_loss_action_follows_com_obl_rc_act() {
    let mut s = Sim::new(Personality::Px4);
    // COM_OBL_RC_ACT is an INT32, sent bytewise: 4 = land.
    s.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: f32::from_bits(4),
        target_system: 1,
        target_component: 1,
        param_id: "COM_OBL_RC_ACT".into(),
        param_type: MavParamType::MAV_PARAM_TYPE_INT32,
    }));
    assert_eq!(s.v.param("COM_OBL_RC_ACT"), Some(4.0));
    s.stream_velocity([0.0, 0.0, -2.0], 0.5);
    s.arm();
    s.set_mode_px4(6, 0);
    s.stream_velocity([0.0, 0.0, -2.0], 3.0);
    s.run_for(1.5);
    assert_eq!(s.v.mode(), Mode::Land);
    s.run_for(30.0);
    assert!(s.v.landed());
    assert!(!s.v.armed(), "disarms after landing");
}

#[test]
fn px4_auto_takeoff_climbs_to_mis_takeoff_alt_then_holds() {
    let mut s = Sim::new(Personality::Px4);
    assert_eq!(s.arm(), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(s.set_mode_px4(4, 2), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(s.v.landed_state(), MavLandedState::MAV_LANDED_STATE_TAKEOFF);
    s.run_for(20.0);
    assert_eq!(s.v.mode(), Mode::Hold);
    let h = -s.v.local_position()[2];
    assert!((h - 2.5).abs() < 0.15, "height {h}");
    assert_eq!(s.v.landed_state(), MavLandedState::MAV_LANDED_STATE_IN_AIR);
    // AUTO.LAND brings it down and disarms it.
    assert_eq!(s.set_mode_px4(4, 6), MavResult::MAV_RESULT_ACCEPTED);
    s.run_for(20.0);
    assert!(s.v.landed() && !s.v.armed());
}

#[test]
fn px4_refuses_modes_that_need_rc() {
    let mut s = Sim::new(Personality::Px4);
    assert_eq!(
        s.set_mode_px4(3, 0),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    assert_eq!(s.set_mode_px4(99, 0), MavResult::MAV_RESULT_DENIED);
    assert_eq!(s.v.mode(), Mode::Hold);
}

#[test]
fn return_flies_home_and_lands() {
    for p in [Personality::Px4, Personality::ArduPilot] {
        let mut s = match p {
            Personality::Px4 => px4_airborne(5.0),
            Personality::ArduPilot => ap_airborne(5.0),
        };
        for _ in 0..100 {
            s.setpoint(VEL_ONLY, [0.0; 3], [3.0, 0.0, 0.0], 0.0);
            s.run_for(0.05);
        }
        assert!(s.v.local_position()[0] > 10.0);
        assert_eq!(
            s.ack(MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7]),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(s.v.mode(), Mode::Return);
        s.run_for(90.0);
        let pos = s.v.local_position();
        assert!(
            pos[0].abs() < 1.0 && pos[1].abs() < 1.0,
            "{p:?} home, at {pos:?}"
        );
        assert!(s.v.landed() && !s.v.armed(), "{p:?} landed and disarmed");
    }
}

#[test]
fn ardupilot_guided_takeoff_reaches_the_relative_altitude() {
    let mut s = Sim::new(Personality::ArduPilot);
    // Refused unless in GUIDED and armed.
    assert_eq!(
        s.ack(
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 5.0]
        ),
        MavResult::MAV_RESULT_FAILED
    );
    assert_eq!(s.set_mode_ap(4), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(
        s.ack(
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 5.0]
        ),
        MavResult::MAV_RESULT_FAILED
    );
    // Velocity setpoints while landed do nothing.
    s.arm();
    s.stream_velocity([1.0, 0.0, -1.0], 1.0);
    assert_eq!(s.v.local_position(), [0.0; 3]);
    let s2 = ap_airborne(5.0);
    let h = -s2.v.local_position()[2];
    assert!((h - 5.0).abs() < 0.15, "height {h}");
    assert_eq!(s2.v.mode(), Mode::Offboard);
    assert_eq!(s2.v.custom_mode(), 4);
}

#[test]
fn ardupilot_stops_guid_timeout_after_the_last_velocity_setpoint() {
    let mut s = ap_airborne(5.0);
    s.stream_velocity([0.0, 2.0, 0.0], 4.0);
    assert!(
        (s.v.velocity()[1] - 2.0).abs() < 0.05,
        "flying east: {:?}",
        s.v.velocity()
    );
    let last = s.now - Duration::from_millis(50);
    s.run_to(last + Duration::from_millis(2900));
    assert!(
        (s.v.velocity()[1] - 2.0).abs() < 0.05,
        "still flying before 3 s"
    );
    s.run_to(last + Duration::from_millis(3100));
    s.run_for(3.0);
    let v = s.v.velocity();
    assert!(v.iter().all(|c| c.abs() < 0.05), "stopped: {v:?}");
    assert_eq!(s.v.mode(), Mode::Offboard, "stays in GUIDED");
    assert!(!s.v.landed());
}

#[test]
fn ardupilot_ignores_setpoints_outside_guided() {
    let mut s = ap_airborne(5.0);
    assert_eq!(s.set_mode_ap(5), MavResult::MAV_RESULT_ACCEPTED);
    let p0 = s.v.local_position();
    s.stream_velocity([3.0, 0.0, 0.0], 3.0);
    let p1 = s.v.local_position();
    assert!((p1[0] - p0[0]).abs() < 0.2, "moved {:?} -> {:?}", p0, p1);
    // BRAKE and LAND are modes too; LAND lands.
    assert_eq!(s.set_mode_ap(17), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(s.v.custom_mode(), 17);
    assert_eq!(s.set_mode_ap(9), MavResult::MAV_RESULT_ACCEPTED);
    s.run_for(20.0);
    assert!(s.v.landed() && !s.v.armed());
    assert_eq!(s.v.custom_mode(), 9);
}

#[test]
fn type_mask_rules_differ_per_autopilot() {
    use PositionTargetTypemask as T;
    // vx, vy with a z position: mask ignores x, y positions and vz.
    let mixed = (T::POSITION_TARGET_TYPEMASK_X_IGNORE
        | T::POSITION_TARGET_TYPEMASK_Y_IGNORE
        | T::POSITION_TARGET_TYPEMASK_VZ_IGNORE
        | T::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | T::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | T::POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | T::POSITION_TARGET_TYPEMASK_YAW_IGNORE
        | T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
        .bits();
    // PX4 reads per axis: climbs to z = -8 while flying north.
    let mut s = px4_airborne(3.0);
    for _ in 0..200 {
        s.setpoint(mixed, [0.0, 0.0, -8.0], [1.0, 0.0, 0.0], 0.0);
        s.run_for(0.05);
    }
    let p = s.v.local_position();
    assert!(
        (p[2] + 8.0).abs() < 0.2,
        "PX4 honours the z position: {p:?}"
    );
    assert!((s.v.velocity()[0] - 1.0).abs() < 0.05);
    // ArduPilot: any position bit set ignores the position, any velocity
    // bit set ignores the velocity: here both are ignored, nothing happens.
    let mut s = ap_airborne(3.0);
    let before = s.v.counters().setpoints_rejected;
    for _ in 0..100 {
        s.setpoint(mixed, [0.0, 0.0, -8.0], [1.0, 0.0, 0.0], 0.0);
        s.run_for(0.05);
    }
    assert_eq!(s.v.counters().setpoints_rejected - before, 100);
    let p = s.v.local_position();
    assert!(
        (p[2] + 3.0).abs() < 0.2 && p[0].abs() < 0.2,
        "ArduPilot ignores it: {p:?}"
    );
    // Velocity with yaw (2503): flies and turns.
    for _ in 0..100 {
        s.setpoint(VEL_YAW, [0.0; 3], [0.0, 1.0, 0.0], 1.0);
        s.run_for(0.05);
    }
    assert!((s.v.velocity()[1] - 1.0).abs() < 0.05);
    assert!((s.v.yaw() - 1.0).abs() < 0.01, "yaw {}", s.v.yaw());
    // Position only.
    let pos_only = (T::POSITION_TARGET_TYPEMASK_VX_IGNORE
        | T::POSITION_TARGET_TYPEMASK_VY_IGNORE
        | T::POSITION_TARGET_TYPEMASK_VZ_IGNORE
        | T::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | T::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | T::POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | T::POSITION_TARGET_TYPEMASK_YAW_IGNORE
        | T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
        .bits();
    s.setpoint(pos_only, [10.0, -4.0, -6.0], [0.0; 3], 0.0);
    s.run_for(20.0);
    let p = s.v.local_position();
    assert!(
        (p[0] - 10.0).abs() < 0.1 && (p[1] + 4.0).abs() < 0.1 && (p[2] + 6.0).abs() < 0.1,
        "{p:?}"
    );
}

#[test]
fn only_local_ned_frame_is_accepted() {
    let mut s = px4_airborne(3.0);
    let p0 = s.v.local_position();
    for _ in 0..40 {
        let mut m = setpoint_msg(1, VEL_ONLY, [0.0; 3], [3.0, 0.0, 0.0], 0.0);
        if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = &mut m {
            d.coordinate_frame = MavFrame::MAV_FRAME_GLOBAL;
        }
        s.send(m);
        s.velocity([0.0; 3]);
        s.run_for(0.05);
    }
    assert!((s.v.local_position()[0] - p0[0]).abs() < 0.05);
    assert!(s.v.counters().setpoints_rejected >= 40);
}

#[test]
fn the_ground_is_a_floor() {
    // Descending into the ground stops at down = 0 and reports landed.
    let mut s = px4_airborne(4.0);
    s.stream_velocity([0.0, 0.0, 1.5], 10.0);
    assert_eq!(s.v.local_position()[2], 0.0);
    assert!(s.v.landed());
    assert_eq!(
        s.v.landed_state(),
        MavLandedState::MAV_LANDED_STATE_ON_GROUND
    );
    // Pushing down or sideways on the ground does not move it.
    s.stream_velocity([2.0, 2.0, 3.0], 3.0);
    assert_eq!(s.v.local_position(), [0.0, 0.0, 0.0]);
    // Reported telemetry never goes below ground either.
    let below = s
        .sent
        .iter()
        .any(|(_, m)| matches!(m, MavMessage::LOCAL_POSITION_NED(l) if l.z > 0.0));
    assert!(!below);
}

#[test]
fn every_command_long_gets_one_ack_and_unknown_ones_are_unsupported() {
    let mut s = Sim::new(Personality::Px4);
    assert_eq!(
        s.ack(MavCmd::MAV_CMD_DO_CHANGE_SPEED, [0.0; 7]),
        MavResult::MAV_RESULT_UNSUPPORTED
    );
    assert_eq!(
        s.ack(MavCmd::MAV_CMD_DO_SET_MODE, [f32::NAN; 7]),
        MavResult::MAV_RESULT_DENIED
    );
    assert_eq!(
        s.ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [7.0; 7]),
        MavResult::MAV_RESULT_DENIED
    );
    // Commands for another system are not ours to answer.
    let before = s.sent.len();
    s.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        param1: 1.0,
        target_system: 9,
        target_component: 1,
        ..Default::default()
    }));
    assert_eq!(s.sent.len(), before);
    assert!(!s.v.armed());
}

#[test]
fn message_interval_sets_the_rate_in_virtual_time() {
    let mut s = Sim::new(Personality::ArduPilot);
    assert_eq!(
        s.ack(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [
                msg_id::LOCAL_POSITION_NED as f32,
                50_000.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0
            ]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let t0 = s.now;
    s.run_for(5.0);
    let n = s.count_since(t0, msg_id::LOCAL_POSITION_NED);
    assert!((99..=101).contains(&n), "20 Hz for 5 s gave {n}");
    // -1 disables it.
    s.ack(
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [
            msg_id::LOCAL_POSITION_NED as f32,
            -1.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
    );
    let i1 = s.sent.len();
    s.run_for(2.0);
    let after = s.sent[i1..]
        .iter()
        .filter(|(_, m)| matches!(m, MavMessage::LOCAL_POSITION_NED(_)))
        .count();
    assert_eq!(after, 0);
    // REQUEST_MESSAGE sends one on the spot, for each required message.
    for id in [
        msg_id::LOCAL_POSITION_NED,
        msg_id::GLOBAL_POSITION_INT,
        msg_id::GPS_GLOBAL_ORIGIN,
        msg_id::HOME_POSITION,
        msg_id::SYS_STATUS,
        msg_id::EXTENDED_SYS_STATE,
    ] {
        let t = s.now;
        assert_eq!(
            s.ack(
                MavCmd::MAV_CMD_REQUEST_MESSAGE,
                [id as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            ),
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert!(s.count_since(t, id) >= 1, "message {id}");
        // And each can be streamed.
        assert_eq!(
            s.ack(
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [id as f32, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            ),
            MavResult::MAV_RESULT_ACCEPTED
        );
        let i = s.sent.len();
        s.run_for(1.0);
        let n = s.sent[i..]
            .iter()
            .filter(|(_, m)| mavlink::Message::message_id(m) == id)
            .count();
        // One at once, then one every 100 ms.
        assert!((10..=11).contains(&n), "message {id} at 10 Hz: {n}");
    }
    assert_eq!(
        s.ack(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [77_777.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_DENIED
    );
}

#[test]
fn parameters_are_encoded_as_each_autopilot_does() {
    let read = |s: &mut Sim, name: &str| {
        let before = s.sent.len();
        s.send(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: 1,
            target_component: 1,
            param_id: name.into(),
        }));
        s.sent[before..]
            .iter()
            .find_map(|(_, m)| match m {
                MavMessage::PARAM_VALUE(p) => Some(p.clone()),
                _ => None,
            })
            .unwrap()
    };
    let mut px4 = Sim::new(Personality::Px4);
    let p = read(&mut px4, "COM_OF_LOSS_T");
    assert_eq!(
        (p.param_value, p.param_type),
        (1.0, MavParamType::MAV_PARAM_TYPE_REAL32)
    );
    let p = read(&mut px4, "MIS_TAKEOFF_ALT");
    assert_eq!(p.param_value, 2.5);
    let p = read(&mut px4, "COM_OBL_RC_ACT");
    assert_eq!(p.param_type, MavParamType::MAV_PARAM_TYPE_INT32);
    assert_eq!(p.param_value.to_bits(), 0);
    // An integer set bytewise comes back bytewise.
    px4.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: f32::from_bits(5),
        target_system: 1,
        target_component: 1,
        param_id: "COM_OBL_RC_ACT".into(),
        param_type: MavParamType::MAV_PARAM_TYPE_INT32,
    }));
    assert_eq!(read(&mut px4, "COM_OBL_RC_ACT").param_value.to_bits(), 5);
    let p = read(&mut px4, "MAV_SYS_ID");
    assert_eq!(p.param_value.to_bits(), 1);

    let mut ap = Sim::new(Personality::ArduPilot);
    let p = read(&mut ap, "GUID_TIMEOUT");
    assert_eq!(
        (p.param_value, p.param_type),
        (3.0, MavParamType::MAV_PARAM_TYPE_REAL32)
    );
    let p = read(&mut ap, "SYSID_THISMAV");
    assert_eq!(
        (p.param_value, p.param_type),
        (1.0, MavParamType::MAV_PARAM_TYPE_INT16)
    );
    // A refused value is answered with the value in force.
    ap.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: f32::NAN,
        target_system: 1,
        target_component: 1,
        param_id: "GUID_TIMEOUT".into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    }));
    assert_eq!(ap.v.param("GUID_TIMEOUT"), Some(3.0));
    // PARAM_REQUEST_LIST sends all, with count and index.
    let before = ap.sent.len();
    ap.send(MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
        target_system: 1,
        target_component: 1,
    }));
    let list: Vec<_> = ap.sent[before..]
        .iter()
        .filter_map(|(_, m)| match m {
            MavMessage::PARAM_VALUE(p) => Some((p.param_index, p.param_count)),
            _ => None,
        })
        .collect();
    let n = ap.v.params().len() as u16;
    assert_eq!(list, (0..n).map(|i| (i, n)).collect::<Vec<_>>());
}

#[test]
fn origins_are_apart_by_the_spawn_offset_while_local_positions_coincide() {
    for p in [Personality::Px4, Personality::ArduPilot] {
        let mut a = Sim::with(VehicleConfig::new(p, 1, REF, (0.0, 0.0)));
        let mut b = Sim::with(VehicleConfig::new(p, 2, REF, (0.0, 5.0)));
        a.run_for(6.0);
        b.run_for(6.0);
        let origin_of = |s: &Sim| {
            s.sent
                .iter()
                .find_map(|(_, m)| match m {
                    MavMessage::GPS_GLOBAL_ORIGIN(o) => Some(GeoPoint {
                        lat_deg: f64::from(o.latitude) * 1e-7,
                        lon_deg: f64::from(o.longitude) * 1e-7,
                        alt_m: f64::from(o.altitude) * 1e-3,
                    }),
                    _ => None,
                })
                .unwrap()
        };
        let (n, e) = geo::distance_ne(p, origin_of(&a), origin_of(&b));
        assert!(
            n.abs() < 0.02 && (e - 5.0).abs() < 0.02,
            "{p:?}: origins {n}, {e} apart"
        );
        // ... while both report the same local position: a daemon that
        // ignores the shared-frame problem puts them on top of each other.
        let lp = |s: &Sim| {
            s.sent
                .iter()
                .rev()
                .find_map(|(_, m)| match m {
                    MavMessage::LOCAL_POSITION_NED(l) => Some([l.x, l.y, l.z]),
                    _ => None,
                })
                .unwrap()
        };
        assert_eq!(lp(&a), lp(&b));
    }
}

#[test]
fn reboot_silences_then_boots_disarmed_with_a_new_origin() {
    let mut s = px4_airborne(3.0);
    s.stream_velocity([2.0, 0.0, 0.0], 5.0);
    let north = s.v.local_position()[0];
    let origin_before = s.v.origin();
    let t_reboot = s.now;
    s.v.reboot(s.now);
    assert!(!s.v.alive());
    s.run_for(1.9);
    assert_eq!(
        s.count_since(t_reboot, msg_id::HEARTBEAT),
        0,
        "silent while rebooting"
    );
    s.run_for(2.2);
    assert!(
        s.count_since(t_reboot, msg_id::HEARTBEAT) >= 1,
        "heartbeats again"
    );
    assert!(s.v.alive() && !s.v.armed());
    assert_eq!(s.v.mode(), Mode::Hold);
    assert_eq!(s.v.local_position(), [0.0; 3]);
    assert_eq!(s.v.counters().reboots, 1);
    let (n, _) = geo::distance_ne(Personality::Px4, origin_before, s.v.origin());
    assert!(
        (n - north).abs() < 0.05,
        "origin moved {n}, vehicle was {north} north"
    );
    // time_boot_ms restarted.
    let tb = s.sent.iter().rev().find_map(|(_, m)| match m {
        MavMessage::LOCAL_POSITION_NED(l) => Some(l.time_boot_ms),
        _ => None,
    });
    assert!(tb.unwrap() < 3_000, "time_boot_ms {tb:?}");
    // A reboot command does the same after its ACK.
    let mut s = Sim::new(Personality::ArduPilot);
    assert_eq!(
        s.ack(
            MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    s.run_for(5.0);
    assert_eq!(s.v.counters().reboots, 1);
}

#[test]
fn kill_silences_for_good() {
    let mut s = Sim::new(Personality::ArduPilot);
    s.run_for(1.0);
    s.v.kill();
    let t = s.now;
    assert_eq!(s.v.next_deadline(), Duration::MAX);
    s.run_for(10.0);
    s.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        param1: 1.0,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    }));
    assert!(s.sent.iter().all(|(tt, _)| *tt <= t));
    assert!(!s.v.armed());
}

#[test]
fn noise_is_seeded_and_deterministic() {
    let mk = |seed| {
        let mut c = VehicleConfig::new(Personality::Px4, 1, REF, (0.0, 0.0));
        c.noise.position_std_m = 0.5;
        c.noise.seed = seed;
        let mut s = Sim::with(c);
        s.ack(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [
                msg_id::LOCAL_POSITION_NED as f32,
                10_000.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
        );
        s.run_for(20.0);
        s.sent
            .iter()
            .filter_map(|(_, m)| match m {
                MavMessage::LOCAL_POSITION_NED(l) => Some(l.x),
                _ => None,
            })
            .collect::<Vec<f32>>()
    };
    let a = mk(7);
    assert_eq!(a, mk(7));
    assert_ne!(a, mk(8));
    let n = a.len() as f64;
    let var = a.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>() / n;
    assert!((var.sqrt() - 0.5).abs() < 0.05, "std {}", var.sqrt());
}

#[test]
fn non_finite_setpoints_never_move_a_vehicle() {
    for p in [Personality::Px4, Personality::ArduPilot] {
        let mut s = match p {
            Personality::Px4 => px4_airborne(4.0),
            Personality::ArduPilot => ap_airborne(4.0),
        };
        let p0 = s.v.local_position();
        let rejected0 = s.v.counters().setpoints_rejected;
        let bad = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY];
        for i in 0..60 {
            let b = bad[i % 3];
            let mut vel = [0.5, 0.5, 0.0];
            vel[i % 3] = b;
            s.setpoint(VEL_ONLY, [0.0; 3], vel, 0.0);
            s.setpoint(0, [b, 1.0, -4.0], [0.0; 3], 0.0);
            s.setpoint(VEL_YAW, [0.0; 3], [0.0; 3], b);
            s.run_for(0.05);
        }
        assert_eq!(s.v.counters().setpoints_rejected - rejected0, 180, "{p:?}");
        let p1 = s.v.local_position();
        let d =
            ((p1[0] - p0[0]).powi(2) + (p1[1] - p0[1]).powi(2) + (p1[2] - p0[2]).powi(2)).sqrt();
        assert!(d < 0.05, "{p:?} moved {d} m on non-finite setpoints");
        // For PX4 they do not count as a stream either: the failsafe fires.
        if p == Personality::Px4 {
            assert_eq!(s.v.mode(), Mode::Hold);
        }
    }
}

fn any_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        Just(f32::NAN),
        Just(f32::INFINITY),
        Just(f32::NEG_INFINITY),
        Just(f32::MAX),
        Just(f32::MIN),
        -100.0f32..100.0,
        any::<f32>(),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// Whatever setpoints arrive, the state stays finite, above ground and
    /// within the speed limits.
    #[test]
    fn hostile_setpoints_keep_the_state_sane(
        sps in proptest::collection::vec((any::<u16>(), [any_f32(), any_f32(), any_f32()], [any_f32(), any_f32(), any_f32()], any_f32()), 1..60),
        ardupilot in any::<bool>(),
    ) {
        let mut s = if ardupilot { ap_airborne(3.0) } else { px4_airborne(3.0) };
        let kin = s.v.config().kinematics;
        for (mask, pos, vel, yaw) in sps {
            s.setpoint(mask, pos, vel, yaw);
            s.run_for(0.05);
            let p = s.v.local_position();
            let v = s.v.velocity();
            prop_assert!(p.iter().chain(v.iter()).all(|x| x.is_finite()));
            prop_assert!(p[2] <= 0.0);
            prop_assert!((v[0] * v[0] + v[1] * v[1]).sqrt() <= kin.max_speed_h + 1e-6);
            prop_assert!(v[2] >= -kin.max_climb - 1e-6 && v[2] <= kin.max_descent + 1e-6);
            prop_assert!(s.v.yaw().is_finite());
        }
    }

    /// Arbitrary commands with arbitrary parameters never panic and are
    /// each answered exactly once.
    #[test]
    fn arbitrary_commands_are_each_acked_once(
        cmds in proptest::collection::vec((0usize..12, [any_f32(), any_f32(), any_f32(), any_f32(), any_f32(), any_f32(), any_f32()]), 1..30),
        ardupilot in any::<bool>(),
    ) {
        let table = [
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavCmd::MAV_CMD_DO_SET_MODE,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            MavCmd::MAV_CMD_NAV_LAND,
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
            MavCmd::MAV_CMD_DO_CHANGE_SPEED,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            MavCmd::MAV_CMD_DO_REPOSITION,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        ];
        let mut s = Sim::new(if ardupilot { Personality::ArduPilot } else { Personality::Px4 });
        for (i, params) in cmds {
            if !s.v.alive() {
                s.run_for(3.0);
            }
            let acks = s.command(table[i], params);
            prop_assert!(acks.len() == 1, "{:?} -> {:?}", table[i], acks);
            s.run_for(0.1);
            let p = s.v.local_position();
            prop_assert!(p.iter().all(|x| x.is_finite()) && p[2] <= 0.0);
        }
    }
}

#[test]
fn takeoff_altitudes_that_are_not_numbers_are_refused() {
    for bad in [f32::NAN, f32::INFINITY, -5.0, 0.0] {
        let mut s = Sim::new(Personality::ArduPilot);
        s.set_mode_ap(4);
        s.arm();
        assert_eq!(
            s.ack(
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, bad]
            ),
            MavResult::MAV_RESULT_FAILED,
            "{bad}"
        );
        s.run_for(2.0);
        assert_eq!(s.v.local_position(), [0.0; 3]);
    }
    // Absurd ones are capped.
    let mut s = Sim::new(Personality::ArduPilot);
    s.set_mode_ap(4);
    s.arm();
    s.ack(
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1e30],
    );
    s.run_for(600.0);
    assert!(-s.v.local_position()[2] <= 1000.0 + 0.2);
}
