//! A virtual-time harness (DESIGN habit 5): the daemon's sans-IO core and
//! SITL vehicle models, messages passed in memory with a chosen latency and
//! loss, time advanced by hand. Minutes of flight run in CPU milliseconds.
#![allow(dead_code, clippy::unwrap_used)]

use std::collections::VecDeque;
use std::time::Duration;

use formationd::config::{CentreMotion, Formation, Spacing};
use formationd::daemon::{CoreConfig, Daemon};
use formationd::field::{Dispersion, Shape, Vec3};
use formationd::frame::{FrameSource, GeoPoint};
use formationd::peers::PeerParams;
use formationd::peerwire::{PeerPolicy, Signer};
use formationd::vehicle::{Engage, Vehicle, VehicleConfig, VehicleSafety};
use formationd_sitl::{MavMessage, Personality, SimVehicle};
use mavlink::MavHeader;

/// The SITL fleet's reference point (PX4 SITL's default home).
pub const REFERENCE: (f64, f64, f64) = (47.397742, 8.545594, 488.0);

/// Sees every message in flight: (vehicle index, towards the daemon?, message).
pub type Filter = Box<dyn FnMut(usize, bool, &mut MavMessage) -> bool>;

/// Harness time step.
pub const STEP: Duration = Duration::from_millis(5);

/// Daemon tick period (20 Hz).
pub const TICK: Duration = Duration::from_millis(50);

pub struct Harness {
    pub now: Duration,
    pub daemon: Daemon,
    pub sims: Vec<SimVehicle>,
    /// (deliver at, to_daemon, vehicle index, header, message).
    in_flight: VecDeque<(Duration, bool, usize, MavHeader, MavMessage)>,
    pub latency: Duration,
    /// Vehicles whose link is cut (nothing passes either way).
    pub cut: Vec<bool>,
    /// Drop every n-th message to the daemon from these vehicles' COMMAND_ACKs.
    pub drop_acks: Vec<u32>,
    next_tick: Duration,
    pub to_daemon: Vec<(usize, MavMessage)>,
    pub keep_log: bool,
    /// Sees every message (vehicle index, towards the daemon?, message) and
    /// may change it; returning false drops it.
    pub filter: Filter,
    /// Messages the daemon sent, per vehicle, when `keep_log` is set.
    pub from_daemon: Vec<(usize, Duration, MavMessage)>,
    /// Whether the daemon ticks (tests of the bare state machine turn it off).
    pub daemon_ticks: bool,
}

pub fn formation() -> Formation {
    Formation {
        shape: Shape {
            r_star: 20.0,
            gamma: 1.0,
            lambda: 1.0,
            dr_in: 2.0,
            dr_out: 2.0,
        },
        dr_avoid: 3.0,
        r_spacing: Spacing::Auto,
        gain: 8.0,
        v_max: 5.0,
        dispersion: Dispersion::Surface,
        avoid_priority: Some(true),
    }
}

pub fn core(formation: Formation, centre: CentreMotion, feedforward: bool) -> CoreConfig {
    CoreConfig {
        formation,
        centre,
        feedforward,
        avoid_priority: true,
        peers: PeerParams::new(formation.dr_avoid),
        fleet_origin: reference(),
        share: false,
        safety: formationd::daemon::CoreSafety::for_formation(&formation),
    }
}

pub fn reference() -> GeoPoint {
    GeoPoint {
        lat_deg: REFERENCE.0,
        lon_deg: REFERENCE.1,
        alt_m: REFERENCE.2,
    }
}

pub fn vehicle_config(sysid: u8, engage: Engage) -> VehicleConfig {
    VehicleConfig {
        name: format!("v{sysid}"),
        sysid,
        frame: FrameSource::GpsOrigin,
        fleet_origin: reference(),
        engage,
        takeoff_alt: 5.0,
        climb_speed: 1.5,
        rate_hz: 20.0,
        position_timeout: Duration::from_millis(500),
        hold_after: Duration::from_secs(2),
        link_timeout: Duration::from_millis(1500),
        announce: true,
        dry_run: false,
    }
}

pub fn sim(personality: Personality, sysid: u8) -> SimVehicle {
    let r = formationd_sitl::GeoPoint {
        lat_deg: REFERENCE.0,
        lon_deg: REFERENCE.1,
        alt_m: REFERENCE.2,
    };
    let cfg = formationd_sitl::VehicleConfig::new(
        personality,
        sysid,
        r,
        (0.0, 5.0 * (sysid as f64 - 1.0)),
    );
    SimVehicle::new(cfg)
}

impl Harness {
    /// `n` vehicles of one personality, the demo's sphere centred over the
    /// spawn line at 30 m.
    pub fn new(n: usize, personality: Personality, engage: Engage) -> Harness {
        let centre = CentreMotion::Static(Vec3::new(0.0, 2.5 * (n as f64 - 1.0), -30.0));
        Harness::with(n, personality, engage, core(formation(), centre, false))
    }

    pub fn with(n: usize, personality: Personality, engage: Engage, core: CoreConfig) -> Harness {
        Harness::with_safety(
            n,
            personality,
            engage,
            core,
            VehicleSafety::default(),
            PeerPolicy::default(),
            None,
        )
    }

    /// Like [`Harness::with`], every vehicle with these safety settings and
    /// the daemon with this peer policy and signer.
    pub fn with_safety(
        n: usize,
        personality: Personality,
        engage: Engage,
        core: CoreConfig,
        safety: VehicleSafety,
        policy: PeerPolicy,
        signer: Option<Signer>,
    ) -> Harness {
        let vehicles = (1..=n as u8)
            .map(|id| Vehicle::with_safety(vehicle_config(id, engage), safety))
            .collect();
        let daemon = Daemon::new(core, vehicles, policy, signer).unwrap();
        let sims = (1..=n as u8).map(|id| sim(personality, id)).collect();
        Harness {
            now: Duration::ZERO,
            daemon,
            sims,
            in_flight: VecDeque::new(),
            latency: Duration::from_millis(5),
            cut: vec![false; n],
            drop_acks: vec![0; n],
            next_tick: Duration::ZERO,
            to_daemon: Vec::new(),
            keep_log: false,
            filter: Box::new(|_, _, _| true),
            from_daemon: Vec::new(),
            daemon_ticks: true,
        }
    }

    /// Wall-clock time the harness gives the daemon at `now`.
    pub fn unix(&self) -> Duration {
        Duration::from_secs(1_800_000_000) + self.now
    }

    /// Advance time by `d`.
    pub fn run_for(&mut self, d: Duration) {
        let end = self.now + d;
        while self.now < end {
            self.step();
        }
    }

    /// Advance until `pred` holds or `limit` passes; returns whether it held.
    pub fn run_until(&mut self, limit: Duration, mut pred: impl FnMut(&Harness) -> bool) -> bool {
        let end = self.now + limit;
        while self.now < end {
            if pred(self) {
                return true;
            }
            self.step();
        }
        pred(self)
    }

    fn step(&mut self) {
        self.now += STEP;
        let now = self.now;
        // Deliver what is due.
        let mut keep = VecDeque::new();
        while let Some(item) = self.in_flight.pop_front() {
            if item.0 <= now {
                let (_, to_daemon, i, h, mut m) = item;
                if self.cut[i] || !(self.filter)(i, to_daemon, &mut m) {
                    continue;
                }
                if to_daemon {
                    if self.keep_log {
                        self.to_daemon.push((i, m.clone()));
                    }
                    self.daemon.handle_vehicle_message(now, i, &h, &m);
                } else {
                    self.sims[i].handle_message(now, &h, &m);
                }
            } else {
                keep.push_back(item);
            }
        }
        self.in_flight = keep;
        // The simulated vehicles.
        for (i, s) in self.sims.iter_mut().enumerate() {
            s.handle_tick(now);
            let mut acks = 0u32;
            while let Some((h, m)) = s.poll_transmit() {
                if matches!(m, MavMessage::COMMAND_ACK(_)) && self.drop_acks[i] > 0 {
                    acks += 1;
                    if acks.is_multiple_of(self.drop_acks[i]) {
                        continue;
                    }
                }
                self.in_flight
                    .push_back((now + self.latency, true, i, h, m));
            }
        }
        // The daemon.
        if self.daemon_ticks && now >= self.next_tick {
            self.next_tick = now + TICK;
            let unix = self.unix();
            self.daemon.handle_tick(now, unix);
        }
        for i in 0..self.sims.len() {
            while let Some((h, m)) = self.daemon.poll_vehicle_transmit(i) {
                if self.keep_log {
                    self.from_daemon.push((i, now, m.clone()));
                }
                self.in_flight
                    .push_back((now + self.latency, false, i, h, m));
            }
        }
    }

    /// Fleet-frame position of simulated vehicle i (ground truth).
    pub fn truth(&self, i: usize) -> Vec3 {
        let p = self.sims[i].local_position();
        Vec3::new(p[0], p[1] + 5.0 * i as f64, p[2])
    }
}

/// A command from a ground station (system 255) straight to a simulated
/// vehicle: a pilot switching modes.
pub fn pilot_command(
    h: &mut Harness,
    i: usize,
    command: mavlink::dialects::common::MavCmd,
    p: [f32; 7],
) {
    let header = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    let msg = MavMessage::COMMAND_LONG(mavlink::dialects::common::COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command,
        target_system: (i + 1) as u8,
        target_component: 1,
        confirmation: 0,
    });
    let now = h.now;
    h.sims[i].handle_message(now, &header, &msg);
    // The ground station's ACK is not for the daemon: drop it.
    while let Some((hh, m)) = h.sims[i].poll_transmit() {
        if !matches!(m, MavMessage::COMMAND_ACK(_)) {
            h.in_flight_push(true, i, hh, m);
        }
    }
}

impl Harness {
    /// Queue a message in flight (towards the daemon or the vehicle).
    pub fn in_flight_push(&mut self, to_daemon: bool, i: usize, h: MavHeader, m: MavMessage) {
        self.in_flight
            .push_back((self.now + self.latency, to_daemon, i, h, m));
    }

    /// Every vehicle engaged (flying the field).
    pub fn all_engaged(&self) -> bool {
        self.daemon.vehicles().iter().all(|v| v.engaged())
    }

    /// Largest excursion outside the strict band of the truth positions.
    pub fn max_excursion(&self, f: &Formation, c: Vec3) -> f64 {
        (0..self.sims.len())
            .map(|i| {
                f.shape
                    .excursion(f.shape.weighted_distance(&(self.truth(i) - c)))
            })
            .fold(0.0, f64::max)
    }
}
