//! The formation field of SPEC section 1: pure maths.
//!
//! Everything here is a function of a snapshot (own position, centre, the
//! other agents' positions and the parameters) and returns a velocity. No I/O,
//! no clock, no globals: the same inputs give the same bits.
//!
//! All positions are in the fleet frame (local NED, metres); velocities in
//! m/s. Other agents' contributions are summed in ascending id order
//! (SPEC section 0), whatever order they are given in, so the naive
//! neighbour sum ([`fleet_tick_naive`]) and the grid search
//! ([`FleetGrid`], [`NeighbourGrid`]) give the
//! same bits.

mod avoid;
mod command;
mod grid;
mod shape;

pub use avoid::{pair_push, AvoidTerm};
pub use command::{
    agent_command, agent_command_with, cap, fleet_tick, fleet_tick_naive, AgentInput, FieldParams,
    Obstacle, Terms,
};
pub use grid::{fleet_tick_grid, FleetGrid, NeighbourGrid, GRID_MIN_AGENTS};
pub use shape::{Shape, ShapeKind};

use nalgebra::Vector3;

/// A 3-vector in the fleet frame (north, east, down).
pub type Vec3 = Vector3<f64>;

/// Below this length a vector is treated as zero (agent at the centre,
/// coincident agents).
pub const EPS_LEN: f64 = 1e-9;

/// A fleet-frame axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    /// North (thesis x).
    North,
    /// East (thesis y).
    East,
    /// Down (thesis z).
    Down,
}

impl Axis {
    /// Index of the axis in a NED vector.
    pub fn index(self) -> usize {
        match self {
            Axis::North => 0,
            Axis::East => 1,
            Axis::Down => 2,
        }
    }

    /// The axis' name as written in configuration files.
    pub fn name(self) -> &'static str {
        match self {
            Axis::North => "north",
            Axis::East => "east",
            Axis::Down => "down",
        }
    }
}

/// The unit vector of the first axis that is not held (north, else east,
/// else down): the fallback direction of SPEC 1.2 and 1.4.
pub fn first_free_axis(held: Option<Axis>) -> Vec3 {
    match held {
        Some(Axis::North) => Vec3::new(0.0, 1.0, 0.0),
        _ => Vec3::new(1.0, 0.0, 0.0),
    }
}

/// How the dispersion part enters the command (SPEC 1.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Dispersion {
    /// The thesis' dispersion `D` as it is: pushes agents somewhat outside the band.
    Thesis,
    /// Only the part of `D` tangent to the level surface: agents stay in the band.
    Surface,
}

impl Dispersion {
    /// The mode's name as written in configuration files.
    pub fn name(self) -> &'static str {
        match self {
            Dispersion::Thesis => "thesis",
            Dispersion::Surface => "surface",
        }
    }
}
