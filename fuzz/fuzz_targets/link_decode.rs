//! Autopilot datagrams: `link::decode_datagram` must never panic, never
//! yield more frames than the bytes can hold, and every
//! `LOCAL_POSITION_NED` it yields must either be finite or be refused by the
//! vehicle state machine (checked by feeding it one).
#![no_main]

use std::time::Duration;

use formationd::frame::{FrameSource, GeoPoint};
use formationd::link::decode_datagram;
use formationd::vehicle::{Engage, Vehicle, VehicleConfig};
use libfuzzer_sys::fuzz_target;
use mavlink::dialects::common::MavMessage;

fuzz_target!(|data: &[u8]| {
    let mut frames = Vec::new();
    let bad = decode_datagram(data, |h, m| frames.push((h, m)));
    // A MAVLink frame is at least 8 bytes (v1 header + CRC).
    assert!(frames.len() <= data.len() / 8 + 1);
    assert!(bad <= 256);
    let mut v = Vehicle::new(VehicleConfig {
        name: "fuzz".into(),
        sysid: 1,
        frame: FrameSource::GpsOrigin,
        fleet_origin: GeoPoint {
            lat_deg: 47.397742,
            lon_deg: 8.545594,
            alt_m: 488.0,
        },
        engage: Engage::Auto,
        takeoff_alt: 5.0,
        climb_speed: 1.5,
        rate_hz: 20.0,
        position_timeout: Duration::from_millis(500),
        hold_after: Duration::from_secs(2),
        link_timeout: Duration::from_millis(1500),
        announce: true,
        dry_run: false,
    });
    let mut now = Duration::ZERO;
    for (h, m) in &frames {
        now += Duration::from_millis(10);
        v.handle_message(now, h, m);
        v.start_auto(now);
        v.handle_tick(
            now,
            v.fleet_position(now)
                .map(|_| formationd::field::Vec3::new(1.0, 0.0, 0.0)),
        );
        if let Some(p) = v.fleet_position(now) {
            assert!(p.iter().all(|x| x.is_finite()), "{p:?}");
        }
        while let Some((_, out)) = v.poll_transmit() {
            if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) = out {
                assert!(sp.vx.is_finite() && sp.vy.is_finite() && sp.vz.is_finite());
            }
        }
    }
});
