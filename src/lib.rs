//! formationd: a MAVLink offboard guidance daemon that flies multirotors in formation.
//!
//! The map (data flows one way: link -> vehicle -> peers -> field -> limits -> setpoint -> link):
//!
//! - [`field`]: the formation field of SPEC section 1; pure maths, no I/O, no clock.

pub mod centre;
pub mod check;
pub mod config;
pub mod field;
pub mod simulate;
