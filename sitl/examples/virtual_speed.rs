//! How fast the sans-IO vehicles run in virtual time (not a test): N PX4
//! vehicles streaming LOCAL_POSITION_NED at 50 Hz, flown with velocity
//! setpoints at 20 Hz in OFFBOARD, for S simulated seconds, no sockets.
//!
//! ```text
//! cargo run --release -p formationd-sitl --example virtual_speed -- 200 60
//! ```
#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use formationd_sitl::geo::GeoPoint;
use formationd_sitl::vehicle::{msg_id, Personality, SimVehicle, VehicleConfig};
use formationd_sitl::MavMessage;
use mavlink::dialects::common::{
    MavCmd, MavFrame, PositionTargetTypemask, COMMAND_LONG_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::MavHeader;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let n: u8 = a.get(1).and_then(|s| s.parse().ok()).unwrap_or(200);
    let secs: u64 = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(60);
    let reference = GeoPoint {
        lat_deg: 47.397_742,
        lon_deg: 8.545_594,
        alt_m: 488.0,
    };
    let gcs = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    let mut fleet: Vec<SimVehicle> = (1..=n)
        .map(|id| {
            SimVehicle::new(VehicleConfig::new(
                Personality::Px4,
                id,
                reference,
                (0.0, 5.0 * f64::from(id)),
            ))
        })
        .collect();
    let cmd = |id: u8, command: MavCmd, p: [f32; 3]| {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command,
            param1: p[0],
            param2: p[1],
            param3: p[2],
            target_system: id,
            target_component: 1,
            ..Default::default()
        })
    };
    let sp = |id: u8, vz: f32| {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            vx: 1.0,
            vz,
            type_mask: PositionTargetTypemask::from_bits_retain(3527),
            target_system: id,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        })
    };
    let wall = Instant::now();
    let mut now = Duration::ZERO;
    let mut next_sp = Duration::ZERO;
    let end = Duration::from_secs(secs);
    let mut out = 0u64;
    let mut step = 0u64;
    for v in fleet.iter_mut() {
        let id = v.system_id();
        v.handle_message(
            now,
            &gcs,
            &cmd(
                id,
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [msg_id::LOCAL_POSITION_NED as f32, 20_000.0, 0.0],
            ),
        );
    }
    while now < end {
        // Advance to the earliest deadline of any vehicle or the setpoint clock.
        let next = fleet
            .iter()
            .map(SimVehicle::next_deadline)
            .min()
            .unwrap_or(end)
            .min(next_sp);
        now = next.max(now);
        if now >= next_sp {
            step += 1;
            for v in fleet.iter_mut() {
                let id = v.system_id();
                v.handle_message(
                    now,
                    &gcs,
                    &sp(
                        id,
                        if now < Duration::from_secs(5) {
                            -1.0
                        } else {
                            0.0
                        },
                    ),
                );
                if step == 10 {
                    v.handle_message(
                        now,
                        &gcs,
                        &cmd(id, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0]),
                    );
                    v.handle_message(
                        now,
                        &gcs,
                        &cmd(id, MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 6.0, 0.0]),
                    );
                }
            }
            next_sp += Duration::from_millis(50);
        }
        for v in fleet.iter_mut() {
            if v.next_deadline() <= now {
                v.handle_tick(now);
            }
            while v.poll_transmit().is_some() {
                out += 1;
            }
        }
    }
    let w = wall.elapsed().as_secs_f64();
    let p = fleet[0].local_position();
    println!(
        "{n} vehicles, {secs} simulated s in {w:.2} s wall: {:.0}x real time, {out} messages out; vehicle 1 at {:.1} N {:.1} D, mode {:?}",
        secs as f64 / w,
        p[0],
        p[2],
        fleet[0].mode()
    );
}
