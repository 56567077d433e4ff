//! TOML configuration -> a typed, validated [`Config`].
//!
//! Parsing is strict (`deny_unknown_fields`) and every value is range-checked
//! before anything runs. Errors name the file, the key, the value and the
//! reason (`config/demo.toml: formation.dr_in = -2: must be > 0`); syntax
//! and type errors carry the line and column from the TOML parser.
//!
//! Units: metres, seconds, m/s. Positions are written `{ n, e, alt }` with
//! `alt` up-positive metres above the fleet origin (SPEC section 0); they are
//! turned into fleet-frame NED (`down = -alt`) here and nowhere else.

use std::collections::BTreeSet;
use std::fmt;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::field::{Axis, Dispersion, Shape, Vec3};
use crate::safety::{
    BreachAction, Fence, FenceError, FenceShape, Limits, Margins, DEFAULT_A_MAX, DEFAULT_DT_MAX,
    DEFAULT_HARD_MARGIN, DEFAULT_RETURN_SPEED, DEFAULT_SOFT_MARGIN, DEFAULT_V_MAX_DOWN,
    DEFAULT_V_MAX_H, DEFAULT_V_MAX_UP,
};

/// Default `gain`, m/s per unit of field (the thesis' 1).
pub const DEFAULT_GAIN: f64 = 1.0;
/// Default `gamma` and `lambda` (a sphere).
pub const DEFAULT_RATIO: f64 = 1.0;
/// Default dispersion mode for flying.
pub const DEFAULT_DISPERSION: Dispersion = Dispersion::Surface;
/// Default simulation step, seconds.
pub const DEFAULT_DT: f64 = 1.0;
/// Default number of simulation steps.
pub const DEFAULT_STEPS: u64 = 10_000;
/// Default random seed.
pub const DEFAULT_SEED: u64 = 1;
/// Most agents a simulation may hold (ids are u32; this keeps memory sane).
pub const MAX_SIM_AGENTS: usize = 100_000;

/// What went wrong loading a configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Io {
        /// The file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML, or a value has the wrong type or an
    /// unknown key (the message carries line and column).
    #[error("{file}: {message}")]
    Syntax {
        /// The file.
        file: PathBuf,
        /// The parser's message, with line and column.
        message: String,
    },
    /// One or more values are out of range or inconsistent.
    #[error("{}", format_problems(file, problems))]
    Invalid {
        /// The file.
        file: PathBuf,
        /// Every problem found, in file order.
        problems: Vec<Problem>,
    },
}

/// One invalid value.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    /// The dotted key, e.g. `formation.dr_in`.
    pub key: String,
    /// The value as written (or derived), for the message.
    pub value: String,
    /// Why it is refused.
    pub reason: String,
}

fn format_problems(file: &Path, problems: &[Problem]) -> String {
    problems
        .iter()
        .map(|p| format!("{}: {} = {}: {}", file.display(), p.key, p.value, p.reason))
        .collect::<Vec<_>>()
        .join("\n")
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} = {}: {}", self.key, self.value, self.reason)
    }
}

/// A position as people write it: north, east metres and `alt` up-positive
/// metres above the fleet origin.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Position {
    /// North, metres.
    pub n: f64,
    /// East, metres.
    pub e: f64,
    /// Altitude above the fleet origin, metres, up-positive.
    pub alt: f64,
}

impl Position {
    /// The fleet-frame NED vector (`down = -alt`).
    pub fn ned(&self) -> Vec3 {
        Vec3::new(self.n, self.e, -self.alt)
    }

    fn is_finite(&self) -> bool {
        self.n.is_finite() && self.e.is_finite() && self.alt.is_finite()
    }
}

impl fmt::Display for Position {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{{ n = {}, e = {}, alt = {} }}",
            self.n, self.e, self.alt
        )
    }
}

/// `r_spacing`: a number of metres, or `"auto"` (SPEC 1.5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Spacing {
    /// A fixed dispersion radius, metres.
    Fixed(f64),
    /// `sqrt(A / N)` for the current team size, floored at `1.5 dr_avoid`.
    Auto,
}

impl fmt::Display for Spacing {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Spacing::Fixed(v) => write!(f, "{v}"),
            Spacing::Auto => write!(f, "\"auto\""),
        }
    }
}

impl<'de> Deserialize<'de> for Spacing {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = Spacing;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a number of metres or \"auto\"")
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> Result<Spacing, E> {
                Ok(Spacing::Fixed(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Spacing, E> {
                Ok(Spacing::Fixed(v as f64))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Spacing, E> {
                Ok(Spacing::Fixed(v as f64))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Spacing, E> {
                if v == "auto" {
                    Ok(Spacing::Auto)
                } else {
                    Err(E::invalid_value(serde::de::Unexpected::Str(v), &self))
                }
            }
        }
        d.deserialize_any(V)
    }
}

/// The formation parameters of SPEC section 1 (thesis names).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Formation {
    /// The band: r_star, gamma, lambda, dr_in, dr_out.
    pub shape: Shape,
    /// Collision radius, metres.
    pub dr_avoid: f64,
    /// Dispersion radius.
    pub r_spacing: Spacing,
    /// m/s per unit of field.
    pub gain: f64,
    /// Speed cap, m/s.
    pub v_max: f64,
    /// Dispersion mode.
    pub dispersion: Dispersion,
    /// Collision part first (SPEC 7); `None` = the command's default (on
    /// when flying, off in `simulate`).
    pub avoid_priority: Option<bool>,
}

impl Formation {
    /// `r_spacing` for a team of `n`, with the auto floor applied; the bool
    /// says whether the floor was hit (the caller warns).
    pub fn spacing_for(&self, n: usize) -> (f64, bool) {
        match self.r_spacing {
            Spacing::Fixed(v) => (v, false),
            Spacing::Auto => {
                let raw = self.shape.auto_spacing(n);
                let floor = Shape::auto_spacing_floor(self.dr_avoid);
                if raw < floor {
                    (floor, true)
                } else {
                    (raw, false)
                }
            }
        }
    }

    /// The largest distance at which another agent or obstacle can act.
    pub fn capacity(&self) -> f64 {
        self.shape.capacity(self.dr_avoid)
    }
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFormation {
    r_star: Option<f64>,
    gamma: Option<f64>,
    lambda: Option<f64>,
    dr_in: Option<f64>,
    dr_out: Option<f64>,
    dr_avoid: Option<f64>,
    r_spacing: Option<Spacing>,
    gain: Option<f64>,
    v_max: Option<f64>,
    dispersion: Option<Dispersion>,
    avoid_priority: Option<bool>,
}

impl RawFormation {
    /// Overlay `patch` on `self` (for a `set` event).
    fn patched(&self, patch: &RawFormation) -> RawFormation {
        RawFormation {
            r_star: patch.r_star.or(self.r_star),
            gamma: patch.gamma.or(self.gamma),
            lambda: patch.lambda.or(self.lambda),
            dr_in: patch.dr_in.or(self.dr_in),
            dr_out: patch.dr_out.or(self.dr_out),
            dr_avoid: patch.dr_avoid.or(self.dr_avoid),
            r_spacing: patch.r_spacing.or(self.r_spacing),
            gain: patch.gain.or(self.gain),
            v_max: patch.v_max.or(self.v_max),
            dispersion: patch.dispersion.or(self.dispersion),
            avoid_priority: patch.avoid_priority.or(self.avoid_priority),
        }
    }
}

/// When the centre starts along its waypoints (SPEC 1.7).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WaypointStart {
    /// At the start of the run (t = 0 of a simulation).
    Immediately,
    /// When the formation has first formed (single process only).
    WhenFormed,
    /// At a UTC instant, seconds since the UNIX epoch.
    At(f64),
}

/// Where the formation centre is (SPEC 1.7).
#[derive(Debug, Clone, PartialEq)]
pub enum CentreMotion {
    /// Fixed at a point (fleet frame, NED).
    Static(Vec3),
    /// Along waypoints (fleet frame, NED) at a speed (m/s).
    Waypoints {
        /// The points; the centre starts at the first.
        points: Vec<Vec3>,
        /// Speed along the path, m/s.
        speed: f64,
        /// Go back to the first point after the last, and again.
        looped: bool,
        /// When the motion begins.
        start: WaypointStart,
    },
    /// On a target vehicle (its GLOBAL_POSITION_INT), plus an offset.
    Follow {
        /// The target's MAVLink system id.
        sysid: u8,
        /// Offset from the target (fleet frame, NED metres).
        offset: Vec3,
    },
}

/// The centre block.
#[derive(Debug, Clone, PartialEq)]
pub struct CentreConfig {
    /// How it moves.
    pub motion: CentreMotion,
    /// Add the centre's velocity to every command.
    pub feedforward: bool,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
enum RawStart {
    Word(String),
    At(toml::value::Datetime),
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFollow {
    sysid: i64,
    offset: Option<Position>,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCentre {
    position: Option<Position>,
    waypoints: Option<Vec<Position>>,
    speed: Option<f64>,
    #[serde(rename = "loop")]
    looped: Option<bool>,
    start: Option<RawStart>,
    follow: Option<RawFollow>,
    feedforward: Option<bool>,
}

/// Where the simulated agents start.
#[derive(Debug, Clone, PartialEq)]
pub enum InitialPositions {
    /// Uniformly at random in a box of `+- half_width` around the centre.
    RandomBox {
        /// How many agents.
        agents: usize,
        /// Half-width of the box, metres.
        half_width: f64,
    },
    /// Exactly these (fleet frame, NED); ids 1, 2, ... in order.
    Explicit(Vec<Vec3>),
}

/// Something that happens at a step of a simulation.
#[derive(Debug, Clone, PartialEq)]
pub enum EventAction {
    /// A new agent (next free id) at a position, or at random in the start box.
    Add(Option<Vec3>),
    /// The agent with this id leaves.
    Remove(u32),
    /// Formation parameters change to these (already validated).
    Set(Formation),
}

/// An event and its step.
#[derive(Debug, Clone, PartialEq)]
pub struct SimEvent {
    /// The step at whose start it happens.
    pub step: u64,
    /// What happens.
    pub action: EventAction,
}

/// The `[simulate]` block.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulateConfig {
    /// Time step, seconds.
    pub dt: f64,
    /// Number of steps.
    pub steps: u64,
    /// Seed of the random start positions.
    pub seed: u64,
    /// Start positions.
    pub initial: InitialPositions,
    /// The axis held at the centre's value (planar run).
    pub planar: Option<Axis>,
    /// Events, in step order.
    pub events: Vec<SimEvent>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
enum RawAdd {
    Word(String),
    At(Position),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEvent {
    step: i64,
    add: Option<RawAdd>,
    remove: Option<i64>,
    set: Option<RawFormation>,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSimulate {
    dt: Option<f64>,
    steps: Option<i64>,
    seed: Option<i64>,
    agents: Option<i64>,
    #[serde(rename = "box")]
    half_width: Option<f64>,
    positions: Option<Vec<Position>>,
    planar: Option<Axis>,
    #[serde(default)]
    events: Vec<RawEvent>,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDaemon {
    rate_hz: Option<f64>,
    engage: Option<String>,
    takeoff_alt: Option<f64>,
    climb_speed: Option<f64>,
    position_timeout: Option<f64>,
    hold_after: Option<f64>,
    link_timeout: Option<f64>,
    control_socket: Option<PathBuf>,
    status_interval: Option<f64>,
    log: Option<PathBuf>,
    tlog: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawOrigin {
    lat: f64,
    lon: f64,
    alt: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawVehicle {
    name: Option<String>,
    sysid: i64,
    connection: String,
    local_port: Option<i64>,
    offset: Option<Position>,
    breach_action: Option<String>,
    key_file: Option<PathBuf>,
    link_id: Option<i64>,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSafety {
    v_max_h: Option<f64>,
    v_max_up: Option<f64>,
    v_max_down: Option<f64>,
    a_max: Option<f64>,
    dt_max: Option<f64>,
    min_alt: Option<f64>,
    battery_min: Option<i64>,
    breach_action: Option<String>,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawNorthEast {
    n: f64,
    e: f64,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLatLon {
    lat: f64,
    lon: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFence {
    kind: String,
    points: Option<Vec<RawNorthEast>>,
    points_geo: Option<Vec<RawLatLon>>,
    centre: Option<RawNorthEast>,
    radius: Option<f64>,
    floor_alt: Option<f64>,
    ceiling_alt: Option<f64>,
    soft_margin: Option<f64>,
    hard_margin: Option<f64>,
    return_speed: Option<f64>,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPeers {
    listen: Option<String>,
    send: Option<Vec<String>>,
    timeout: Option<f64>,
    forget: Option<f64>,
    obstacle_growth: Option<f64>,
    obstacle_radius_max: Option<f64>,
    max_speed: Option<f64>,
    roster: Option<Vec<i64>>,
    key_file: Option<PathBuf>,
    link_id: Option<i64>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    formation: RawFormation,
    centre: Option<RawCentre>,
    simulate: Option<RawSimulate>,
    daemon: Option<RawDaemon>,
    fleet_origin: Option<RawOrigin>,
    #[serde(default)]
    vehicle: Vec<RawVehicle>,
    peers: Option<RawPeers>,
    safety: Option<RawSafety>,
    fence: Option<RawFence>,
}

/// Upper bound of the flying part's times, heights and speeds.
pub const MAX_FLIGHT_VALUE: f64 = 1e6;
/// Default control rate, Hz (SPEC 3: PX4 needs more than 2 Hz).
pub const DEFAULT_RATE_HZ: f64 = 20.0;
/// Default take-off height, metres above where the vehicle was armed.
pub const DEFAULT_TAKEOFF_ALT: f64 = 5.0;
/// Default PX4 take-off climb speed, m/s.
pub const DEFAULT_CLIMB_SPEED: f64 = 1.5;
/// Default own-position freshness limit, seconds.
pub const DEFAULT_POSITION_TIMEOUT: f64 = 0.5;
/// Default stale time before hold, seconds.
pub const DEFAULT_HOLD_AFTER: f64 = 2.0;
/// Default link silence before the link counts as lost, seconds.
pub const DEFAULT_LINK_TIMEOUT: f64 = 1.5;
/// Default status line period, seconds.
pub const DEFAULT_STATUS_INTERVAL: f64 = 5.0;
/// Default peer listen address.
pub const DEFAULT_PEER_LISTEN: &str = "0.0.0.0:15600";

/// How the daemon reaches one autopilot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Connection {
    /// Bind this address and answer whoever sends (the autopilot speaks first).
    UdpIn(std::net::SocketAddr),
    /// Send to this address from a fixed local port (we speak first).
    UdpOut {
        /// The autopilot's address.
        remote: std::net::SocketAddr,
        /// Our fixed local port (0 = any, not recommended: PX4 latches onto
        /// the first client address).
        local_port: u16,
    },
    /// Connect to a TCP server (SITL's 5760, a telemetry radio bridge);
    /// reconnected when it drops.
    TcpOut(std::net::SocketAddr),
    /// A serial device (telemetry radio, USB) at a baud rate.
    Serial {
        /// Device path, e.g. `/dev/ttyACM0`.
        device: PathBuf,
        /// Baud rate.
        baud: u32,
    },
}

/// One `[[vehicle]]`.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleEntry {
    /// Name for logs and operator commands.
    pub name: String,
    /// Expected MAVLink system id.
    pub sysid: u8,
    /// The link.
    pub connection: Connection,
    /// Fixed offset of the estimator origin in the fleet frame (NED), or
    /// `None` to take it from `GPS_GLOBAL_ORIGIN`.
    pub offset: Option<Vec3>,
    /// What the daemon commands when this vehicle is beyond the fence's
    /// hard margin (`[[vehicle]] breach_action`, else `safety.breach_action`).
    pub breach_action: BreachAction,
    /// MAVLink 2 signing key file for this autopilot link: outgoing frames
    /// are signed, incoming ones must be signed with it.
    pub key_file: Option<PathBuf>,
    /// Our signing link id on this link.
    pub link_id: u8,
}

/// The `[safety]` block (SPEC 7).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetySettings {
    /// Speed caps (m/s), acceleration limit (m/s²), `dt_max` (s) and the
    /// minimum altitude (metres up-positive above the fleet origin).
    pub limits: Limits,
    /// Battery minimum before an auto engage, percent.
    pub battery_min: Option<u8>,
    /// The fleet's breach action (hold or land; never rtl).
    pub breach_action: BreachAction,
}

/// The `[daemon]` block.
#[derive(Debug, Clone, PartialEq)]
pub struct DaemonSettings {
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Auto or manual engage.
    pub engage_auto: bool,
    /// Take-off height, metres.
    pub takeoff_alt: f64,
    /// PX4 climb speed, m/s.
    pub climb_speed: f64,
    /// Seconds.
    pub position_timeout: f64,
    /// Seconds.
    pub hold_after: f64,
    /// Seconds.
    pub link_timeout: f64,
    /// Unix socket for `formationd ctl`.
    pub control_socket: Option<PathBuf>,
    /// Status line period, seconds.
    pub status_interval: f64,
    /// Fleet-frame CSV log (the columns of `simulate --out`).
    pub log: Option<PathBuf>,
    /// Directory for one `.tlog` per autopilot link.
    pub tlog: Option<PathBuf>,
}

/// The fleet origin, WGS-84 degrees and metres AMSL.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FleetOrigin {
    /// Latitude, degrees.
    pub lat: f64,
    /// Longitude, degrees.
    pub lon: f64,
    /// Altitude AMSL, metres.
    pub alt: f64,
}

/// The `[peers]` block.
#[derive(Debug, Clone, PartialEq)]
pub struct PeerSettings {
    /// Address the peer socket binds.
    pub listen: std::net::SocketAddr,
    /// Where own positions go (unicast or broadcast).
    pub send: Vec<std::net::SocketAddr>,
    /// Seconds.
    pub timeout: f64,
    /// Seconds.
    pub forget: f64,
    /// m/s.
    pub obstacle_growth: f64,
    /// Metres (default 2 dr_avoid).
    pub obstacle_radius_max: Option<f64>,
    /// Fastest believable peer, m/s.
    pub max_speed: Option<f64>,
    /// Accepted peer system ids.
    pub roster: Option<Vec<u8>>,
    /// Signing key file.
    pub key_file: Option<PathBuf>,
    /// Our signing link id.
    pub link_id: u8,
}

/// Everything `run` needs beyond the formation.
#[derive(Debug, Clone, PartialEq)]
pub struct Flight {
    /// The daemon block.
    pub daemon: DaemonSettings,
    /// The fleet origin, when any vehicle takes its frame from GPS.
    pub fleet_origin: Option<FleetOrigin>,
    /// Own vehicles.
    pub vehicles: Vec<VehicleEntry>,
    /// The peer exchange, if configured.
    pub peers: Option<PeerSettings>,
}

/// A loaded, validated configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// Where it came from (for messages).
    pub source: PathBuf,
    /// The formation parameters.
    pub formation: Formation,
    /// The centre.
    pub centre: CentreConfig,
    /// The offline run, if the file has one.
    pub simulate: Option<SimulateConfig>,
    /// The flying part (`[daemon]`, `[[vehicle]]`, `[peers]`), if any.
    pub flight: Option<Flight>,
    /// The `[safety]` block, if given (without it the daemon derives its
    /// limits from `formation.v_max`).
    pub safety: Option<SafetySettings>,
    /// The `[fence]`, if given (fleet frame).
    pub fence: Option<Fence>,
}

impl Config {
    /// Read and validate a configuration file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            file: path.to_path_buf(),
            source,
        })?;
        Config::parse(&text, path)
    }

    /// Validate configuration text; `source` names it in messages.
    pub fn parse(text: &str, source: &Path) -> Result<Config, ConfigError> {
        let raw: RawConfig = toml::from_str(text).map_err(|e| ConfigError::Syntax {
            file: source.to_path_buf(),
            message: e.to_string().trim_end().to_string(),
        })?;
        let mut v = Validator::default();
        let formation = v.formation("formation", &raw.formation);
        let centre = v.centre(raw.centre.as_ref());
        let simulate = raw
            .simulate
            .as_ref()
            .map(|s| v.simulate(s, &raw.formation, formation.as_ref()));
        if let (Some(f), Some(Some(sim))) = (formation.as_ref(), simulate.as_ref()) {
            v.team_checks(f, sim);
        }
        let safety = raw.safety.as_ref().map(|s| v.safety(s));
        let fence = raw
            .fence
            .as_ref()
            .and_then(|f| v.fence(f, raw.fleet_origin));
        let flight = v.flight(&raw, formation.as_ref(), safety.as_ref());
        if let (Some(f), Some(c), Some(fence)) =
            (formation.as_ref(), centre.as_ref(), fence.as_ref())
        {
            v.band_above_floor(f, &c.motion, fence);
        }
        if !v.problems.is_empty() {
            return Err(ConfigError::Invalid {
                file: source.to_path_buf(),
                problems: v.problems,
            });
        }
        // Without problems every part is present.
        match (formation, centre, simulate) {
            (Some(formation), Some(centre), simulate) => Ok(Config {
                source: source.to_path_buf(),
                formation,
                centre,
                simulate: simulate.flatten(),
                flight,
                safety,
                fence,
            }),
            _ => Err(ConfigError::Invalid {
                file: source.to_path_buf(),
                problems: vec![Problem {
                    key: "formation".into(),
                    value: "?".into(),
                    reason: "incomplete".into(),
                }],
            }),
        }
    }
}

#[derive(Default)]
struct Validator {
    problems: Vec<Problem>,
}

impl Validator {
    fn bad(&mut self, key: &str, value: impl fmt::Display, reason: impl Into<String>) {
        self.problems.push(Problem {
            key: key.to_string(),
            value: value.to_string(),
            reason: reason.into(),
        });
    }

    fn required(&mut self, prefix: &str, name: &str, v: Option<f64>) -> Option<f64> {
        if v.is_none() {
            self.bad(&format!("{prefix}.{name}"), "(missing)", "is required");
        }
        v
    }

    /// Check `v > 0` and finite.
    fn positive(&mut self, key: &str, v: f64) -> bool {
        if !v.is_finite() || v <= 0.0 {
            self.bad(key, v, "must be a finite number > 0");
            false
        } else {
            true
        }
    }

    fn formation(&mut self, prefix: &str, raw: &RawFormation) -> Option<Formation> {
        let before = self.problems.len();
        let r_star = self.required(prefix, "r_star", raw.r_star);
        let dr_in = self.required(prefix, "dr_in", raw.dr_in);
        let dr_out = self.required(prefix, "dr_out", raw.dr_out);
        let dr_avoid = self.required(prefix, "dr_avoid", raw.dr_avoid);
        let v_max = self.required(prefix, "v_max", raw.v_max);
        if raw.r_spacing.is_none() {
            self.bad(
                &format!("{prefix}.r_spacing"),
                "(missing)",
                "is required (metres, or \"auto\")",
            );
        }
        let gamma = raw.gamma.unwrap_or(DEFAULT_RATIO);
        let lambda = raw.lambda.unwrap_or(DEFAULT_RATIO);
        let gain = raw.gain.unwrap_or(DEFAULT_GAIN);
        let k = |n: &str| format!("{prefix}.{n}");
        if let Some(r) = r_star {
            self.positive(&k("r_star"), r);
        }
        if let Some(x) = dr_in {
            if self.positive(&k("dr_in"), x) {
                if let Some(r) = r_star {
                    if x >= r {
                        self.bad(&k("dr_in"), x, format!("must be < r_star ({r})"));
                    }
                }
            }
        }
        if let Some(x) = dr_out {
            self.positive(&k("dr_out"), x);
        }
        self.positive(&k("gamma"), gamma);
        self.positive(&k("lambda"), lambda);
        if let Some(x) = dr_avoid {
            self.positive(&k("dr_avoid"), x);
        }
        self.positive(&k("gain"), gain);
        if let Some(x) = v_max {
            self.positive(&k("v_max"), x);
        }
        if let (Some(Spacing::Fixed(s)), Some(a)) = (raw.r_spacing, dr_avoid) {
            if !s.is_finite() || s <= a {
                self.bad(
                    &k("r_spacing"),
                    s,
                    format!("must be > dr_avoid ({a}), or \"auto\""),
                );
            }
        }
        if self.problems.len() > before {
            return None;
        }
        Some(Formation {
            shape: Shape {
                r_star: r_star?,
                gamma,
                lambda,
                dr_in: dr_in?,
                dr_out: dr_out?,
            },
            dr_avoid: dr_avoid?,
            r_spacing: raw.r_spacing?,
            gain,
            v_max: v_max?,
            dispersion: raw.dispersion.unwrap_or(DEFAULT_DISPERSION),
            avoid_priority: raw.avoid_priority,
        })
    }

    fn position(&mut self, key: &str, p: &Position) -> Option<Vec3> {
        if p.is_finite() {
            Some(p.ned())
        } else {
            self.bad(key, p, "every coordinate must be finite");
            None
        }
    }

    fn centre(&mut self, raw: Option<&RawCentre>) -> Option<CentreConfig> {
        let default = RawCentre::default();
        let raw = raw.unwrap_or(&default);
        let before = self.problems.len();
        let given = [
            raw.position.is_some(),
            raw.waypoints.is_some(),
            raw.follow.is_some(),
        ]
        .iter()
        .filter(|x| **x)
        .count();
        if given > 1 {
            self.bad(
                "centre",
                "{ .. }",
                "give one of position, waypoints or follow, not several",
            );
            return None;
        }
        let waypoint_only = [
            ("centre.speed", raw.speed.is_some()),
            ("centre.loop", raw.looped.is_some()),
            ("centre.start", raw.start.is_some()),
        ];
        if raw.waypoints.is_none() {
            for (key, present) in waypoint_only {
                if present {
                    self.bad(key, "(set)", "only applies with centre.waypoints");
                }
            }
        }
        let motion = if let Some(points) = &raw.waypoints {
            let pts: Vec<Vec3> = points
                .iter()
                .enumerate()
                .filter_map(|(i, p)| self.position(&format!("centre.waypoints[{i}]"), p))
                .collect();
            if points.len() < 2 {
                self.bad(
                    "centre.waypoints",
                    format!("({} points)", points.len()),
                    "needs at least 2 points",
                );
            }
            let speed = match raw.speed {
                Some(s) => {
                    self.positive("centre.speed", s);
                    s
                }
                None => {
                    self.bad(
                        "centre.speed",
                        "(missing)",
                        "is required with waypoints (m/s)",
                    );
                    0.0
                }
            };
            let start = match &raw.start {
                None => WaypointStart::Immediately,
                Some(RawStart::Word(w)) if w == "formed" => WaypointStart::WhenFormed,
                Some(RawStart::Word(w)) if w == "immediately" => WaypointStart::Immediately,
                Some(RawStart::Word(w)) => {
                    self.bad(
                        "centre.start",
                        format!("{w:?}"),
                        "must be \"immediately\", \"formed\" or a UTC date-time like 2026-06-01T10:00:00Z",
                    );
                    WaypointStart::Immediately
                }
                Some(RawStart::At(dt)) => match datetime_to_unix(dt) {
                    Some(t) => WaypointStart::At(t),
                    None => {
                        self.bad(
                            "centre.start",
                            dt,
                            "must be a full date-time with an offset, like 2026-06-01T10:00:00Z",
                        );
                        WaypointStart::Immediately
                    }
                },
            };
            CentreMotion::Waypoints {
                points: pts,
                speed,
                looped: raw.looped.unwrap_or(false),
                start,
            }
        } else if let Some(f) = &raw.follow {
            if !(1..=255).contains(&f.sysid) {
                self.bad(
                    "centre.follow.sysid",
                    f.sysid,
                    "must be a MAVLink system id, 1..255",
                );
            }
            let offset = match &f.offset {
                Some(p) => self.position("centre.follow.offset", p).unwrap_or_default(),
                None => Vec3::zeros(),
            };
            CentreMotion::Follow {
                sysid: u8::try_from(f.sysid).unwrap_or(1),
                offset,
            }
        } else {
            let p = match &raw.position {
                Some(p) => self.position("centre.position", p).unwrap_or_default(),
                None => Vec3::zeros(),
            };
            CentreMotion::Static(p)
        };
        if self.problems.len() > before {
            return None;
        }
        Some(CentreConfig {
            motion,
            feedforward: raw.feedforward.unwrap_or(false),
        })
    }

    fn simulate(
        &mut self,
        raw: &RawSimulate,
        raw_formation: &RawFormation,
        formation: Option<&Formation>,
    ) -> Option<SimulateConfig> {
        let before = self.problems.len();
        let dt = raw.dt.unwrap_or(DEFAULT_DT);
        self.positive("simulate.dt", dt);
        let steps = raw.steps.unwrap_or(DEFAULT_STEPS as i64);
        if steps < 1 {
            self.bad("simulate.steps", steps, "must be >= 1");
        }
        let seed = raw.seed.unwrap_or(DEFAULT_SEED as i64);
        if seed < 0 {
            self.bad("simulate.seed", seed, "must be >= 0");
        }
        let initial = match (&raw.positions, raw.agents, raw.half_width) {
            (Some(_), Some(_), _) | (Some(_), _, Some(_)) => {
                self.bad(
                    "simulate.positions",
                    "[..]",
                    "give either positions, or agents (and box), not both",
                );
                None
            }
            (Some(ps), None, None) => {
                if ps.is_empty() {
                    self.bad("simulate.positions", "[]", "needs at least one position");
                }
                let v: Vec<Vec3> = ps
                    .iter()
                    .enumerate()
                    .filter_map(|(i, p)| self.position(&format!("simulate.positions[{i}]"), p))
                    .collect();
                Some(InitialPositions::Explicit(v))
            }
            (None, agents, half) => {
                let agents = match agents {
                    Some(n) if n >= 1 && (n as usize) <= MAX_SIM_AGENTS => n as usize,
                    Some(n) => {
                        self.bad(
                            "simulate.agents",
                            n,
                            format!("must be between 1 and {MAX_SIM_AGENTS}"),
                        );
                        1
                    }
                    None => {
                        self.bad(
                            "simulate.agents",
                            "(missing)",
                            "is required unless simulate.positions is given",
                        );
                        1
                    }
                };
                let half_width = match half {
                    Some(h) => {
                        self.positive("simulate.box", h);
                        h
                    }
                    None => 2.0 * formation.map(|f| f.shape.r_star).unwrap_or(1.0),
                };
                Some(InitialPositions::RandomBox { agents, half_width })
            }
        };
        let mut events = Vec::new();
        let mut current = raw_formation.clone();
        let mut order: Vec<(usize, &RawEvent)> = raw.events.iter().enumerate().collect();
        order.sort_by_key(|(i, e)| (e.step, *i));
        for (i, e) in order {
            let key = format!("simulate.events[{i}]");
            if e.step < 0 || e.step >= steps {
                self.bad(
                    &format!("{key}.step"),
                    e.step,
                    format!("must be within the run, 0..{steps}"),
                );
            }
            let n_actions =
                e.add.is_some() as usize + e.remove.is_some() as usize + e.set.is_some() as usize;
            if n_actions != 1 {
                self.bad(&key, "{ .. }", "give exactly one of add, remove or set");
                continue;
            }
            let step = e.step.max(0) as u64;
            if let Some(add) = &e.add {
                let at = match add {
                    RawAdd::Word(w) if w == "random" => None,
                    RawAdd::Word(w) => {
                        self.bad(
                            &format!("{key}.add"),
                            format!("{w:?}"),
                            "must be \"random\" or a position { n, e, alt }",
                        );
                        None
                    }
                    RawAdd::At(p) => self.position(&format!("{key}.add"), p),
                };
                events.push(SimEvent {
                    step,
                    action: EventAction::Add(at),
                });
            } else if let Some(id) = e.remove {
                if id < 1 || id > u32::MAX as i64 {
                    self.bad(&format!("{key}.remove"), id, "must be an agent id >= 1");
                }
                events.push(SimEvent {
                    step,
                    action: EventAction::Remove(id.clamp(1, u32::MAX as i64) as u32),
                });
            } else if let Some(patch) = &e.set {
                current = current.patched(patch);
                if let Some(f) = self.formation(&format!("{key}.set"), &current) {
                    events.push(SimEvent {
                        step,
                        action: EventAction::Set(f),
                    });
                }
            }
        }
        if self.problems.len() > before {
            return None;
        }
        Some(SimulateConfig {
            dt,
            steps: steps as u64,
            seed: seed as u64,
            initial: initial?,
            planar: raw.planar,
            events,
        })
    }

    /// A positive time (s), height (m) or speed (m/s) of the flying part,
    /// bounded so that it converts to a `Duration` and means something.
    fn seconds(&mut self, key: &str, v: Option<f64>, default: f64) -> f64 {
        let x = v.unwrap_or(default);
        if self.positive(key, x) && x > MAX_FLIGHT_VALUE {
            self.bad(key, x, format!("must be at most {MAX_FLIGHT_VALUE}"));
        }
        x
    }

    fn safety(&mut self, raw: &RawSafety) -> SafetySettings {
        let limits = Limits {
            v_max_h: raw.v_max_h.unwrap_or(DEFAULT_V_MAX_H),
            v_max_up: raw.v_max_up.unwrap_or(DEFAULT_V_MAX_UP),
            v_max_down: raw.v_max_down.unwrap_or(DEFAULT_V_MAX_DOWN),
            a_max: raw.a_max.unwrap_or(DEFAULT_A_MAX),
            min_alt: raw.min_alt,
            dt_max: raw.dt_max.unwrap_or(DEFAULT_DT_MAX),
        };
        for e in limits.validate() {
            self.bad(&format!("safety.{}", e.name), e.value, e.reason);
        }
        let battery_min = raw.battery_min.and_then(|b| {
            if (0..=100).contains(&b) {
                Some(b as u8)
            } else {
                self.bad("safety.battery_min", b, "must be a percentage, 0..100");
                None
            }
        });
        let breach_action = match raw.breach_action.as_deref() {
            None => BreachAction::default(),
            Some(word) => match BreachAction::from_name(word) {
                Some(BreachAction::Rtl) => {
                    self.bad(
                        "safety.breach_action",
                        format!("{word:?}"),
                        "rtl is allowed per vehicle only ([[vehicle]] breach_action = \"rtl\"): \
                         every vehicle returning to its own home at once flies through the formation",
                    );
                    BreachAction::default()
                }
                Some(a) => a,
                None => {
                    self.bad(
                        "safety.breach_action",
                        format!("{word:?}"),
                        "must be \"hold\" or \"land\"",
                    );
                    BreachAction::default()
                }
            },
        };
        SafetySettings {
            limits,
            battery_min,
            breach_action,
        }
    }

    /// The `[fence]`, projected and validated; `None` after a problem.
    fn fence(&mut self, raw: &RawFence, origin: Option<RawOrigin>) -> Option<Fence> {
        let before = self.problems.len();
        let margins = Margins {
            soft: raw.soft_margin.unwrap_or(DEFAULT_SOFT_MARGIN),
            hard: raw.hard_margin.unwrap_or(DEFAULT_HARD_MARGIN),
            return_speed: raw.return_speed.unwrap_or(DEFAULT_RETURN_SPEED),
        };
        let (points_key, shape) = match raw.kind.as_str() {
            "polygon" => {
                if raw.centre.is_some() || raw.radius.is_some() {
                    self.bad(
                        "fence.centre",
                        "(given)",
                        "centre and radius belong to kind = \"cylinder\"",
                    );
                }
                match (&raw.points, &raw.points_geo) {
                    (Some(p), None) => (
                        "fence.points",
                        Some(FenceShape::Polygon(p.iter().map(|q| (q.n, q.e)).collect())),
                    ),
                    (None, Some(g)) => match origin {
                        None => {
                            self.bad(
                                "fence.points_geo",
                                "(given)",
                                "latitude/longitude corners need a [fleet_origin] to project around",
                            );
                            ("fence.points_geo", None)
                        }
                        Some(o) => {
                            let corners: Vec<(f64, f64)> =
                                g.iter().map(|q| (q.lat, q.lon)).collect();
                            let shape = crate::frame::GeoPoint::new(o.lat, o.lon, o.alt)
                                .map_err(|source| FenceError::Geo { index: 0, source })
                                .and_then(|origin| {
                                    FenceShape::polygon_from_geo(&origin, &corners, |a, b| {
                                        crate::frame::Projection::Px4.project(a, b)
                                    })
                                });
                            match shape {
                                Ok(s) => ("fence.points_geo", Some(s)),
                                Err(e) => {
                                    self.bad("fence.points_geo", "(corners)", e.to_string());
                                    ("fence.points_geo", None)
                                }
                            }
                        }
                    },
                    (Some(_), Some(_)) => {
                        self.bad(
                            "fence.points",
                            "(given with points_geo)",
                            "give points or points_geo, not both",
                        );
                        ("fence.points", None)
                    }
                    (None, None) => {
                        self.bad(
                            "fence.points",
                            "(missing)",
                            "a polygon fence needs points = [{ n, e }, ..] or points_geo = [{ lat, lon }, ..]",
                        );
                        ("fence.points", None)
                    }
                }
            }
            "cylinder" => {
                if raw.points.is_some() || raw.points_geo.is_some() {
                    self.bad(
                        "fence.points",
                        "(given)",
                        "points belong to kind = \"polygon\"",
                    );
                }
                let centre = raw.centre.unwrap_or(RawNorthEast { n: 0.0, e: 0.0 });
                match raw.radius {
                    None => {
                        self.bad(
                            "fence.radius",
                            "(missing)",
                            "a cylinder fence needs a radius, metres",
                        );
                        ("fence.radius", None)
                    }
                    Some(radius) => (
                        "fence.centre",
                        Some(FenceShape::Cylinder {
                            n: centre.n,
                            e: centre.e,
                            radius,
                        }),
                    ),
                }
            }
            other => {
                self.bad(
                    "fence.kind",
                    format!("{other:?}"),
                    "must be \"polygon\" or \"cylinder\"",
                );
                ("fence.kind", None)
            }
        };
        let shape = shape?;
        if self.problems.len() > before {
            return None;
        }
        let floor = raw.floor_alt.unwrap_or(f64::NEG_INFINITY);
        let ceiling = raw.ceiling_alt.unwrap_or(f64::INFINITY);
        match Fence::new(shape, floor, ceiling, margins) {
            Ok(f) => Some(f),
            Err(e) => {
                let (key, value) = match &e {
                    FenceError::NonFinite { what, value } => {
                        let key = match what.as_str() {
                            "floor_alt" => "fence.floor_alt",
                            "ceiling_alt" => "fence.ceiling_alt",
                            w if w.starts_with("cylinder centre") => "fence.centre",
                            _ => points_key,
                        };
                        (key.to_string(), value.to_string())
                    }
                    FenceError::BadRadius(r) => ("fence.radius".into(), r.to_string()),
                    FenceError::FloorAboveCeiling { ceiling, .. } => {
                        ("fence.ceiling_alt".into(), ceiling.to_string())
                    }
                    FenceError::BadMargin { what, value, .. } => {
                        (format!("fence.{what}"), value.to_string())
                    }
                    FenceError::TooFewPoints(_)
                    | FenceError::DuplicatePoint(..)
                    | FenceError::NoArea(_)
                    | FenceError::SelfIntersecting(..)
                    | FenceError::Geo { .. } => (points_key.to_string(), "(corners)".into()),
                };
                let reason = match &e {
                    FenceError::BadMargin { reason, .. } => reason.to_string(),
                    other => other.to_string(),
                };
                self.bad(&key, value, reason);
                None
            }
        }
    }

    /// The band's lowest point (the outer surface, `alt_c - r_out / lambda`)
    /// must stay above the fence floor, for the static centre or every
    /// waypoint.
    fn band_above_floor(&mut self, f: &Formation, motion: &CentreMotion, fence: &Fence) {
        let floor = fence.floor_alt();
        if !floor.is_finite() {
            return;
        }
        let drop = f.shape.r_out() / f.shape.lambda;
        let centres: Vec<(String, Vec3)> = match motion {
            CentreMotion::Static(c) => vec![("centre.position".into(), *c)],
            CentreMotion::Waypoints { points, .. } => points
                .iter()
                .enumerate()
                .map(|(i, p)| (format!("centre.waypoints[{i}]"), *p))
                .collect(),
            CentreMotion::Follow { .. } => Vec::new(),
        };
        for (key, c) in centres {
            let lowest = -c.z - drop;
            if lowest < floor {
                self.bad(
                    &key,
                    format!("alt {}", -c.z),
                    format!(
                        "the band's lowest point is at alt {lowest:.2} m (centre alt minus (r_star + dr_out) / lambda = {drop:.2} m), below fence.floor_alt = {floor} m"
                    ),
                );
            }
        }
    }

    fn flight(
        &mut self,
        raw: &RawConfig,
        formation: Option<&Formation>,
        safety: Option<&SafetySettings>,
    ) -> Option<Flight> {
        if raw.daemon.is_none() && raw.vehicle.is_empty() && raw.peers.is_none() {
            return None;
        }
        let before = self.problems.len();
        let d = raw.daemon.clone().unwrap_or_default();
        let rate_hz = d.rate_hz.unwrap_or(DEFAULT_RATE_HZ);
        if !rate_hz.is_finite() || !(2.5..=200.0).contains(&rate_hz) {
            self.bad(
                "daemon.rate_hz",
                rate_hz,
                "must be between 2.5 and 200 (PX4 needs more than 2 Hz)",
            );
        }
        let engage_auto = match d.engage.as_deref() {
            None | Some("manual") => false,
            Some("auto") => true,
            Some(other) => {
                self.bad(
                    "daemon.engage",
                    format!("{other:?}"),
                    "must be \"manual\" or \"auto\"",
                );
                false
            }
        };
        let takeoff_alt = self.seconds("daemon.takeoff_alt", d.takeoff_alt, DEFAULT_TAKEOFF_ALT);
        let climb_speed = self.seconds("daemon.climb_speed", d.climb_speed, DEFAULT_CLIMB_SPEED);
        let position_timeout = self.seconds(
            "daemon.position_timeout",
            d.position_timeout,
            DEFAULT_POSITION_TIMEOUT,
        );
        let hold_after = self.seconds("daemon.hold_after", d.hold_after, DEFAULT_HOLD_AFTER);
        let link_timeout =
            self.seconds("daemon.link_timeout", d.link_timeout, DEFAULT_LINK_TIMEOUT);
        let status_interval = self.seconds(
            "daemon.status_interval",
            d.status_interval,
            DEFAULT_STATUS_INTERVAL,
        );
        let fleet_origin = raw.fleet_origin.map(|o| {
            if !o.lat.is_finite() || !(-90.0..=90.0).contains(&o.lat) {
                self.bad(
                    "fleet_origin.lat",
                    o.lat,
                    "must be a latitude in degrees, -90..90",
                );
            }
            if !o.lon.is_finite() || !(-180.0..=180.0).contains(&o.lon) {
                self.bad(
                    "fleet_origin.lon",
                    o.lon,
                    "must be a longitude in degrees, -180..180",
                );
            }
            if !o.alt.is_finite() {
                self.bad("fleet_origin.alt", o.alt, "must be finite (metres AMSL)");
            }
            FleetOrigin {
                lat: o.lat,
                lon: o.lon,
                alt: o.alt,
            }
        });
        let mut vehicles = Vec::new();
        let mut seen = BTreeSet::new();
        for (i, rv) in raw.vehicle.iter().enumerate() {
            let key = format!("vehicle[{i}]");
            if !(1..=255).contains(&rv.sysid) {
                self.bad(
                    &format!("{key}.sysid"),
                    rv.sysid,
                    "must be a MAVLink system id, 1..255",
                );
            } else if !seen.insert(rv.sysid) {
                self.bad(
                    &format!("{key}.sysid"),
                    rv.sysid,
                    "is given to two vehicles",
                );
            }
            let connection = match parse_connection(&rv.connection, rv.local_port) {
                Ok(c) => Some(c),
                Err(reason) => {
                    self.bad(
                        &format!("{key}.connection"),
                        format!("{:?}", rv.connection),
                        reason,
                    );
                    None
                }
            };
            if let Some(p) = rv.local_port {
                if !(0..=65535).contains(&p) {
                    self.bad(
                        &format!("{key}.local_port"),
                        p,
                        "must be a UDP port, 0..65535",
                    );
                }
            }
            let offset = rv
                .offset
                .as_ref()
                .and_then(|p| self.position(&format!("{key}.offset"), p));
            if rv.offset.is_none() && fleet_origin.is_none() {
                self.bad(
                    &format!("{key}.offset"),
                    "(missing)",
                    "give the vehicle's offset { n, e, alt }, or a [fleet_origin] to take it from GPS_GLOBAL_ORIGIN",
                );
            }
            let breach_action = match rv.breach_action.as_deref() {
                None => safety.map(|s| s.breach_action).unwrap_or_default(),
                Some(word) => BreachAction::from_name(word).unwrap_or_else(|| {
                    self.bad(
                        &format!("{key}.breach_action"),
                        format!("{word:?}"),
                        "must be \"hold\", \"land\" or \"rtl\"",
                    );
                    BreachAction::default()
                }),
            };
            if let Some(connection) = connection {
                let link_id = rv.link_id.unwrap_or(0);
                if !(0..=255).contains(&link_id) {
                    self.bad(&format!("{key}.link_id"), link_id, "must be 0..255");
                }
                if rv.link_id.is_some() && rv.key_file.is_none() {
                    self.bad(
                        &format!("{key}.link_id"),
                        link_id,
                        "applies only with key_file",
                    );
                }
                vehicles.push(VehicleEntry {
                    name: rv.name.clone().unwrap_or_else(|| format!("v{}", rv.sysid)),
                    sysid: rv.sysid.clamp(1, 255) as u8,
                    connection,
                    offset,
                    breach_action,
                    key_file: rv.key_file.clone(),
                    link_id: link_id.clamp(0, 255) as u8,
                });
            }
        }
        // The team this daemon flies itself must fit the band (peers can
        // only add to it; their number is known at run time).
        if let Some(f) = formation {
            let n = raw.vehicle.len();
            let cap = f.capacity();
            if n > 0 && n as f64 >= cap * (1.0 - 1e-9) {
                self.bad(
                    "vehicle",
                    format!("({n} vehicles)"),
                    format!("a team of {n} is at or over the band's capacity N_max = {cap:.1}"),
                );
            }
            if n > 0 && f.r_spacing == Spacing::Auto {
                let raw_spacing = f.shape.auto_spacing(n);
                let floor = Shape::auto_spacing_floor(f.dr_avoid);
                if raw_spacing < floor {
                    self.bad(
                        "formation.r_spacing",
                        "\"auto\"",
                        format!("for the {n} vehicles configured it gives {raw_spacing:.2}, below its floor 1.5 dr_avoid = {floor:.2}"),
                    );
                }
            }
        }
        let peers = raw.peers.as_ref().map(|p| {
            let listen_s = p
                .listen
                .clone()
                .unwrap_or_else(|| DEFAULT_PEER_LISTEN.into());
            let listen = listen_s.parse().unwrap_or_else(|_| {
                self.bad(
                    "peers.listen",
                    format!("{listen_s:?}"),
                    "must be ADDRESS:PORT",
                );
                std::net::SocketAddr::from(([0, 0, 0, 0], 15600))
            });
            let send = p
                .send
                .clone()
                .unwrap_or_default()
                .iter()
                .enumerate()
                .filter_map(|(i, a)| match a.parse() {
                    Ok(x) => Some(x),
                    Err(_) => {
                        self.bad(
                            &format!("peers.send[{i}]"),
                            format!("{a:?}"),
                            "must be ADDRESS:PORT",
                        );
                        None
                    }
                })
                .collect();
            let timeout = self.seconds("peers.timeout", p.timeout, 1.0);
            let forget = self.seconds("peers.forget", p.forget, 30.0);
            if forget <= timeout {
                self.bad(
                    "peers.forget",
                    forget,
                    format!("must be longer than peers.timeout ({timeout})"),
                );
            }
            let obstacle_growth = p.obstacle_growth.unwrap_or(0.5);
            if !obstacle_growth.is_finite() || obstacle_growth < 0.0 {
                self.bad(
                    "peers.obstacle_growth",
                    obstacle_growth,
                    "must be >= 0 (m/s)",
                );
            }
            if let (Some(r), Some(f)) = (p.obstacle_radius_max, formation) {
                if !r.is_finite() || r < f.dr_avoid {
                    self.bad(
                        "peers.obstacle_radius_max",
                        r,
                        format!("must be >= dr_avoid ({})", f.dr_avoid),
                    );
                }
            }
            if let Some(m) = p.max_speed {
                self.positive("peers.max_speed", m);
            }
            let roster = p.roster.as_ref().map(|r| {
                r.iter()
                    .filter_map(|id| {
                        if (1..=255).contains(id) {
                            Some(*id as u8)
                        } else {
                            self.bad("peers.roster", id, "system ids are 1..255");
                            None
                        }
                    })
                    .collect()
            });
            let link_id = p.link_id.unwrap_or(0);
            if !(0..=255).contains(&link_id) {
                self.bad("peers.link_id", link_id, "must be 0..255");
            }
            PeerSettings {
                listen,
                send,
                timeout,
                forget,
                obstacle_growth,
                obstacle_radius_max: p.obstacle_radius_max,
                max_speed: p.max_speed,
                roster,
                key_file: p.key_file.clone(),
                link_id: link_id.clamp(0, 255) as u8,
            }
        });
        if self.problems.len() > before {
            return None;
        }
        Some(Flight {
            daemon: DaemonSettings {
                rate_hz,
                engage_auto,
                takeoff_alt,
                climb_speed,
                position_timeout,
                hold_after,
                link_timeout,
                control_socket: d.control_socket.clone(),
                status_interval,
                log: d.log.clone(),
                tlog: d.tlog.clone(),
            },
            fleet_origin,
            vehicles,
            peers,
        })
    }

    /// Team size against capacity and the auto spacing floor, for every
    /// team size the run goes through.
    fn team_checks(&mut self, formation: &Formation, sim: &SimulateConfig) {
        let mut n = match &sim.initial {
            InitialPositions::RandomBox { agents, .. } => *agents,
            InitialPositions::Explicit(v) => v.len(),
        };
        let mut ids: Vec<u32> = (1..=n as u32).collect();
        let mut f = *formation;
        let mut key = "formation".to_string();
        self.team_fits(&key, &f, n, sim.planar);
        for (i, e) in sim.events.iter().enumerate() {
            match &e.action {
                EventAction::Add(_) => {
                    let next = ids.last().copied().unwrap_or(0) + 1;
                    ids.push(next);
                    n += 1;
                }
                EventAction::Remove(id) => {
                    if let Some(pos) = ids.iter().position(|x| x == id) {
                        ids.remove(pos);
                        n -= 1;
                    } else {
                        self.bad(
                            &format!("simulate.events[{i}].remove"),
                            id,
                            format!("no agent with that id at step {}", e.step),
                        );
                    }
                }
                EventAction::Set(nf) => {
                    f = *nf;
                    key = format!("simulate.events[{i}].set");
                }
            }
            self.team_fits(&key, &f, n, sim.planar);
        }
    }

    fn team_fits(&mut self, key: &str, f: &Formation, n: usize, planar: Option<Axis>) {
        let cap = f.capacity();
        // A relative tolerance: N_max of a sphere is often a whole number
        // that rounding may put a hair above or below.
        if n as f64 >= cap * (1.0 - 1e-9) {
            self.bad(
                "simulate.agents",
                n,
                format!("a team of {n} is at or over the band's capacity N_max = {cap:.1} ({key})"),
            );
        }
        if f.r_spacing == Spacing::Auto {
            if let Some(axis) = planar {
                self.bad(
                    &format!("{key}.r_spacing"),
                    "\"auto\"",
                    format!(
                        "a planar run (simulate.planar = \"{}\") has a band that is a curve; give r_spacing in metres",
                        axis.name()
                    ),
                );
                return;
            }
            let raw = f.shape.auto_spacing(n);
            let floor = Shape::auto_spacing_floor(f.dr_avoid);
            if raw < floor {
                self.bad(
                    &format!("{key}.r_spacing"),
                    "\"auto\"",
                    format!(
                        "for a team of {n} it gives {raw:.2}, below its floor 1.5 dr_avoid = {floor:.2}"
                    ),
                );
            }
        }
    }
}

/// Parse `udpin:ADDR:PORT`, `udpout:ADDR:PORT`, `tcpout:ADDR:PORT` or
/// `serial:DEVICE:BAUD`.
pub fn parse_connection(s: &str, local_port: Option<i64>) -> Result<Connection, String> {
    let usage = "must be udpin:ADDRESS:PORT, udpout:ADDRESS:PORT, tcpout:ADDRESS:PORT or serial:DEVICE:BAUD";
    let (scheme, rest) = s.split_once(':').ok_or_else(|| usage.to_string())?;
    if local_port.is_some() && scheme != "udpout" {
        return Err(format!(
            "local_port applies to udpout only ({scheme} has no local port to fix)"
        ));
    }
    let addr = || -> Result<std::net::SocketAddr, String> {
        rest.parse()
            .map_err(|_| format!("{rest:?} is not ADDRESS:PORT (a numeric IP address and a port)"))
    };
    match scheme {
        "udpin" => Ok(Connection::UdpIn(addr()?)),
        "udpout" => Ok(Connection::UdpOut {
            remote: addr()?,
            local_port: local_port.unwrap_or(0).clamp(0, 65535) as u16,
        }),
        "tcpout" => Ok(Connection::TcpOut(addr()?)),
        "serial" => {
            let (device, baud) = rest.rsplit_once(':').ok_or_else(|| {
                format!("{rest:?}: give the device and the baud rate, serial:/dev/ttyACM0:57600")
            })?;
            let baud: u32 = baud
                .parse()
                .ok()
                .filter(|b| (300..=4_000_000).contains(b))
                .ok_or_else(|| format!("{baud:?} is not a baud rate (300..4000000)"))?;
            if device.is_empty() {
                return Err("the serial device path is empty".into());
            }
            Ok(Connection::Serial {
                device: PathBuf::from(device),
                baud,
            })
        }
        "tcpin" => {
            Err("tcpin is not supported: the autopilot is the TCP server; use tcpout".into())
        }
        other => Err(format!("unknown link type {other:?}: {usage}")),
    }
}

/// Seconds since the UNIX epoch of a TOML offset date-time; `None` when it
/// lacks a date, a time or an offset.
fn datetime_to_unix(dt: &toml::value::Datetime) -> Option<f64> {
    let date = dt.date?;
    let time = dt.time?;
    let offset_min = match dt.offset? {
        toml::value::Offset::Z => 0i64,
        toml::value::Offset::Custom { minutes } => minutes as i64,
    };
    let days = days_from_civil(date.year as i64, date.month as i64, date.day as i64);
    let secs =
        days * 86_400 + time.hour as i64 * 3600 + time.minute as i64 * 60 + time.second as i64
            - offset_min * 60;
    Some(secs as f64 + time.nanosecond as f64 * 1e-9)
}

/// Days from 1970-01-01 to a proleptic Gregorian date (Howard Hinnant's algorithm).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = if y >= 0 { y } else { y - 399 } / 400;
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const BASE: &str = r#"
[formation]
r_star = 80
dr_in = 5
dr_out = 5
dr_avoid = 5
r_spacing = 95
v_max = 2
"#;

    fn parse(extra: &str) -> Result<Config, ConfigError> {
        Config::parse(&format!("{BASE}{extra}"), Path::new("test.toml"))
    }

    fn message(extra: &str) -> String {
        parse(extra).unwrap_err().to_string()
    }

    #[test]
    fn minimal_config_gets_defaults() {
        let c = parse("").unwrap();
        assert_eq!(c.formation.shape.gamma, 1.0);
        assert_eq!(c.formation.gain, DEFAULT_GAIN);
        assert_eq!(c.formation.dispersion, Dispersion::Surface);
        assert_eq!(c.centre.motion, CentreMotion::Static(Vec3::zeros()));
        assert!(c.simulate.is_none());
    }

    #[test]
    fn errors_name_file_key_value_and_reason() {
        let text = BASE.replace("dr_in = 5", "dr_in = -2");
        let e = Config::parse(&text, Path::new("config/demo.toml")).unwrap_err();
        assert_eq!(
            e.to_string(),
            "config/demo.toml: formation.dr_in = -2: must be a finite number > 0"
        );
    }

    #[test]
    fn every_range_is_checked() {
        let bad = [
            ("r_star = 80", "r_star = 0", "formation.r_star = 0"),
            (
                "dr_in = 5",
                "dr_in = 80",
                "formation.dr_in = 80: must be < r_star",
            ),
            ("dr_out = 5", "dr_out = 0", "formation.dr_out = 0"),
            ("v_max = 2", "v_max = -1", "formation.v_max = -1"),
            ("dr_avoid = 5", "dr_avoid = 0", "formation.dr_avoid = 0"),
            (
                "r_spacing = 95",
                "r_spacing = 4",
                "formation.r_spacing = 4: must be > dr_avoid",
            ),
            ("v_max = 2", "v_max = 2\ngamma = 0", "formation.gamma = 0"),
            (
                "v_max = 2",
                "v_max = 2\nlambda = -1",
                "formation.lambda = -1",
            ),
            ("v_max = 2", "v_max = 2\ngain = 0", "formation.gain = 0"),
            ("v_max = 2", "v_max = nan", "formation.v_max = NaN"),
        ];
        for (from, to, expect) in bad {
            let text = BASE.replace(from, to);
            let e = Config::parse(&text, Path::new("t.toml"))
                .unwrap_err()
                .to_string();
            assert!(e.contains(expect), "{to}: {e}");
        }
    }

    #[test]
    fn missing_keys_are_named() {
        let text = BASE.replace("dr_avoid = 5\n", "");
        let e = Config::parse(&text, Path::new("t.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("formation.dr_avoid = (missing): is required"),
            "{e}"
        );
    }

    #[test]
    fn unknown_keys_and_syntax_errors_give_line_and_column() {
        let e = message("[centre]\npositon = { n = 0, e = 0, alt = 0 }\n");
        assert!(e.starts_with("test.toml: "), "{e}");
        assert!(e.contains("line 10"), "{e}");
        assert!(e.contains("positon"), "{e}");
        let e = message("[simulate\n");
        assert!(e.contains("line 9"), "{e}");
        let e = message("[centre]\nposition = { n = 0, e = 0, down = 5 }\n");
        assert!(e.contains("down"), "{e}");
    }

    #[test]
    fn r_spacing_accepts_auto_only_as_the_word() {
        let c = Config::parse(
            &BASE.replace("r_spacing = 95", "r_spacing = \"auto\""),
            Path::new("t"),
        )
        .unwrap();
        assert_eq!(c.formation.r_spacing, Spacing::Auto);
        let e = Config::parse(
            &BASE.replace("r_spacing = 95", "r_spacing = \"wide\""),
            Path::new("t"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("\"auto\""), "{e}");
    }

    #[test]
    fn positions_are_up_positive() {
        let c = parse("[centre]\nposition = { n = 1, e = 2, alt = 30 }\n").unwrap();
        assert_eq!(
            c.centre.motion,
            CentreMotion::Static(Vec3::new(1.0, 2.0, -30.0))
        );
    }

    #[test]
    fn a_team_at_capacity_is_refused_naming_both_numbers() {
        // Sphere r_star 80, dr_avoid 5: N_max = 4096 exactly.
        let e = message("[simulate]\nagents = 4096\n");
        assert!(e.contains("team of 4096"), "{e}");
        assert!(e.contains("N_max = 4096.0"), "{e}");
        assert!(parse("[simulate]\nagents = 4095\n").is_ok());
    }

    #[test]
    fn auto_spacing_below_its_floor_is_refused() {
        // A small sphere: sqrt(4 pi 100 / 30) = 6.47 < 1.5 * 5 (N_max = 64).
        let text = r#"
[formation]
r_star = 10
dr_in = 1
dr_out = 1
dr_avoid = 5
r_spacing = "auto"
v_max = 2
[simulate]
agents = 30
"#;
        let e = Config::parse(text, Path::new("t")).unwrap_err().to_string();
        assert!(e.contains("below its floor 1.5 dr_avoid = 7.50"), "{e}");
    }

    #[test]
    fn planar_runs_refuse_auto() {
        let text = BASE.replace("r_spacing = 95", "r_spacing = \"auto\"");
        let e = Config::parse(
            &format!("{text}[simulate]\nagents = 4\nplanar = \"down\"\n"),
            Path::new("t"),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("planar"), "{e}");
    }

    #[test]
    fn events_are_validated_and_ordered() {
        let c = parse(
            "[simulate]\nagents = 5\n[[simulate.events]]\nstep = 20\nremove = 5\n[[simulate.events]]\nstep = 10\nset = { r_spacing = 120 }\n",
        )
        .unwrap();
        let sim = c.simulate.unwrap();
        assert_eq!(sim.events[0].step, 10);
        match &sim.events[0].action {
            EventAction::Set(f) => assert_eq!(f.r_spacing, Spacing::Fixed(120.0)),
            other => panic!("{other:?}"),
        }
        assert_eq!(sim.events[1].action, EventAction::Remove(5));
        let e = message("[simulate]\nagents = 5\n[[simulate.events]]\nstep = 20\nremove = 6\n");
        assert!(
            e.contains("simulate.events[0].remove = 6: no agent with that id"),
            "{e}"
        );
        let e = message("[simulate]\nagents = 5\nsteps = 100\n[[simulate.events]]\nstep = 200\nadd = \"random\"\n");
        assert!(e.contains("simulate.events[0].step = 200"), "{e}");
        let e = message(
            "[simulate]\nagents = 5\n[[simulate.events]]\nstep = 2\nset = { r_spacing = 1 }\n",
        );
        assert!(e.contains("simulate.events[0].set.r_spacing = 1"), "{e}");
    }

    #[test]
    fn waypoints_need_speed_and_two_points() {
        let e = message("[centre]\nwaypoints = [{ n = 0, e = 0, alt = 0 }]\n");
        assert!(e.contains("centre.waypoints"), "{e}");
        assert!(e.contains("centre.speed = (missing)"), "{e}");
        let c = parse(
            "[centre]\nwaypoints = [{ n = 0, e = 0, alt = 0 }, { n = 10, e = 0, alt = 0 }]\nspeed = 0.5\nstart = 2026-06-01T10:00:00Z\nfeedforward = true\n",
        )
        .unwrap();
        match c.centre.motion {
            CentreMotion::Waypoints { start, speed, .. } => {
                assert_eq!(speed, 0.5);
                assert_eq!(start, WaypointStart::At(1_780_308_000.0));
            }
            other => panic!("{other:?}"),
        }
        assert!(c.centre.feedforward);
        let e = message("[centre]\nspeed = 2\n");
        assert!(
            e.contains("centre.speed = (set): only applies with centre.waypoints"),
            "{e}"
        );
    }

    #[test]
    fn a_flight_team_at_capacity_is_refused() {
        // r_star 10, dr_avoid 5: N_max = 4 * 100 / 6.25 = 64.
        let mut text = String::from(
            "[formation]\nr_star = 10\ndr_in = 1\ndr_out = 1\ndr_avoid = 5\nr_spacing = 20\nv_max = 2\n",
        );
        for id in 1..=64 {
            text += &format!(
                "[[vehicle]]\nsysid = {id}\nconnection = \"udpout:127.0.0.1:{}\"\noffset = {{ n = 0, e = 0, alt = 0 }}\n",
                20000 + id
            );
        }
        let e = Config::parse(&text, Path::new("t"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("a team of 64 is at or over the band's capacity N_max = 64.0"),
            "{e}"
        );
    }

    #[test]
    fn absurd_flight_times_are_refused_not_a_panic() {
        let e = parse("[daemon]\nlink_timeout = 1e30\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(
                "daemon.link_timeout = 1000000000000000000000000000000: must be at most 1000000"
            ),
            "{e}"
        );
    }

    #[test]
    fn civil_dates_convert() {
        assert_eq!(days_from_civil(1970, 1, 1), 0);
        assert_eq!(days_from_civil(2000, 3, 1), 11_017);
        assert_eq!(days_from_civil(2015, 1, 1), 16_436);
    }

    const FLIGHT: &str = r#"
[daemon]
engage = "auto"

[[vehicle]]
sysid = 1
connection = "udpout:127.0.0.1:14580"
local_port = 14540
offset = { n = 0, e = 0, alt = 0 }
"#;

    #[test]
    fn safety_block_defaults_ranges_and_breach_actions() {
        let c = parse(&format!(
            "{FLIGHT}\n[safety]\nbattery_min = 30\nmin_alt = 3\n"
        ))
        .unwrap();
        let s = c.safety.unwrap();
        assert_eq!(s.limits.v_max_h, DEFAULT_V_MAX_H);
        assert_eq!(s.limits.a_max, DEFAULT_A_MAX);
        assert_eq!(s.limits.min_alt, Some(3.0));
        assert_eq!(s.battery_min, Some(30));
        assert_eq!(s.breach_action, BreachAction::Hold);
        assert_eq!(
            c.flight.unwrap().vehicles[0].breach_action,
            BreachAction::Hold
        );
        assert!(parse("").unwrap().safety.is_none());
        let m = message("[safety]\na_max = 0\nv_max_up = -1\nbattery_min = 120\n");
        assert!(
            m.contains("test.toml: safety.v_max_up = -1: must be a finite number > 0"),
            "{m}"
        );
        assert!(m.contains("safety.a_max = 0:"), "{m}");
        assert!(
            m.contains("safety.battery_min = 120: must be a percentage"),
            "{m}"
        );
        // rtl: refused for the fleet, with the reason; allowed per vehicle.
        let m = message("[safety]\nbreach_action = \"rtl\"\n");
        assert!(
            m.contains("safety.breach_action = \"rtl\": rtl is allowed per vehicle only"),
            "{m}"
        );
        let m = message("[safety]\nbreach_action = \"stop\"\n");
        assert!(
            m.contains("safety.breach_action = \"stop\": must be"),
            "{m}"
        );
        let c = parse(&format!(
            "{}\nbreach_action = \"rtl\"\n[safety]\nbreach_action = \"land\"\n",
            FLIGHT.trim_end()
        ))
        .unwrap();
        assert_eq!(
            c.flight.unwrap().vehicles[0].breach_action,
            BreachAction::Rtl
        );
        let c = parse(&format!("{FLIGHT}\n[safety]\nbreach_action = \"land\"\n")).unwrap();
        assert_eq!(
            c.flight.unwrap().vehicles[0].breach_action,
            BreachAction::Land
        );
        let m = message(&format!("{}\nbreach_action = \"RTL\"\n", FLIGHT.trim_end()));
        assert!(
            m.contains("vehicle[0].breach_action = \"RTL\": must be"),
            "{m}"
        );
    }

    #[test]
    fn fence_block_shapes_and_errors_name_keys() {
        let c = parse(
            "[fence]\nkind = \"polygon\"\npoints = [{n = -100, e = -100}, {n = 100, e = -100}, {n = 100, e = 100}]\nfloor_alt = -90\nceiling_alt = 120\n",
        )
        .unwrap();
        let f = c.fence.unwrap();
        assert_eq!(f.polygon().unwrap().len(), 3);
        assert_eq!(f.margins().soft, DEFAULT_SOFT_MARGIN);
        assert_eq!(f.margins().hard, DEFAULT_HARD_MARGIN);
        assert_eq!(f.margins().return_speed, DEFAULT_RETURN_SPEED);
        assert_eq!(f.floor_alt(), -90.0);
        let c =
            parse("[fence]\nkind = \"cylinder\"\ncentre = {n = 5, e = 6}\nradius = 200\n").unwrap();
        let f = c.fence.unwrap();
        assert!(f.contains(&Vec3::new(5.0, 206.0 - 1.0, -1000.0)));
        assert!(!f.contains(&Vec3::new(5.0, 207.0, 0.0)));
        for (extra, want) in [
            ("kind = \"box\"", "fence.kind = \"box\": must be"),
            ("kind = \"cylinder\"", "fence.radius = (missing)"),
            ("kind = \"cylinder\"\nradius = -3", "fence.radius = -3: cylinder radius -3 m: must be > 0"),
            ("kind = \"polygon\"", "fence.points = (missing)"),
            (
                "kind = \"polygon\"\npoints = [{n = 0, e = 0}, {n = 1, e = 0}]",
                "fence.points = (corners): a polygon fence needs at least 3",
            ),
            (
                "kind = \"polygon\"\npoints_geo = [{lat = 47.0, lon = 8.0}, {lat = 47.001, lon = 8.0}, {lat = 47.0, lon = 8.001}]",
                "fence.points_geo = (given): latitude/longitude corners need a [fleet_origin]",
            ),
            (
                "kind = \"cylinder\"\nradius = 300\nsoft_margin = 6",
                "fence.hard_margin = 5: must be a finite number >= soft_margin",
            ),
            (
                "kind = \"cylinder\"\nradius = 300\nfloor_alt = 10\nceiling_alt = 5",
                "fence.ceiling_alt = 5: ceiling_alt 5 m must be above floor_alt 10 m",
            ),
        ] {
            let m = message(&format!("[fence]\n{extra}\n"));
            assert!(m.contains(want), "{extra}: {m}");
        }
        // Geographic corners are projected around the fleet origin.
        let c = parse(
            "[fleet_origin]\nlat = 47.0\nlon = 8.0\nalt = 400\n[fence]\nkind = \"polygon\"\npoints_geo = [{lat = 46.999, lon = 7.999}, {lat = 47.001, lon = 7.999}, {lat = 47.001, lon = 8.001}, {lat = 46.999, lon = 8.001}]\n",
        )
        .unwrap();
        let f = c.fence.unwrap();
        assert!(f.contains(&Vec3::new(100.0, 70.0, -10.0)));
        assert!(!f.contains(&Vec3::new(120.0, 0.0, -10.0)));
    }

    #[test]
    fn a_band_below_the_fence_floor_is_refused() {
        // r_out 85 below a centre at alt 80: lowest point alt -5.
        let fence = "[fence]\nkind = \"cylinder\"\nradius = 500\nfloor_alt = 0\n";
        let m = message(&format!(
            "[centre]\nposition = {{ n = 0, e = 0, alt = 80 }}\n{fence}"
        ));
        assert!(
            m.contains("centre.position = alt 80: the band's lowest point is at alt -5.00 m"),
            "{m}"
        );
        assert!(parse(&format!(
            "[centre]\nposition = {{ n = 0, e = 0, alt = 86 }}\n{fence}"
        ))
        .is_ok());
        // lambda = 2 halves the downward semi-axis.
        let m = message(&format!(
            "[centre]\nwaypoints = [{{ n = 0, e = 0, alt = 50 }}, {{ n = 10, e = 0, alt = 40 }}]\nspeed = 1\n{fence}"
        ))
        .replace('\n', " ");
        assert!(m.contains("centre.waypoints[0] = alt 50"), "{m}");
        assert!(m.contains("centre.waypoints[1] = alt 40"), "{m}");
        let text = BASE.replace("v_max = 2", "v_max = 2\nlambda = 2");
        let ok = Config::parse(
            &format!("{text}[centre]\nposition = {{ n = 0, e = 0, alt = 43 }}\n{fence}"),
            Path::new("t.toml"),
        );
        assert!(ok.is_ok(), "{ok:?}");
    }
}
