//! Hostile autopilot input, end to end: over 100,000 seeded mutations of
//! valid MAVLink frames (LOCAL_POSITION_NED, HEARTBEAT, COMMAND_ACK,
//! GPS_GLOBAL_ORIGIN; NaN, infinite and huge values, flipped and truncated
//! bytes, frames re-sealed with a correct CRC so that bad values reach the
//! state machine) go through `link::decode_datagram` into two `Vehicle`s,
//! whose field input is the safety filter's output. Nothing may panic, and
//! every `SET_POSITION_TARGET_LOCAL_NED` sent must carry a finite velocity
//! within the caps given.

#![allow(clippy::unwrap_used)]

use std::time::Duration;

use formationd::field::Vec3;
use formationd::frame::{FrameSource, GeoPoint};
use formationd::link::decode_datagram;
use formationd::safety::{Fence, FenceShape, Limits, Margins, SafetyFilter};
use formationd::vehicle::{Engage, Operator, Vehicle, VehicleConfig};
use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavResult, MavState, MavType, COMMAND_ACK_DATA,
    GPS_GLOBAL_ORIGIN_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
};
use mavlink::{MavHeader, Message};

const FRAMES: usize = 100_000;
const CLIMB_SPEED: f64 = 1.5;

/// splitmix64: small, seeded, good enough to pick mutations.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
    fn chance(&mut self, percent: u64) -> bool {
        self.below(100) < percent
    }
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn pick<T: Copy>(&mut self, xs: &[T]) -> T {
        xs[self.below(xs.len() as u64) as usize]
    }
}

fn evil_f32(rng: &mut Rng) -> f32 {
    if rng.chance(70) {
        return ((rng.unit() - 0.5) * 40.0) as f32;
    }
    rng.pick(&[
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::MAX,
        -f32::MAX,
        1e30,
        -1e30,
        f32::MIN_POSITIVE / 2.0,
        -0.0,
        f32::from_bits(0x7fa0_0001), // a signalling NaN
    ])
}

fn message(rng: &mut Rng) -> MavMessage {
    match rng.below(10) {
        0..=4 => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: rng.next() as u32,
            x: evil_f32(rng),
            y: evil_f32(rng),
            z: evil_f32(rng),
            vx: evil_f32(rng),
            vy: evil_f32(rng),
            vz: evil_f32(rng),
        }),
        5..=6 => {
            let autopilot = rng.pick(&[
                MavAutopilot::MAV_AUTOPILOT_PX4,
                MavAutopilot::MAV_AUTOPILOT_PX4,
                MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                MavAutopilot::MAV_AUTOPILOT_GENERIC,
            ]);
            let any = rng.next() as u32;
            let custom_mode = rng.pick(&[
                6 << 16,
                (4 << 16) | (3 << 24),
                (4 << 16) | (6 << 24),
                (4 << 16) | (2 << 24),
                4,
                5,
                9,
                17,
                u32::MAX,
                any,
            ]);
            let base_mode = if rng.chance(50) {
                MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                    | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            } else {
                MavModeFlag::from_bits_truncate(rng.next() as u8)
            };
            MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode,
                mavtype: rng.pick(&[MavType::MAV_TYPE_QUADROTOR, MavType::MAV_TYPE_GCS]),
                autopilot,
                base_mode,
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            })
        }
        7..=8 => MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: rng.pick(&[
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                MavCmd::MAV_CMD_DO_SET_MODE,
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                MavCmd::MAV_CMD_REQUEST_MESSAGE,
            ]),
            result: rng.pick(&[
                MavResult::MAV_RESULT_ACCEPTED,
                MavResult::MAV_RESULT_ACCEPTED,
                MavResult::MAV_RESULT_DENIED,
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                MavResult::MAV_RESULT_IN_PROGRESS,
                MavResult::MAV_RESULT_FAILED,
            ]),
        }),
        _ => {
            let e7 = |rng: &mut Rng| {
                if rng.chance(60) {
                    473_977_420 + (rng.below(20_000) as i32 - 10_000)
                } else {
                    let any = rng.next() as i32;
                    rng.pick(&[0, i32::MAX, i32::MIN, 1_800_000_000, -900_000_001, any])
                }
            };
            MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
                latitude: e7(rng),
                longitude: e7(rng),
                altitude: {
                    let any = rng.next() as i32;
                    rng.pick(&[488_000, 0, i32::MAX, i32::MIN, any])
                },
            })
        }
    }
}

/// Recompute a frame's CRC (MAVLink 1 or 2, unsigned), so mutated payloads
/// still decode.
fn reseal(frame: &mut [u8]) {
    let (body_end, msgid) = match frame.first() {
        Some(0xFD) if frame.len() >= 12 => {
            let len = usize::from(frame[1]);
            let id = u32::from(frame[7]) | u32::from(frame[8]) << 8 | u32::from(frame[9]) << 16;
            (10 + len, id)
        }
        Some(0xFE) if frame.len() >= 8 => (6 + usize::from(frame[1]), u32::from(frame[5])),
        _ => return,
    };
    if body_end + 2 > frame.len() {
        return;
    }
    let crc = mavlink::calculate_crc(&frame[1..body_end], MavMessage::extra_crc(msgid));
    frame[body_end..body_end + 2].copy_from_slice(&crc.to_le_bytes());
}

fn payload_range(frame: &[u8]) -> std::ops::Range<usize> {
    match frame[0] {
        0xFD => 10..10 + usize::from(frame[1]),
        _ => 6..6 + usize::from(frame[1]),
    }
}

fn frame(rng: &mut Rng) -> Vec<u8> {
    let header = MavHeader {
        system_id: if rng.chance(92) {
            1
        } else {
            rng.below(256) as u32
        },
        component_id: if rng.chance(92) {
            1
        } else {
            rng.below(256) as u8
        },
        sequence: rng.next() as u8,
    };
    let msg = message(rng);
    let mut buf = Vec::new();
    if rng.chance(85) {
        mavlink::write_v2_msg(&mut buf, header, &msg).unwrap();
    } else {
        mavlink::write_v1_msg(&mut buf, header, &msg).unwrap();
    }
    match rng.below(100) {
        // As encoded.
        0..=39 => {}
        // Payload bytes changed, CRC fixed: odd values reach the vehicle.
        40..=59 => {
            let r = payload_range(&buf);
            if !r.is_empty() {
                for _ in 0..1 + rng.below(3) {
                    let i = r.start + rng.below(r.len() as u64) as usize;
                    buf[i] = rng.next() as u8;
                }
                reseal(&mut buf);
            }
        }
        // A NaN written over a float-aligned spot, CRC fixed.
        60..=69 => {
            let r = payload_range(&buf);
            if r.len() >= 4 {
                let slots = (r.len() / 4) as u64;
                let i = r.start + 4 * rng.below(slots) as usize;
                let nan = rng.pick(&[0x7fc0_0000u32, 0x7f80_0000, 0xff80_0000, 0x7f7f_ffff]);
                buf[i..i + 4].copy_from_slice(&nan.to_le_bytes());
                reseal(&mut buf);
            }
        }
        // Random bit flips anywhere (header, length, CRC).
        70..=84 => {
            for _ in 0..1 + rng.below(4) {
                let i = rng.below(buf.len() as u64) as usize;
                buf[i] ^= 1 << rng.below(8);
            }
        }
        // Truncated.
        85..=94 => {
            let keep = rng.below(buf.len() as u64) as usize;
            buf.truncate(keep);
        }
        // Garbage around it.
        _ => {
            let junk: Vec<u8> = (0..rng.below(20)).map(|_| rng.next() as u8).collect();
            if rng.chance(50) {
                buf.splice(0..0, junk);
            } else {
                buf.extend(junk);
            }
        }
    }
    buf
}

fn vehicle(name: &str, engage: Engage, frame: FrameSource) -> Vehicle {
    Vehicle::new(VehicleConfig {
        name: name.into(),
        sysid: 1,
        frame,
        fleet_origin: GeoPoint::new(47.397742, 8.545594, 488.0).unwrap(),
        engage,
        takeoff_alt: 5.0,
        climb_speed: CLIMB_SPEED,
        rate_hz: 20.0,
        position_timeout: Duration::from_millis(500),
        hold_after: Duration::from_secs(2),
        link_timeout: Duration::from_millis(1500),
        announce: false,
        dry_run: false,
    })
}

#[test]
fn mutated_frames_never_panic_and_never_reach_a_setpoint_unsafe() {
    let limits = Limits {
        v_max_h: 3.0,
        v_max_up: 2.0,
        v_max_down: 1.0,
        a_max: 2.0,
        min_alt: Some(1.0),
        dt_max: 0.5,
    };
    let fence = Fence::new(
        FenceShape::Cylinder {
            n: 0.0,
            e: 0.0,
            radius: 15.0,
        },
        -5.0,
        30.0,
        Margins::default(),
    )
    .unwrap();
    let mut vehicles = [
        (
            vehicle("auto-gps", Engage::Auto, FrameSource::GpsOrigin),
            SafetyFilter::new(Some(fence.clone()), limits),
        ),
        (
            vehicle(
                "manual-offset",
                Engage::Manual,
                FrameSource::Configured(Vec3::new(3.0, -2.0, 0.0)),
            ),
            SafetyFilter::new(None, limits),
        ),
    ];
    let mut rng = Rng(0x5AFE_7EA5);
    let mut now = Duration::ZERO;
    let (mut frames, mut decoded, mut nonfinite_positions, mut setpoints, mut moving) =
        (0usize, 0u64, 0u64, 0u64, 0u64);
    let dt = 0.01;
    while frames < FRAMES {
        let mut datagram = Vec::new();
        for _ in 0..1 + rng.below(3) {
            datagram.extend(frame(&mut rng));
            frames += 1;
        }
        let mut msgs = Vec::new();
        decode_datagram(&datagram, |h, m| msgs.push((h, m)));
        decoded += msgs.len() as u64;
        for (_, m) in &msgs {
            if let MavMessage::LOCAL_POSITION_NED(p) = m {
                if ![p.x, p.y, p.z, p.vx, p.vy, p.vz]
                    .iter()
                    .all(|v| v.is_finite())
                {
                    nonfinite_positions += 1;
                }
            }
        }
        // Mostly 10 ms apart; now and then a long silence (link loss).
        now += if rng.below(1000) < 3 {
            Duration::from_secs(2)
        } else {
            Duration::from_secs_f64(dt)
        };
        let cmd = Vec3::new(
            f64::from(evil_f32(&mut rng)),
            f64::from(evil_f32(&mut rng)),
            f64::from(evil_f32(&mut rng)),
        );
        for (v, sf) in vehicles.iter_mut() {
            for (h, m) in &msgs {
                v.handle_message(now, h, m);
            }
            if rng.chance(1) {
                let op = rng.pick(&[Operator::Hold, Operator::Land, Operator::Resume]);
                v.handle_operator(now, op);
            }
            v.start_auto(now);
            let field = v.fleet_position(now).map(|p| {
                let vel = v.velocity().unwrap_or_default();
                sf.apply(dt, p, vel, cmd).v
            });
            v.handle_tick(now, field);
            while let Some((_, out)) = v.poll_transmit() {
                if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) = out {
                    setpoints += 1;
                    let (vx, vy, vz) = (f64::from(sp.vx), f64::from(sp.vy), f64::from(sp.vz));
                    assert!(vx.is_finite() && vy.is_finite() && vz.is_finite(), "{sp:?}");
                    assert!(vx.hypot(vy) <= limits.v_max_h + 1e-5, "{sp:?}");
                    assert!(vz <= limits.v_max_down + 1e-5, "{sp:?}");
                    assert!(vz >= -limits.v_max_up.max(CLIMB_SPEED) - 1e-5, "{sp:?}");
                    if vx.hypot(vy) > 0.0 {
                        moving += 1;
                    }
                }
            }
        }
    }
    eprintln!(
        "{frames} frames, {decoded} decoded, {nonfinite_positions} non-finite positions, \
         {setpoints} setpoints ({moving} moving)"
    );
    // The run must actually have exercised the path it claims to.
    assert!(frames >= FRAMES);
    assert!(decoded > (FRAMES / 2) as u64, "decoded {decoded}");
    assert!(
        nonfinite_positions > 1_000,
        "non-finite positions decoded: {nonfinite_positions}"
    );
    assert!(setpoints > 10_000, "setpoints {setpoints}");
    assert!(moving > 1_000, "setpoints with horizontal motion {moving}");
}
