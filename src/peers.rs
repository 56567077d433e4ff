//! The peer table (SPEC section 3.3): who is where, since when, and whether
//! they count as team mates, obstacles, or nothing at all. Sans-IO: reports
//! and the time (`now`, a [`Duration`] since an arbitrary monotonic start,
//! the receiver's own clock on arrival) come in, snapshots and events come
//! out.
//!
//! Rules, each counted when it drops a report ([`PeerStats`]):
//!
//! - Reports about the daemon's own vehicles are ignored; system id 0 and
//!   ids outside the roster (when one is configured) are refused; a
//!   non-finite position never enters the table.
//! - `time_boot_ms` (the sender's clock) only orders reports: one not newer
//!   than the last accepted is dropped as out of order, **unless** the
//!   sender has restarted: its clock went back by at least
//!   [`PeerParams::restart_backjump`], or the peer has had no accepted
//!   report for longer than [`PeerParams::peer_timeout`].
//! - A position jump faster than [`PeerParams::max_peer_speed`] (plus
//!   [`PeerParams::jump_tolerance`] metres of noise) is refused. The time
//!   the jump is measured over is the sender's clock difference, capped at
//!   the receiver's time since the last accepted report plus
//!   [`SENDER_CLOCK_SLACK`] (so a sender clock running ahead cannot buy a
//!   big jump); after a restart it is the receiver's time since the last
//!   report. The comparison is `distance <= speed * dt + tolerance`: no
//!   division, so zero or tiny `dt` is harmless. A refused report does not
//!   move the reference, and the allowance grows with the time since the
//!   last accepted report, so a peer whose real position disagrees with a
//!   bad earlier report is accepted again after a bounded time (meanwhile it
//!   is an obstacle at its last accepted position).
//!
//! Freshness by age `a = now - last accepted arrival`: **active** while
//! `a <= peer_timeout` (counts in the team and acts with the full field),
//! **obstacle** while `peer_timeout < a < peer_forget`, **forgotten**
//! (removed) once `a >= peer_forget`. An obstacle's radius is
//! `min(dr_avoid + obstacle_growth * a, obstacle_radius_max)` with `a` the
//! time **since last heard**, not the time beyond the timeout: the vehicle
//! may have drifted from its last known position during the whole silence,
//! the first `peer_timeout` of it included, so this is the conservative
//! choice (it makes the radius step up by `obstacle_growth * peer_timeout`,
//! 0.5 m with the defaults, at the moment the peer goes silent).

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::time::Duration;

use nalgebra::Vector3;
use thiserror::Error;

use crate::peerwire::PeerReport;

/// Default [`PeerParams::peer_timeout`]: 1 s.
pub const DEFAULT_PEER_TIMEOUT: Duration = Duration::from_secs(1);
/// Default [`PeerParams::peer_forget`]: 30 s.
pub const DEFAULT_PEER_FORGET: Duration = Duration::from_secs(30);
/// Default [`PeerParams::obstacle_growth`]: 0.5 m/s.
pub const DEFAULT_OBSTACLE_GROWTH: f64 = 0.5;
/// Default [`PeerParams::obstacle_radius_max`] as a multiple of `dr_avoid`: 2.
pub const DEFAULT_OBSTACLE_RADIUS_MAX_FACTOR: f64 = 2.0;
/// Default [`PeerParams::max_peer_speed`]: 30 m/s, above what the
/// multirotors this daemon flies reach, far below a spoofed teleport.
pub const DEFAULT_MAX_PEER_SPEED: f64 = 30.0;
/// Default [`PeerParams::jump_tolerance`]: 1 m of position noise allowed on
/// top of the speed bound.
pub const DEFAULT_JUMP_TOLERANCE: f64 = 1.0;
/// Default [`PeerParams::restart_backjump`]: 5 s. UDP reordering is at most
/// a fraction of a second; a sender clock going back this far is a restart.
pub const DEFAULT_RESTART_BACKJUMP: Duration = Duration::from_secs(5);
/// How far the sender's clock difference may exceed the receiver's time
/// between two arrivals and still be believed (network jitter).
pub const SENDER_CLOCK_SLACK: Duration = Duration::from_millis(250);
/// Events kept for [`PeerTable::poll_event`]; older ones are dropped (and
/// counted in [`PeerStats::events_dropped`]) if the caller never polls.
pub const MAX_QUEUED_EVENTS: usize = 1024;

/// Parameters of the peer table. Times are durations of the receiver's
/// clock, distances metres, speeds m/s.
#[derive(Debug, Clone, PartialEq)]
pub struct PeerParams {
    /// A peer unheard for longer than this leaves the team and becomes an
    /// obstacle.
    pub peer_timeout: Duration,
    /// A peer unheard for this long is forgotten (removed).
    pub peer_forget: Duration,
    /// Growth of an obstacle's radius per second since last heard, m/s.
    pub obstacle_growth: f64,
    /// Cap of an obstacle's radius, metres.
    pub obstacle_radius_max: f64,
    /// Collision radius between two agents (SPEC 1.4), metres; an
    /// obstacle's radius starts here.
    pub dr_avoid: f64,
    /// Position jumps implying a speed above this are refused, m/s.
    pub max_peer_speed: f64,
    /// Distance allowed on top of `max_peer_speed * dt` (position noise),
    /// metres.
    pub jump_tolerance: f64,
    /// A sender clock (`time_boot_ms`) going back by at least this much is
    /// a restarted sender, accepted at once.
    pub restart_backjump: Duration,
    /// If set, only these system ids are accepted.
    pub roster: Option<BTreeSet<u8>>,
}

impl PeerParams {
    /// The defaults for a given `dr_avoid` (metres).
    pub fn new(dr_avoid: f64) -> Self {
        Self {
            peer_timeout: DEFAULT_PEER_TIMEOUT,
            peer_forget: DEFAULT_PEER_FORGET,
            obstacle_growth: DEFAULT_OBSTACLE_GROWTH,
            obstacle_radius_max: DEFAULT_OBSTACLE_RADIUS_MAX_FACTOR * dr_avoid,
            dr_avoid,
            max_peer_speed: DEFAULT_MAX_PEER_SPEED,
            jump_tolerance: DEFAULT_JUMP_TOLERANCE,
            restart_backjump: DEFAULT_RESTART_BACKJUMP,
            roster: None,
        }
    }

    /// Checks every range; [`PeerTable::new`] calls it.
    pub fn validate(&self) -> Result<(), PeerParamsError> {
        let pos = |name: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(PeerParamsError::NotPositive { name, value: v })
            }
        };
        pos("dr_avoid", self.dr_avoid)?;
        pos("max_peer_speed", self.max_peer_speed)?;
        if !(self.obstacle_growth.is_finite() && self.obstacle_growth >= 0.0) {
            return Err(PeerParamsError::Negative {
                name: "obstacle_growth",
                value: self.obstacle_growth,
            });
        }
        if !(self.jump_tolerance.is_finite() && self.jump_tolerance >= 0.0) {
            return Err(PeerParamsError::Negative {
                name: "jump_tolerance",
                value: self.jump_tolerance,
            });
        }
        if !(self.obstacle_radius_max.is_finite() && self.obstacle_radius_max >= self.dr_avoid) {
            return Err(PeerParamsError::RadiusMaxBelowAvoid {
                obstacle_radius_max: self.obstacle_radius_max,
                dr_avoid: self.dr_avoid,
            });
        }
        if self.peer_timeout.is_zero() {
            return Err(PeerParamsError::NotPositive {
                name: "peer_timeout",
                value: 0.0,
            });
        }
        if self.peer_forget <= self.peer_timeout {
            return Err(PeerParamsError::ForgetNotAfterTimeout {
                peer_timeout: self.peer_timeout,
                peer_forget: self.peer_forget,
            });
        }
        Ok(())
    }
}

/// An invalid [`PeerParams`].
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PeerParamsError {
    /// A parameter that must be finite and > 0 is not.
    #[error("{name} = {value}: must be > 0")]
    NotPositive {
        /// The parameter's name.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// A parameter that must be finite and >= 0 is not.
    #[error("{name} = {value}: must be >= 0")]
    Negative {
        /// The parameter's name.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// `obstacle_radius_max` is below `dr_avoid`.
    #[error("obstacle_radius_max = {obstacle_radius_max} m: must be >= dr_avoid = {dr_avoid} m")]
    RadiusMaxBelowAvoid {
        /// The cap, metres.
        obstacle_radius_max: f64,
        /// The collision radius, metres.
        dr_avoid: f64,
    },
    /// `peer_forget` is not longer than `peer_timeout`.
    #[error("peer_forget = {peer_forget:?}: must be longer than peer_timeout = {peer_timeout:?}")]
    ForgetNotAfterTimeout {
        /// The timeout.
        peer_timeout: Duration,
        /// The forget time.
        peer_forget: Duration,
    },
}

/// Why [`PeerTable::handle_report`] dropped a report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum RejectReason {
    /// The report is about one of the daemon's own vehicles.
    OwnVehicle,
    /// System id 0, or not in the roster.
    OffRoster,
    /// A position component is NaN or infinite.
    NonFinite,
    /// `time_boot_ms` not newer than the last accepted, and no restart.
    OutOfOrder,
    /// The position moved faster than `max_peer_speed` allows.
    TooFast,
}

/// What [`PeerTable::handle_report`] did with a report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReportOutcome {
    /// Stored: the peer is active.
    Accepted,
    /// Dropped, for this reason (counted).
    Rejected(RejectReason),
}

/// A state change the caller can log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PeerEvent {
    /// A peer heard for the first time (or again after being forgotten).
    Joined {
        /// System id.
        id: u8,
        /// Position, fleet frame, NED metres.
        pos: Vector3<f64>,
    },
    /// A peer's sender restarted (its `time_boot_ms` went back).
    Restarted {
        /// System id.
        id: u8,
        /// Position, fleet frame, NED metres.
        pos: Vector3<f64>,
    },
    /// A peer unheard for longer than `peer_timeout` left the team and is
    /// now an obstacle.
    WentSilent {
        /// System id.
        id: u8,
        /// Its last known position, fleet frame, NED metres.
        pos: Vector3<f64>,
        /// Time since it was last heard.
        silent_for: Duration,
    },
    /// An obstacle was heard again and is active.
    Returned {
        /// System id.
        id: u8,
        /// Position, fleet frame, NED metres.
        pos: Vector3<f64>,
        /// How long it had been silent.
        silent_for: Duration,
    },
    /// A peer unheard for `peer_forget` was removed.
    Forgotten {
        /// System id.
        id: u8,
        /// Time since it was last heard.
        silent_for: Duration,
    },
}

/// Counters of the peer table.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PeerStats {
    /// Reports stored (restarts included).
    pub accepted: u64,
    /// Accepted reports that were sender restarts.
    pub restarts: u64,
    /// [`RejectReason::OwnVehicle`].
    pub own_vehicle: u64,
    /// [`RejectReason::OffRoster`].
    pub off_roster: u64,
    /// [`RejectReason::NonFinite`].
    pub non_finite: u64,
    /// [`RejectReason::OutOfOrder`].
    pub out_of_order: u64,
    /// [`RejectReason::TooFast`].
    pub too_fast: u64,
    /// Events dropped because more than [`MAX_QUEUED_EVENTS`] were queued.
    pub events_dropped: u64,
}

/// A peer that stopped talking, kept so that nobody flies into it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obstacle {
    /// System id.
    pub id: u8,
    /// Last known position, fleet frame, NED metres.
    pub pos: Vector3<f64>,
    /// Radius replacing `dr_avoid` in the collision part (SPEC 1.4), metres.
    pub radius: f64,
}

/// The table at one instant, sorted by ascending id (SPEC 0: contributions
/// are summed in ascending id order).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PeerSnapshot {
    /// Peers heard within `peer_timeout`: id and position (fleet frame, NED
    /// metres). They count in the team size and act with the full field.
    pub active: Vec<(u8, Vector3<f64>)>,
    /// Peers silent for longer than `peer_timeout` but less than
    /// `peer_forget`. Collision part only, with their own radius.
    pub obstacles: Vec<Obstacle>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Liveness {
    Active,
    Silent,
}

#[derive(Debug, Clone)]
struct Peer {
    pos: Vector3<f64>,
    time_boot_ms: u32,
    last_heard: Duration,
    liveness: Liveness,
}

/// The peer table.
#[derive(Debug, Clone)]
pub struct PeerTable {
    params: PeerParams,
    own: BTreeSet<u8>,
    peers: BTreeMap<u8, Peer>,
    stats: PeerStats,
    events: VecDeque<PeerEvent>,
}

impl PeerTable {
    /// An empty table. `own` are the system ids of the vehicles this daemon
    /// flies; reports about them are ignored.
    pub fn new(params: PeerParams, own: BTreeSet<u8>) -> Result<Self, PeerParamsError> {
        params.validate()?;
        Ok(Self {
            params,
            own,
            peers: BTreeMap::new(),
            stats: PeerStats::default(),
            events: VecDeque::new(),
        })
    }

    /// The parameters.
    pub fn params(&self) -> &PeerParams {
        &self.params
    }

    /// The counters.
    pub fn stats(&self) -> PeerStats {
        self.stats
    }

    /// Replaces the set of own system ids; entries for them are removed
    /// silently (they are the daemon's own vehicles, not peers).
    pub fn set_own_vehicles(&mut self, own: BTreeSet<u8>) {
        self.peers.retain(|id, _| !own.contains(id));
        self.own = own;
    }

    /// The next queued event, oldest first.
    pub fn poll_event(&mut self) -> Option<PeerEvent> {
        self.events.pop_front()
    }

    fn push_event(&mut self, e: PeerEvent) {
        if self.events.len() >= MAX_QUEUED_EVENTS {
            self.events.pop_front();
            self.stats.events_dropped = self.stats.events_dropped.saturating_add(1);
        }
        self.events.push_back(e);
    }

    fn reject(&mut self, reason: RejectReason) -> ReportOutcome {
        let c = match reason {
            RejectReason::OwnVehicle => &mut self.stats.own_vehicle,
            RejectReason::OffRoster => &mut self.stats.off_roster,
            RejectReason::NonFinite => &mut self.stats.non_finite,
            RejectReason::OutOfOrder => &mut self.stats.out_of_order,
            RejectReason::TooFast => &mut self.stats.too_fast,
        };
        *c = c.saturating_add(1);
        ReportOutcome::Rejected(reason)
    }

    /// A decoded wire report (see [`PeerTable::handle_report`]).
    pub fn handle_wire(&mut self, now: Duration, report: &PeerReport) -> ReportOutcome {
        self.handle_report(now, report.sysid, report.time_boot_ms, report.pos)
    }

    /// One report of peer `sysid` arriving at `now` (receiver's clock):
    /// sender clock `time_boot_ms` (ms), position `pos` (fleet frame, NED
    /// metres).
    pub fn handle_report(
        &mut self,
        now: Duration,
        sysid: u8,
        time_boot_ms: u32,
        pos: Vector3<f64>,
    ) -> ReportOutcome {
        if self.own.contains(&sysid) {
            return self.reject(RejectReason::OwnVehicle);
        }
        let on_roster = sysid != 0
            && self
                .params
                .roster
                .as_ref()
                .is_none_or(|r| r.contains(&sysid));
        if !on_roster {
            return self.reject(RejectReason::OffRoster);
        }
        if !(pos.x.is_finite() && pos.y.is_finite() && pos.z.is_finite()) {
            return self.reject(RejectReason::NonFinite);
        }
        let Some(peer) = self.peers.get(&sysid) else {
            self.peers.insert(
                sysid,
                Peer {
                    pos,
                    time_boot_ms,
                    last_heard: now,
                    liveness: Liveness::Active,
                },
            );
            self.stats.accepted = self.stats.accepted.saturating_add(1);
            self.push_event(PeerEvent::Joined { id: sysid, pos });
            return ReportOutcome::Accepted;
        };
        let age = now.saturating_sub(peer.last_heard);
        let (dt, restart) = if time_boot_ms > peer.time_boot_ms {
            let sender_dt = Duration::from_millis(u64::from(time_boot_ms - peer.time_boot_ms));
            (sender_dt.min(age.saturating_add(SENDER_CLOCK_SLACK)), false)
        } else {
            let back = Duration::from_millis(u64::from(peer.time_boot_ms - time_boot_ms));
            if age > self.params.peer_timeout || back >= self.params.restart_backjump {
                (age, true)
            } else {
                return self.reject(RejectReason::OutOfOrder);
            }
        };
        let allowed = self.params.max_peer_speed * dt.as_secs_f64() + self.params.jump_tolerance;
        let moved = (pos - peer.pos).norm();
        // A NaN distance is refused too, though the finite checks above
        // make one impossible.
        if moved.is_nan() || moved > allowed {
            return self.reject(RejectReason::TooFast);
        }
        let was_silent = peer.liveness == Liveness::Silent;
        self.peers.insert(
            sysid,
            Peer {
                pos,
                time_boot_ms,
                last_heard: now,
                liveness: Liveness::Active,
            },
        );
        self.stats.accepted = self.stats.accepted.saturating_add(1);
        if restart {
            self.stats.restarts = self.stats.restarts.saturating_add(1);
            self.push_event(PeerEvent::Restarted { id: sysid, pos });
        }
        if was_silent {
            self.push_event(PeerEvent::Returned {
                id: sysid,
                pos,
                silent_for: age,
            });
        }
        ReportOutcome::Accepted
    }

    /// The table at `now` (receiver's clock): active peers and obstacles,
    /// ascending id. Peers that went silent or are forgotten since the last
    /// call produce their events here; forgotten ones are removed.
    pub fn snapshot(&mut self, now: Duration) -> PeerSnapshot {
        let mut snap = PeerSnapshot::default();
        let mut events = Vec::new();
        let p = &self.params;
        self.peers.retain(|&id, peer| {
            let age = now.saturating_sub(peer.last_heard);
            if age >= p.peer_forget {
                events.push(PeerEvent::Forgotten {
                    id,
                    silent_for: age,
                });
                return false;
            }
            if age <= p.peer_timeout {
                snap.active.push((id, peer.pos));
            } else {
                if peer.liveness == Liveness::Active {
                    peer.liveness = Liveness::Silent;
                    events.push(PeerEvent::WentSilent {
                        id,
                        pos: peer.pos,
                        silent_for: age,
                    });
                }
                let radius =
                    (p.dr_avoid + p.obstacle_growth * age.as_secs_f64()).min(p.obstacle_radius_max);
                snap.obstacles.push(Obstacle {
                    id,
                    pos: peer.pos,
                    radius,
                });
            }
            true
        });
        for e in events {
            self.push_event(e);
        }
        snap
    }

    /// Number of peers in the table (active and obstacles).
    pub fn len(&self) -> usize {
        self.peers.len()
    }

    /// True when the table holds no peer.
    pub fn is_empty(&self) -> bool {
        self.peers.is_empty()
    }
}
