//! formationd: a MAVLink offboard guidance daemon that flies multirotors in formation.
//!
//! The map (data flows one way: link -> vehicle -> peers -> field -> limits -> setpoint -> link):
//!
//! - [`field`]: the formation field of SPEC section 1; pure maths, no I/O, no clock.
//! - [`centre`]: where the formation centre is at time t (static, waypoints).
//! - [`config`]: TOML -> typed, validated `Config`; errors name file, key and why.
//! - [`check`]: the derived values `formationd check` prints.
//! - [`vehicle`]: one vehicle's guidance state machine (handshake, freshness, modes, engage, failsafes); sans-IO.
//! - [`link`]: the tokio driver: UDP links to autopilots and peers, the control socket, the timer, shutdown.
//! - [`demo`]: `formationd demo`: the bundled SITL fleet and the daemon in one process.
//! - [`live`]: `formationd check --live`: probe each vehicle, commanding nothing.
//! - [`daemon`]: the sans-IO core: own vehicles, peer table, centre and field at each tick.
//! - [`simulate`]: the offline runner: the same field, particles, no sockets.
//! - [`frame`]: WGS-84 points, PX4/ArduPilot local projections, each vehicle's frame into the fleet frame (SPEC 3.1); pure maths.
//! - [`peerwire`]: the peer-exchange wire format, MAVLink 2 `LOCAL_POSITION_NED` frames, optionally signed (SPEC 3.3); sans-IO.
//! - [`peers`]: the peer table: who is where, since when, active, obstacle or forgotten (SPEC 3.3); sans-IO.
//! - [`log`]: the per-agent per-step CSV log: its header, a buffered writer and a checked reader.
//! - [`plot`]: SVG figures (three views, weighted distance, pair distances, speed) from a CSV log.
//! - [`report`]: a self-contained HTML report (parameters, summary, the figures inline).
//! - [`tlog`]: `.tlog` telemetry files (each MAVLink frame after its 64-bit microsecond timestamp).
//! - [`progress`]: a progress bar on a terminal, plain periodic lines otherwise.
//! - [`safety`]: the layer after the field (SPEC 7): geofence, speed/slew limits, breach, separation monitor, health gate, autopilot failsafe warnings; pure.

pub mod centre;
pub mod check;
pub mod config;
pub mod daemon;
pub mod demo;
pub mod field;
pub mod frame;
pub mod link;
pub mod live;
pub mod log;
pub mod peers;
pub mod peerwire;
pub mod plot;
pub mod progress;
pub mod report;
pub mod safety;
pub mod simulate;
pub mod tlog;
pub mod vehicle;
