//! What the single-link tests (TCP, serial, signing) share: a SITL vehicle
//! model standing in for the autopilot at the far end of the transport, a
//! one-vehicle flight configuration and a runtime.
#![allow(dead_code, clippy::unwrap_used)]

use std::path::Path;

use formationd::config::Config;
use formationd_sitl::{Personality, SimVehicle, VehicleConfig};

/// A vehicle model (system 1) at PX4 SITL's default home.
pub fn sim_vehicle(personality: Personality) -> SimVehicle {
    let reference = formationd_sitl::GeoPoint {
        lat_deg: 47.397742,
        lon_deg: 8.545594,
        alt_m: 488.0,
    };
    SimVehicle::new(VehicleConfig::new(personality, 1, reference, (0.0, 0.0)))
}

/// The demo's sphere with one auto-engaging vehicle on `connection`;
/// `extra` lines go into its `[[vehicle]]` block.
pub fn one_vehicle(connection: &str, extra: &str) -> Config {
    let text = format!(
        "[formation]\nr_star = 20\ndr_in = 2\ndr_out = 2\ndr_avoid = 3\nr_spacing = \"auto\"\ngain = 8\nv_max = 5\n\
         [centre]\nposition = {{ n = 0, e = 0, alt = 30 }}\n\
         [daemon]\nengage = \"auto\"\nstatus_interval = 1000\n\
         [[vehicle]]\nsysid = 1\nconnection = \"{connection}\"\noffset = {{ n = 0, e = 0, alt = 0 }}\n{extra}"
    );
    Config::parse(&text, Path::new("one-vehicle.toml")).unwrap()
}

/// A two-thread runtime, as `formationd` uses.
pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}
