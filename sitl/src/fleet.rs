//! The UDP fleet: one tokio task and one UDP socket per [`SimVehicle`], on
//! PX4 SITL's port layout, with loss, latency, kills and reboots.
//!
//! Ports (SPEC section 4): vehicle `i` (0-based, system id `i + 1`) listens
//! on `listen_base + i` and sends to `send_base + i`.
//!
//! - PX4 personality: always sends to the fixed remote `bind:send_base + i`
//!   (`127.0.0.1` when bound to an unspecified address), whether anyone
//!   listens or not, as PX4 does.
//! - ArduPilot personality: answers whoever last sent it a valid frame and
//!   sends nothing before the first contact (nor after a reboot until
//!   contacted again).
//!
//! Ranges that overlap (`|listen_base - send_base| < N`) are refused with a
//! message naming bases that work. `listen_base = 0` binds every vehicle to
//! an ephemeral port instead (for tests; read them from
//! [`FleetHandle::local_addrs`]); then no overlap check applies.
//!
//! This is the only module (with [`crate::cli`]) that reads the OS clock:
//! the fleet's clock is a [`tokio::time::Instant`] taken at spawn, and each
//! vehicle sees the [`Duration`] since then as `now`.

use std::collections::VecDeque;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use mavlink::dialects::common::MavMessage;
use mavlink::MavHeader;
use tokio::net::UdpSocket;
use tokio::sync::{mpsc, oneshot, watch};
use tokio::task::JoinHandle;
use tokio::time::Instant;

use crate::codec::{self, DecodeStats};
use crate::error::SitlError;
use crate::geo::GeoPoint;
use crate::kinematics::Kinematics;
use crate::rng::SplitMix64;
use crate::vehicle::{Mode, Noise, Personality, SimVehicle, Telemetry, VehicleConfig};

/// `MAV_RESULT_UNSUPPORTED`.
const UNSUPPORTED: u8 = 3;

/// Most vehicles one MAVLink network can hold besides a GCS.
pub const MAX_VEHICLES: usize = 254;
/// PX4 SITL's first vehicle listens here.
pub const DEFAULT_LISTEN_BASE: u16 = 14580;
/// PX4 SITL's first vehicle sends here.
pub const DEFAULT_SEND_BASE: u16 = 14540;

/// A fault that happens to one vehicle at a time after the fleet starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// Power loss: silent from then on (until a reboot).
    Kill,
    /// Reboot: silent for the vehicle's reboot downtime, then boots again.
    Reboot,
}

/// Everything a fleet is made of.
#[derive(Debug, Clone, PartialEq)]
pub struct FleetConfig {
    /// Number of vehicles, 1..=254 (system ids 1..=N).
    pub vehicles: usize,
    /// Personality of every vehicle.
    pub personality: Personality,
    /// Vehicle i listens on `listen_base + i` (0 = ephemeral ports).
    pub listen_base: u16,
    /// Vehicle i sends to `send_base + i`.
    pub send_base: u16,
    /// Address the sockets bind to (and where PX4 vehicles send).
    pub bind: IpAddr,
    /// Percentage of incoming datagrams dropped, 0..=100.
    pub loss_in_pct: f64,
    /// Percentage of outgoing datagrams dropped, 0..=100.
    pub loss_out_pct: f64,
    /// Delay added to every datagram in each direction.
    pub latency: Duration,
    /// (system id, time since start) at which a vehicle is killed.
    pub kills: Vec<(u8, Duration)>,
    /// (system id, time since start) at which a vehicle reboots.
    pub reboots: Vec<(u8, Duration)>,
    /// The fleet's reference point; each vehicle's estimator origin is this
    /// plus its spawn offset.
    pub reference: GeoPoint,
    /// Spawn line: vehicle i stands `i * spacing_m` metres east of the
    /// reference.
    pub spacing_m: f64,
    /// Kinematics of every vehicle.
    pub kinematics: Kinematics,
    /// Position noise (the seed is mixed with each system id).
    pub noise: Noise,
    /// Default telemetry rates.
    pub telemetry: Telemetry,
    /// Seed of the loss generators.
    pub seed: u64,
    /// Parameter overrides applied to every vehicle.
    pub param_overrides: Vec<(String, f64)>,
}

impl Default for FleetConfig {
    fn default() -> Self {
        Self {
            vehicles: 1,
            personality: Personality::Px4,
            listen_base: DEFAULT_LISTEN_BASE,
            send_base: DEFAULT_SEND_BASE,
            bind: IpAddr::V4(Ipv4Addr::LOCALHOST),
            loss_in_pct: 0.0,
            loss_out_pct: 0.0,
            latency: Duration::ZERO,
            kills: Vec::new(),
            reboots: Vec::new(),
            // PX4 SITL's default home (Zurich).
            reference: GeoPoint {
                lat_deg: 47.397_742,
                lon_deg: 8.545_594,
                alt_m: 488.0,
            },
            spacing_m: 5.0,
            kinematics: Kinematics::default(),
            noise: Noise::default(),
            telemetry: Telemetry::default(),
            seed: 1,
            param_overrides: Vec::new(),
        }
    }
}

impl FleetConfig {
    /// Check the configuration; the error says what would work.
    pub fn validate(&self) -> Result<(), SitlError> {
        let n = self.vehicles;
        if n == 0 || n > MAX_VEHICLES {
            return Err(SitlError::Config(format!(
                "--vehicles {n}: must be 1..={MAX_VEHICLES} (MAVLink system ids 1..255, one left for a GCS)"
            )));
        }
        for (what, base) in [
            ("--send-base", self.send_base),
            ("--listen-base", self.listen_base),
        ] {
            if base == 0 && what == "--listen-base" {
                continue;
            }
            if base == 0 || usize::from(base) + n - 1 > usize::from(u16::MAX) {
                return Err(SitlError::Config(format!(
                    "{what} {base}: the range {base}..{} must lie within 1..=65535",
                    usize::from(base) + n - 1
                )));
            }
        }
        if self.listen_base != 0 {
            let gap =
                (i64::from(self.listen_base) - i64::from(self.send_base)).unsigned_abs() as usize;
            if gap < n {
                return Err(SitlError::Config(format!(
                    "port ranges overlap: {n} vehicles listen on {}..{} and send to {}..{} \
                     (|listen_base - send_base| = {gap} < {n}); use bases at least {n} apart, \
                     e.g. {}",
                    self.listen_base,
                    usize::from(self.listen_base) + n - 1,
                    self.send_base,
                    usize::from(self.send_base) + n - 1,
                    suggest_bases(self.send_base, n)
                )));
            }
        }
        for (what, p) in [
            ("--loss-in", self.loss_in_pct),
            ("--loss-out", self.loss_out_pct),
        ] {
            if !(0.0..=100.0).contains(&p) {
                return Err(SitlError::Config(format!(
                    "{what} {p}: must be a percentage 0..=100"
                )));
            }
        }
        for (what, list) in [("--kill", &self.kills), ("--reboot", &self.reboots)] {
            for (id, _) in list {
                if *id == 0 || usize::from(*id) > n {
                    return Err(SitlError::Config(format!(
                        "{what} {id}@..: no such vehicle (system ids are 1..={n})"
                    )));
                }
            }
        }
        if !(self.spacing_m.is_finite()) {
            return Err(SitlError::Config("spacing must be finite".into()));
        }
        Ok(())
    }

    /// The configuration of vehicle `index` (0-based).
    pub fn vehicle_config(&self, index: usize) -> VehicleConfig {
        let mut c = VehicleConfig::new(
            self.personality,
            (index + 1) as u8,
            self.reference,
            (0.0, index as f64 * self.spacing_m),
        );
        c.kinematics = self.kinematics;
        c.noise = self.noise;
        c.telemetry = self.telemetry;
        c.param_overrides = self.param_overrides.clone();
        c
    }

    /// Where vehicle `index` listens (port 0 when ephemeral).
    pub fn listen_addr(&self, index: usize) -> SocketAddr {
        let port = if self.listen_base == 0 {
            0
        } else {
            self.listen_base + index as u16
        };
        SocketAddr::new(self.bind, port)
    }

    /// The fixed remote a PX4 vehicle `index` sends to.
    pub fn send_addr(&self, index: usize) -> SocketAddr {
        let ip = if self.bind.is_unspecified() {
            match self.bind {
                IpAddr::V4(_) => IpAddr::V4(Ipv4Addr::LOCALHOST),
                IpAddr::V6(_) => IpAddr::V6(std::net::Ipv6Addr::LOCALHOST),
            }
        } else {
            self.bind
        };
        SocketAddr::new(ip, self.send_base.wrapping_add(index as u16))
    }
}

/// Bases for `n` vehicles that keep `send_base` and do not overlap.
fn suggest_bases(send_base: u16, n: usize) -> String {
    let up = usize::from(send_base) + n;
    if up + n - 1 <= usize::from(u16::MAX) {
        format!("--send-base {send_base} --listen-base {up}")
    } else {
        format!(
            "--send-base {send_base} --listen-base {}",
            usize::from(send_base).saturating_sub(n).max(1)
        )
    }
}

/// What happened on one vehicle's link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct VehicleStats {
    /// System id.
    pub system_id: u8,
    /// Datagrams received.
    pub datagrams_in: u64,
    /// Datagrams sent.
    pub datagrams_out: u64,
    /// Incoming datagrams dropped by simulated loss.
    pub lost_in: u64,
    /// Outgoing datagrams dropped by simulated loss.
    pub lost_out: u64,
    /// Outgoing messages with nobody to send to (ArduPilot before contact).
    pub no_remote: u64,
    /// Frame decoding counts.
    pub decode: DecodeStats,
    /// Socket receive errors (e.g. ICMP port unreachable), counted, ignored.
    pub recv_errors: u64,
    /// Socket send errors, counted, ignored.
    pub send_errors: u64,
}

/// The counts of a whole fleet run.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FleetStats {
    /// One entry per vehicle, by index.
    pub vehicles: Vec<VehicleStats>,
}

impl FleetStats {
    /// Sum over all vehicles (system_id 0).
    pub fn total(&self) -> VehicleStats {
        let mut t = VehicleStats::default();
        for v in &self.vehicles {
            t.datagrams_in += v.datagrams_in;
            t.datagrams_out += v.datagrams_out;
            t.lost_in += v.lost_in;
            t.lost_out += v.lost_out;
            t.no_remote += v.no_remote;
            t.decode.add(&v.decode);
            t.recv_errors += v.recv_errors;
            t.send_errors += v.send_errors;
        }
        t
    }
}

/// A vehicle's state as a test sees it through [`FleetHandle::snapshot`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleSnapshot {
    /// System id.
    pub system_id: u8,
    /// True position, local NED metres.
    pub local_position: [f64; 3],
    /// True velocity, local NED m/s.
    pub velocity: [f64; 3],
    /// Flight mode.
    pub mode: Mode,
    /// Armed.
    pub armed: bool,
    /// On the ground.
    pub landed: bool,
    /// Not killed and not rebooting.
    pub alive: bool,
    /// Estimator origin.
    pub origin: GeoPoint,
}

/// Link faults shared by all vehicles, changeable at run time.
#[derive(Debug)]
struct LinkFaults {
    loss_in_bits: AtomicU64,
    loss_out_bits: AtomicU64,
    latency_us: AtomicU64,
}

impl LinkFaults {
    fn loss_in(&self) -> f64 {
        f64::from_bits(self.loss_in_bits.load(Ordering::Relaxed))
    }
    fn loss_out(&self) -> f64 {
        f64::from_bits(self.loss_out_bits.load(Ordering::Relaxed))
    }
    fn latency(&self) -> Duration {
        Duration::from_micros(self.latency_us.load(Ordering::Relaxed))
    }
}

enum Ctl {
    Fault(Fault),
    Snapshot(oneshot::Sender<VehicleSnapshot>),
    Stats(oneshot::Sender<VehicleStats>),
}

/// Starts fleets.
#[derive(Debug)]
pub struct Fleet;

impl Fleet {
    /// Validate `cfg`, bind every vehicle's socket and start the vehicles.
    /// Must be called inside a tokio runtime. The fleet clock starts now.
    pub async fn spawn(cfg: FleetConfig) -> Result<FleetHandle, SitlError> {
        cfg.validate()?;
        let mut sockets = Vec::with_capacity(cfg.vehicles);
        for i in 0..cfg.vehicles {
            let addr = cfg.listen_addr(i);
            let sock = UdpSocket::bind(addr)
                .await
                .map_err(|source| SitlError::Bind {
                    system_id: (i + 1) as u8,
                    addr,
                    source,
                })?;
            sockets.push(sock);
        }
        let local_addrs = sockets
            .iter()
            .zip(0..)
            .map(|(s, i)| s.local_addr().unwrap_or_else(|_| cfg.listen_addr(i)))
            .collect();
        let faults = Arc::new(LinkFaults {
            loss_in_bits: AtomicU64::new(cfg.loss_in_pct.to_bits()),
            loss_out_bits: AtomicU64::new(cfg.loss_out_pct.to_bits()),
            latency_us: AtomicU64::new(cfg.latency.as_micros().min(u128::from(u64::MAX)) as u64),
        });
        let (shutdown_tx, shutdown_rx) = watch::channel(false);
        let start = Instant::now();
        let mut ctl = Vec::with_capacity(cfg.vehicles);
        let mut tasks = Vec::with_capacity(cfg.vehicles);
        for (i, sock) in sockets.into_iter().enumerate() {
            let sysid = (i + 1) as u8;
            let mut scheduled: Vec<(Duration, Fault)> = cfg
                .kills
                .iter()
                .filter(|(id, _)| *id == sysid)
                .map(|(_, t)| (*t, Fault::Kill))
                .chain(
                    cfg.reboots
                        .iter()
                        .filter(|(id, _)| *id == sysid)
                        .map(|(_, t)| (*t, Fault::Reboot)),
                )
                .collect();
            scheduled.sort_by_key(|(t, _)| *t);
            let (tx, rx) = mpsc::unbounded_channel();
            ctl.push(tx);
            let link = Link {
                vehicle: SimVehicle::new(cfg.vehicle_config(i)),
                sock,
                personality: cfg.personality,
                remote: match cfg.personality {
                    Personality::Px4 => Some(cfg.send_addr(i)),
                    Personality::ArduPilot => None,
                },
                faults: faults.clone(),
                start,
                scheduled: scheduled.into(),
                rng: SplitMix64::new(cfg.seed ^ (u64::from(sysid) << 32)),
                inbox: VecDeque::new(),
                outbox: VecDeque::new(),
                stats: VehicleStats {
                    system_id: sysid,
                    ..VehicleStats::default()
                },
            };
            tasks.push(tokio::spawn(link.run(rx, shutdown_rx.clone())));
        }
        Ok(FleetHandle {
            local_addrs,
            ctl,
            faults,
            tasks,
            shutdown: shutdown_tx,
            start,
        })
    }
}

/// A running fleet: addresses, run-time faults, and shutdown.
#[derive(Debug)]
pub struct FleetHandle {
    local_addrs: Vec<SocketAddr>,
    ctl: Vec<mpsc::UnboundedSender<Ctl>>,
    faults: Arc<LinkFaults>,
    tasks: Vec<JoinHandle<VehicleStats>>,
    shutdown: watch::Sender<bool>,
    start: Instant,
}

impl std::fmt::Debug for Ctl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Ctl::Fault(x) => write!(f, "Fault({x:?})"),
            Ctl::Snapshot(_) => write!(f, "Snapshot"),
            Ctl::Stats(_) => write!(f, "Stats"),
        }
    }
}

impl FleetHandle {
    /// The address each vehicle's socket is bound to, by index.
    pub fn local_addrs(&self) -> &[SocketAddr] {
        &self.local_addrs
    }

    /// Time on the fleet clock (the vehicles' `now`).
    pub fn elapsed(&self) -> Duration {
        self.start.elapsed()
    }

    fn send(&self, system_id: u8, c: Ctl) -> bool {
        let Some(i) = usize::from(system_id).checked_sub(1) else {
            return false;
        };
        self.ctl
            .get(i)
            .map(|tx| tx.send(c).is_ok())
            .unwrap_or(false)
    }

    /// Kill vehicle `system_id` now. False if there is no such vehicle.
    pub fn kill(&self, system_id: u8) -> bool {
        self.send(system_id, Ctl::Fault(Fault::Kill))
    }

    /// Reboot vehicle `system_id` now. False if there is no such vehicle.
    pub fn reboot(&self, system_id: u8) -> bool {
        self.send(system_id, Ctl::Fault(Fault::Reboot))
    }

    /// Change the simulated loss (percent, clamped to 0..=100).
    pub fn set_loss(&self, in_pct: f64, out_pct: f64) {
        let c = |p: f64| {
            if p.is_finite() {
                p.clamp(0.0, 100.0)
            } else {
                0.0
            }
        };
        self.faults
            .loss_in_bits
            .store(c(in_pct).to_bits(), Ordering::Relaxed);
        self.faults
            .loss_out_bits
            .store(c(out_pct).to_bits(), Ordering::Relaxed);
    }

    /// Change the added latency (each direction).
    pub fn set_latency(&self, latency: Duration) {
        self.faults.latency_us.store(
            latency.as_micros().min(u128::from(u64::MAX)) as u64,
            Ordering::Relaxed,
        );
    }

    /// The state of vehicle `system_id`, or None if there is no such vehicle.
    pub async fn snapshot(&self, system_id: u8) -> Option<VehicleSnapshot> {
        let (tx, rx) = oneshot::channel();
        if !self.send(system_id, Ctl::Snapshot(tx)) {
            return None;
        }
        rx.await.ok()
    }

    /// The link counts of vehicle `system_id` so far.
    pub async fn vehicle_stats(&self, system_id: u8) -> Option<VehicleStats> {
        let (tx, rx) = oneshot::channel();
        if !self.send(system_id, Ctl::Stats(tx)) {
            return None;
        }
        rx.await.ok()
    }

    /// Stop every vehicle and return the counts.
    pub async fn shutdown(self) -> FleetStats {
        let _ = self.shutdown.send(true);
        let mut stats = FleetStats::default();
        for t in self.tasks {
            if let Ok(s) = t.await {
                stats.vehicles.push(s);
            }
        }
        stats
    }
}

/// Run a fleet until `shutdown` completes, then return its counts.
pub async fn run_fleet(
    cfg: FleetConfig,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<FleetStats, SitlError> {
    let handle = Fleet::spawn(cfg).await?;
    shutdown.await;
    Ok(handle.shutdown().await)
}

/// One vehicle with its socket and link faults.
struct Link {
    vehicle: SimVehicle,
    sock: UdpSocket,
    personality: Personality,
    remote: Option<SocketAddr>,
    faults: Arc<LinkFaults>,
    start: Instant,
    scheduled: VecDeque<(Duration, Fault)>,
    rng: SplitMix64,
    /// Delayed incoming messages: (deliver at, header, message).
    inbox: VecDeque<(Duration, MavHeader, MavMessage)>,
    /// Delayed outgoing datagrams: (send at, bytes, to).
    outbox: VecDeque<(Duration, Vec<u8>, SocketAddr)>,
    stats: VehicleStats,
}

impl Link {
    async fn run(
        mut self,
        mut ctl: mpsc::UnboundedReceiver<Ctl>,
        mut shutdown: watch::Receiver<bool>,
    ) -> VehicleStats {
        let mut buf = vec![0u8; 4096];
        // Receive errors with nothing else in between; a socket that only
        // errors is backed off from, so that it cannot spin the loop (one
        // ICMP error per datagram sent to nobody resets at the next timer).
        let mut errors_in_a_row = 0u32;
        loop {
            if errors_in_a_row >= 10 {
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
            let now = self.start.elapsed();
            self.service(now).await;
            let wake = self.next_wake();
            let wake_at = self
                .start
                .checked_add(wake)
                .unwrap_or_else(|| self.start + Duration::from_secs(86_400 * 365));
            tokio::select! {
                r = self.sock.recv_from(&mut buf) => match r {
                    Ok((n, from)) => {
                        errors_in_a_row = 0;
                        let now = self.start.elapsed();
                        self.on_datagram(now, buf.get(..n).unwrap_or(&[]), from);
                    }
                    Err(_) => {
                        // E.g. ICMP port unreachable after sending to nobody.
                        self.stats.recv_errors += 1;
                        errors_in_a_row = errors_in_a_row.saturating_add(1);
                    }
                },
                _ = tokio::time::sleep_until(wake_at) => errors_in_a_row = 0,
                c = ctl.recv() => match c {
                    Some(Ctl::Fault(f)) => {
                        let now = self.start.elapsed();
                        self.apply_fault(now, f);
                    }
                    Some(Ctl::Snapshot(tx)) => {
                        let v = &self.vehicle;
                        let _ = tx.send(VehicleSnapshot {
                            system_id: v.system_id(),
                            local_position: v.local_position(),
                            velocity: v.velocity(),
                            mode: v.mode(),
                            armed: v.armed(),
                            landed: v.landed(),
                            alive: v.alive(),
                            origin: v.origin(),
                        });
                    }
                    Some(Ctl::Stats(tx)) => {
                        let _ = tx.send(self.stats);
                    }
                    None => break,
                },
                _ = shutdown.changed() => break,
            }
        }
        self.stats
    }

    fn next_wake(&self) -> Duration {
        let mut w = self.vehicle.next_deadline();
        if let Some((t, _)) = self.scheduled.front() {
            w = w.min(*t);
        }
        if let Some((t, _, _)) = self.inbox.front() {
            w = w.min(*t);
        }
        if let Some((t, _, _)) = self.outbox.front() {
            w = w.min(*t);
        }
        w
    }

    fn apply_fault(&mut self, now: Duration, f: Fault) {
        tracing::info!(system_id = self.vehicle.system_id(), fault = ?f, at = ?now, "sitl fault");
        match f {
            Fault::Kill => {
                self.vehicle.kill();
                self.outbox.clear();
                self.inbox.clear();
            }
            Fault::Reboot => {
                self.vehicle.reboot(now);
                self.outbox.clear();
                self.inbox.clear();
                if self.personality == Personality::ArduPilot {
                    // A rebooted ArduPilot has forgotten its peer.
                    self.remote = None;
                }
            }
        }
    }

    fn on_datagram(&mut self, now: Duration, bytes: &[u8], from: SocketAddr) {
        self.stats.datagrams_in += 1;
        if self.rng.chance_pct(self.faults.loss_in()) {
            self.stats.lost_in += 1;
            return;
        }
        if !self.vehicle.alive() {
            return;
        }
        let latency = self.faults.latency();
        let mut got = Vec::new();
        let mut unknown = Vec::new();
        let st = codec::decode_datagram_with(bytes, |h, m| got.push((h, m)), |u| unknown.push(u));
        self.stats.decode.add(&st);
        if st.rejected() > 0 {
            self.vehicle.note_bad_frames(st.rejected());
        }
        if !got.is_empty() && self.personality == Personality::ArduPilot {
            self.remote = Some(from);
        }
        if !unknown.is_empty() && self.personality == Personality::ArduPilot {
            self.remote = Some(from);
        }
        for u in unknown {
            // Commands outside the dialect: answered UNSUPPORTED, raw.
            if let (Some(h), Some(to)) = (self.vehicle.handle_unknown_command(now, &u), self.remote)
            {
                if self.rng.chance_pct(self.faults.loss_out()) {
                    self.stats.lost_out += 1;
                    continue;
                }
                let mut b = Vec::with_capacity(16);
                codec::encode_raw_command_ack(&mut b, h, u.command, UNSUPPORTED);
                let at = (now + latency).max(self.outbox.back().map(|e| e.0).unwrap_or_default());
                self.outbox.push_back((at, b, to));
            }
        }
        for (h, m) in got {
            if latency.is_zero() && self.inbox.is_empty() {
                self.vehicle.handle_message(now, &h, &m);
            } else {
                // FIFO even if the latency changes: never before the last.
                let at = (now + latency).max(self.inbox.back().map(|e| e.0).unwrap_or_default());
                self.inbox.push_back((at, h, m));
            }
        }
    }

    async fn service(&mut self, now: Duration) {
        while let Some((t, f)) = self.scheduled.front().copied() {
            if t > now {
                break;
            }
            self.scheduled.pop_front();
            self.apply_fault(t, f);
        }
        while let Some((t, _, _)) = self.inbox.front() {
            if *t > now {
                break;
            }
            if let Some((t, h, m)) = self.inbox.pop_front() {
                self.vehicle.handle_message(t, &h, &m);
            }
        }
        self.vehicle.handle_tick(now);
        let latency = self.faults.latency();
        while let Some((h, m)) = self.vehicle.poll_transmit() {
            let Some(to) = self.remote else {
                self.stats.no_remote += 1;
                continue;
            };
            if self.rng.chance_pct(self.faults.loss_out()) {
                self.stats.lost_out += 1;
                continue;
            }
            let mut bytes = Vec::with_capacity(64);
            codec::encode_v2(&mut bytes, h, &m);
            if latency.is_zero() && self.outbox.is_empty() {
                self.send_now(&bytes, to).await;
            } else {
                let at = (now + latency).max(self.outbox.back().map(|e| e.0).unwrap_or_default());
                self.outbox.push_back((at, bytes, to));
            }
        }
        while let Some((t, _, _)) = self.outbox.front() {
            if *t > now {
                break;
            }
            if let Some((_, bytes, to)) = self.outbox.pop_front() {
                self.send_now(&bytes, to).await;
            }
        }
    }

    async fn send_now(&mut self, bytes: &[u8], to: SocketAddr) {
        match self.sock.send_to(bytes, to).await {
            Ok(_) => self.stats.datagrams_out += 1,
            Err(_) => self.stats.send_errors += 1,
        }
    }
}
