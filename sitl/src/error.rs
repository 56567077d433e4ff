//! Errors at the SITL's boundaries: configuration and sockets.

use std::net::SocketAddr;

/// Why a fleet could not start or run.
#[derive(Debug, thiserror::Error)]
pub enum SitlError {
    /// The fleet configuration is inconsistent; the message says what to use.
    #[error("{0}")]
    Config(String),
    /// A vehicle's UDP socket could not be bound.
    #[error("vehicle {system_id}: cannot bind UDP {addr}: {source}")]
    Bind {
        /// System id of the vehicle.
        system_id: u8,
        /// The address that was tried.
        addr: SocketAddr,
        /// The OS error.
        source: std::io::Error,
    },
    /// The tokio runtime could not be built (CLI only).
    #[error("cannot start the async runtime: {0}")]
    Runtime(std::io::Error),
}
