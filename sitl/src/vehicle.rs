//! One simulated multirotor and its autopilot personality, sans-IO.
//!
//! [`SimVehicle`] never reads a clock and never touches a socket. Time is a
//! [`Duration`] since an arbitrary start of a monotonic simulation clock,
//! passed in as `now` (the vehicle boots at `now = 0`). Inputs are decoded
//! MAVLink messages ([`SimVehicle::handle_message`]) and the passage of time
//! ([`SimVehicle::handle_tick`]); outputs are MAVLink messages drained with
//! [`SimVehicle::poll_transmit`]; [`SimVehicle::next_deadline`] says when the
//! vehicle next needs a tick. A driver (the UDP fleet in [`crate::fleet`], or
//! a virtual-time harness passing messages in memory) owns the clock.
//!
//! Frames and units: positions in the vehicle's own local NED frame in
//! metres, relative to its estimator origin (`GPS_GLOBAL_ORIGIN`), which is
//! where the vehicle was spawned (so every vehicle starts near (0, 0, 0) in
//! its own frame, as in real fleets); velocities in m/s in the same frame.
//!
//! What each personality does is written next to the code that does it;
//! the README's SITL section lists the behaviour and its simplifications.

use std::collections::VecDeque;
use std::time::Duration;

use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavFrame, MavLandedState, MavMessage, MavModeFlag, MavParamType,
    MavProtocolCapability, MavResult, MavSeverity, MavState, MavSysStatusSensor, MavType,
    MavVtolState, PositionTargetTypemask, AUTOPILOT_VERSION_DATA, COMMAND_ACK_DATA,
    COMMAND_LONG_DATA, EXTENDED_SYS_STATE_DATA, GLOBAL_POSITION_INT_DATA, GPS_GLOBAL_ORIGIN_DATA,
    HEARTBEAT_DATA, HOME_POSITION_DATA, LOCAL_POSITION_NED_DATA, MESSAGE_INTERVAL_DATA,
    PARAM_VALUE_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA, STATUSTEXT_DATA, SYS_STATUS_DATA,
};
use mavlink::MavHeader;

use crate::geo::{self, GeoPoint};
use crate::kinematics::{Body, Kinematics};
use crate::params::{self, ParamTable};
use crate::rng::SplitMix64;

/// Which autopilot the vehicle imitates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, clap::ValueEnum)]
pub enum Personality {
    /// PX4: autopilot 12, custom_mode main/sub modes, OFFBOARD.
    Px4,
    /// ArduPilot Copter: autopilot 3, custom_mode is the mode number, GUIDED.
    #[value(name = "ardupilot")]
    ArduPilot,
}

impl Personality {
    /// The `HEARTBEAT.autopilot` value.
    pub fn autopilot(self) -> MavAutopilot {
        match self {
            Personality::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
            Personality::ArduPilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        }
    }

    /// The mode a freshly booted vehicle is in.
    pub fn boot_mode(self) -> Mode {
        match self {
            // With no RC in SITL, PX4 sits in Hold.
            Personality::Px4 => Mode::Hold,
            // ArduPilot Copter boots in STABILIZE.
            Personality::ArduPilot => Mode::Manual,
        }
    }
}

/// A flight mode, independent of how a personality encodes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Mode {
    /// PX4 MANUAL (main 1) / ArduPilot STABILIZE (0).
    Manual,
    /// PX4 ALTCTL (main 2) / ArduPilot ALT_HOLD (2).
    AltHold,
    /// PX4 POSCTL (main 3) / ArduPilot POSHOLD (16).
    Position,
    /// PX4 OFFBOARD (main 6) / ArduPilot GUIDED (4): driven by setpoints.
    Offboard,
    /// PX4 AUTO.TAKEOFF (main 4, sub 2). ArduPilot takes off inside GUIDED.
    Takeoff,
    /// PX4 AUTO.LOITER (main 4, sub 3) / ArduPilot LOITER (5).
    Hold,
    /// PX4 AUTO.RTL (main 4, sub 5) / ArduPilot RTL (6).
    Return,
    /// PX4 AUTO.LAND (main 4, sub 6) / ArduPilot LAND (9).
    Land,
    /// ArduPilot BRAKE (17); PX4 has none.
    Brake,
}

/// PX4 main modes (bits 16-23 of custom_mode).
mod px4_main {
    pub const MANUAL: u32 = 1;
    pub const ALTCTL: u32 = 2;
    pub const POSCTL: u32 = 3;
    pub const AUTO: u32 = 4;
    pub const OFFBOARD: u32 = 6;
}
/// PX4 AUTO sub modes (bits 24-31 of custom_mode).
mod px4_sub {
    pub const TAKEOFF: u32 = 2;
    pub const LOITER: u32 = 3;
    pub const RTL: u32 = 5;
    pub const LAND: u32 = 6;
}

impl Mode {
    /// The `HEARTBEAT.custom_mode` of this mode for `personality`, or `None`
    /// when that autopilot has no such mode.
    pub fn custom_mode(self, personality: Personality) -> Option<u32> {
        match personality {
            Personality::Px4 => {
                let (main, sub) = match self {
                    Mode::Manual => (px4_main::MANUAL, 0),
                    Mode::AltHold => (px4_main::ALTCTL, 0),
                    Mode::Position => (px4_main::POSCTL, 0),
                    Mode::Offboard => (px4_main::OFFBOARD, 0),
                    Mode::Takeoff => (px4_main::AUTO, px4_sub::TAKEOFF),
                    Mode::Hold => (px4_main::AUTO, px4_sub::LOITER),
                    Mode::Return => (px4_main::AUTO, px4_sub::RTL),
                    Mode::Land => (px4_main::AUTO, px4_sub::LAND),
                    Mode::Brake => return None,
                };
                Some((main << 16) | (sub << 24))
            }
            Personality::ArduPilot => match self {
                Mode::Manual => Some(0),
                Mode::AltHold => Some(2),
                Mode::Offboard => Some(4),
                Mode::Hold => Some(5),
                Mode::Return => Some(6),
                Mode::Land => Some(9),
                Mode::Position => Some(16),
                Mode::Brake => Some(17),
                Mode::Takeoff => None,
            },
        }
    }

    /// The mode `MAV_CMD_DO_SET_MODE` asks for: `main` is param2 (PX4 main
    /// mode, or ArduPilot mode number), `sub` is param3 (PX4 sub mode).
    pub fn from_command(personality: Personality, main: u32, sub: u32) -> Option<Mode> {
        match personality {
            Personality::Px4 => match (main, sub) {
                (px4_main::MANUAL, _) => Some(Mode::Manual),
                (px4_main::ALTCTL, _) => Some(Mode::AltHold),
                (px4_main::POSCTL, _) => Some(Mode::Position),
                (px4_main::OFFBOARD, _) => Some(Mode::Offboard),
                (px4_main::AUTO, px4_sub::TAKEOFF) => Some(Mode::Takeoff),
                (px4_main::AUTO, px4_sub::LOITER) => Some(Mode::Hold),
                (px4_main::AUTO, px4_sub::RTL) => Some(Mode::Return),
                (px4_main::AUTO, px4_sub::LAND) => Some(Mode::Land),
                _ => None,
            },
            Personality::ArduPilot => match main {
                0 => Some(Mode::Manual),
                2 => Some(Mode::AltHold),
                4 => Some(Mode::Offboard),
                5 => Some(Mode::Hold),
                6 => Some(Mode::Return),
                9 => Some(Mode::Land),
                16 => Some(Mode::Position),
                17 => Some(Mode::Brake),
                _ => None,
            },
        }
    }

    /// The mode from a full PX4 custom_mode (main in bits 16-23, sub in
    /// bits 24-31) or an ArduPilot mode number.
    pub fn from_custom_mode(personality: Personality, custom_mode: u32) -> Option<Mode> {
        match personality {
            Personality::Px4 => {
                Mode::from_command(personality, (custom_mode >> 16) & 0xff, custom_mode >> 24)
            }
            Personality::ArduPilot => Mode::from_command(personality, custom_mode, 0),
        }
    }

    /// The name the autopilot's ground stations show.
    pub fn name(self, personality: Personality) -> &'static str {
        match (personality, self) {
            (Personality::Px4, Mode::Manual) => "MANUAL",
            (Personality::Px4, Mode::AltHold) => "ALTCTL",
            (Personality::Px4, Mode::Position) => "POSCTL",
            (Personality::Px4, Mode::Offboard) => "OFFBOARD",
            (Personality::Px4, Mode::Takeoff) => "AUTO.TAKEOFF",
            (Personality::Px4, Mode::Hold) => "AUTO.LOITER",
            (Personality::Px4, Mode::Return) => "AUTO.RTL",
            (Personality::Px4, Mode::Land) => "AUTO.LAND",
            (Personality::Px4, Mode::Brake) => "BRAKE",
            (Personality::ArduPilot, Mode::Manual) => "STABILIZE",
            (Personality::ArduPilot, Mode::AltHold) => "ALT_HOLD",
            (Personality::ArduPilot, Mode::Position) => "POSHOLD",
            (Personality::ArduPilot, Mode::Offboard) => "GUIDED",
            (Personality::ArduPilot, Mode::Takeoff) => "TAKEOFF",
            (Personality::ArduPilot, Mode::Hold) => "LOITER",
            (Personality::ArduPilot, Mode::Return) => "RTL",
            (Personality::ArduPilot, Mode::Land) => "LAND",
            (Personality::ArduPilot, Mode::Brake) => "BRAKE",
        }
    }
}

/// Optional position noise on the reported (not the true) position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Noise {
    /// Standard deviation of white Gaussian noise per axis, metres (0 = off).
    pub position_std_m: f64,
    /// Seed of the deterministic generator (mixed with the system id).
    pub seed: u64,
}

impl Default for Noise {
    fn default() -> Self {
        Self {
            position_std_m: 0.0,
            seed: 1,
        }
    }
}

/// Default telemetry rates of a freshly booted vehicle, Hz (0 = off until
/// requested). HEARTBEAT is always 1 Hz.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Telemetry {
    /// LOCAL_POSITION_NED and GLOBAL_POSITION_INT.
    pub position_hz: f64,
    /// SYS_STATUS and EXTENDED_SYS_STATE.
    pub status_hz: f64,
    /// GPS_GLOBAL_ORIGIN and HOME_POSITION.
    pub origin_hz: f64,
}

impl Default for Telemetry {
    fn default() -> Self {
        Self {
            position_hz: 4.0,
            status_hz: 1.0,
            origin_hz: 0.2,
        }
    }
}

/// Everything that defines one simulated vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleConfig {
    /// Which autopilot to imitate.
    pub personality: Personality,
    /// MAVLink system id (1..=254); component id is always 1.
    pub system_id: u8,
    /// The fleet's reference point; the vehicle's estimator origin is this
    /// plus [`Self::spawn_offset_ne`], projected as the personality does.
    pub reference: GeoPoint,
    /// Where the vehicle stands at boot, (north, east) metres from
    /// [`Self::reference`].
    pub spawn_offset_ne: (f64, f64),
    /// Kinematic limits and physics rate.
    pub kinematics: Kinematics,
    /// Position noise.
    pub noise: Noise,
    /// Default telemetry rates.
    pub telemetry: Telemetry,
    /// Parameter values replacing the personality's defaults at boot.
    pub param_overrides: Vec<(String, f64)>,
    /// How long a reboot keeps the vehicle silent.
    pub reboot_downtime: Duration,
}

impl VehicleConfig {
    /// A vehicle with default kinematics, no noise and default telemetry.
    pub fn new(
        personality: Personality,
        system_id: u8,
        reference: GeoPoint,
        spawn_offset_ne: (f64, f64),
    ) -> Self {
        Self {
            personality,
            system_id,
            reference,
            spawn_offset_ne,
            kinematics: Kinematics::default(),
            noise: Noise::default(),
            telemetry: Telemetry::default(),
            param_overrides: Vec::new(),
            reboot_downtime: Duration::from_secs(2),
        }
    }
}

/// The value of `param2` that forces a disarm in flight (MAVLink convention).
pub const FORCE_DISARM_MAGIC: f32 = 21196.0;
/// PX4 accepts OFFBOARD only after this many setpoints ...
pub const PX4_OFFBOARD_MIN_SETPOINTS: usize = 3;
/// ... within this window.
pub const PX4_OFFBOARD_WINDOW: Duration = Duration::from_secs(1);
/// Proportional gain from position error to velocity command, 1/s.
pub const POSITION_GAIN: f64 = 1.0;
/// Within this distance (metres) a take-off altitude counts as reached.
pub const TAKEOFF_REACHED_M: f64 = 0.1;
/// Highest take-off altitude accepted, metres above the ground.
pub const MAX_TAKEOFF_ALT_M: f64 = 1000.0;
/// Return altitude above the ground, metres, for both personalities.
pub const RETURN_ALT_M: f64 = 15.0;
/// Final descent speed when landing, m/s.
pub const LAND_SPEED: f64 = 0.7;
/// Outgoing messages kept before the oldest is dropped.
pub const TX_QUEUE_CAP: usize = 512;
/// Shortest accepted message interval.
pub const MIN_STREAM_INTERVAL: Duration = Duration::from_millis(5);
/// Longest accepted message interval (longer requests are refused).
pub const MAX_STREAM_INTERVAL: Duration = Duration::from_secs(3600);

/// Message ids the vehicle can stream or send on request.
pub mod msg_id {
    /// HEARTBEAT
    pub const HEARTBEAT: u32 = 0;
    /// SYS_STATUS
    pub const SYS_STATUS: u32 = 1;
    /// LOCAL_POSITION_NED
    pub const LOCAL_POSITION_NED: u32 = 32;
    /// GLOBAL_POSITION_INT
    pub const GLOBAL_POSITION_INT: u32 = 33;
    /// GPS_GLOBAL_ORIGIN
    pub const GPS_GLOBAL_ORIGIN: u32 = 49;
    /// AUTOPILOT_VERSION (on request only)
    pub const AUTOPILOT_VERSION: u32 = 148;
    /// HOME_POSITION
    pub const HOME_POSITION: u32 = 242;
    /// EXTENDED_SYS_STATE
    pub const EXTENDED_SYS_STATE: u32 = 245;
}

/// One accepted position/velocity target, after the personality's type_mask
/// rules; `None` means "not controlled".
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// Position target, local NED metres.
    pub pos: [Option<f64>; 3],
    /// Velocity target, local NED m/s.
    pub vel: [Option<f64>; 3],
    /// Yaw target, radians.
    pub yaw: Option<f64>,
    /// Yaw rate target, rad/s.
    pub yaw_rate: Option<f64>,
    /// When it arrived.
    pub at: Duration,
}

/// Why a setpoint was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SetpointReject {
    /// Frame other than MAV_FRAME_LOCAL_NED.
    Frame,
    /// A used field was NaN or infinite.
    NonFinite,
    /// Nothing usable (all ignored, acceleration-only or force).
    Unsupported,
}

/// ArduPilot GUIDED sub-state.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Guided {
    /// Holding where GUIDED was entered (or on the ground).
    Idle,
    /// Climbing to `target_down` after MAV_CMD_NAV_TAKEOFF.
    Takeoff { target_down: f64 },
    /// Flying a velocity target (with optional position target).
    Target(Setpoint),
    /// Velocity timed out (GUID_TIMEOUT): holding where it stopped.
    Stopped,
}

/// Phase of a return.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ReturnPhase {
    Climb,
    Cruise,
    Descend,
}

#[derive(Debug, Clone, Copy)]
struct Stream {
    msg_id: u32,
    default_interval: Option<Duration>,
    interval: Option<Duration>,
    next_due: Duration,
}

/// Counters a test (or the fleet's stats) can read.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct VehicleCounters {
    /// Messages handled (addressed to this vehicle or broadcast).
    pub messages_in: u64,
    /// Messages queued for transmission.
    pub messages_out: u64,
    /// Outgoing messages dropped because the queue was full.
    pub tx_overflow: u64,
    /// Setpoints accepted.
    pub setpoints_accepted: u64,
    /// Setpoints refused (frame, non-finite field, unsupported mask).
    pub setpoints_rejected: u64,
    /// COMMAND_LONG/COMMAND_INT handled (each one acknowledged).
    pub commands: u64,
    /// Malformed frames the driver reported ([`SimVehicle::note_bad_frames`]).
    pub bad_frames: u64,
    /// Times the vehicle booted after a reboot.
    pub reboots: u64,
}

/// One simulated multirotor with its autopilot personality. See the module
/// docs for the sans-IO contract.
#[derive(Debug, Clone)]
pub struct SimVehicle {
    cfg: VehicleConfig,
    /// Estimator origin (GPS_GLOBAL_ORIGIN).
    origin: GeoPoint,
    params: ParamTable,
    body: Body,
    /// Reported (noisy) position.
    reported_pos: [f64; 3],
    armed: bool,
    mode: Mode,
    home: [f64; 3],
    hold_point: [f64; 3],
    takeoff_target_down: f64,
    /// Altitude (local down, metres) a return flies at.
    return_down: f64,
    return_phase: ReturnPhase,
    guided: Guided,
    /// PX4: the last accepted setpoint (whatever the mode).
    last_setpoint: Option<Setpoint>,
    /// PX4: arrival times of recent setpoints (OFFBOARD entry rule).
    recent_setpoints: VecDeque<Duration>,
    streams: Vec<Stream>,
    tx: VecDeque<(MavHeader, MavMessage)>,
    sequence: u8,
    boot_at: Duration,
    next_step: Duration,
    last_now: Duration,
    alive: bool,
    down_until: Option<Duration>,
    pending_reboot: Option<Duration>,
    rng: SplitMix64,
    counters: VehicleCounters,
}

fn stagger(system_id: u8, interval: Duration) -> Duration {
    // Spread the first emission of each stream over one interval, so that a
    // fleet does not send in bursts. Golden-ratio fractions are well spread.
    let frac = (f64::from(system_id) * 0.618_033_988_75).fract();
    interval.mul_f64(frac)
}

fn hz_to_interval(hz: f64) -> Option<Duration> {
    if hz.is_finite() && hz > 0.0 {
        Duration::try_from_secs_f64(1.0 / hz)
            .ok()
            .map(|d| d.clamp(MIN_STREAM_INTERVAL, MAX_STREAM_INTERVAL))
    } else {
        None
    }
}

impl SimVehicle {
    /// A vehicle booting at `now = 0`, disarmed on the ground at its spawn
    /// point, which is its estimator origin.
    pub fn new(cfg: VehicleConfig) -> Self {
        let origin = geo::offset(
            cfg.personality,
            cfg.reference,
            cfg.spawn_offset_ne.0,
            cfg.spawn_offset_ne.1,
        );
        let mut params = ParamTable::new(cfg.personality, cfg.system_id);
        for (name, value) in &cfg.param_overrides {
            params.override_value(name, *value);
        }
        let seed = cfg.noise.seed ^ (u64::from(cfg.system_id).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let mut v = Self {
            origin,
            params,
            body: Body::default(),
            reported_pos: [0.0; 3],
            armed: false,
            mode: cfg.personality.boot_mode(),
            home: [0.0; 3],
            hold_point: [0.0; 3],
            takeoff_target_down: 0.0,
            return_down: -RETURN_ALT_M,
            return_phase: ReturnPhase::Climb,
            guided: Guided::Idle,
            last_setpoint: None,
            recent_setpoints: VecDeque::new(),
            streams: Vec::new(),
            tx: VecDeque::new(),
            sequence: 0,
            boot_at: Duration::ZERO,
            next_step: Duration::ZERO,
            last_now: Duration::ZERO,
            alive: true,
            down_until: None,
            pending_reboot: None,
            rng: SplitMix64::new(seed),
            counters: VehicleCounters::default(),
            cfg,
        };
        v.reset_streams(Duration::ZERO);
        v
    }

    // ----- read access -------------------------------------------------

    /// The configuration the vehicle was built from.
    pub fn config(&self) -> &VehicleConfig {
        &self.cfg
    }

    /// MAVLink system id.
    pub fn system_id(&self) -> u8 {
        self.cfg.system_id
    }

    /// Personality.
    pub fn personality(&self) -> Personality {
        self.cfg.personality
    }

    /// True position, local NED metres from the estimator origin.
    pub fn local_position(&self) -> [f64; 3] {
        self.body.pos
    }

    /// True velocity, local NED m/s.
    pub fn velocity(&self) -> [f64; 3] {
        self.body.vel
    }

    /// Heading, radians clockwise from north.
    pub fn yaw(&self) -> f64 {
        self.body.yaw
    }

    /// Current flight mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The HEARTBEAT custom_mode of the current mode.
    pub fn custom_mode(&self) -> u32 {
        self.mode.custom_mode(self.cfg.personality).unwrap_or(0)
    }

    /// Motors armed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// Resting on the ground.
    pub fn landed(&self) -> bool {
        self.body.on_ground()
    }

    /// The MAVLink landed state (as EXTENDED_SYS_STATE reports it).
    pub fn landed_state(&self) -> MavLandedState {
        if self.body.on_ground() && !(self.armed && self.climbing_for_takeoff()) {
            MavLandedState::MAV_LANDED_STATE_ON_GROUND
        } else if self.armed && self.climbing_for_takeoff() {
            MavLandedState::MAV_LANDED_STATE_TAKEOFF
        } else if self.mode == Mode::Land
            || (self.mode == Mode::Return && self.return_phase == ReturnPhase::Descend)
        {
            MavLandedState::MAV_LANDED_STATE_LANDING
        } else {
            MavLandedState::MAV_LANDED_STATE_IN_AIR
        }
    }

    /// Estimator origin (what GPS_GLOBAL_ORIGIN reports).
    pub fn origin(&self) -> GeoPoint {
        self.origin
    }

    /// The global position of the vehicle, projected from its origin.
    pub fn global_position(&self) -> GeoPoint {
        let mut g = geo::offset(
            self.cfg.personality,
            self.origin,
            self.body.pos[0],
            self.body.pos[1],
        );
        g.alt_m = self.origin.alt_m - self.body.pos[2];
        g
    }

    /// A parameter's current value.
    pub fn param(&self, name: &str) -> Option<f64> {
        self.params.get(name)
    }

    /// The parameter table.
    pub fn params(&self) -> &ParamTable {
        &self.params
    }

    /// False after [`Self::kill`] and while rebooting.
    pub fn alive(&self) -> bool {
        self.alive && self.down_until.is_none()
    }

    /// Counters.
    pub fn counters(&self) -> VehicleCounters {
        self.counters
    }

    /// The current interval of stream `msg_id` (None = not streamed).
    pub fn stream_interval(&self, msg_id: u32) -> Option<Duration> {
        self.streams
            .iter()
            .find(|s| s.msg_id == msg_id)
            .and_then(|s| s.interval)
    }

    // ----- fault hooks -------------------------------------------------

    /// Power loss: the vehicle falls silent and ignores everything until
    /// [`Self::reboot`]. Its physical state is frozen.
    pub fn kill(&mut self) {
        self.alive = false;
        self.tx.clear();
        self.down_until = None;
        self.pending_reboot = None;
    }

    /// Reboot at `now`: silent for [`VehicleConfig::reboot_downtime`], then
    /// boots disarmed on the ground below where it was, in its boot mode,
    /// with default streams and a *new estimator origin* at that spot (local
    /// position restarts at (0, 0, 0), as an EKF reset does). Parameters
    /// persist, as they do in flash.
    pub fn reboot(&mut self, now: Duration) {
        let now = now.max(self.last_now);
        self.last_now = now;
        // Where the vehicle now is becomes the new origin.
        let mut here = geo::offset(
            self.cfg.personality,
            self.origin,
            self.body.pos[0],
            self.body.pos[1],
        );
        here.alt_m = self.origin.alt_m;
        self.origin = here;
        self.body = Body::default();
        self.reported_pos = [0.0; 3];
        self.armed = false;
        self.mode = self.cfg.personality.boot_mode();
        self.home = [0.0; 3];
        self.hold_point = [0.0; 3];
        self.guided = Guided::Idle;
        self.last_setpoint = None;
        self.recent_setpoints.clear();
        self.tx.clear();
        self.sequence = 0;
        self.alive = true;
        self.pending_reboot = None;
        self.down_until = Some(now.saturating_add(self.cfg.reboot_downtime));
    }

    /// Tell the vehicle that the driver dropped `n` malformed frames meant
    /// for it (reported in SYS_STATUS.errors_comm).
    pub fn note_bad_frames(&mut self, n: u64) {
        self.counters.bad_frames = self.counters.bad_frames.saturating_add(n);
    }

    // ----- the sans-IO interface --------------------------------------

    /// When the vehicle next needs [`Self::handle_tick`]: the next physics
    /// step, stream emission or boot. `Duration::MAX` when killed.
    pub fn next_deadline(&self) -> Duration {
        if !self.alive {
            return Duration::MAX;
        }
        if let Some(t) = self.down_until {
            return t;
        }
        let mut d = self.next_step;
        for s in &self.streams {
            if s.interval.is_some() {
                d = d.min(s.next_due);
            }
        }
        if let Some(t) = self.pending_reboot {
            d = d.min(t);
        }
        d
    }

    /// Advance physics to `now` and queue the telemetry that is due.
    pub fn handle_tick(&mut self, now: Duration) {
        self.advance(now);
        if !self.alive() {
            return;
        }
        let now = self.last_now;
        for i in 0..self.streams.len() {
            let s = self.streams[i];
            let Some(interval) = s.interval else { continue };
            if now >= s.next_due {
                if let Some(m) = self.make_message(s.msg_id) {
                    self.queue(m);
                }
                let mut next = s.next_due.saturating_add(interval);
                if next <= now {
                    // Fell behind (a long gap between ticks): do not burst.
                    next = now.saturating_add(interval);
                }
                self.streams[i].next_due = next;
            }
        }
    }

    /// Alias of [`Self::handle_tick`].
    pub fn step(&mut self, now: Duration) {
        self.handle_tick(now);
    }

    /// The next outgoing message, with the vehicle's header (system id,
    /// component 1, a sequence number counting per vehicle).
    pub fn poll_transmit(&mut self) -> Option<(MavHeader, MavMessage)> {
        let (mut h, m) = self.tx.pop_front()?;
        h.sequence = self.sequence;
        self.sequence = self.sequence.wrapping_add(1);
        Some((h, m))
    }

    /// Handle one decoded incoming message at `now`. Messages addressed to
    /// another system are ignored; commands get exactly one COMMAND_ACK.
    // SET_MODE is superseded but PX4 and ArduPilot still honour it.
    #[allow(deprecated)]
    pub fn handle_message(&mut self, now: Duration, header: &MavHeader, msg: &MavMessage) {
        self.advance(now);
        if !self.alive() {
            return;
        }
        let now = self.last_now;
        let _ = header;
        let addressed = match msg {
            MavMessage::COMMAND_LONG(c) => self.addressed(c.target_system, c.target_component),
            MavMessage::COMMAND_INT(c) => self.addressed(c.target_system, c.target_component),
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => {
                self.addressed(sp.target_system, sp.target_component)
            }
            MavMessage::SET_MODE(m) => m.target_system == self.cfg.system_id,
            MavMessage::PARAM_REQUEST_READ(r) => {
                self.addressed(r.target_system, r.target_component)
            }
            MavMessage::PARAM_REQUEST_LIST(r) => {
                self.addressed(r.target_system, r.target_component)
            }
            MavMessage::PARAM_SET(r) => self.addressed(r.target_system, r.target_component),
            MavMessage::HEARTBEAT(_) => true,
            _ => false,
        };
        if !addressed {
            return;
        }
        self.counters.messages_in += 1;
        match msg {
            MavMessage::COMMAND_LONG(c) => self.handle_command(now, c),
            MavMessage::COMMAND_INT(c) => {
                let as_long = COMMAND_LONG_DATA {
                    param1: c.param1,
                    param2: c.param2,
                    param3: c.param3,
                    param4: c.param4,
                    param5: c.x as f32,
                    param6: c.y as f32,
                    param7: c.z,
                    command: c.command,
                    target_system: c.target_system,
                    target_component: c.target_component,
                    confirmation: 0,
                };
                self.handle_command(now, &as_long);
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) => self.handle_setpoint(now, sp),
            MavMessage::SET_MODE(m) => {
                if let Some(mode) = Mode::from_custom_mode(self.cfg.personality, m.custom_mode) {
                    let _ = self.request_mode(now, mode);
                }
            }
            MavMessage::PARAM_REQUEST_READ(r) => {
                let found = if r.param_index >= 0 {
                    Some(r.param_index as usize).filter(|i| *i < self.params.len())
                } else {
                    r.param_id
                        .to_str()
                        .ok()
                        .and_then(|n| self.params.by_name(n).map(|(i, _)| i))
                };
                if let Some(i) = found {
                    self.queue_param(i);
                }
            }
            MavMessage::PARAM_REQUEST_LIST(_) => {
                for i in 0..self.params.len() {
                    self.queue_param(i);
                }
            }
            MavMessage::PARAM_SET(s) => {
                let Ok(name) = s.param_id.to_str() else {
                    return;
                };
                let Some((index, _)) = self.params.by_name(name) else {
                    return;
                };
                let personality = self.cfg.personality;
                if let Some(value) = params::decode(personality, s.param_type, s.param_value) {
                    let _ = self
                        .params
                        .set(personality, name, Some(s.param_type), value);
                }
                // Both autopilots answer a PARAM_SET with the value now in
                // force, changed or not.
                self.queue_param(index);
            }
            _ => {}
        }
    }

    /// A COMMAND_LONG/COMMAND_INT whose id is outside the common dialect (the
    /// driver found it with [`crate::codec::decode_datagram_with`]). Returns
    /// the header (with this vehicle's next sequence number) for the
    /// `MAV_RESULT_UNSUPPORTED` ACK the driver must send, or None when the
    /// command is not for this vehicle or the vehicle is silent.
    pub fn handle_unknown_command(
        &mut self,
        now: Duration,
        cmd: &crate::codec::UnknownCommand,
    ) -> Option<MavHeader> {
        self.advance(now);
        if !self.alive() || !self.addressed(cmd.target_system, cmd.target_component) {
            return None;
        }
        self.counters.messages_in += 1;
        self.counters.commands += 1;
        self.counters.messages_out += 1;
        let mut h = self.header();
        h.sequence = self.sequence;
        self.sequence = self.sequence.wrapping_add(1);
        Some(h)
    }

    // ----- internals ---------------------------------------------------

    fn addressed(&self, target_system: u8, target_component: u8) -> bool {
        (target_system == self.cfg.system_id || target_system == 0)
            && (target_component == 0 || target_component == 1)
    }

    fn header(&self) -> MavHeader {
        MavHeader {
            system_id: u32::from(self.cfg.system_id),
            component_id: 1,
            sequence: 0,
        }
    }

    fn queue(&mut self, msg: MavMessage) {
        if self.tx.len() >= TX_QUEUE_CAP {
            self.tx.pop_front();
            self.counters.tx_overflow += 1;
        }
        self.counters.messages_out += 1;
        let h = self.header();
        self.tx.push_back((h, msg));
    }

    fn status_text(&mut self, severity: MavSeverity, text: &str) {
        self.queue(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: text.into(),
        }));
    }

    fn ack(&mut self, command: MavCmd, result: MavResult) {
        self.queue(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result,
        }));
    }

    fn queue_param(&mut self, index: usize) {
        let personality = self.cfg.personality;
        let count = self.params.len() as u16;
        if let Some(p) = self.params.by_index(index) {
            let msg = MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                param_value: params::encode(personality, p),
                param_count: count,
                param_index: index as u16,
                param_id: p.name.into(),
                param_type: p.kind.mav_type(),
            });
            self.queue(msg);
        }
    }

    fn reset_streams(&mut self, boot_at: Duration) {
        let t = self.cfg.telemetry;
        let id = self.cfg.system_id;
        let entries = [
            (msg_id::HEARTBEAT, hz_to_interval(1.0)),
            (msg_id::SYS_STATUS, hz_to_interval(t.status_hz)),
            (msg_id::EXTENDED_SYS_STATE, hz_to_interval(t.status_hz)),
            (msg_id::LOCAL_POSITION_NED, hz_to_interval(t.position_hz)),
            (msg_id::GLOBAL_POSITION_INT, hz_to_interval(t.position_hz)),
            (msg_id::GPS_GLOBAL_ORIGIN, hz_to_interval(t.origin_hz)),
            (msg_id::HOME_POSITION, hz_to_interval(t.origin_hz)),
        ];
        self.streams = entries
            .iter()
            .map(|&(msg_id, interval)| Stream {
                msg_id,
                default_interval: interval,
                interval,
                next_due: boot_at
                    .saturating_add(interval.map(|i| stagger(id, i)).unwrap_or_default()),
            })
            .collect();
    }

    fn can_make(id: u32) -> bool {
        matches!(
            id,
            msg_id::HEARTBEAT
                | msg_id::SYS_STATUS
                | msg_id::LOCAL_POSITION_NED
                | msg_id::GLOBAL_POSITION_INT
                | msg_id::GPS_GLOBAL_ORIGIN
                | msg_id::HOME_POSITION
                | msg_id::EXTENDED_SYS_STATE
                | msg_id::AUTOPILOT_VERSION
        )
    }

    fn time_boot_ms(&self) -> u32 {
        self.last_now.saturating_sub(self.boot_at).as_millis() as u32
    }

    fn make_message(&self, id: u32) -> Option<MavMessage> {
        let p = self.cfg.personality;
        Some(match id {
            msg_id::HEARTBEAT => MavMessage::HEARTBEAT(self.heartbeat()),
            msg_id::SYS_STATUS => {
                let sensors = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_MAG
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS
                    | MavSysStatusSensor::MAV_SYS_STATUS_AHRS
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_BATTERY;
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors,
                    onboard_control_sensors_enabled: sensors,
                    onboard_control_sensors_health: sensors,
                    load: 100,
                    voltage_battery: 16_200,
                    current_battery: if self.armed { 1_500 } else { 50 },
                    drop_rate_comm: 0,
                    errors_comm: self.counters.bad_frames.min(u64::from(u16::MAX)) as u16,
                    battery_remaining: 100,
                    ..Default::default()
                })
            }
            msg_id::EXTENDED_SYS_STATE => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: self.landed_state(),
            }),
            msg_id::LOCAL_POSITION_NED => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: self.time_boot_ms(),
                x: self.reported_pos[0] as f32,
                y: self.reported_pos[1] as f32,
                z: self.reported_pos[2] as f32,
                vx: self.body.vel[0] as f32,
                vy: self.body.vel[1] as f32,
                vz: self.body.vel[2] as f32,
            }),
            msg_id::GLOBAL_POSITION_INT => {
                let mut g = geo::offset(p, self.origin, self.reported_pos[0], self.reported_pos[1]);
                g.alt_m = self.origin.alt_m - self.reported_pos[2];
                let cms =
                    |v: f64| (v * 100.0).round().clamp(i16::MIN as f64, i16::MAX as f64) as i16;
                let hdg_cdeg =
                    (self.body.yaw.to_degrees().rem_euclid(360.0) * 100.0).round() as u16 % 36_000;
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: self.time_boot_ms(),
                    lat: g.lat_e7(),
                    lon: g.lon_e7(),
                    alt: g.alt_mm(),
                    relative_alt: ((self.home[2] - self.reported_pos[2]) * 1000.0).round() as i32,
                    vx: cms(self.body.vel[0]),
                    vy: cms(self.body.vel[1]),
                    vz: cms(self.body.vel[2]),
                    hdg: hdg_cdeg,
                })
            }
            msg_id::GPS_GLOBAL_ORIGIN => MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
                latitude: self.origin.lat_e7(),
                longitude: self.origin.lon_e7(),
                altitude: self.origin.alt_mm(),
            }),
            msg_id::HOME_POSITION => {
                let mut g = geo::offset(p, self.origin, self.home[0], self.home[1]);
                g.alt_m = self.origin.alt_m - self.home[2];
                MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                    latitude: g.lat_e7(),
                    longitude: g.lon_e7(),
                    altitude: g.alt_mm(),
                    x: self.home[0] as f32,
                    y: self.home[1] as f32,
                    z: self.home[2] as f32,
                    q: [1.0, 0.0, 0.0, 0.0],
                    ..Default::default()
                })
            }
            msg_id::AUTOPILOT_VERSION => {
                let encoding = match p {
                    Personality::Px4 => {
                        MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                    }
                    Personality::ArduPilot => {
                        MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                    }
                };
                MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
                    capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                        | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                        | encoding,
                    uid: u64::from(self.cfg.system_id),
                    ..Default::default()
                })
            }
            _ => return None,
        })
    }

    fn heartbeat(&self) -> HEARTBEAT_DATA {
        let p = self.cfg.personality;
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
        match self.mode {
            Mode::Offboard
            | Mode::Takeoff
            | Mode::Hold
            | Mode::Return
            | Mode::Land
            | Mode::Brake => {
                base |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
                if p == Personality::Px4 {
                    base |= MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED;
                }
            }
            Mode::Manual | Mode::AltHold | Mode::Position => {
                base |= MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED;
            }
        }
        if self.armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        HEARTBEAT_DATA {
            custom_mode: self.custom_mode(),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: p.autopilot(),
            base_mode: base,
            system_status: if self.armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        }
    }

    fn advance(&mut self, now: Duration) {
        let now = now.max(self.last_now);
        self.last_now = now;
        if !self.alive {
            return;
        }
        if let Some(until) = self.down_until {
            if now < until {
                return;
            }
            self.finish_boot(until);
        }
        if let Some(at) = self.pending_reboot {
            if now >= at {
                self.reboot(at);
                self.last_now = now;
                if let Some(until) = self.down_until {
                    if now < until {
                        return;
                    }
                    self.finish_boot(until);
                }
            }
        }
        let dt = self.cfg.kinematics.step();
        while self.next_step <= now {
            let t = self.next_step;
            self.physics_step(t, dt.as_secs_f64());
            self.next_step = t.saturating_add(dt);
            if self.next_step == t {
                // The clock is at its end: nothing later can happen.
                break;
            }
        }
    }

    fn finish_boot(&mut self, at: Duration) {
        self.down_until = None;
        self.boot_at = at;
        self.next_step = at;
        self.counters.reboots += 1;
        self.reset_streams(at);
    }

    fn climbing_for_takeoff(&self) -> bool {
        match (self.cfg.personality, self.mode) {
            (_, Mode::Takeoff) => true,
            (Personality::ArduPilot, Mode::Offboard) => {
                matches!(self.guided, Guided::Takeoff { .. })
            }
            _ => false,
        }
    }

    fn set_mode(&mut self, mode: Mode) {
        if mode == self.mode {
            return;
        }
        self.mode = mode;
        self.hold_point = self.body.pos;
        match mode {
            Mode::Takeoff => {
                let alt = self.params.get("MIS_TAKEOFF_ALT").unwrap_or(2.5);
                self.takeoff_target_down = self.body.pos[2].min(-alt);
            }
            Mode::Return => {
                self.return_phase = ReturnPhase::Climb;
                self.return_down = self.body.pos[2].min(-RETURN_ALT_M);
            }
            Mode::Offboard => self.guided = Guided::Idle,
            _ => {}
        }
        let text = format!("Mode {}", mode.name(self.cfg.personality));
        self.status_text(MavSeverity::MAV_SEVERITY_INFO, &text);
    }

    /// Ask for `mode` as DO_SET_MODE would; the result to acknowledge.
    fn request_mode(&mut self, now: Duration, mode: Mode) -> MavResult {
        let p = self.cfg.personality;
        if mode == self.mode {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        match (p, mode) {
            (Personality::Px4, Mode::Manual | Mode::AltHold | Mode::Position) => {
                // SITL has no RC: PX4 refuses the modes that need it.
                self.status_text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Mode not available: no RC",
                );
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED
            }
            (Personality::Px4, Mode::Offboard) => {
                if self.offboard_stream_ok(now) {
                    self.set_mode(Mode::Offboard);
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    self.status_text(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Switching to Offboard is currently not possible",
                    );
                    MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                }
            }
            (Personality::Px4, Mode::Brake) | (Personality::ArduPilot, Mode::Takeoff) => {
                MavResult::MAV_RESULT_DENIED
            }
            _ => {
                self.set_mode(mode);
                MavResult::MAV_RESULT_ACCEPTED
            }
        }
    }

    fn offboard_stream_ok(&mut self, now: Duration) -> bool {
        self.prune_recent(now);
        self.recent_setpoints.len() >= PX4_OFFBOARD_MIN_SETPOINTS
    }

    fn prune_recent(&mut self, now: Duration) {
        while let Some(&t) = self.recent_setpoints.front() {
            if now.saturating_sub(t) > PX4_OFFBOARD_WINDOW {
                self.recent_setpoints.pop_front();
            } else {
                break;
            }
        }
    }

    fn refusal(&self) -> MavResult {
        match self.cfg.personality {
            Personality::Px4 => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
            Personality::ArduPilot => MavResult::MAV_RESULT_FAILED,
        }
    }

    // GET_MESSAGE_INTERVAL and REQUEST_AUTOPILOT_CAPABILITIES are
    // superseded, but ground stations still send them.
    #[allow(deprecated)]
    fn handle_command(&mut self, now: Duration, c: &COMMAND_LONG_DATA) {
        self.counters.commands += 1;
        let p = self.cfg.personality;
        let result = match c.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => self.cmd_arm(c.param1, c.param2),
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let ok = c.param1.is_finite() && c.param2.is_finite() && c.param3.is_finite();
                if !ok || (c.param1 as u32) & 1 == 0 || c.param2 < 0.0 || c.param3 < 0.0 {
                    MavResult::MAV_RESULT_DENIED
                } else {
                    match Mode::from_command(p, c.param2 as u32, c.param3 as u32) {
                        Some(mode) => self.request_mode(now, mode),
                        None => MavResult::MAV_RESULT_DENIED,
                    }
                }
            }
            MavCmd::MAV_CMD_NAV_TAKEOFF => self.cmd_takeoff(now, c.param7),
            MavCmd::MAV_CMD_NAV_LAND => self.request_mode(now, Mode::Land),
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => self.request_mode(now, Mode::Return),
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => self.cmd_set_interval(now, c.param1, c.param2),
            MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL => {
                if c.param1.is_finite() && c.param1 >= 0.0 && Self::can_make(c.param1 as u32) {
                    let id = c.param1 as u32;
                    let interval_us = match self.streams.iter().find(|s| s.msg_id == id) {
                        Some(Stream {
                            interval: Some(i), ..
                        }) => i.as_micros().min(i32::MAX as u128) as i32,
                        Some(_) => -1,
                        None => 0,
                    };
                    self.ack(c.command, MavResult::MAV_RESULT_ACCEPTED);
                    self.queue(MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
                        interval_us,
                        message_id: id as u16,
                    }));
                    return;
                }
                MavResult::MAV_RESULT_DENIED
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                if c.param1.is_finite() && c.param1 >= 0.0 && Self::can_make(c.param1 as u32) {
                    self.ack(c.command, MavResult::MAV_RESULT_ACCEPTED);
                    if let Some(m) = self.make_message(c.param1 as u32) {
                        self.queue(m);
                    }
                    return;
                }
                MavResult::MAV_RESULT_DENIED
            }
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                self.ack(c.command, MavResult::MAV_RESULT_ACCEPTED);
                if let Some(m) = self.make_message(msg_id::AUTOPILOT_VERSION) {
                    self.queue(m);
                }
                return;
            }
            MavCmd::MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN => {
                if c.param1 == 1.0 && !self.armed {
                    // Acknowledge first; the reboot follows shortly.
                    self.pending_reboot = Some(now.saturating_add(Duration::from_millis(100)));
                    MavResult::MAV_RESULT_ACCEPTED
                } else if self.armed {
                    self.refusal()
                } else {
                    MavResult::MAV_RESULT_UNSUPPORTED
                }
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        };
        self.ack(c.command, result);
    }

    fn cmd_arm(&mut self, param1: f32, param2: f32) -> MavResult {
        if param1 == 1.0 {
            if self.armed {
                return MavResult::MAV_RESULT_ACCEPTED;
            }
            let armable = match self.cfg.personality {
                Personality::Px4 => !matches!(self.mode, Mode::Land | Mode::Return),
                Personality::ArduPilot => {
                    !matches!(self.mode, Mode::Land | Mode::Return | Mode::Brake)
                }
            };
            if !armable {
                self.status_text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Arming denied: mode not armable",
                );
                return self.refusal();
            }
            self.armed = true;
            self.home = self.body.pos;
            self.hold_point = self.body.pos;
            if self.mode == Mode::Takeoff {
                let alt = self.params.get("MIS_TAKEOFF_ALT").unwrap_or(2.5);
                self.takeoff_target_down = self.body.pos[2].min(-alt);
            }
            let text = match self.cfg.personality {
                Personality::Px4 => "Armed by external command",
                Personality::ArduPilot => "Arming motors",
            };
            self.status_text(MavSeverity::MAV_SEVERITY_INFO, text);
            if let Some(m) = self.make_message(msg_id::HOME_POSITION) {
                self.queue(m);
            }
            MavResult::MAV_RESULT_ACCEPTED
        } else if param1 == 0.0 {
            if !self.armed {
                return MavResult::MAV_RESULT_ACCEPTED;
            }
            if !self.body.on_ground() && param2 != FORCE_DISARM_MAGIC {
                self.status_text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Disarming denied: not landed",
                );
                return self.refusal();
            }
            self.disarm();
            MavResult::MAV_RESULT_ACCEPTED
        } else {
            MavResult::MAV_RESULT_DENIED
        }
    }

    fn disarm(&mut self) {
        self.armed = false;
        let text = match self.cfg.personality {
            Personality::Px4 => "Disarmed",
            Personality::ArduPilot => "Disarming motors",
        };
        self.status_text(MavSeverity::MAV_SEVERITY_INFO, text);
    }

    fn cmd_takeoff(&mut self, now: Duration, param7: f32) -> MavResult {
        match self.cfg.personality {
            Personality::Px4 => {
                // param7 is an AMSL altitude; NaN means MIS_TAKEOFF_ALT.
                let r = self.request_mode(now, Mode::Takeoff);
                if r == MavResult::MAV_RESULT_ACCEPTED && param7.is_finite() {
                    let rel = (f64::from(param7) - self.origin.alt_m).min(MAX_TAKEOFF_ALT_M);
                    if rel > 0.0 {
                        self.takeoff_target_down = self.body.pos[2].min(-rel);
                    }
                }
                r
            }
            Personality::ArduPilot => {
                let alt = f64::from(param7);
                if self.mode != Mode::Offboard
                    || !self.armed
                    || !self.body.on_ground()
                    || !alt.is_finite()
                    || alt <= 0.0
                {
                    return MavResult::MAV_RESULT_FAILED;
                }
                self.guided = Guided::Takeoff {
                    target_down: self.body.pos[2] - alt.min(MAX_TAKEOFF_ALT_M),
                };
                self.hold_point = self.body.pos;
                MavResult::MAV_RESULT_ACCEPTED
            }
        }
    }

    fn cmd_set_interval(&mut self, now: Duration, param1: f32, param2: f32) -> MavResult {
        if !(param1.is_finite() && param2.is_finite()) || param1 < 0.0 {
            return MavResult::MAV_RESULT_DENIED;
        }
        let id = param1 as u32;
        let Some(i) = self.streams.iter().position(|s| s.msg_id == id) else {
            if Self::can_make(id) {
                // On-request-only messages cannot be streamed.
                return MavResult::MAV_RESULT_DENIED;
            }
            return MavResult::MAV_RESULT_UNSUPPORTED;
        };
        let s = &mut self.streams[i];
        s.interval = if param2 < 0.0 {
            None
        } else if param2 == 0.0 {
            s.default_interval
        } else {
            match Duration::try_from_secs_f64(f64::from(param2) * 1e-6) {
                Ok(d) if d <= MAX_STREAM_INTERVAL => Some(d.max(MIN_STREAM_INTERVAL)),
                _ => return MavResult::MAV_RESULT_DENIED,
            }
        };
        s.next_due = now;
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn handle_setpoint(&mut self, now: Duration, sp: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
        match parse_setpoint(self.cfg.personality, sp, now) {
            Ok(s) => {
                self.counters.setpoints_accepted += 1;
                match self.cfg.personality {
                    Personality::Px4 => {
                        self.last_setpoint = Some(s);
                        self.recent_setpoints.push_back(now);
                        self.prune_recent(now);
                        if self.recent_setpoints.len() > 64 {
                            self.recent_setpoints.pop_front();
                        }
                    }
                    Personality::ArduPilot => {
                        // ArduPilot only listens in GUIDED, and not before a
                        // take-off it was given has completed.
                        if self.mode == Mode::Offboard
                            && !matches!(self.guided, Guided::Takeoff { .. })
                        {
                            self.guided = Guided::Target(s);
                        }
                    }
                }
            }
            Err(_) => self.counters.setpoints_rejected += 1,
        }
    }

    fn physics_step(&mut self, t: Duration, dt: f64) {
        let cmd = self.guidance(t);
        let kin = self.cfg.kinematics;
        self.body.step(&kin, cmd, dt);
        // Yaw follows setpoints where given.
        let yaw_target = match (self.cfg.personality, self.mode, self.guided) {
            (Personality::Px4, Mode::Offboard, _) => {
                self.last_setpoint.map(|s| (s.yaw, s.yaw_rate))
            }
            (Personality::ArduPilot, Mode::Offboard, Guided::Target(s)) => {
                Some((s.yaw, s.yaw_rate))
            }
            _ => None,
        };
        if self.armed && !self.body.on_ground() {
            match yaw_target {
                Some((Some(y), _)) => self.body.turn_towards(y, std::f64::consts::FRAC_PI_2, dt),
                Some((None, Some(r))) => {
                    let r = r.clamp(-std::f64::consts::FRAC_PI_2, std::f64::consts::FRAC_PI_2);
                    self.body.yaw = crate::kinematics::wrap_pi(self.body.yaw + r * dt);
                }
                _ => {}
            }
        }
        if self.cfg.noise.position_std_m > 0.0 && self.cfg.noise.position_std_m.is_finite() {
            let s = self.cfg.noise.position_std_m;
            for k in 0..3 {
                self.reported_pos[k] = self.body.pos[k] + s * self.rng.next_gaussian();
            }
        } else {
            self.reported_pos = self.body.pos;
        }
        self.after_step(t);
    }

    /// Mode transitions that follow from the new state.
    fn after_step(&mut self, t: Duration) {
        let p = self.cfg.personality;
        match self.mode {
            Mode::Takeoff
                if self.armed
                    && (self.body.pos[2] - self.takeoff_target_down).abs() < TAKEOFF_REACHED_M =>
            {
                // PX4 holds when the take-off altitude is reached.
                self.set_mode(Mode::Hold);
            }
            Mode::Offboard if p == Personality::Px4 => {
                let timeout = self.params.get("COM_OF_LOSS_T").unwrap_or(1.0);
                let last = self.last_setpoint.map(|s| s.at).unwrap_or(Duration::ZERO);
                if t.saturating_sub(last).as_secs_f64() > timeout {
                    let action = self.params.get("COM_OBL_RC_ACT").unwrap_or(0.0) as i64;
                    let fallback = match action {
                        3 => Mode::Return,
                        4 => Mode::Land,
                        // Position/altitude/manual need RC, which SITL lacks: hold.
                        _ => Mode::Hold,
                    };
                    self.status_text(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        "Failsafe activated: no offboard signal",
                    );
                    self.set_mode(fallback);
                }
            }
            Mode::Offboard => match self.guided {
                Guided::Takeoff { target_down }
                    if (self.body.pos[2] - target_down).abs() < TAKEOFF_REACHED_M =>
                {
                    // Take-off complete: hold there.
                    self.hold_point = self.body.pos;
                    self.guided = Guided::Idle;
                }
                Guided::Target(s) if s.vel.iter().any(Option::is_some) => {
                    let timeout = self.params.get("GUID_TIMEOUT").unwrap_or(3.0);
                    if t.saturating_sub(s.at).as_secs_f64() > timeout {
                        if s.pos.iter().all(Option::is_none) {
                            self.hold_point = self.body.pos;
                            self.guided = Guided::Stopped;
                        } else {
                            // Position+velocity: the velocity feed-forward stops.
                            self.guided = Guided::Target(Setpoint {
                                vel: [None; 3],
                                ..s
                            });
                        }
                        self.status_text(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            "Guided velocity timeout: stopping",
                        );
                    }
                }
                _ => {}
            },
            _ => {}
        }
        // Touchdown in LAND (or at the end of a return) disarms.
        let landing = self.mode == Mode::Land
            || (self.mode == Mode::Return && self.return_phase == ReturnPhase::Descend);
        if landing && self.armed && self.body.on_ground() {
            self.status_text(MavSeverity::MAV_SEVERITY_INFO, "Landing detected");
            self.disarm();
        }
    }

    fn hold(&self, target: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|k| POSITION_GAIN * (target[k] - self.body.pos[k]))
    }

    /// The velocity command (local NED, m/s) for the current mode at `t`.
    fn guidance(&mut self, t: Duration) -> [f64; 3] {
        let kin = self.cfg.kinematics;
        if !self.armed {
            // Motors off: anything in the air comes down.
            return if self.body.on_ground() {
                [0.0; 3]
            } else {
                [0.0, 0.0, kin.max_descent]
            };
        }
        let on_ground = self.body.on_ground();
        match self.mode {
            Mode::Offboard => match self.cfg.personality {
                Personality::Px4 => match self.last_setpoint {
                    Some(s) => self.track(&s),
                    None => [0.0; 3],
                },
                Personality::ArduPilot => match self.guided {
                    Guided::Idle | Guided::Stopped if on_ground => [0.0; 3],
                    Guided::Idle | Guided::Stopped => self.hold(self.hold_point),
                    Guided::Takeoff { target_down } => {
                        let mut target = self.hold_point;
                        target[2] = target_down;
                        let mut v = self.hold(target);
                        // Climb at full rate until close.
                        v[2] = v[2].max(-kin.max_climb);
                        v
                    }
                    // Landed: ArduPilot ignores guided targets until it has
                    // taken off.
                    Guided::Target(_) if on_ground => [0.0; 3],
                    Guided::Target(s) => self.track(&s),
                },
            },
            Mode::Takeoff => {
                let mut target = self.hold_point;
                target[2] = self.takeoff_target_down;
                self.hold(target)
            }
            Mode::Hold | Mode::Brake | Mode::Position | Mode::AltHold | Mode::Manual => {
                if on_ground {
                    [0.0; 3]
                } else {
                    self.hold(self.hold_point)
                }
            }
            Mode::Land => {
                let mut v = self.hold(self.hold_point);
                v[2] = if self.body.height() > 10.0 {
                    kin.max_descent
                } else {
                    LAND_SPEED.min(kin.max_descent)
                };
                v
            }
            Mode::Return => {
                let _ = t;
                match self.return_phase {
                    ReturnPhase::Climb => {
                        if self.body.pos[2] <= self.return_down + 0.5 {
                            self.return_phase = ReturnPhase::Cruise;
                        }
                        self.hold([self.hold_point[0], self.hold_point[1], self.return_down])
                    }
                    ReturnPhase::Cruise => {
                        let target = [self.home[0], self.home[1], self.return_down];
                        let d = ((target[0] - self.body.pos[0]).powi(2)
                            + (target[1] - self.body.pos[1]).powi(2))
                        .sqrt();
                        if d < 1.0 {
                            self.return_phase = ReturnPhase::Descend;
                        }
                        self.hold(target)
                    }
                    ReturnPhase::Descend => {
                        let mut v = self.hold([self.home[0], self.home[1], 0.0]);
                        v[2] = if self.body.height() > 10.0 {
                            kin.max_descent
                        } else {
                            LAND_SPEED.min(kin.max_descent)
                        };
                        v
                    }
                }
            }
        }
    }

    /// Velocity command for a setpoint: position where controlled (with the
    /// velocity as feed-forward), else the velocity, else hold that axis.
    fn track(&self, s: &Setpoint) -> [f64; 3] {
        std::array::from_fn(|k| match (s.pos[k], s.vel[k]) {
            (Some(p), ff) => POSITION_GAIN * (p - self.body.pos[k]) + ff.unwrap_or(0.0),
            (None, Some(vel)) => vel,
            (None, None) => 0.0,
        })
    }
}

/// Apply a personality's type_mask rules to a SET_POSITION_TARGET_LOCAL_NED.
///
/// - Only `MAV_FRAME_LOCAL_NED` is accepted.
/// - PX4 reads each axis on its own: an axis whose position bit is clear is
///   position-controlled, else one whose velocity bit is clear is
///   velocity-controlled.
/// - ArduPilot reads the three position bits as one ("any set" ignores the
///   position) and likewise the velocity bits: position, velocity, or both.
/// - Acceleration-only and force setpoints are refused (not simulated).
/// - A NaN or infinite value in a field that is used refuses the whole
///   setpoint: it never moves the vehicle and does not count as a setpoint.
pub fn parse_setpoint(
    personality: Personality,
    sp: &SET_POSITION_TARGET_LOCAL_NED_DATA,
    now: Duration,
) -> Result<Setpoint, SetpointReject> {
    use PositionTargetTypemask as T;
    if sp.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED {
        return Err(SetpointReject::Frame);
    }
    let m = sp.type_mask;
    if m.contains(T::POSITION_TARGET_TYPEMASK_FORCE_SET) {
        return Err(SetpointReject::Unsupported);
    }
    let pos_bits = [
        T::POSITION_TARGET_TYPEMASK_X_IGNORE,
        T::POSITION_TARGET_TYPEMASK_Y_IGNORE,
        T::POSITION_TARGET_TYPEMASK_Z_IGNORE,
    ];
    let vel_bits = [
        T::POSITION_TARGET_TYPEMASK_VX_IGNORE,
        T::POSITION_TARGET_TYPEMASK_VY_IGNORE,
        T::POSITION_TARGET_TYPEMASK_VZ_IGNORE,
    ];
    let pos_vals = [sp.x, sp.y, sp.z];
    let vel_vals = [sp.vx, sp.vy, sp.vz];
    let mut pos = [None; 3];
    let mut vel = [None; 3];
    match personality {
        Personality::Px4 => {
            for k in 0..3 {
                if !m.contains(pos_bits[k]) {
                    pos[k] = Some(f64::from(pos_vals[k]));
                }
                if !m.contains(vel_bits[k]) {
                    vel[k] = Some(f64::from(vel_vals[k]));
                }
            }
        }
        Personality::ArduPilot => {
            let pos_ignore = pos_bits.iter().any(|b| m.contains(*b));
            let vel_ignore = vel_bits.iter().any(|b| m.contains(*b));
            for k in 0..3 {
                if !pos_ignore {
                    pos[k] = Some(f64::from(pos_vals[k]));
                }
                if !vel_ignore {
                    vel[k] = Some(f64::from(vel_vals[k]));
                }
            }
        }
    }
    if pos.iter().chain(vel.iter()).all(Option::is_none) {
        return Err(SetpointReject::Unsupported);
    }
    let yaw = (!m.contains(T::POSITION_TARGET_TYPEMASK_YAW_IGNORE)).then_some(f64::from(sp.yaw));
    let yaw_rate = (!m.contains(T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE))
        .then_some(f64::from(sp.yaw_rate));
    let used_finite = pos
        .iter()
        .chain(vel.iter())
        .chain([yaw, yaw_rate].iter())
        .flatten()
        .all(|v| v.is_finite());
    if !used_finite {
        return Err(SetpointReject::NonFinite);
    }
    Ok(Setpoint {
        pos,
        vel,
        yaw,
        yaw_rate,
        at: now,
    })
}

/// MAVLink type of a parameter kind, for callers that build PARAM_SET.
pub fn param_type_of(vehicle: &SimVehicle, name: &str) -> Option<MavParamType> {
    vehicle.params.by_name(name).map(|(_, p)| p.kind.mav_type())
}
