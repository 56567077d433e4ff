//! One vehicle's guidance state machine (SPEC 3, 3.2, 3.4), sans-IO.
//!
//! It takes MAVLink messages from its autopilot and ticks, with the time
//! passed in (`now`, a monotonic [`Duration`] since the daemon started), and
//! queues the messages to send ([`Vehicle::poll_transmit`]). The driver in
//! `link` only moves bytes; every rule about handshakes, freshness, modes,
//! arming and failsafes lives here, where a test drives it with a fake clock.
//!
//! Positions: the autopilot's `LOCAL_POSITION_NED` is in its own estimator
//! frame; [`Vehicle::fleet_position`] shifts it into the fleet frame (NED
//! metres) with the vehicle's [`VehicleFrame`]. Setpoints are velocities
//! (m/s, NED) and need no shift.

use std::collections::VecDeque;
use std::time::Duration;

use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavFrame, MavLandedState, MavMessage, MavModeFlag, MavResult, MavState,
    MavType, PositionTargetTypemask, COMMAND_LONG_DATA, HEARTBEAT_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::MavHeader;
use tracing::{error, info, warn};

use crate::field::Vec3;
use crate::frame::{FrameSource, GeoPoint, OriginUpdate, Projection, VehicleFrame};
use crate::safety::{
    assess_failsafe, health_check, px4_int_param, BreachAction, FailsafeParams, FailsafeReport,
    HealthInputs, HealthProblem,
};

/// Our component id: `MAV_COMP_ID_ONBOARD_COMPUTER`.
pub const COMPANION_COMPONENT_ID: u8 = 191;
/// `type_mask` for velocity-only setpoints (SPEC 3).
pub const VELOCITY_ONLY_TYPE_MASK: u16 = 3527;
/// How long PX4 gets zero-velocity setpoints before it is armed (SPEC 3.2).
pub const PX4_PRESTREAM: Duration = Duration::from_millis(1500);
/// How long to wait for a `COMMAND_ACK` before sending the command again.
pub const ACK_TIMEOUT: Duration = Duration::from_millis(800);
/// Tries of one command before the step is given up.
pub const MAX_COMMAND_ATTEMPTS: u32 = 5;
/// How often the interval and origin requests are repeated until answered.
pub const REQUEST_REPEAT: Duration = Duration::from_secs(1);
/// Climb speed of the PX4 take-off by velocity setpoints, m/s.
pub const DEFAULT_CLIMB_SPEED: f64 = 1.5;
/// A climb of this much (metres) after `MAV_CMD_NAV_TAKEOFF` counts as its
/// acceptance, whatever became of the ack.
pub const TAKEOFF_CLIMB_SEEN: f64 = 0.5;
/// A take-off is complete within this fraction of `takeoff_alt` (SPEC 3.2).
pub const TAKEOFF_DONE_FRACTION: f64 = 0.9;
/// `MAV_CMD_REQUEST_MESSAGE` (512), by number: some dialect versions name it differently.
const GPS_GLOBAL_ORIGIN_ID: f32 = 49.0;
const LOCAL_POSITION_NED_ID: f32 = 32.0;
const SYS_STATUS_ID: f32 = 1.0;
const EXTENDED_SYS_STATE_ID: f32 = 245.0;
/// Tries of the start-up failsafe parameter reads (one per
/// [`REQUEST_REPEAT`]) before they count as unanswered.
pub const MAX_PARAM_REQUESTS: u32 = 5;

/// Our heartbeat (SPEC 3): an onboard controller, no autopilot of its own.
pub fn companion_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// Which autopilot flies the vehicle, learned from its heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Autopilot {
    /// PX4 (`MAV_AUTOPILOT_PX4`, 12).
    Px4,
    /// ArduPilot (`MAV_AUTOPILOT_ARDUPILOTMEGA`, 3).
    ArduPilot,
}

impl Autopilot {
    /// The autopilot's projection for `GPS_GLOBAL_ORIGIN` offsets (SPEC 3.1).
    pub fn projection(self) -> Projection {
        match self {
            Autopilot::Px4 => Projection::Px4,
            Autopilot::ArduPilot => Projection::ArduPilot,
        }
    }

    /// Name for people.
    pub fn name(self) -> &'static str {
        match self {
            Autopilot::Px4 => "PX4",
            Autopilot::ArduPilot => "ArduPilot",
        }
    }

    fn offboard_name(self) -> &'static str {
        match self {
            Autopilot::Px4 => "OFFBOARD",
            Autopilot::ArduPilot => "GUIDED",
        }
    }
}

/// A flight mode, decoded from `custom_mode` per autopilot (SPEC 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FlightMode {
    /// PX4 OFFBOARD or ArduPilot GUIDED: driven by our setpoints.
    Offboard,
    /// PX4 AUTO.LOITER, ArduPilot LOITER or BRAKE.
    Hold,
    /// PX4 AUTO.LAND, ArduPilot LAND.
    Land,
    /// PX4 AUTO.RTL, ArduPilot RTL.
    Rtl,
    /// PX4 AUTO.TAKEOFF.
    Takeoff,
    /// Anything else (the raw custom_mode).
    Other(u32),
}

impl FlightMode {
    /// Decode a heartbeat's `custom_mode`.
    pub fn decode(ap: Autopilot, custom_mode: u32) -> FlightMode {
        match ap {
            Autopilot::Px4 => {
                let main = (custom_mode >> 16) & 0xff;
                let sub = (custom_mode >> 24) & 0xff;
                match (main, sub) {
                    (6, _) => FlightMode::Offboard,
                    (4, 2) => FlightMode::Takeoff,
                    (4, 3) => FlightMode::Hold,
                    (4, 5) => FlightMode::Rtl,
                    (4, 6) => FlightMode::Land,
                    _ => FlightMode::Other(custom_mode),
                }
            }
            Autopilot::ArduPilot => match custom_mode {
                4 => FlightMode::Offboard,
                5 | 17 => FlightMode::Hold,
                6 => FlightMode::Rtl,
                9 => FlightMode::Land,
                other => FlightMode::Other(other),
            },
        }
    }

    /// `MAV_CMD_DO_SET_MODE` param2 (main mode / mode number) and param3
    /// (sub mode) for this mode; `None` for modes the daemon never asks for.
    pub fn set_mode_params(self, ap: Autopilot) -> Option<(f32, f32)> {
        match (ap, self) {
            (Autopilot::Px4, FlightMode::Offboard) => Some((6.0, 0.0)),
            (Autopilot::Px4, FlightMode::Hold) => Some((4.0, 3.0)),
            (Autopilot::Px4, FlightMode::Land) => Some((4.0, 6.0)),
            (Autopilot::Px4, FlightMode::Rtl) => Some((4.0, 5.0)),
            (Autopilot::ArduPilot, FlightMode::Offboard) => Some((4.0, 0.0)),
            // BRAKE holds position whatever the sticks say.
            (Autopilot::ArduPilot, FlightMode::Hold) => Some((17.0, 0.0)),
            (Autopilot::ArduPilot, FlightMode::Land) => Some((9.0, 0.0)),
            (Autopilot::ArduPilot, FlightMode::Rtl) => Some((6.0, 0.0)),
            _ => None,
        }
    }

    /// Name for people, in the autopilot's words.
    pub fn describe(self, ap: Autopilot) -> String {
        match (ap, self) {
            (Autopilot::Px4, FlightMode::Offboard) => "OFFBOARD".into(),
            (Autopilot::Px4, FlightMode::Hold) => "AUTO.LOITER".into(),
            (Autopilot::Px4, FlightMode::Land) => "AUTO.LAND".into(),
            (Autopilot::Px4, FlightMode::Rtl) => "AUTO.RTL".into(),
            (Autopilot::Px4, FlightMode::Takeoff) => "AUTO.TAKEOFF".into(),
            (Autopilot::Px4, FlightMode::Other(m)) => {
                format!("main {} sub {}", (m >> 16) & 0xff, (m >> 24) & 0xff)
            }
            (Autopilot::ArduPilot, FlightMode::Offboard) => "GUIDED".into(),
            (Autopilot::ArduPilot, FlightMode::Hold) => "LOITER/BRAKE".into(),
            (Autopilot::ArduPilot, FlightMode::Land) => "LAND".into(),
            (Autopilot::ArduPilot, FlightMode::Rtl) => "RTL".into(),
            (Autopilot::ArduPilot, FlightMode::Takeoff) => "TAKEOFF".into(),
            (Autopilot::ArduPilot, FlightMode::Other(m)) => format!("mode {m}"),
        }
    }
}

/// How a vehicle gets into OFFBOARD/GUIDED (SPEC 3.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Engage {
    /// Stream setpoints and wait for the pilot; never arm.
    Manual,
    /// Arm, switch and take off by the per-autopilot sequence.
    Auto,
}

/// Per-vehicle settings (times in seconds as `Duration`, lengths in metres).
#[derive(Debug, Clone)]
pub struct VehicleConfig {
    /// A name for logs and operator commands.
    pub name: String,
    /// The system id the configuration expects.
    pub sysid: u8,
    /// Where the vehicle's offset into the fleet frame comes from.
    pub frame: FrameSource,
    /// The fleet frame's origin (needed with [`FrameSource::GpsOrigin`]).
    pub fleet_origin: GeoPoint,
    /// Manual or auto engage.
    pub engage: Engage,
    /// Take-off height above where the vehicle stood when armed, metres.
    pub takeoff_alt: f64,
    /// PX4 take-off climb speed, m/s.
    pub climb_speed: f64,
    /// Control and position-request rate, Hz.
    pub rate_hz: f64,
    /// Own position older than this: zero velocity.
    pub position_timeout: Duration,
    /// Stale for this long: command hold.
    pub hold_after: Duration,
    /// Nothing heard for this long: the link is lost.
    pub link_timeout: Duration,
    /// Send our heartbeat before the autopilot's first (for links that
    /// initiate: udpout, tcpout; the autopilot cannot answer before).
    pub announce: bool,
    /// Compute and log, but send no setpoint and change no mode.
    pub dry_run: bool,
}

/// The safety settings of one vehicle (SPEC 7).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleSafety {
    /// Battery minimum for an auto engage, percent (`None`: not checked).
    pub battery_min: Option<u8>,
    /// What the daemon commands when the vehicle breaches the fence.
    pub breach_action: BreachAction,
    /// The fastest setpoint the vehicle may be flying on, m/s (for the
    /// failsafe assessment: how far it flies on after the daemon dies).
    pub v_max: f64,
}

impl Default for VehicleSafety {
    fn default() -> Self {
        VehicleSafety {
            battery_min: None,
            breach_action: BreachAction::default(),
            v_max: 0.0,
        }
    }
}

/// Where the vehicle's link stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkPhase {
    /// No autopilot heartbeat yet.
    AwaitHeartbeat,
    /// The autopilot's system id differs from the configuration: nothing is
    /// sent to it (until the configured system shows up on the link).
    Mismatch(u32),
    /// Heartbeat seen; asking for positions (and origin).
    Handshake,
    /// Positions arriving: ready.
    Up,
    /// Silent for `link_timeout`.
    Lost,
}

/// A step of the auto engage sequence (SPEC 3.2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AutoStep {
    /// Waiting for a fresh, healthy position (and origin).
    WaitHealthy,
    /// PX4: zero-velocity setpoints before arming, since this time.
    Prestream(Duration),
    /// Arming.
    Arm,
    /// Switching into OFFBOARD / GUIDED.
    SetOffboard,
    /// ArduPilot: `MAV_CMD_NAV_TAKEOFF` sent, waiting for its ack.
    Takeoff,
    /// Climbing to this local `down` (PX4 by setpoints; ArduPilot by itself).
    Climb(f64),
}

/// What the vehicle is doing, from the daemon's side.
#[derive(Debug, Clone, PartialEq)]
pub enum Phase {
    /// Streaming field setpoints and waiting for the pilot (manual engage),
    /// or waiting for the link before the auto sequence.
    Idle,
    /// In the auto sequence.
    Auto(AutoStep),
    /// Engaged: in OFFBOARD/GUIDED, flying the field.
    Field,
    /// Left OFFBOARD/GUIDED without the daemon asking: no mode commands
    /// until an operator `resume`.
    Released,
    /// The daemon commanded hold (stale data, operator, shutdown).
    Holding,
    /// The daemon commanded land.
    Landing,
    /// The daemon commanded return to launch (a breach action).
    Returning,
    /// The auto sequence gave up; the reason is kept.
    Failed(String),
}

/// An operator command (SPEC 3.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Operator {
    /// Command hold.
    Hold,
    /// Command land.
    Land,
    /// Re-engage a held or released vehicle.
    Resume,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Purpose {
    Arm,
    SetMode(FlightMode),
    Takeoff,
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    purpose: Purpose,
    command: MavCmd,
    params: [f32; 7],
    sent_at: Duration,
    attempts: u32,
    /// Do not send before this (back-off after a refusal).
    not_before: Duration,
}

/// Counters shown in the status line.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct VehicleCounters {
    /// Setpoints queued for sending.
    pub setpoints: u64,
    /// Ticks with a stale own position.
    pub stale_ticks: u64,
    /// Messages ignored: from other systems or components, or not finite.
    pub ignored: u64,
    /// `LOCAL_POSITION_NED` with a non-finite field.
    pub rejected_positions: u64,
    /// Commands refused by the autopilot.
    pub refusals: u64,
    /// Times the link was lost.
    pub link_losses: u64,
    /// Fence breaches that got the breach action.
    pub breaches: u64,
}

/// A snapshot for the status line and `formationd ctl status`.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleStatus {
    /// Configured name.
    pub name: String,
    /// System id.
    pub sysid: u8,
    /// Autopilot, once known.
    pub autopilot: Option<Autopilot>,
    /// Link phase.
    pub link: LinkPhase,
    /// Mode in the autopilot's words.
    pub mode: String,
    /// Armed flag from the heartbeat.
    pub armed: bool,
    /// The daemon's phase.
    pub phase: Phase,
    /// Fleet-frame position, if known and fresh.
    pub position: Option<Vec3>,
    /// Battery remaining, percent, if reported.
    pub battery: Option<i8>,
    /// Counters.
    pub counters: VehicleCounters,
}

/// One vehicle's state machine.
#[derive(Debug)]
pub struct Vehicle {
    cfg: VehicleConfig,
    autopilot: Option<Autopilot>,
    autopilot_component: u8,
    link: LinkPhase,
    last_rx: Option<Duration>,
    mode: Option<FlightMode>,
    armed: bool,
    landed: Option<MavLandedState>,
    battery: Option<i8>,
    frame: Option<VehicleFrame>,
    /// Local (estimator frame) position, velocity and arrival time.
    local: Option<(Duration, Vec3, Vec3)>,
    interval_sent: Option<Duration>,
    origin_sent: Option<Duration>,
    heartbeat_sent: Option<Duration>,
    phase: Phase,
    pending: Option<Pending>,
    /// A mode the daemon asked for: leaving OFFBOARD towards it is expected.
    asked_mode: Option<FlightMode>,
    stale_since: Option<Duration>,
    armed_down: Option<f64>,
    outbox: VecDeque<MavMessage>,
    counters: VehicleCounters,
    shutting_down: bool,
    last_setpoint: Option<Vec3>,
    safety: VehicleSafety,
    /// The health gate's last reasons, logged when they change.
    last_health: Option<Vec<HealthProblem>>,
    /// Failsafe parameters read so far (name, raw PARAM_VALUE value).
    params: Vec<(String, f32)>,
    param_sent: Option<Duration>,
    param_requests: u32,
    failsafe: Option<FailsafeReport>,
}

fn header_ok(x: f32) -> bool {
    x.is_finite()
}

impl Vehicle {
    /// A vehicle that has heard nothing yet, with default safety settings
    /// (no battery minimum, breach action hold).
    pub fn new(cfg: VehicleConfig) -> Vehicle {
        Vehicle::with_safety(cfg, VehicleSafety::default())
    }

    /// A vehicle with these safety settings.
    pub fn with_safety(cfg: VehicleConfig, safety: VehicleSafety) -> Vehicle {
        Vehicle {
            cfg,
            autopilot: None,
            autopilot_component: 1,
            link: LinkPhase::AwaitHeartbeat,
            last_rx: None,
            mode: None,
            armed: false,
            landed: None,
            battery: None,
            frame: None,
            local: None,
            interval_sent: None,
            origin_sent: None,
            heartbeat_sent: None,
            phase: Phase::Idle,
            pending: None,
            asked_mode: None,
            stale_since: None,
            armed_down: None,
            outbox: VecDeque::new(),
            counters: VehicleCounters::default(),
            shutting_down: false,
            last_setpoint: None,
            safety,
            last_health: None,
            params: Vec::new(),
            param_sent: None,
            param_requests: 0,
            failsafe: None,
        }
    }

    /// Why the health gate last kept the vehicle on the ground (empty once
    /// it passed; `None` before the gate ran).
    pub fn health_problems(&self) -> Option<&[HealthProblem]> {
        self.last_health.as_deref()
    }

    /// The safety settings.
    pub fn safety(&self) -> &VehicleSafety {
        &self.safety
    }

    /// What the autopilot does when the daemon dies, once its parameters
    /// were read (or their reads gave up).
    pub fn failsafe(&self) -> Option<&FailsafeReport> {
        self.failsafe.as_ref()
    }

    /// Command the breach action (SPEC 7): hold, land or return to launch.
    /// The vehicle then stays in that phase until an operator `resume`.
    pub fn command_breach(&mut self, now: Duration, action: BreachAction) {
        self.counters.breaches += 1;
        match action {
            BreachAction::Hold => self.command_mode(now, FlightMode::Hold, Phase::Holding),
            BreachAction::Land => self.command_mode(now, FlightMode::Land, Phase::Landing),
            BreachAction::Rtl => self.command_mode(now, FlightMode::Rtl, Phase::Returning),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &VehicleConfig {
        &self.cfg
    }

    /// The expected system id.
    pub fn sysid(&self) -> u8 {
        self.cfg.sysid
    }

    /// The link phase.
    pub fn link(&self) -> LinkPhase {
        self.link
    }

    /// The daemon's phase for this vehicle.
    pub fn phase(&self) -> &Phase {
        &self.phase
    }

    /// The autopilot, once its heartbeat was seen.
    pub fn autopilot(&self) -> Option<Autopilot> {
        self.autopilot
    }

    /// The current mode, if known.
    pub fn mode(&self) -> Option<FlightMode> {
        self.mode
    }

    /// Armed, per the last heartbeat.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// Engaged: in OFFBOARD/GUIDED and flying the field (SPEC 3.2).
    pub fn engaged(&self) -> bool {
        self.phase == Phase::Field
            && self.mode == Some(FlightMode::Offboard)
            && self.link == LinkPhase::Up
    }

    /// Released by a pilot or an autopilot failsafe.
    pub fn released(&self) -> bool {
        self.phase == Phase::Released
    }

    /// Counters.
    pub fn counters(&self) -> VehicleCounters {
        self.counters
    }

    /// The vehicle's frame, once set up.
    pub fn frame(&self) -> Option<&VehicleFrame> {
        self.frame.as_ref()
    }

    /// Fleet-frame position and its arrival time, whether fresh or not.
    pub fn last_fleet_position(&self) -> Option<(Duration, Vec3)> {
        let (t, local, _) = self.local?;
        let frame = self.frame.as_ref()?;
        frame.to_fleet(&local).map(|p| (t, p))
    }

    /// Fleet-frame position if it is fresh at `now` and the link is up.
    pub fn fleet_position(&self, now: Duration) -> Option<Vec3> {
        if self.link != LinkPhase::Up {
            return None;
        }
        let (t, p) = self.last_fleet_position()?;
        (now.saturating_sub(t) <= self.cfg.position_timeout).then_some(p)
    }

    /// The velocity of the last setpoint queued, m/s NED.
    pub fn last_setpoint(&self) -> Option<Vec3> {
        self.last_setpoint
    }

    /// The last local velocity, m/s NED.
    pub fn velocity(&self) -> Option<Vec3> {
        self.local.map(|(_, _, v)| v)
    }

    /// Whether the field should steer this vehicle now: it is airborne under
    /// our setpoints, or a pilot may switch it in (manual engage).
    pub fn wants_field(&self) -> bool {
        matches!(
            self.phase,
            Phase::Field | Phase::Idle | Phase::Released | Phase::Holding
        )
    }

    /// The status snapshot.
    pub fn status(&self, now: Duration) -> VehicleStatus {
        VehicleStatus {
            name: self.cfg.name.clone(),
            sysid: self.cfg.sysid,
            autopilot: self.autopilot,
            link: self.link,
            mode: match (self.autopilot, self.mode) {
                (Some(ap), Some(m)) => m.describe(ap),
                _ => "-".into(),
            },
            armed: self.armed,
            phase: self.phase.clone(),
            position: self.fleet_position(now),
            battery: self.battery,
            counters: self.counters,
        }
    }

    /// Next message to send, with the header the link should use.
    pub fn poll_transmit(&mut self) -> Option<(MavHeader, MavMessage)> {
        let msg = self.outbox.pop_front()?;
        Some((
            MavHeader {
                system_id: self.cfg.sysid as u32,
                component_id: COMPANION_COMPONENT_ID,
                sequence: 0,
            },
            msg,
        ))
    }

    fn send(&mut self, msg: MavMessage) {
        if self.cfg.dry_run {
            let commands = match &msg {
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(_) => true,
                MavMessage::COMMAND_LONG(c) => matches!(
                    c.command,
                    MavCmd::MAV_CMD_DO_SET_MODE
                        | MavCmd::MAV_CMD_COMPONENT_ARM_DISARM
                        | MavCmd::MAV_CMD_NAV_TAKEOFF
                ),
                _ => false,
            };
            if commands {
                return;
            }
        }
        // A stuck link must not grow the queue without bound.
        if self.outbox.len() >= 256 {
            self.outbox.pop_front();
        }
        self.outbox.push_back(msg);
    }

    fn command_long(&self, command: MavCmd, p: [f32; 7]) -> MavMessage {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: self.cfg.sysid,
            target_component: self.autopilot_component,
            confirmation: 0,
        })
    }

    /// Take one message from the vehicle's link.
    pub fn handle_message(&mut self, now: Duration, header: &MavHeader, msg: &MavMessage) {
        if let MavLinkVerdict::Ignore = self.admit(now, header, msg) {
            self.counters.ignored += 1;
            return;
        }
        self.last_rx = Some(now);
        match msg {
            MavMessage::HEARTBEAT(hb) => self.on_heartbeat(now, hb),
            MavMessage::LOCAL_POSITION_NED(p) => {
                let vals = [p.x, p.y, p.z, p.vx, p.vy, p.vz];
                if !vals.iter().all(|v| header_ok(*v)) {
                    self.counters.rejected_positions += 1;
                    return;
                }
                let pos = Vec3::new(p.x as f64, p.y as f64, p.z as f64);
                let vel = Vec3::new(p.vx as f64, p.vy as f64, p.vz as f64);
                self.local = Some((now, pos, vel));
                if self.link == LinkPhase::Handshake && self.frame_ready() {
                    info!(vehicle = %self.cfg.name, "positions arriving: link up");
                    self.link = LinkPhase::Up;
                }
            }
            MavMessage::GPS_GLOBAL_ORIGIN(o) => {
                if let Some(frame) = self.frame.as_mut() {
                    match frame.handle_gps_origin(o.latitude, o.longitude, o.altitude) {
                        OriginUpdate::Initial { offset, .. } => info!(
                            vehicle = %self.cfg.name,
                            "GPS origin known: estimator origin at n {:.2} e {:.2} d {:.2} in the fleet frame",
                            offset.x, offset.y, offset.z
                        ),
                        OriginUpdate::Changed {
                            old_offset,
                            new_offset,
                            ..
                        } => warn!(
                            vehicle = %self.cfg.name,
                            "estimator origin changed (reset): offset {:.2},{:.2},{:.2} -> {:.2},{:.2},{:.2}; applied",
                            old_offset.x, old_offset.y, old_offset.z,
                            new_offset.x, new_offset.y, new_offset.z
                        ),
                        OriginUpdate::Rejected(why) => warn!(
                            vehicle = %self.cfg.name,
                            "GPS_GLOBAL_ORIGIN refused: {why:?}"
                        ),
                        OriginUpdate::Unchanged | OriginUpdate::Recorded { .. } => {}
                    }
                }
            }
            MavMessage::COMMAND_ACK(ack) => self.on_ack(now, ack.command, ack.result),
            MavMessage::SYS_STATUS(s) => {
                self.battery = (s.battery_remaining >= 0).then_some(s.battery_remaining);
            }
            MavMessage::EXTENDED_SYS_STATE(s) => self.landed = Some(s.landed_state),
            MavMessage::PARAM_VALUE(p) => {
                let name = p
                    .param_id
                    .to_str()
                    .unwrap_or("")
                    .trim_end_matches('\0')
                    .to_string();
                if self.failsafe_param_names().contains(&name.as_str())
                    && !self.params.iter().any(|(n, _)| *n == name)
                {
                    self.params.push((name, p.param_value));
                    if self.params.len() == self.failsafe_param_names().len() {
                        self.assess_failsafe();
                    }
                }
            }
            MavMessage::STATUSTEXT(t) => {
                let text = t
                    .text
                    .to_str()
                    .unwrap_or("(not UTF-8)")
                    .trim_end_matches('\0');
                info!(vehicle = %self.cfg.name, "autopilot says: {text}");
            }
            _ => {}
        }
    }

    fn failsafe_param_names(&self) -> &'static [&'static str] {
        match self.autopilot {
            Some(Autopilot::Px4) => &["COM_OF_LOSS_T", "COM_OBL_RC_ACT"],
            Some(Autopilot::ArduPilot) => &["GUID_TIMEOUT"],
            None => &[],
        }
    }

    fn param(&self, name: &str) -> Option<f32> {
        self.params.iter().find(|(n, _)| n == name).map(|(_, v)| *v)
    }

    /// Run the assessment on what was read and log it.
    fn assess_failsafe(&mut self) {
        let params = match self.autopilot {
            Some(Autopilot::Px4) => FailsafeParams::Px4 {
                com_of_loss_t: self.param("COM_OF_LOSS_T"),
                com_obl_rc_act: self.param("COM_OBL_RC_ACT").map(px4_int_param),
            },
            Some(Autopilot::ArduPilot) => FailsafeParams::ArduPilot {
                guid_timeout: self.param("GUID_TIMEOUT"),
            },
            None => return,
        };
        let report = assess_failsafe(&params, self.safety.v_max);
        info!(
            vehicle = %self.cfg.name,
            "if the daemon dies: after {} the autopilot {}",
            report
                .after_s
                .map(|t| format!("{t:.1} s"))
                .unwrap_or_else(|| "an unknown time".into()),
            report.action
        );
        for w in &report.warnings {
            warn!(vehicle = %self.cfg.name, "failsafe: {w}");
        }
        self.failsafe = Some(report);
    }

    /// Ask for the failsafe parameters by name until answered (bounded).
    fn request_params(&mut self, now: Duration) {
        if self.failsafe.is_some() {
            return;
        }
        let due = self
            .param_sent
            .is_none_or(|t| now.saturating_sub(t) >= REQUEST_REPEAT);
        if !due {
            return;
        }
        if self.param_requests >= MAX_PARAM_REQUESTS {
            warn!(vehicle = %self.cfg.name, "failsafe parameters: no answer after {} requests", self.param_requests);
            self.assess_failsafe();
            return;
        }
        self.param_requests += 1;
        self.param_sent = Some(now);
        for name in self.failsafe_param_names() {
            if self.param(name).is_some() {
                continue;
            }
            let m = MavMessage::PARAM_REQUEST_READ(
                mavlink::dialects::common::PARAM_REQUEST_READ_DATA {
                    param_index: -1,
                    target_system: self.cfg.sysid,
                    target_component: self.autopilot_component,
                    param_id: mavlink::types::CharArray::from(*name),
                },
            );
            self.send(m);
        }
    }

    fn frame_ready(&self) -> bool {
        self.frame.as_ref().is_some_and(|f| f.offset().is_some())
    }

    fn admit(&mut self, now: Duration, header: &MavHeader, msg: &MavMessage) -> MavLinkVerdict {
        match self.link {
            // A mismatch is not final: the configured system may still
            // appear on the link (a stray heartbeat must not lock it out).
            LinkPhase::AwaitHeartbeat | LinkPhase::Lost | LinkPhase::Mismatch(_) => {
                // Only an autopilot's heartbeat opens (or reopens) the link.
                let MavMessage::HEARTBEAT(hb) = msg else {
                    return MavLinkVerdict::Ignore;
                };
                let ap = match hb.autopilot {
                    MavAutopilot::MAV_AUTOPILOT_PX4 => Autopilot::Px4,
                    MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Autopilot::ArduPilot,
                    _ => return MavLinkVerdict::Ignore,
                };
                if matches!(
                    hb.mavtype,
                    MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER
                ) {
                    return MavLinkVerdict::Ignore;
                }
                if header.system_id != self.cfg.sysid as u32 {
                    if self.link == LinkPhase::Mismatch(header.system_id) {
                        return MavLinkVerdict::Ignore;
                    }
                    error!(
                        vehicle = %self.cfg.name,
                        "system id mismatch: the configuration says {} but the autopilot on this link is system {}; refusing to command it (fix the configuration or the autopilot's MAV_SYS_ID / SYSID_THISMAV)",
                        self.cfg.sysid, header.system_id
                    );
                    self.link = LinkPhase::Mismatch(header.system_id);
                    return MavLinkVerdict::Ignore;
                }
                if self.autopilot.is_some_and(|a| a != ap) {
                    warn!(vehicle = %self.cfg.name, "autopilot type changed to {}", ap.name());
                }
                let was_lost = self.link == LinkPhase::Lost;
                if let LinkPhase::Mismatch(other) = self.link {
                    warn!(vehicle = %self.cfg.name, "the configured system {} is on the link after all (system {other} was heard before)", self.cfg.sysid);
                }
                self.autopilot = Some(ap);
                self.autopilot_component = header.component_id;
                if self.frame.is_none()
                    || was_lost
                    || self.frame.as_ref().map(|f| f.projection()) != Some(ap.projection())
                {
                    match VehicleFrame::new(self.cfg.frame, ap.projection(), self.cfg.fleet_origin)
                    {
                        Ok(f) => self.frame = Some(f),
                        Err(e) => {
                            error!(vehicle = %self.cfg.name, "cannot set up the vehicle frame: {e}");
                            return MavLinkVerdict::Ignore;
                        }
                    }
                }
                info!(
                    vehicle = %self.cfg.name,
                    "{} {} (system {}, component {}): handshaking",
                    ap.name(),
                    if was_lost { "back" } else { "heard" },
                    header.system_id,
                    header.component_id
                );
                self.link = LinkPhase::Handshake;
                self.local = None;
                self.interval_sent = None;
                self.origin_sent = None;
                if self.failsafe.is_none() {
                    self.params.clear();
                    self.param_requests = 0;
                    self.param_sent = None;
                }
                self.request_streams(now);
                MavLinkVerdict::Admit
            }
            LinkPhase::Handshake | LinkPhase::Up => {
                if header.system_id != self.cfg.sysid as u32
                    || header.component_id != self.autopilot_component
                {
                    return MavLinkVerdict::Ignore;
                }
                MavLinkVerdict::Admit
            }
        }
    }

    fn request_streams(&mut self, now: Duration) {
        let interval_us = (1e6 / self.cfg.rate_hz) as f32;
        let m = self.command_long(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [LOCAL_POSITION_NED_ID, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        self.send(m);
        for id in [SYS_STATUS_ID, EXTENDED_SYS_STATE_ID] {
            let m = self.command_long(
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [id, 1e6, 0.0, 0.0, 0.0, 0.0, 0.0],
            );
            self.send(m);
        }
        self.interval_sent = Some(now);
        if self.wants_origin() {
            let m = self.command_long(
                MavCmd::MAV_CMD_REQUEST_MESSAGE,
                [GPS_GLOBAL_ORIGIN_ID, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            );
            self.send(m);
            self.origin_sent = Some(now);
        }
    }

    fn wants_origin(&self) -> bool {
        match self.frame.as_ref() {
            Some(f) => f.origin().is_none(),
            None => true,
        }
    }

    fn on_heartbeat(&mut self, now: Duration, hb: &HEARTBEAT_DATA) {
        let Some(ap) = self.autopilot else { return };
        let mode = FlightMode::decode(ap, hb.custom_mode);
        let armed = hb
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        if armed && self.armed_down.is_none() {
            // Armed by someone else (a pilot): the best base we have.
            self.armed_down = self.local.map(|(_, p, _)| p.z);
        } else if !armed && self.armed {
            self.armed_down = None;
        }
        let disarmed = self.armed && !armed;
        self.armed = armed;
        if disarmed && matches!(self.phase, Phase::Auto(_) | Phase::Field) {
            // Disarmed under us (a pilot, a pre-flight check, a crash
            // detector): the sequence must not go on as if it were flying.
            warn!(vehicle = %self.cfg.name, "released: disarmed without the daemon asking; no mode commands until an operator resume");
            self.phase = Phase::Released;
            self.pending = None;
        }
        let previous = self.mode.replace(mode);
        if previous == Some(mode) {
            return;
        }
        if previous.is_some()
            && matches!(self.phase, Phase::Auto(_))
            && self.asked_mode != Some(mode)
        {
            // A mode nobody here asked for, in the middle of the engage
            // sequence: the pilot (or the autopilot) has the vehicle.
            warn!(
                vehicle = %self.cfg.name,
                "released: switched to {} during the engage sequence without the daemon asking; no mode commands until an operator resume",
                mode.describe(ap)
            );
            self.phase = Phase::Released;
            self.pending = None;
            self.asked_mode = None;
            return;
        }
        info!(vehicle = %self.cfg.name, "mode {}", mode.describe(ap));
        let left_offboard = previous == Some(FlightMode::Offboard) && mode != FlightMode::Offboard;
        if mode == FlightMode::Offboard {
            match self.phase {
                // The pilot (manual) or our own command switched it in.
                Phase::Idle | Phase::Released => {
                    info!(vehicle = %self.cfg.name, "engaged: {} under the daemon's setpoints", ap.offboard_name());
                    self.phase = Phase::Field;
                }
                _ => {}
            }
        }
        if left_offboard {
            let asked = self.asked_mode.take();
            let expected = asked == Some(mode);
            if !expected && matches!(self.phase, Phase::Field | Phase::Auto(AutoStep::Climb(_))) {
                warn!(
                    vehicle = %self.cfg.name,
                    "released: left {} for {} without the daemon asking (pilot or autopilot failsafe); no mode commands until an operator resume",
                    ap.offboard_name(),
                    mode.describe(ap)
                );
                self.phase = Phase::Released;
                self.pending = None;
            }
        }
        let _ = now;
    }

    fn on_ack(&mut self, now: Duration, command: MavCmd, result: MavResult) {
        let Some(p) = self.pending else {
            if result != MavResult::MAV_RESULT_ACCEPTED {
                warn!(vehicle = %self.cfg.name, "{command:?} answered {result:?}");
            }
            return;
        };
        if p.command != command {
            if result != MavResult::MAV_RESULT_ACCEPTED {
                warn!(vehicle = %self.cfg.name, "{command:?} answered {result:?}");
            }
            return;
        }
        match result {
            MavResult::MAV_RESULT_ACCEPTED => {
                self.pending = None;
                self.step_done(now, p.purpose);
            }
            MavResult::MAV_RESULT_IN_PROGRESS => {
                // Wait for the final answer; do not resend meanwhile.
                if let Some(pp) = self.pending.as_mut() {
                    pp.sent_at = now;
                }
            }
            other => {
                self.counters.refusals += 1;
                let words = refusal_words(self.autopilot, p.purpose, other);
                if p.attempts >= MAX_COMMAND_ATTEMPTS {
                    error!(vehicle = %self.cfg.name, "{words}; giving up after {} tries", p.attempts);
                    self.pending = None;
                    if matches!(self.phase, Phase::Auto(_)) {
                        self.phase = Phase::Failed(words);
                    }
                } else {
                    let backoff = backoff(p.attempts);
                    warn!(vehicle = %self.cfg.name, "{words}; trying again in {:.1} s", backoff.as_secs_f64());
                    if let Some(pp) = self.pending.as_mut() {
                        pp.not_before = now + backoff;
                        // Resend at not_before, not after an ack timeout.
                        pp.sent_at = Duration::ZERO;
                    }
                }
            }
        }
    }

    fn step_done(&mut self, now: Duration, purpose: Purpose) {
        if self.shutting_down && !matches!(purpose, Purpose::SetMode(FlightMode::Hold)) {
            return;
        }
        match (purpose, self.phase.clone()) {
            (Purpose::Arm, Phase::Auto(AutoStep::Arm)) => {
                // Where it stood when armed: heartbeats may come only after
                // the climb has begun.
                self.armed_down = self.local.map(|(_, p, _)| p.z);
                self.step_after_arm(now);
            }
            _ => self.step_done_rest(now, purpose),
        }
    }

    fn step_after_arm(&mut self, now: Duration) {
        match self.autopilot {
            Some(Autopilot::Px4) => self.start_step(now, AutoStep::SetOffboard),
            _ => self.start_step(now, AutoStep::Takeoff),
        }
    }

    fn step_done_rest(&mut self, now: Duration, purpose: Purpose) {
        match (purpose, self.phase.clone()) {
            (Purpose::SetMode(FlightMode::Offboard), Phase::Auto(AutoStep::SetOffboard)) => {
                match self.autopilot {
                    Some(Autopilot::Px4) => {
                        let down = self.local.map(|(_, p, _)| p.z).unwrap_or(0.0);
                        let base = self.armed_down.unwrap_or(down);
                        self.start_step(now, AutoStep::Climb(base - self.cfg.takeoff_alt));
                    }
                    _ => self.start_step(now, AutoStep::Arm),
                }
            }
            (Purpose::Takeoff, Phase::Auto(AutoStep::Takeoff)) => {
                let down = self.local.map(|(_, p, _)| p.z).unwrap_or(0.0);
                let base = self.armed_down.unwrap_or(down);
                self.start_step(now, AutoStep::Climb(base - self.cfg.takeoff_alt));
            }
            (Purpose::SetMode(FlightMode::Offboard), Phase::Released | Phase::Holding) => {
                info!(vehicle = %self.cfg.name, "resumed: back under the daemon's setpoints");
                self.phase = Phase::Field;
            }
            _ => {}
        }
    }

    fn issue(&mut self, now: Duration, purpose: Purpose) {
        let Some(ap) = self.autopilot else { return };
        let (command, params) = match purpose {
            Purpose::Arm => (
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            ),
            Purpose::SetMode(m) => {
                let Some((main, sub)) = m.set_mode_params(ap) else {
                    return;
                };
                self.asked_mode = Some(m);
                (
                    MavCmd::MAV_CMD_DO_SET_MODE,
                    [1.0, main, sub, 0.0, 0.0, 0.0, 0.0],
                )
            }
            Purpose::Takeoff => (
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                [
                    0.0,
                    0.0,
                    0.0,
                    f32::NAN,
                    0.0,
                    0.0,
                    self.cfg.takeoff_alt as f32,
                ],
            ),
        };
        self.pending = Some(Pending {
            purpose,
            command,
            params,
            sent_at: now,
            attempts: 1,
            not_before: now,
        });
        let m = self.command_long(command, params);
        self.send(m);
    }

    fn start_step(&mut self, now: Duration, step: AutoStep) {
        self.phase = Phase::Auto(step);
        match step {
            AutoStep::Arm => self.issue(now, Purpose::Arm),
            AutoStep::SetOffboard => self.issue(now, Purpose::SetMode(FlightMode::Offboard)),
            AutoStep::Takeoff => self.issue(now, Purpose::Takeoff),
            AutoStep::WaitHealthy | AutoStep::Prestream(_) | AutoStep::Climb(_) => {}
        }
    }

    /// An operator command.
    pub fn handle_operator(&mut self, now: Duration, op: Operator) {
        match op {
            Operator::Hold => self.command_mode(now, FlightMode::Hold, Phase::Holding),
            Operator::Land => self.command_mode(now, FlightMode::Land, Phase::Landing),
            Operator::Resume => {
                if self.armed {
                    info!(vehicle = %self.cfg.name, "operator resume: asking for {}", self.autopilot.map(|a| a.offboard_name()).unwrap_or("offboard"));
                    if self.mode == Some(FlightMode::Offboard) {
                        self.phase = Phase::Field;
                    } else {
                        self.phase = Phase::Holding;
                        self.issue(now, Purpose::SetMode(FlightMode::Offboard));
                    }
                } else if self.cfg.engage == Engage::Auto {
                    info!(vehicle = %self.cfg.name, "operator resume: starting the auto sequence");
                    self.pending = None;
                    self.start_step(now, AutoStep::WaitHealthy);
                } else {
                    info!(vehicle = %self.cfg.name, "operator resume: streaming, waiting for the pilot");
                    self.pending = None;
                    self.phase = Phase::Idle;
                }
            }
        }
    }

    fn command_mode(&mut self, now: Duration, mode: FlightMode, phase: Phase) {
        if self.autopilot.is_none() {
            return;
        }
        self.phase = phase;
        self.issue(now, Purpose::SetMode(mode));
    }

    /// Begin shutdown: hold if engaged and not released (SPEC 3.4).
    /// Returns whether a hold was commanded (the driver then waits, bounded,
    /// for [`Vehicle::shutdown_settled`]).
    pub fn begin_shutdown(&mut self, now: Duration) -> bool {
        self.shutting_down = true;
        // An engage sequence that has not reached the climb stops here: no
        // arming or take-off after the daemon was told to go.
        if let Phase::Auto(step) = self.phase {
            if !matches!(step, AutoStep::Climb(_)) {
                info!(vehicle = %self.cfg.name, "shutdown: the engage sequence stops");
                self.pending = None;
                self.phase = Phase::Failed("stopped by shutdown".into());
            }
        }
        let flying = matches!(
            self.phase,
            Phase::Field | Phase::Holding | Phase::Auto(AutoStep::Climb(_))
        ) && self.mode == Some(FlightMode::Offboard)
            && self.link == LinkPhase::Up;
        if flying {
            info!(vehicle = %self.cfg.name, "shutdown: commanding hold");
            self.command_mode(now, FlightMode::Hold, Phase::Holding);
        }
        flying
    }

    /// No command awaits an answer.
    pub fn shutdown_settled(&self) -> bool {
        self.pending.is_none()
    }

    /// One control tick. `field` is the field's velocity for this vehicle
    /// (fleet frame NED, m/s, finite and capped), when it has one.
    pub fn handle_tick(&mut self, now: Duration, field: Option<Vec3>) {
        // Link timeout.
        if let Some(t) = self.last_rx {
            if matches!(self.link, LinkPhase::Handshake | LinkPhase::Up)
                && now.saturating_sub(t) > self.cfg.link_timeout
            {
                warn!(vehicle = %self.cfg.name, "link lost: nothing heard for {:.1} s; no setpoints until it is back and handshaken", now.saturating_sub(t).as_secs_f64());
                self.link = LinkPhase::Lost;
                self.counters.link_losses += 1;
            }
        }
        // Our heartbeat at 1 Hz, once the autopilot is heard (or at once on
        // links where we speak first).
        let speak = match self.link {
            LinkPhase::AwaitHeartbeat | LinkPhase::Lost => self.cfg.announce,
            LinkPhase::Handshake | LinkPhase::Up => true,
            LinkPhase::Mismatch(_) => false,
        };
        if speak
            && self
                .heartbeat_sent
                .is_none_or(|t| now.saturating_sub(t) >= Duration::from_secs(1))
        {
            let hb = companion_heartbeat();
            self.send(hb);
            self.heartbeat_sent = Some(now);
        }
        match self.link {
            LinkPhase::Handshake => {
                self.repeat_requests(now);
                return;
            }
            LinkPhase::Up => {}
            _ => return,
        }
        self.repeat_requests(now);
        self.request_params(now);
        self.resend_pending(now);

        let fresh = self.fleet_position(now).is_some();
        if fresh {
            self.stale_since = None;
        } else {
            self.counters.stale_ticks += 1;
            let since = *self.stale_since.get_or_insert(now);
            let climbing = matches!(self.phase, Phase::Auto(AutoStep::Climb(_)))
                && self.mode == Some(FlightMode::Offboard);
            if now.saturating_sub(since) >= self.cfg.hold_after && (self.engaged() || climbing) {
                warn!(vehicle = %self.cfg.name, "own position stale for {:.1} s: commanding hold", now.saturating_sub(since).as_secs_f64());
                self.command_mode(now, FlightMode::Hold, Phase::Holding);
            }
        }

        // The auto sequence.
        if let Phase::Auto(step) = self.phase.clone() {
            self.auto_tick(now, step, fresh);
        }
        if self.shutting_down && self.phase != Phase::Holding {
            return;
        }

        let zero = Vec3::zeros();
        let v = match &self.phase {
            Phase::Failed(_) | Phase::Landing | Phase::Returning => None,
            Phase::Auto(AutoStep::Takeoff) => None,
            Phase::Auto(AutoStep::Climb(target)) => match self.autopilot {
                Some(Autopilot::Px4) => {
                    let down = self.local.map(|(_, p, _)| p.z).unwrap_or(*target);
                    let to_go = down - target;
                    let speed = self.cfg.climb_speed.min((to_go * 1.0).max(0.3));
                    Some(Vec3::new(0.0, 0.0, -speed))
                }
                _ => None,
            },
            Phase::Auto(_) => Some(zero),
            Phase::Idle | Phase::Field | Phase::Released => {
                Some(if fresh { field.unwrap_or(zero) } else { zero })
            }
            // Held: zero until the hold mode takes over (and for a resume:
            // PX4 takes OFFBOARD from a zero stream too).
            Phase::Holding => Some(zero),
        };
        if let Some(v) = v {
            let v = if fresh { v } else { zero };
            let v = if v.iter().all(|x| x.is_finite()) {
                v
            } else {
                zero
            };
            self.counters.setpoints += 1;
            self.last_setpoint = Some(v);
            let sp =
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
                    time_boot_ms: now.as_millis() as u32,
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    vx: v.x as f32,
                    vy: v.y as f32,
                    vz: v.z as f32,
                    afx: 0.0,
                    afy: 0.0,
                    afz: 0.0,
                    yaw: 0.0,
                    yaw_rate: 0.0,
                    type_mask: PositionTargetTypemask::from_bits_truncate(VELOCITY_ONLY_TYPE_MASK),
                    target_system: self.cfg.sysid,
                    target_component: self.autopilot_component,
                    coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                });
            self.send(sp);
        }
    }

    fn auto_tick(&mut self, now: Duration, step: AutoStep, fresh: bool) {
        match step {
            AutoStep::WaitHealthy => {
                let health = health_check(&HealthInputs::from_vehicle(
                    self,
                    now,
                    self.safety.battery_min,
                ));
                let problems = health.err().unwrap_or_default();
                if self.last_health.as_ref() != Some(&problems) {
                    if !problems.is_empty() {
                        let words: Vec<String> = problems.iter().map(|p| p.to_string()).collect();
                        warn!(vehicle = %self.cfg.name, "not engaging, staying on the ground: {}", words.join("; "));
                    }
                    self.last_health = Some(problems.clone());
                }
                if self.armed {
                    // Already armed (a restarted daemon, a pilot): never
                    // arm, switch or take off a vehicle that may be flying.
                    if self.mode == Some(FlightMode::Offboard) {
                        info!(vehicle = %self.cfg.name, "already armed and under offboard control: flying the field");
                        self.phase = Phase::Field;
                    } else {
                        warn!(vehicle = %self.cfg.name, "already armed in another mode: not engaging it (released); an operator resume hands it to the daemon");
                        self.phase = Phase::Released;
                    }
                    return;
                }
                if fresh && self.frame_ready() && problems.is_empty() {
                    match self.autopilot {
                        Some(Autopilot::Px4) => self.start_step(now, AutoStep::Prestream(now)),
                        Some(Autopilot::ArduPilot) => self.start_step(now, AutoStep::SetOffboard),
                        None => {}
                    }
                }
            }
            AutoStep::Prestream(since) => {
                if now.saturating_sub(since) >= PX4_PRESTREAM {
                    self.start_step(now, AutoStep::Arm);
                }
            }
            AutoStep::Climb(target) => {
                let down = self.local.map(|(_, p, _)| p.z);
                let base = self.armed_down.unwrap_or(target + self.cfg.takeoff_alt);
                if let Some(d) = down {
                    let climbed = base - d;
                    if climbed >= TAKEOFF_DONE_FRACTION * self.cfg.takeoff_alt {
                        info!(vehicle = %self.cfg.name, "take-off done at {:.1} m: flying the field", climbed);
                        self.phase = Phase::Field;
                    }
                }
            }
            AutoStep::Takeoff => {
                // The take-off's ack may be lost, and a resent one refused
                // once airborne: climbing is the answer that counts.
                if let (Some(base), Some((_, p, _))) = (self.armed_down, self.local) {
                    if base - p.z > TAKEOFF_CLIMB_SEEN {
                        info!(vehicle = %self.cfg.name, "climbing: the take-off was accepted");
                        self.pending = None;
                        self.start_step(now, AutoStep::Climb(base - self.cfg.takeoff_alt));
                    }
                }
            }
            AutoStep::Arm | AutoStep::SetOffboard => {}
        }
    }

    fn repeat_requests(&mut self, now: Duration) {
        let due = |t: Option<Duration>| t.is_none_or(|t| now.saturating_sub(t) >= REQUEST_REPEAT);
        let have_pos = self
            .local
            .is_some_and(|(t, _, _)| now.saturating_sub(t) <= self.cfg.position_timeout);
        if !have_pos && due(self.interval_sent) {
            let interval_us = (1e6 / self.cfg.rate_hz) as f32;
            let m = self.command_long(
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [LOCAL_POSITION_NED_ID, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
            );
            self.send(m);
            self.interval_sent = Some(now);
        }
        if self.wants_origin() && due(self.origin_sent) {
            let m = self.command_long(
                MavCmd::MAV_CMD_REQUEST_MESSAGE,
                [GPS_GLOBAL_ORIGIN_ID, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            );
            self.send(m);
            self.origin_sent = Some(now);
        }
        if self.link == LinkPhase::Handshake && self.local.is_some() && self.frame_ready() {
            self.link = LinkPhase::Up;
        }
    }

    fn resend_pending(&mut self, now: Duration) {
        let Some(p) = self.pending else { return };
        if now < p.not_before {
            return;
        }
        let waited = now.saturating_sub(p.sent_at);
        let resend = p.sent_at == Duration::ZERO || waited >= ACK_TIMEOUT;
        if !resend {
            return;
        }
        if p.attempts >= MAX_COMMAND_ATTEMPTS && p.sent_at != Duration::ZERO {
            let words = format!("no answer to {:?} after {} tries", p.command, p.attempts);
            error!(vehicle = %self.cfg.name, "{words}; giving up");
            self.pending = None;
            if matches!(self.phase, Phase::Auto(_)) {
                self.phase = Phase::Failed(words);
            }
            return;
        }
        let m = self.command_long(p.command, p.params);
        self.send(m);
        if let Some(pp) = self.pending.as_mut() {
            pp.sent_at = now;
            pp.attempts += 1;
            pp.not_before = now;
        }
    }

    /// Start the auto engage sequence (engage = auto), once.
    pub fn start_auto(&mut self, now: Duration) {
        if self.cfg.engage == Engage::Auto && self.phase == Phase::Idle {
            self.start_step(now, AutoStep::WaitHealthy);
        }
    }

    /// The landed state reported by `EXTENDED_SYS_STATE`.
    pub fn landed_state(&self) -> Option<MavLandedState> {
        self.landed
    }

    /// Battery remaining, percent, if reported.
    pub fn battery(&self) -> Option<i8> {
        self.battery
    }
}

enum MavLinkVerdict {
    Admit,
    Ignore,
}

fn backoff(attempts: u32) -> Duration {
    let ms = 500u64.saturating_mul(1 << attempts.min(4));
    Duration::from_millis(ms.min(4000))
}

fn refusal_words(ap: Option<Autopilot>, purpose: Purpose, result: MavResult) -> String {
    let who = ap.map(|a| a.name()).unwrap_or("the autopilot");
    let what = match purpose {
        Purpose::Arm => "arming".to_string(),
        Purpose::SetMode(m) => match ap {
            Some(a) => format!("the switch to {}", m.describe(a)),
            None => "a mode switch".to_string(),
        },
        Purpose::Takeoff => "the take-off".to_string(),
    };
    let why = match result {
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED => {
            "temporarily rejected (busy or not ready yet)"
        }
        MavResult::MAV_RESULT_DENIED => "denied (pre-arm or mode checks failed; see its messages)",
        MavResult::MAV_RESULT_UNSUPPORTED => "not supported by this autopilot",
        MavResult::MAV_RESULT_FAILED => "failed while executing",
        MavResult::MAV_RESULT_CANCELLED => "cancelled",
        _ => "refused",
    };
    format!("{who} refused {what}: {why}")
}
