//! formationd: a MAVLink offboard guidance daemon that flies multirotors in formation.
//!
//! The map (data flows one way: link -> vehicle -> peers -> field -> limits -> setpoint -> link):
//!
//! - [`field`]: the formation field of SPEC section 1; pure maths, no I/O, no clock.
//! - [`log`]: the per-agent per-step CSV log: its header, a buffered writer and a checked reader.
//! - [`plot`]: SVG figures (three views, weighted distance, pair distances, speed) from a CSV log.
//! - [`report`]: a self-contained HTML report (parameters, summary, the figures inline).
//! - [`tlog`]: `.tlog` telemetry files (each MAVLink frame after its 64-bit microsecond timestamp).
//! - [`progress`]: a progress bar on a terminal, plain periodic lines otherwise.

pub mod log;
pub mod plot;
pub mod progress;
pub mod report;
pub mod tlog;
