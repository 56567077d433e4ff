//! The auto-engage health gate (`safety::health_check`) read from a real
//! vehicle state machine: refused with every reason before the handshake,
//! passed once positions, origin and battery arrive, refused again for a
//! flat battery or a stale position.

#![allow(clippy::unwrap_used)]

use std::time::Duration;

use formationd::frame::{FrameSource, GeoPoint};
use formationd::vehicle::{Engage, Vehicle, VehicleConfig};
use mavlink::dialects::common::{
    MavAutopilot, MavMessage, MavModeFlag, MavState, MavType, GPS_GLOBAL_ORIGIN_DATA,
    HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
};
use mavlink::MavHeader;

fn vehicle(name: &str, engage: Engage, frame: FrameSource) -> Vehicle {
    Vehicle::new(VehicleConfig {
        name: name.into(),
        sysid: 1,
        frame,
        fleet_origin: GeoPoint::new(47.397742, 8.545594, 488.0).unwrap(),
        engage,
        takeoff_alt: 5.0,
        climb_speed: 1.5,
        rate_hz: 20.0,
        position_timeout: Duration::from_millis(500),
        hold_after: Duration::from_secs(2),
        link_timeout: Duration::from_millis(1500),
        announce: false,
        dry_run: false,
    })
}

#[test]
fn the_health_gate_reads_a_vehicle() {
    use formationd::safety::{health_check, HealthInputs, HealthProblem};
    let v = vehicle("fresh", Engage::Auto, FrameSource::GpsOrigin);
    let got = health_check(&HealthInputs::from_vehicle(&v, Duration::ZERO, Some(30)));
    assert_eq!(
        got,
        Err(vec![
            HealthProblem::LinkDown,
            HealthProblem::BatteryUnknown { min: 30 },
            HealthProblem::NoPosition,
            HealthProblem::NoGpsOrigin,
        ])
    );
}

#[test]
fn the_health_gate_passes_a_handshaken_vehicle_and_refuses_a_flat_battery() {
    use formationd::safety::{health_check, HealthInputs, HealthProblem};
    use mavlink::dialects::common::SYS_STATUS_DATA;
    let mut v = vehicle("ok", Engage::Auto, FrameSource::GpsOrigin);
    let h = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let t = Duration::from_millis(100);
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    });
    let origin = MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
        latitude: 473_977_420,
        longitude: 85_455_940,
        altitude: 488_000,
    });
    let pos = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA::default());
    let battery = |pct: i8| {
        MavMessage::SYS_STATUS(SYS_STATUS_DATA {
            battery_remaining: pct,
            ..Default::default()
        })
    };
    for m in [hb, origin, pos, battery(80)] {
        v.handle_message(t, &h, &m);
    }
    let at = t + Duration::from_millis(50);
    assert_eq!(
        health_check(&HealthInputs::from_vehicle(&v, at, Some(30))),
        Ok(())
    );
    v.handle_message(t, &h, &battery(12));
    assert_eq!(
        health_check(&HealthInputs::from_vehicle(&v, at, Some(30))),
        Err(vec![HealthProblem::BatteryLow {
            remaining: 12,
            min: 30
        }])
    );
    // A second later the position is stale.
    let late = t + Duration::from_secs(1);
    assert!(matches!(
        health_check(&HealthInputs::from_vehicle(&v, late, None)).unwrap_err()[..],
        [HealthProblem::PositionStale { .. }]
    ));
}
