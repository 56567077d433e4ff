//! The bundled SITL stand-in fleet (SPEC section 4): N simulated multirotors
//! that speak MAVLink as PX4 or ArduPilot do, in one process, so that the
//! daemon and the usual MAVLink tools can be tested with no autopilot.
//!
//! The map (edges swapped, core shared):
//!
//! - [`vehicle`]: one vehicle and its autopilot personality, **sans-IO**:
//!   `handle_message(now, ..)`, `handle_tick(now)`, `poll_transmit()`,
//!   `next_deadline()`. Arming, modes, failsafes, setpoints, parameters and
//!   telemetry live here, where tests drive them with a fake clock.
//! - [`kinematics`]: the point-mass model (time constant, acceleration and
//!   speed limits, ground, landed state).
//! - [`geo`]: each personality's projection between local NED and
//!   latitude/longitude (SPEC 3.1), independent of the daemon's.
//! - [`params`]: the parameter table and each autopilot's wire encoding.
//! - [`codec`]: MAVLink 1/2 frames in datagrams, malformed input counted and
//!   dropped.
//! - [`fleet`]: the tokio UDP driver: one socket per vehicle on the PX4 SITL
//!   port layout, loss, latency, kill and reboot, at start and at run time.
//! - [`cli`]: `formationd sitl` arguments and the entry point.
//! - [`rng`]: the deterministic generator behind noise and loss.
//!
//! Only [`fleet`] and [`cli`] read the OS clock or touch sockets.

pub mod cli;
pub mod codec;
pub mod error;
pub mod fleet;
pub mod geo;
pub mod kinematics;
pub mod params;
pub mod rng;
pub mod vehicle;

pub use error::SitlError;
pub use fleet::{run_fleet, Fault, Fleet, FleetConfig, FleetHandle, FleetStats, VehicleStats};
pub use geo::GeoPoint;
pub use kinematics::Kinematics;
pub use vehicle::{Mode, Noise, Personality, SimVehicle, Telemetry, VehicleConfig};

/// The message set the SITL speaks: `mavlink::dialects::common::MavMessage`.
pub use mavlink::dialects::common::MavMessage;
