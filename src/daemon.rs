//! The daemon's core, sans-IO: its own vehicles, the peer table, the centre
//! and the field, ticked at a fixed rate with the time passed in.
//!
//! One tick: own fresh positions and active peers make the team (ascending
//! sysid), silent peers and own vehicles whose link went quiet are
//! obstacles (SPEC 3.3), the field gives each own vehicle its velocity, and
//! each vehicle's state machine decides what to send. Peer datagrams to
//! send are queued ([`Daemon::poll_peer_datagram`]).
//!
//! Positions are fleet-frame NED metres; time `now` is a monotonic
//! [`Duration`] since the daemon started; `now_unix` is wall-clock time
//! (for signing and UTC waypoint starts) and is also passed in.

use std::collections::{BTreeSet, VecDeque};
use std::time::Duration;

use mavlink::dialects::common::MavMessage;
use mavlink::MavHeader;
use tracing::{info, warn};

use crate::centre::WaypointPath;
use crate::config::{CentreMotion, Formation, WaypointStart};
use crate::field::{agent_command_with, Dispersion, FieldParams, NeighbourGrid, Obstacle, Vec3};
use crate::frame::{GeoPoint, Projection};
use crate::peers::{PeerParams, PeerTable};
use crate::peerwire::{self, PeerPolicy, ReplayGuard, Signer, WireStats};
use crate::safety::{pair_summary, Fence, Limits, SafetyFilter, DEFAULT_A_MAX, DEFAULT_DT_MAX};
use crate::vehicle::{Operator, Vehicle, VehicleStatus};

/// A followed target unheard this long stops moving the centre.
pub const FOLLOW_TIMEOUT: Duration = Duration::from_secs(2);

/// Everything the core needs, validated.
#[derive(Debug, Clone)]
pub struct CoreConfig {
    /// The formation.
    pub formation: Formation,
    /// The centre's motion.
    pub centre: CentreMotion,
    /// Feedforward of the centre velocity.
    pub feedforward: bool,
    /// Collision part first (SPEC 7); on by default when flying.
    pub avoid_priority: bool,
    /// Peer-table parameters (also used for own silent vehicles).
    pub peers: PeerParams,
    /// The fleet origin (for a followed target's GLOBAL_POSITION_INT).
    pub fleet_origin: GeoPoint,
    /// Share own positions with other daemons.
    pub share: bool,
    /// The safety layer after the field (SPEC 7).
    pub safety: CoreSafety,
}

/// The safety layer's settings for the whole daemon.
#[derive(Debug, Clone, PartialEq)]
pub struct CoreSafety {
    /// Speed caps, acceleration limit and minimum altitude.
    pub limits: Limits,
    /// The geofence, if any (fleet frame).
    pub fence: Option<Fence>,
}

impl CoreSafety {
    /// The limits used when no `[safety]` is configured: every speed cap at
    /// the formation's `v_max` (so the field's own cap decides, as before),
    /// the default acceleration limit, no minimum altitude, no fence.
    pub fn for_formation(formation: &Formation) -> CoreSafety {
        CoreSafety {
            limits: Limits {
                v_max_h: formation.v_max,
                v_max_up: formation.v_max,
                v_max_down: formation.v_max,
                a_max: DEFAULT_A_MAX,
                min_alt: None,
                dt_max: DEFAULT_DT_MAX,
            },
            fence: None,
        }
    }
}

/// Counters of the whole daemon.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CoreStats {
    /// Ticks run.
    pub ticks: u64,
    /// Pair-ticks closer than dr_avoid (separation monitor).
    pub close_pairs: u64,
    /// Smallest pair distance seen among flying vehicles, metres.
    pub min_pair: Option<f64>,
    /// Peer datagrams queued.
    pub peer_sent: u64,
    /// Fence breaches that got the breach action.
    pub breaches: u64,
}

/// The daemon's core.
#[derive(Debug)]
pub struct Daemon {
    cfg: CoreConfig,
    vehicles: Vec<Vehicle>,
    peers: PeerTable,
    own_table: PeerTable,
    path: Option<WaypointPath>,
    /// Daemon time (s) the waypoint motion began.
    centre_t0: Option<f64>,
    follow: Option<(Duration, Vec3, Vec3)>,
    policy: PeerPolicy,
    replay: ReplayGuard,
    signer: Option<Signer>,
    wire: WireStats,
    peer_out: VecDeque<Vec<u8>>,
    peer_seq: u8,
    stats: CoreStats,
    last_spacing: Option<f64>,
    formed_at: Option<Duration>,
    formed_now: bool,
    scratch: Vec<(u32, crate::field::AvoidTerm)>,
    grid: NeighbourGrid,
    near_idx: Vec<u32>,
    near: Vec<(u32, Vec3)>,
    /// Per own vehicle at the last tick: in the band, neighbours in reach.
    last_view: Vec<(bool, usize)>,
    /// One safety filter per own vehicle.
    filters: Vec<SafetyFilter>,
    /// Per own vehicle: the breach action was commanded and the vehicle has
    /// not been back within the hard margin since (edge trigger).
    breached: Vec<bool>,
    last_tick: Option<Duration>,
}

impl Daemon {
    /// A core for these vehicles.
    pub fn new(
        cfg: CoreConfig,
        vehicles: Vec<Vehicle>,
        policy: PeerPolicy,
        signer: Option<Signer>,
    ) -> Result<Daemon, crate::peers::PeerParamsError> {
        let own: BTreeSet<u8> = vehicles.iter().map(|v| v.sysid()).collect();
        let peers = PeerTable::new(cfg.peers.clone(), own)?;
        let mut own_params = cfg.peers.clone();
        own_params.roster = None;
        let own_table = PeerTable::new(own_params, BTreeSet::new())?;
        let path = match &cfg.centre {
            CentreMotion::Waypoints {
                points,
                speed,
                looped,
                ..
            } => Some(WaypointPath::new(points.clone(), *speed, *looped)),
            _ => None,
        };
        let filters = vehicles
            .iter()
            .map(|_| SafetyFilter::new(cfg.safety.fence.clone(), cfg.safety.limits))
            .collect();
        let breached = vec![false; vehicles.len()];
        Ok(Daemon {
            filters,
            breached,
            last_tick: None,
            cfg,
            vehicles,
            peers,
            own_table,
            path,
            centre_t0: None,
            follow: None,
            policy,
            replay: ReplayGuard::new(),
            signer,
            wire: WireStats::default(),
            peer_out: VecDeque::new(),
            peer_seq: 0,
            stats: CoreStats::default(),
            last_spacing: None,
            formed_at: None,
            formed_now: false,
            scratch: Vec::new(),
            grid: NeighbourGrid::new(),
            near_idx: Vec::new(),
            near: Vec::new(),
            last_view: Vec::new(),
        })
    }

    /// The own vehicles.
    pub fn vehicles(&self) -> &[Vehicle] {
        &self.vehicles
    }

    /// One own vehicle, mutably (tests, operator commands).
    pub fn vehicle_mut(&mut self, i: usize) -> Option<&mut Vehicle> {
        self.vehicles.get_mut(i)
    }

    /// Counters.
    pub fn stats(&self) -> CoreStats {
        self.stats
    }

    /// Peer wire counters.
    pub fn wire_stats(&self) -> WireStats {
        self.wire
    }

    /// The peer table.
    pub fn peers(&self) -> &PeerTable {
        &self.peers
    }

    /// When the formation first formed (daemon time).
    pub fn formed_at(&self) -> Option<Duration> {
        self.formed_at
    }

    /// Whether the formation is formed at the last tick (SPEC section 0).
    pub fn formed(&self) -> bool {
        self.formed_now
    }

    /// A message from own vehicle `i`'s link. A followed target's
    /// `GLOBAL_POSITION_INT` is taken from any link.
    pub fn handle_vehicle_message(
        &mut self,
        now: Duration,
        i: usize,
        header: &MavHeader,
        msg: &MavMessage,
    ) {
        if let (CentreMotion::Follow { sysid, .. }, MavMessage::GLOBAL_POSITION_INT(g)) =
            (&self.cfg.centre, msg)
        {
            if header.system_id == *sysid as u32 {
                self.follow_update(now, g);
            }
        }
        if let Some(v) = self.vehicles.get_mut(i) {
            v.handle_message(now, header, msg);
        }
    }

    fn follow_update(
        &mut self,
        now: Duration,
        g: &mavlink::dialects::common::GLOBAL_POSITION_INT_DATA,
    ) {
        let Ok(point) = GeoPoint::from_mavlink(g.lat, g.lon, g.alt) else {
            return;
        };
        // A target without a fix reports 0/0; anything that far from the
        // fleet origin is not a target to fly to.
        if g.lat == 0 && g.lon == 0 {
            return;
        }
        let pos = Projection::Px4.project(&self.cfg.fleet_origin, &point);
        let vel = Vec3::new(g.vx as f64, g.vy as f64, g.vz as f64) / 100.0;
        let near = pos.x.hypot(pos.y) <= crate::frame::MAX_ORIGIN_DISTANCE_M;
        if near && pos.iter().chain(vel.iter()).all(|x| x.is_finite()) {
            self.follow = Some((now, pos, vel));
        }
    }

    /// A datagram from the peer socket.
    pub fn handle_peer_datagram(&mut self, now: Duration, now_unix: Duration, bytes: &[u8]) {
        for outcome in peerwire::decode(bytes, &self.policy, &mut self.replay, now_unix) {
            self.wire.record(&outcome);
            if let Ok(report) = outcome {
                let _ = self.peers.handle_wire(now, &report);
            }
        }
        while let Some(e) = self.peers.poll_event() {
            info!("peer: {e:?}");
        }
    }

    /// An operator command for vehicle `i`, or all when `None`.
    pub fn operator(&mut self, now: Duration, target: Option<usize>, op: Operator) {
        for (k, v) in self.vehicles.iter_mut().enumerate() {
            if target.is_none_or(|t| t == k) {
                v.handle_operator(now, op);
            }
        }
    }

    /// Begin shutdown on every vehicle; returns how many were told to hold.
    pub fn begin_shutdown(&mut self, now: Duration) -> usize {
        self.vehicles
            .iter_mut()
            .map(|v| v.begin_shutdown(now) as usize)
            .sum()
    }

    /// Every vehicle's shutdown command was answered.
    pub fn shutdown_settled(&self) -> bool {
        self.vehicles.iter().all(|v| v.shutdown_settled())
    }

    /// Next message for own vehicle `i`.
    pub fn poll_vehicle_transmit(&mut self, i: usize) -> Option<(MavHeader, MavMessage)> {
        self.vehicles.get_mut(i)?.poll_transmit()
    }

    /// Next datagram for the peer socket.
    pub fn poll_peer_datagram(&mut self) -> Option<Vec<u8>> {
        self.peer_out.pop_front()
    }

    /// Status snapshots.
    pub fn status(&self, now: Duration) -> Vec<VehicleStatus> {
        self.vehicles.iter().map(|v| v.status(now)).collect()
    }

    /// Where the centre is and how it moves at daemon time `now`.
    pub fn centre(&self, now: Duration, now_unix: Duration) -> (Vec3, Vec3) {
        match &self.cfg.centre {
            CentreMotion::Static(c) => (*c, Vec3::zeros()),
            CentreMotion::Waypoints { start, .. } => {
                let Some(path) = &self.path else {
                    return (Vec3::zeros(), Vec3::zeros());
                };
                let elapsed = match start {
                    WaypointStart::Immediately => now.as_secs_f64(),
                    WaypointStart::At(t) => now_unix.as_secs_f64() - t,
                    WaypointStart::WhenFormed => match self.centre_t0 {
                        Some(t0) => now.as_secs_f64() - t0,
                        None => 0.0,
                    },
                };
                path.sample(elapsed)
            }
            CentreMotion::Follow { offset, .. } => match self.follow {
                // A silent target: the centre stays where it was last seen.
                Some((t, p, _)) if now.saturating_sub(t) > FOLLOW_TIMEOUT => {
                    (p + offset, Vec3::zeros())
                }
                Some((_, p, v)) => (p + offset, v),
                None => (*offset, Vec3::zeros()),
            },
        }
    }

    /// Start every vehicle's auto sequence (engage = auto).
    pub fn start_auto(&mut self, now: Duration) {
        for v in &mut self.vehicles {
            v.start_auto(now);
        }
    }

    /// One control tick.
    pub fn handle_tick(&mut self, now: Duration, now_unix: Duration) {
        self.stats.ticks += 1;
        let now_ms = now.as_millis() as u32;
        // Own vehicles: fresh ones are agents; the table keeps silent ones
        // as obstacles.
        let mut own_fresh: Vec<(usize, u8, Vec3)> = Vec::new();
        for (i, v) in self.vehicles.iter().enumerate() {
            if let Some(p) = v.fleet_position(now) {
                own_fresh.push((i, v.sysid(), p));
                let _ = self.own_table.handle_report(now, v.sysid(), now_ms, p);
            }
        }
        while let Some(e) = self.own_table.poll_event() {
            info!("own vehicle: {e:?}");
        }
        let own_snap = self.own_table.snapshot(now);
        let peer_snap = self.peers.snapshot(now);
        while let Some(e) = self.peers.poll_event() {
            info!("peer: {e:?}");
        }

        let mut team: Vec<(u32, Vec3)> = own_fresh
            .iter()
            .map(|(_, id, p)| (*id as u32, *p))
            .chain(peer_snap.active.iter().map(|(id, p)| (*id as u32, *p)))
            .collect();
        team.sort_by_key(|(id, _)| *id);
        let mut obstacles: Vec<Obstacle> = own_snap
            .obstacles
            .iter()
            .chain(peer_snap.obstacles.iter())
            .filter(|o| !team.iter().any(|(id, _)| *id == o.id as u32))
            .map(|o| Obstacle {
                id: o.id as u32,
                pos: o.pos,
                radius: o.radius,
            })
            .collect();
        obstacles.sort_by_key(|o| o.id);

        let f = &self.cfg.formation;
        let (spacing, clamped) = f.spacing_for(team.len().max(1));
        if self.last_spacing != Some(spacing) {
            if clamped {
                warn!(
                    "auto r_spacing for a team of {} is below 1.5 dr_avoid: clamped to {spacing:.2} m",
                    team.len()
                );
            } else if self.last_spacing.is_some() {
                info!("team of {}: r_spacing {spacing:.2} m", team.len());
            }
            self.last_spacing = Some(spacing);
        }
        let params = FieldParams {
            shape: f.shape,
            dr_avoid: f.dr_avoid,
            r_spacing: spacing,
            gain: f.gain,
            v_max: f.v_max,
            dispersion: f.dispersion,
            feedforward: self.cfg.feedforward,
            avoid_priority: self.cfg.avoid_priority,
            held: None,
        };
        let (c, c_dot) = self.centre(now, now_unix);

        // Separation monitor and the formed test over the team.
        let (pairs, min_pair) = pair_summary(&team, f.dr_avoid);
        for p in &pairs {
            warn!(
                "separation: systems {} and {} are {:.2} m apart (dr_avoid {} m)",
                p.a, p.b, p.distance, f.dr_avoid
            );
        }
        let close = pairs.len() as u64;
        // Every own vehicle that is up and not released must be engaged: one
        // whose link is lost is an obstacle, a released one flies on as a
        // team member under its pilot.
        let mut up = self
            .vehicles
            .iter()
            .filter(|v| v.link() == crate::vehicle::LinkPhase::Up && !v.released())
            .peekable();
        let engaged_all = up.peek().is_some() && up.all(|v| v.engaged());
        if engaged_all {
            self.stats.close_pairs += close;
            if let Some(m) = min_pair {
                self.stats.min_pair = Some(self.stats.min_pair.map_or(m, |x: f64| x.min(m)));
            }
        }
        let all_in_band = team
            .iter()
            .all(|(_, p)| f.shape.in_band(f.shape.weighted_distance(&(p - c))));
        self.formed_now = engaged_all && !team.is_empty() && all_in_band && close == 0;
        if self.formed_now && self.formed_at.is_none() {
            info!("formation formed at t = {:.1} s", now.as_secs_f64());
            self.formed_at = Some(now);
            if self.centre_t0.is_none() {
                self.centre_t0 = Some(now.as_secs_f64());
            }
        }

        // The field for each own vehicle, then its state machine. Each one's
        // neighbours come from a grid over the team (SPEC section 0: the
        // same bits as the naive sum over everyone).
        let reach = spacing.max(f.dr_avoid);
        self.grid.rebuild(reach, team.iter().map(|(_, p)| *p));
        self.last_view.clear();

        // Time since the last tick for the slew limit (the filter guards
        // zero, negative and huge values too).
        let dt = self
            .last_tick
            .map_or(0.0, |t| now.saturating_sub(t).as_secs_f64());
        self.last_tick = Some(now);

        // The field for each own vehicle, the safety layer, then its state
        // machine.
        for (i, v) in self.vehicles.iter_mut().enumerate() {
            let Some((_, id, p)) = own_fresh.iter().find(|(k, _, _)| *k == i).copied() else {
                self.last_view.push((false, 0));
                if let Some(filter) = self.filters.get_mut(i) {
                    filter.reset();
                }
                v.handle_tick(now, None);
                continue;
            };
            let me = team
                .binary_search_by_key(&(id as u32), |(j, _)| *j)
                .ok()
                .map(|k| k as u32);
            self.grid.neighbours(&p, reach, me, &mut self.near_idx);
            self.near.clear();
            self.near
                .extend(self.near_idx.iter().map(|&k| team[k as usize]));
            // What it sees, for the status line.
            let in_reach = self
                .near
                .iter()
                .filter(|(_, q)| (p - q).norm() < reach)
                .count()
                + obstacles
                    .iter()
                    .filter(|o| (p - o.pos).norm() < o.radius)
                    .count();
            self.last_view.push((
                f.shape.in_band(f.shape.weighted_distance(&(p - c))),
                in_reach,
            ));
            let field = v.wants_field().then(|| {
                let input = crate::field::AgentInput {
                    id: id as u32,
                    pos: p,
                    centre: c,
                    centre_velocity: c_dot,
                    others: &self.near,
                    obstacles: &obstacles,
                };
                agent_command_with(&params, &input, &mut self.scratch).v
            });
            let Some(filter) = self.filters.get_mut(i) else {
                // One filter per vehicle is made with the vehicles.
                v.handle_tick(now, None);
                continue;
            };
            let safe = match field {
                Some(v_field) => {
                    // A vehicle not under our setpoints slews from its own
                    // velocity when it comes back.
                    if !v.engaged() {
                        filter.reset();
                    }
                    let vel = v.velocity().unwrap_or_default();
                    let out = filter.apply(dt, p, vel, v_field);
                    if out.breach() {
                        if v.engaged() && !self.breached[i] {
                            self.breached[i] = true;
                            self.stats.breaches += 1;
                            let by = match out.fence {
                                crate::safety::FenceState::Breach { by } => by,
                                _ => f64::NAN,
                            };
                            let action = v.safety().breach_action;
                            warn!(
                                vehicle = %v.config().name,
                                "fence breach: {by:.2} m outside the fence (hard margin {:.2} m): commanding {}; it stays there until an operator resume",
                                filter.fence().map_or(f64::NAN, |f| f.margins().hard),
                                action.name()
                            );
                            v.command_breach(now, action);
                        }
                    } else {
                        self.breached[i] = false;
                    }
                    Some(out.v)
                }
                None => {
                    filter.reset();
                    None
                }
            };
            v.handle_tick(now, safe);
        }

        // Tell the peers.
        if self.cfg.share {
            for (i, id, p) in &own_fresh {
                let vel = self.vehicles[*i].velocity().unwrap_or_default();
                let seq = self.peer_seq;
                self.peer_seq = self.peer_seq.wrapping_add(1);
                let msg = peerwire::PeerMessage {
                    sysid: *id,
                    time_boot_ms: now_ms,
                    pos: *p,
                    vel,
                };
                match peerwire::encode(&msg, seq, self.signer.as_mut(), now_unix) {
                    Ok(bytes) => {
                        self.peer_out.push_back(bytes);
                        self.stats.peer_sent += 1;
                    }
                    Err(e) => warn!("peer message for system {id} not sent: {e}"),
                }
            }
            while self.peer_out.len() > 4096 {
                self.peer_out.pop_front();
            }
        }
    }

    /// Own vehicle `i` at the last tick: (in the band, agents and obstacles
    /// within reach).
    pub fn view(&self, i: usize) -> (bool, usize) {
        self.last_view.get(i).copied().unwrap_or((false, 0))
    }

    /// The dispersion mode in force (for reports).
    pub fn dispersion(&self) -> Dispersion {
        self.cfg.formation.dispersion
    }
}
