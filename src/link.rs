//! The tokio driver: UDP sockets to the autopilots and the peers, the
//! control socket, the fixed-rate timer and shutdown. It only moves bytes
//! and reads the clock; every decision is made in [`crate::daemon`] and
//! [`crate::vehicle`].
//!
//! Incoming datagrams are decoded here (MAVLink 1 and 2); bytes that do not
//! make a valid frame are counted and dropped, and a read error never ends a
//! receive loop.

use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use mavlink::dialects::common::MavMessage;
use mavlink::{MavHeader, MavlinkReader};
use tokio::net::UdpSocket;
use tokio::sync::{mpsc, oneshot};
use tracing::{debug, info, warn};

use crate::config::{Config, Connection, Flight};
use crate::daemon::{CoreConfig, Daemon};
use crate::frame::{FrameSource, GeoPoint};
use crate::peers::PeerParams;
use crate::peerwire::{self, PeerPolicy, Signer};
use crate::vehicle::{Engage, Operator, Vehicle, VehicleConfig, VehicleSafety};

/// A tick that starts more than this fraction of the period after it was
/// due counts as late (5 ms at 20 Hz).
pub const LATE_TICK_FRACTION: f64 = 0.1;

/// What can stop the daemon before it flies.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The configuration has no `[daemon]`/`[[vehicle]]` part.
    #[error("{0}: has no [[vehicle]] to fly (add [daemon] and [[vehicle]] blocks)")]
    NotAFlight(String),
    /// A socket could not be bound.
    #[error("cannot bind {what} on {addr}: {source}")]
    Bind {
        /// Which socket.
        what: String,
        /// The address.
        addr: String,
        /// The error.
        source: std::io::Error,
    },
    /// The peer signing key could not be loaded.
    #[error("peer signing key: {0}")]
    Key(#[from] peerwire::KeyError),
    /// A parameter is out of range.
    #[error("{0}")]
    Params(String),
    /// A log file could not be created.
    #[error("{}: {source}", path.display())]
    Log {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
}

/// Options of `formationd run`.
#[derive(Debug, Clone, Copy, Default)]
pub struct RunOptions {
    /// Compute and log setpoints, send none, change no mode.
    pub dry_run: bool,
}

/// What a run measured (for the demo's report and the benchmarks).
#[derive(Debug, Clone, Default)]
pub struct RunReport {
    /// When the formation first formed, seconds since start.
    pub formed_at: Option<f64>,
    /// Whether it was formed at the end.
    pub formed_at_end: bool,
    /// Vehicles (own) in the band at the end.
    pub in_band: usize,
    /// Own vehicles.
    pub vehicles: usize,
    /// Smallest pair distance while all were engaged, metres.
    pub min_pair: Option<f64>,
    /// Pair-ticks closer than dr_avoid.
    pub close_pairs: u64,
    /// Setpoints sent per vehicle per second.
    pub setpoint_rate: f64,
    /// Control ticks run.
    pub ticks: u64,
    /// Ticks that started late (more than [`LATE_TICK_FRACTION`] of the period).
    pub late_ticks: u64,
    /// Tick lateness, milliseconds, p50 and p99.
    pub lateness_ms: (f64, f64),
    /// Time spent in one tick (field, state machines, sends), ms, p50 and p99.
    pub tick_ms: (f64, f64),
    /// LOCAL_POSITION_NED arrival to the setpoint that used it leaving, ms, p50 and p99.
    pub pos_to_setpoint_ms: (f64, f64),
    /// Datagrams with no valid MAVLink frame, or undecodable frames.
    pub bad_frames: u64,
    /// Seconds run.
    pub seconds: f64,
}

/// A request from the control socket.
struct CtlRequest {
    line: String,
    reply: oneshot::Sender<String>,
}

enum Inbound {
    Vehicle {
        idx: usize,
        from: Option<SocketAddr>,
        bytes: Vec<u8>,
        at: Instant,
    },
    Peer {
        bytes: Vec<u8>,
    },
}

/// How frames leave for one autopilot.
enum Tx {
    /// A UDP socket; the remote is learnt from the first datagram on udpin.
    Udp {
        socket: Arc<UdpSocket>,
        remote: Option<SocketAddr>,
        learn: bool,
    },
    /// A byte stream (TCP, serial) served by its own task.
    Stream(mpsc::Sender<Vec<u8>>),
}

struct Link {
    tx: Tx,
    seq: u8,
    tlog: Option<crate::tlog::TlogWriter>,
    /// MAVLink 2 signing of this autopilot link, when keyed.
    signing: Option<mavlink::SigningData>,
}

fn unix_micros() -> u64 {
    unix_now().as_micros() as u64
}

/// Append the fleet-frame rows of this tick to the CSV log.
pub fn log_tick(
    w: &mut crate::log::LogWriter,
    step: u64,
    now: Duration,
    now_unix: Duration,
    daemon: &Daemon,
    formation: &crate::config::Formation,
) -> std::io::Result<()> {
    let (c, _) = daemon.centre(now, now_unix);
    let f = formation;
    let team = daemon
        .vehicles()
        .iter()
        .filter(|v| v.fleet_position(now).is_some())
        .count()
        + daemon.peers().len();
    let (spacing, _) = f.spacing_for(team.max(1));
    for v in daemon.vehicles() {
        if let Some(p) = v.fleet_position(now) {
            let vel = v.last_setpoint().unwrap_or_default();
            let row = crate::log::LogRow {
                step,
                t: now.as_secs_f64(),
                id: v.sysid() as u32,
                pos: [p.x, p.y, p.z],
                vel: [vel.x, vel.y, vel.z],
                centre: [c.x, c.y, c.z],
                r: f.shape.weighted_distance(&(p - c)),
                r_spacing: spacing,
                r_star: f.shape.r_star,
                r_in: f.shape.r_in(),
                r_out: f.shape.r_out(),
                gamma: f.shape.gamma,
                lambda: f.shape.lambda,
                dr_avoid: f.dr_avoid,
            };
            w.write_row(&row)?;
        }
    }
    Ok(())
}

fn unix_now() -> Duration {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap_or_default()
}

/// Decode every MAVLink frame of one datagram; returns how many bytes runs
/// or frames were bad (0 for a clean datagram).
pub fn decode_datagram(bytes: &[u8], mut sink: impl FnMut(MavHeader, MavMessage)) -> u64 {
    decode_datagram_raw(bytes, |h, m, _| sink(h, m))
}

/// [`decode_datagram`], also giving each frame's raw bytes (for the tlog).
pub fn decode_datagram_raw(bytes: &[u8], sink: impl FnMut(MavHeader, MavMessage, &[u8])) -> u64 {
    decode_datagram_signed(bytes, None, sink)
}

/// [`decode_datagram_raw`] on a signed link: with `signing`, frames that are
/// unsigned or badly signed are dropped (and counted as bad).
pub fn decode_datagram_signed(
    bytes: &[u8],
    signing: Option<&mavlink::SigningData>,
    mut sink: impl FnMut(MavHeader, MavMessage, &[u8]),
) -> u64 {
    use mavlink::{MAVLinkMessageRaw, Message as _};
    let mut reader = MavlinkReader::new(bytes);
    let mut good = 0u64;
    let mut bad = 0u64;
    // A datagram holds at most a few dozen frames; the bound keeps a
    // hostile one from costing more.
    for _ in 0..256 {
        let next = match signing {
            Some(sd) => reader.read_any_raw_message_signed::<MavMessage>(Some(sd)),
            None => reader.read_any_raw_message::<MavMessage>(),
        };
        match next {
            Ok(raw) => {
                let header = MavHeader {
                    system_id: raw.system_id(),
                    component_id: raw.component_id(),
                    sequence: raw.sequence(),
                };
                match MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) {
                    Ok(m) => {
                        good += 1;
                        let frame = match &raw {
                            MAVLinkMessageRaw::V1(r) => r.raw_bytes(),
                            MAVLinkMessageRaw::V2(r) => r.raw_bytes(),
                        };
                        sink(header, m, frame);
                    }
                    Err(_) => bad += 1,
                }
            }
            Err(mavlink::error::MessageReadError::Io(_)) => break,
            Err(mavlink::error::MessageReadError::Parse(_)) => bad += 1,
        }
    }
    if good == 0 && !bytes.is_empty() && bad == 0 {
        bad = 1;
    }
    bad
}

/// Build the per-vehicle state machines from the configuration.
pub fn vehicle_configs(flight: &Flight, dry_run: bool) -> Vec<VehicleConfig> {
    let origin = flight
        .fleet_origin
        .map(|o| GeoPoint {
            lat_deg: o.lat,
            lon_deg: o.lon,
            alt_m: o.alt,
        })
        .unwrap_or(GeoPoint {
            lat_deg: 0.0,
            lon_deg: 0.0,
            alt_m: 0.0,
        });
    let d = &flight.daemon;
    flight
        .vehicles
        .iter()
        .map(|v| VehicleConfig {
            name: v.name.clone(),
            sysid: v.sysid,
            frame: match v.offset {
                Some(o) => FrameSource::Configured(o),
                None => FrameSource::GpsOrigin,
            },
            fleet_origin: origin,
            engage: if d.engage_auto {
                Engage::Auto
            } else {
                Engage::Manual
            },
            takeoff_alt: d.takeoff_alt,
            climb_speed: d.climb_speed,
            rate_hz: d.rate_hz,
            position_timeout: Duration::from_secs_f64(d.position_timeout),
            hold_after: Duration::from_secs_f64(d.hold_after),
            link_timeout: Duration::from_secs_f64(d.link_timeout),
            // Only on udpin must the autopilot speak first.
            announce: !matches!(v.connection, Connection::UdpIn(_)),
            dry_run,
        })
        .collect()
}

/// Each vehicle's safety settings from the file (`[safety]` battery
/// minimum, the vehicle's breach action, the formation's `v_max`).
pub fn vehicle_safety(config: &Config, flight: &Flight) -> Vec<VehicleSafety> {
    flight
        .vehicles
        .iter()
        .map(|v| VehicleSafety {
            battery_min: config.safety.and_then(|s| s.battery_min),
            breach_action: v.breach_action,
            v_max: config.formation.v_max,
        })
        .collect()
}

/// The core configuration from the file.
pub fn core_config(config: &Config, flight: &Flight) -> Result<CoreConfig, LinkError> {
    let f = &config.formation;
    let mut peers = PeerParams::new(f.dr_avoid);
    if let Some(p) = &flight.peers {
        peers.peer_timeout = Duration::from_secs_f64(p.timeout);
        peers.peer_forget = Duration::from_secs_f64(p.forget);
        peers.obstacle_growth = p.obstacle_growth;
        if let Some(r) = p.obstacle_radius_max {
            peers.obstacle_radius_max = r;
        }
        if let Some(m) = p.max_speed {
            peers.max_peer_speed = m;
        }
        peers.roster = p.roster.as_ref().map(|r| r.iter().copied().collect());
    }
    peers
        .validate()
        .map_err(|e| LinkError::Params(format!("{}: peers: {e}", config.source.display())))?;
    let origin = flight.fleet_origin.map(|o| GeoPoint {
        lat_deg: o.lat,
        lon_deg: o.lon,
        alt_m: o.alt,
    });
    Ok(CoreConfig {
        formation: *f,
        centre: config.centre.motion.clone(),
        feedforward: config.centre.feedforward,
        avoid_priority: f.avoid_priority.unwrap_or(true),
        peers,
        fleet_origin: origin.unwrap_or(GeoPoint {
            lat_deg: 0.0,
            lon_deg: 0.0,
            alt_m: 0.0,
        }),
        share: flight.peers.is_some(),
        safety: crate::daemon::CoreSafety {
            limits: config
                .safety
                .map(|s| s.limits)
                .unwrap_or_else(|| crate::daemon::CoreSafety::for_formation(f).limits),
            fence: config.fence.clone(),
        },
    })
}

/// The local address to bind for a UDP link, and the remote when it is
/// known up front (udpout: on loopback when the autopilot is, on every
/// interface otherwise, at the configured fixed local port); `None` for
/// stream links.
pub fn endpoints(connection: &Connection) -> Option<(SocketAddr, Option<SocketAddr>)> {
    match *connection {
        Connection::UdpIn(a) => Some((a, None)),
        Connection::UdpOut { remote, local_port } => {
            let ip: std::net::IpAddr = if remote.ip().is_loopback() {
                std::net::Ipv4Addr::LOCALHOST.into()
            } else {
                std::net::Ipv4Addr::UNSPECIFIED.into()
            };
            Some((SocketAddr::new(ip, local_port), Some(remote)))
        }
        Connection::TcpOut(_) | Connection::Serial { .. } => None,
    }
}

async fn bind(what: String, addr: SocketAddr) -> Result<UdpSocket, LinkError> {
    UdpSocket::bind(addr)
        .await
        .map_err(|source| LinkError::Bind {
            what,
            addr: addr.to_string(),
            source,
        })
}

/// A histogram of milliseconds with fixed memory, for percentiles over a
/// flight of any length: 10 µs bins up to 500 ms, one bin above.
#[derive(Debug, Clone)]
pub struct MsHistogram {
    bins: Vec<u32>,
    count: u64,
}

/// Bin width of [`MsHistogram`], ms.
const HIST_BIN_MS: f64 = 0.01;
/// Bins of [`MsHistogram`] (the last one holds everything beyond 500 ms).
const HIST_BINS: usize = 50_001;

impl Default for MsHistogram {
    fn default() -> Self {
        MsHistogram {
            bins: vec![0; HIST_BINS],
            count: 0,
        }
    }
}

impl MsHistogram {
    /// Count one value, ms (negative and non-finite values count as 0).
    pub fn record(&mut self, ms: f64) {
        let k = if ms.is_finite() && ms > 0.0 {
            ((ms / HIST_BIN_MS) as usize).min(HIST_BINS - 1)
        } else {
            0
        };
        self.bins[k] = self.bins[k].saturating_add(1);
        self.count += 1;
    }

    /// The q-quantile (0..1), ms, to the bin's upper edge; 0 when empty.
    pub fn percentile(&self, q: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let target = ((self.count as f64 * q.clamp(0.0, 1.0)).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (k, n) in self.bins.iter().enumerate() {
            seen += *n as u64;
            if seen >= target {
                return (k + 1) as f64 * HIST_BIN_MS;
            }
        }
        HIST_BINS as f64 * HIST_BIN_MS
    }
}

/// A hook a caller (the demo, tests) can use to watch and stop a run.
pub trait Watch: Send {
    /// Called after every tick; return `true` to stop the run.
    fn tick(&mut self, now: Duration, daemon: &Daemon) -> bool;
}

/// No watcher.
pub struct NoWatch;

impl Watch for NoWatch {
    fn tick(&mut self, _now: Duration, _daemon: &Daemon) -> bool {
        false
    }
}

/// A borrowed watcher, so the caller can read it after the run.
impl<W: Watch> Watch for &mut W {
    fn tick(&mut self, now: Duration, daemon: &Daemon) -> bool {
        (**self).tick(now, daemon)
    }
}

/// Fly `config` until `shutdown` resolves (or the watcher says stop).
pub async fn run(
    config: &Config,
    opts: RunOptions,
    shutdown: impl Future<Output = ()>,
    mut watch: impl Watch,
) -> Result<RunReport, LinkError> {
    let flight = config
        .flight
        .as_ref()
        .filter(|f| !f.vehicles.is_empty())
        .ok_or_else(|| LinkError::NotAFlight(config.source.display().to_string()))?;
    let core = core_config(config, flight)?;
    let vehicles: Vec<Vehicle> = vehicle_configs(flight, opts.dry_run)
        .into_iter()
        .zip(vehicle_safety(config, flight))
        .map(|(mut c, s)| {
            if let Some(w) = s.breach_action.warning() {
                warn!(vehicle = %c.name, "{w}");
            }
            // The take-off climb never exceeds the climb cap.
            let up_cap = config
                .safety
                .map_or(config.formation.v_max, |x| x.limits.v_max_up);
            c.climb_speed = c.climb_speed.min(up_cap);
            Vehicle::with_safety(c, s)
        })
        .collect();
    let (policy, signer) = match flight.peers.as_ref().and_then(|p| p.key_file.as_ref()) {
        Some(path) => {
            let key = peerwire::load_key(path)?;
            let link_id = flight.peers.as_ref().map(|p| p.link_id).unwrap_or(0);
            (
                PeerPolicy {
                    key: Some(key),
                    roster: core.peers.roster.clone(),
                },
                Some(Signer::new(key, link_id)),
            )
        }
        None => (
            PeerPolicy {
                key: None,
                roster: core.peers.roster.clone(),
            },
            None,
        ),
    };
    let mut daemon = Daemon::new(core, vehicles, policy, signer)
        .map_err(|e| LinkError::Params(format!("peers: {e}")))?;

    let (tx, mut rx) = mpsc::channel::<Inbound>(4096);
    let mut links = Vec::new();
    for (idx, v) in flight.vehicles.iter().enumerate() {
        let tx_kind = match &v.connection {
            Connection::UdpIn(a) | Connection::UdpOut { remote: a, .. } => {
                let (addr, remote) = endpoints(&v.connection).unwrap_or((*a, None));
                let socket = Arc::new(bind(format!("the link of {}", v.name), addr).await?);
                spawn_udp_reader(idx, socket.clone(), tx.clone());
                Tx::Udp {
                    socket,
                    remote,
                    learn: matches!(v.connection, Connection::UdpIn(_)),
                }
            }
            Connection::TcpOut(addr) => {
                let (out_tx, out_rx) = mpsc::channel(1024);
                tokio::spawn(tcp_link(idx, *addr, v.name.clone(), tx.clone(), out_rx));
                Tx::Stream(out_tx)
            }
            Connection::Serial { device, baud } => {
                let (out_tx, out_rx) = mpsc::channel(1024);
                serial_link(
                    idx,
                    device.clone(),
                    *baud,
                    v.name.clone(),
                    tx.clone(),
                    out_rx,
                )?;
                Tx::Stream(out_tx)
            }
        };
        let tlog = match &flight.daemon.tlog {
            Some(dir) => {
                let path = dir.join(format!("{}.tlog", v.name));
                std::fs::create_dir_all(dir)
                    .and_then(|_| crate::tlog::TlogWriter::create(&path))
                    .map(Some)
                    .map_err(|source| LinkError::Log { path, source })?
            }
            None => None,
        };
        let signing = match &v.key_file {
            Some(path) => {
                let key = peerwire::load_key(path)?;
                info!("{}: MAVLink 2 signing on (link id {}); unsigned frames from the autopilot are dropped", v.name, v.link_id);
                Some(mavlink::SigningData::from_config(
                    mavlink::SigningConfig::new(key, v.link_id, true, false),
                ))
            }
            None => None,
        };
        links.push(Link {
            tx: tx_kind,
            seq: 0,
            tlog,
            signing,
        });
    }
    let mut peer_sock: Option<(Arc<UdpSocket>, Vec<SocketAddr>)> = None;
    if let Some(p) = &flight.peers {
        let s = Arc::new(bind("the peer socket".into(), p.listen).await?);
        if p.send.iter().any(|a| match a.ip() {
            std::net::IpAddr::V4(ip) => ip.is_broadcast() || ip.octets()[3] == 255,
            _ => false,
        }) {
            let _ = s.set_broadcast(true);
        }
        let rs = s.clone();
        let txc = tx.clone();
        tokio::spawn(async move {
            let mut buf = vec![0u8; 65536];
            loop {
                match rs.recv_from(&mut buf).await {
                    Ok((n, _)) => {
                        if txc
                            .send(Inbound::Peer {
                                bytes: buf[..n].to_vec(),
                            })
                            .await
                            .is_err()
                        {
                            break;
                        }
                    }
                    Err(e) => {
                        debug!("peer socket: receive error {e}");
                        tokio::time::sleep(Duration::from_millis(5)).await;
                    }
                }
            }
        });
        peer_sock = Some((s, p.send.clone()));
    }
    drop(tx);

    let (ctl_tx, mut ctl_rx) = mpsc::channel::<CtlRequest>(16);
    let _ctl_guard = match &flight.daemon.control_socket {
        Some(path) => Some(start_control_socket(path.clone(), ctl_tx)?),
        None => None,
    };

    let mut csv = match &flight.daemon.log {
        Some(path) => {
            Some(
                crate::log::LogWriter::create(path).map_err(|source| LinkError::Log {
                    path: path.clone(),
                    source,
                })?,
            )
        }
        None => None,
    };
    let mut last_flush = Instant::now();
    let start = Instant::now();
    let period = Duration::from_secs_f64(1.0 / flight.daemon.rate_hz);
    let mut timer = tokio::time::interval(period);
    timer.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let status_every = Duration::from_secs_f64(flight.daemon.status_interval);
    let mut last_status = start;
    let mut lateness = MsHistogram::default();
    let mut latencies = MsHistogram::default();
    let mut last_pos_at: Vec<Option<Instant>> = vec![None; links.len()];
    let mut last_setpoints: Vec<u64> = vec![0; links.len()];
    let mut tick_durations = MsHistogram::default();
    let mut report = RunReport {
        vehicles: links.len(),
        ..RunReport::default()
    };
    let mut setpoints_at_start = 0u64;
    let mut shutting_down: Option<Instant> = None;
    let mut auto_started = false;
    tokio::pin!(shutdown);
    let mut buf = Vec::with_capacity(300);

    loop {
        tokio::select! {
            biased;
            _ = &mut shutdown, if shutting_down.is_none() => {
                report.formed_at_end = daemon.formed();
                info!("shutting down: holding engaged vehicles");
                let now = start.elapsed();
                daemon.begin_shutdown(now);
                shutting_down = Some(Instant::now());
                flush(&mut daemon, &mut links, &mut buf);
            }
            // The timer first: ticks stay on time however busy the links are.
            _ = timer.tick() => {
                let tick_start = Instant::now();
                // Lateness against the fixed schedule start + k * period
                // (the timer skips missed ticks, so k is the latest due one).
                let since = tick_start.saturating_duration_since(start).as_secs_f64();
                let p = period.as_secs_f64();
                let late = since - (since / p).floor() * p;
                lateness.record(late * 1e3);
                if late > LATE_TICK_FRACTION * p {
                    report.late_ticks += 1;
                }
                let now = start.elapsed();
                if !auto_started && flight.daemon.engage_auto && !opts.dry_run {
                    daemon.start_auto(now);
                    auto_started = true;
                }
                daemon.handle_tick(now, unix_now());
                if let Some(w) = csv.as_mut() {
                    if let Err(e) = log_tick(w, report.ticks, now, unix_now(), &daemon, &config.formation) {
                        warn!("flight log: {e}; logging stops");
                        csv = None;
                    }
                }
                if tick_start.duration_since(last_flush) >= Duration::from_secs(1) {
                    last_flush = tick_start;
                    if let Some(w) = csv.as_mut() {
                        let _ = w.flush();
                    }
                    for l in links.iter_mut() {
                        if let Some(t) = l.tlog.as_mut() {
                            let _ = t.flush();
                        }
                    }
                }
                report.ticks += 1;
                flush(&mut daemon, &mut links, &mut buf);
                let sent = Instant::now();
                tick_durations.record(sent.saturating_duration_since(tick_start).as_secs_f64() * 1e3);
                for (i, at) in last_pos_at.iter_mut().enumerate() {
                    if let Some(a) = at.take() {
                        if daemon.vehicles()[i].engaged() {
                            latencies.record(sent.saturating_duration_since(a).as_secs_f64() * 1e3);
                        }
                    }
                }
                if let Some((sock, dests)) = &peer_sock {
                    while let Some(d) = daemon.poll_peer_datagram() {
                        for a in dests {
                            let _ = sock.try_send_to(&d, *a);
                        }
                    }
                }
                if tick_start.duration_since(last_status) >= status_every {
                    let span = tick_start.duration_since(last_status).as_secs_f64().max(1e-3);
                    last_status = tick_start;
                    for (i, s) in daemon.status(now).into_iter().enumerate() {
                        let (in_band, neighbours) = daemon.view(i);
                        let rate = (s.counters.setpoints - last_setpoints[i]) as f64 / span;
                        last_setpoints[i] = s.counters.setpoints;
                        info!(
                            "status {}: link {:?}, mode {}, {}, phase {:?}{}, {}, {} neighbours, setpoints {:.1} Hz, battery {}, stale ticks {}, ignored {}, rejected positions {}, refusals {}, fence breaches {}",
                            s.name, s.link, s.mode,
                            if s.armed { "armed" } else { "disarmed" },
                            s.phase,
                            if matches!(s.phase, crate::vehicle::Phase::Released) { " (released)" } else { "" },
                            if in_band { "in band" } else { "not in band" },
                            neighbours,
                            rate,
                            s.battery.map(|b| format!("{b}%")).unwrap_or_else(|| "-".into()),
                            s.counters.stale_ticks, s.counters.ignored,
                            s.counters.rejected_positions, s.counters.refusals,
                            s.counters.breaches,
                        );
                    }
                    let w = daemon.wire_stats();
                    info!("peers: {} known, {} accepted, {} rejected; bad frames from autopilots {}; late ticks {}", daemon.peers().len(), w.accepted, w.rejected(), report.bad_frames, report.late_ticks);
                }
                if report.formed_at.is_none() {
                    if let Some(t) = daemon.formed_at() {
                        report.formed_at = Some(t.as_secs_f64());
                        setpoints_at_start = total_setpoints(&daemon);
                    }
                }
                if shutting_down.is_none() && watch.tick(now, &daemon) {
                    report.formed_at_end = daemon.formed();
                    info!("run complete: holding engaged vehicles");
                    daemon.begin_shutdown(now);
                    shutting_down = Some(Instant::now());
                }
                if let Some(t0) = shutting_down {
                    if daemon.shutdown_settled() || t0.elapsed() > Duration::from_secs(3) {
                        if !daemon.shutdown_settled() {
                            warn!("shutdown: not every hold was acknowledged within 3 s");
                        }
                        break;
                    }
                }
            }
            Some(msg) = rx.recv() => {
                let now = start.elapsed();
                match msg {
                    Inbound::Vehicle { idx, from, bytes, at } => {

                        let mut msgs = Vec::new();
                        let stamp = unix_micros();
                        let bad = match links.get_mut(idx) {
                            Some(l) => {
                                let Link { tlog, signing, .. } = l;
                                decode_datagram_signed(&bytes, signing.as_ref(), |h, m, raw| {
                                    if let Some(t) = tlog.as_mut() {
                                        let _ = t.write_frame(stamp, raw);
                                    }
                                    msgs.push((h, m));
                                })
                            }
                            None => 0,
                        };
                        report.bad_frames += bad;
                        // Reply only to where the configured system speaks
                        // from: a stray datagram must not redirect setpoints.
                        let sysid = flight.vehicles[idx].sysid as u32;
                        if let (Some(Link { tx: Tx::Udp { remote, learn, .. }, .. }), Some(from)) = (links.get_mut(idx), from) {
                            if (remote.is_none() || *learn) && msgs.iter().any(|(h, _)| h.system_id == sysid) {
                                *remote = Some(from);
                            }
                        }
                        for (h, m) in msgs {
                            if matches!(m, MavMessage::LOCAL_POSITION_NED(_)) {
                                last_pos_at[idx] = Some(at);
                            }
                            daemon.handle_vehicle_message(now, idx, &h, &m);
                        }
                    }
                    Inbound::Peer { bytes } => {
                        daemon.handle_peer_datagram(now, unix_now(), &bytes);
                    }
                }
            }
            Some(req) = ctl_rx.recv() => {
                let now = start.elapsed();
                let answer = control(&mut daemon, now, &req.line);
                let _ = req.reply.send(answer);
            }
        }
    }
    if let Some(w) = csv.as_mut() {
        let _ = w.flush();
    }
    for l in links.iter_mut() {
        if let Some(t) = l.tlog.as_mut() {
            let _ = t.flush();
        }
    }
    let end = start.elapsed();
    report.seconds = end.as_secs_f64();
    let stats = daemon.stats();
    report.min_pair = stats.min_pair;
    report.close_pairs = stats.close_pairs;
    let since = report.formed_at.unwrap_or(0.0);
    let span = (report.seconds - since).max(1e-3);
    let sent = total_setpoints(&daemon).saturating_sub(setpoints_at_start);
    report.setpoint_rate = sent as f64 / span / links.len().max(1) as f64;
    report.lateness_ms = (lateness.percentile(0.5), lateness.percentile(0.99));
    report.tick_ms = (
        tick_durations.percentile(0.5),
        tick_durations.percentile(0.99),
    );
    report.pos_to_setpoint_ms = (latencies.percentile(0.5), latencies.percentile(0.99));
    let f = &config.formation;
    let (c, _) = daemon.centre(end, unix_now());
    report.in_band = daemon
        .vehicles()
        .iter()
        .filter_map(|v| v.fleet_position(end))
        .filter(|p| f.shape.in_band(f.shape.weighted_distance(&(p - c))))
        .count();
    Ok(report)
}

fn total_setpoints(d: &Daemon) -> u64 {
    d.vehicles().iter().map(|v| v.counters().setpoints).sum()
}

fn flush(daemon: &mut Daemon, links: &mut [Link], buf: &mut Vec<u8>) {
    for (i, link) in links.iter_mut().enumerate() {
        while let Some((mut h, m)) = daemon.poll_vehicle_transmit(i) {
            if let Tx::Udp { remote: None, .. } = link.tx {
                // udpin before the autopilot spoke: nothing can be sent (SPEC 3.5).
                continue;
            }
            h.sequence = link.seq;
            link.seq = link.seq.wrapping_add(1);
            buf.clear();
            if mavlink::write_v2_msg_signed(buf, h, &m, link.signing.as_ref()).is_err() {
                continue;
            }
            if let Some(t) = link.tlog.as_mut() {
                let _ = t.write_frame(unix_micros(), buf);
            }
            match &link.tx {
                Tx::Udp {
                    socket,
                    remote: Some(remote),
                    ..
                } => {
                    if let Err(e) = socket.try_send_to(buf, *remote) {
                        debug!("link {i}: send failed: {e}");
                    }
                }
                Tx::Udp { remote: None, .. } => {}
                Tx::Stream(out) => {
                    // A full queue means the stream is stuck: drop, never block the loop.
                    if out.try_send(buf.clone()).is_err() {
                        debug!("link {i}: stream queue full or closed");
                    }
                }
            }
        }
    }
}

fn spawn_udp_reader(idx: usize, socket: Arc<UdpSocket>, tx: mpsc::Sender<Inbound>) {
    tokio::spawn(async move {
        let mut buf = vec![0u8; 65536];
        loop {
            match socket.recv_from(&mut buf).await {
                Ok((n, from)) => {
                    let msg = Inbound::Vehicle {
                        idx,
                        from: Some(from),
                        bytes: buf[..n].to_vec(),
                        at: Instant::now(),
                    };
                    if tx.send(msg).await.is_err() {
                        break;
                    }
                }
                Err(e) => {
                    // ICMP port unreachable and the like: note and go on.
                    debug!("link {idx}: receive error {e}");
                    tokio::time::sleep(Duration::from_millis(5)).await;
                }
            }
        }
    });
}

/// A TCP client link: connect (again after a drop, once a second), pass
/// each whole frame in as its own "datagram", write what the loop sends.
async fn tcp_link(
    idx: usize,
    addr: SocketAddr,
    name: String,
    tx: mpsc::Sender<Inbound>,
    mut out: mpsc::Receiver<Vec<u8>>,
) {
    use mavlink::{AsyncMavlinkReader, MAVLinkMessageRaw};
    use tokio::io::AsyncWriteExt;
    let mut warned = false;
    loop {
        let stream = match tokio::net::TcpStream::connect(addr).await {
            Ok(s) => s,
            Err(e) => {
                if !warned {
                    warn!("{name}: cannot connect to {addr}: {e}; retrying every second");
                    warned = true;
                }
                // Drop what was queued meanwhile: it is stale.
                while out.try_recv().is_ok() {}
                tokio::time::sleep(Duration::from_secs(1)).await;
                continue;
            }
        };
        info!("{name}: connected to {addr}");
        warned = false;
        let _ = stream.set_nodelay(true);
        let (r, mut w) = stream.into_split();
        let mut reader = AsyncMavlinkReader::new(r);
        let read = async {
            loop {
                match reader.read_any_raw_message::<MavMessage>().await {
                    Ok(raw) => {
                        let bytes = match &raw {
                            MAVLinkMessageRaw::V1(f) => f.raw_bytes().to_vec(),
                            MAVLinkMessageRaw::V2(f) => f.raw_bytes().to_vec(),
                        };
                        let msg = Inbound::Vehicle {
                            idx,
                            from: None,
                            bytes,
                            at: Instant::now(),
                        };
                        if tx.send(msg).await.is_err() {
                            return true;
                        }
                    }
                    Err(mavlink::error::MessageReadError::Parse(_)) => continue,
                    Err(mavlink::error::MessageReadError::Io(e)) => {
                        warn!("{name}: TCP link to {addr} closed: {e}");
                        return false;
                    }
                }
            }
        };
        let write = async {
            while let Some(frame) = out.recv().await {
                if let Err(e) = w.write_all(&frame).await {
                    warn!("{name}: TCP write to {addr} failed: {e}");
                    return false;
                }
            }
            true
        };
        let done = tokio::select! {
            d = read => d,
            d = write => d,
        };
        if done {
            return;
        }
        tokio::time::sleep(Duration::from_secs(1)).await;
    }
}

/// A serial link: a reader thread and a writer thread on the device.
fn serial_link(
    idx: usize,
    device: PathBuf,
    baud: u32,
    name: String,
    tx: mpsc::Sender<Inbound>,
    mut out: mpsc::Receiver<Vec<u8>>,
) -> Result<(), LinkError> {
    use mavlink::MAVLinkMessageRaw;
    use std::io::Write as _;
    let port = serialport::new(device.to_string_lossy(), baud)
        .timeout(Duration::from_millis(200))
        .open()
        .map_err(|e| LinkError::Bind {
            what: format!("the serial link of {name}"),
            addr: format!("{}:{baud}", device.display()),
            source: std::io::Error::other(e.to_string()),
        })?;
    let mut writer = port.try_clone().map_err(|e| LinkError::Bind {
        what: format!("the serial link of {name}"),
        addr: device.display().to_string(),
        source: std::io::Error::other(e.to_string()),
    })?;
    let reader_name = name.clone();
    std::thread::spawn(move || {
        let mut reader = MavlinkReader::new(port);
        loop {
            match reader.read_any_raw_message::<MavMessage>() {
                Ok(raw) => {
                    let bytes = match &raw {
                        MAVLinkMessageRaw::V1(f) => f.raw_bytes().to_vec(),
                        MAVLinkMessageRaw::V2(f) => f.raw_bytes().to_vec(),
                    };
                    let msg = Inbound::Vehicle {
                        idx,
                        from: None,
                        bytes,
                        at: Instant::now(),
                    };
                    if tx.blocking_send(msg).is_err() {
                        return;
                    }
                }
                Err(mavlink::error::MessageReadError::Parse(_)) => continue,
                Err(mavlink::error::MessageReadError::Io(e)) => {
                    if e.kind() != std::io::ErrorKind::TimedOut {
                        debug!("{reader_name}: serial read: {e}");
                        std::thread::sleep(Duration::from_millis(50));
                    }
                    if tx.is_closed() {
                        return;
                    }
                }
            }
        }
    });
    std::thread::spawn(move || {
        while let Some(frame) = out.blocking_recv() {
            if let Err(e) = writer.write_all(&frame) {
                debug!("{name}: serial write: {e}");
            }
        }
    });
    Ok(())
}

/// Answer one control-socket line.
fn control(daemon: &mut Daemon, now: Duration, line: &str) -> String {
    let mut words = line.split_whitespace();
    let cmd = words.next().unwrap_or("");
    let target = words.next();
    let index = match target {
        None => None,
        Some(name) => match daemon
            .vehicles()
            .iter()
            .position(|v| v.config().name == name || v.sysid().to_string() == name)
        {
            Some(i) => Some(i),
            None => return format!("error: no vehicle {name:?}\n"),
        },
    };
    let op = match cmd {
        "status" => {
            let mut out = String::new();
            for s in daemon.status(now) {
                out += &format!(
                    "{} sysid {} {} link {:?} mode {} {} phase {:?} position {}\n",
                    s.name,
                    s.sysid,
                    s.autopilot.map(|a| a.name()).unwrap_or("-"),
                    s.link,
                    s.mode,
                    if s.armed { "armed" } else { "disarmed" },
                    s.phase,
                    s.position
                        .map(|p| format!("n {:.2} e {:.2} alt {:.2}", p.x, p.y, -p.z))
                        .unwrap_or_else(|| "-".into())
                );
            }
            out += &format!("formed: {}\n", daemon.formed());
            return out;
        }
        "hold" => Operator::Hold,
        "land" => Operator::Land,
        "resume" => Operator::Resume,
        other => return format!("error: unknown command {other:?} (status, hold, land, resume)\n"),
    };
    daemon.operator(now, index, op);
    format!("ok: {cmd} {}\n", target.unwrap_or("all"))
}

/// Removes the control socket file when dropped.
pub struct SocketGuard(PathBuf);

impl Drop for SocketGuard {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

fn start_control_socket(
    path: PathBuf,
    tx: mpsc::Sender<CtlRequest>,
) -> Result<SocketGuard, LinkError> {
    use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
    let _ = std::fs::remove_file(&path);
    let listener = tokio::net::UnixListener::bind(&path).map_err(|source| LinkError::Bind {
        what: "the control socket".into(),
        addr: path.display().to_string(),
        source,
    })?;
    tokio::spawn(async move {
        loop {
            let Ok((stream, _)) = listener.accept().await else {
                // Out of descriptors and the like: wait, never spin.
                tokio::time::sleep(Duration::from_millis(100)).await;
                continue;
            };
            let tx = tx.clone();
            tokio::spawn(async move {
                use tokio::io::AsyncReadExt as _;
                let (r, mut w) = stream.into_split();
                // One short line, soon: a silent or endless client is dropped.
                let mut lines = BufReader::new(r.take(4096)).lines();
                let line = tokio::time::timeout(Duration::from_secs(5), lines.next_line()).await;
                if let Ok(Ok(Some(line))) = line {
                    let (reply, rx) = oneshot::channel();
                    if tx.send(CtlRequest { line, reply }).await.is_ok() {
                        if let Ok(answer) = rx.await {
                            let _ = w.write_all(answer.as_bytes()).await;
                        }
                    }
                }
            });
        }
    });
    Ok(SocketGuard(path))
}

/// `formationd ctl`: send one command line to a running daemon's control
/// socket and return its answer.
pub async fn ctl(socket: &std::path::Path, line: &str) -> std::io::Result<String> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::UnixStream::connect(socket).await?;
    s.write_all(format!("{line}\n").as_bytes()).await?;
    s.shutdown().await?;
    let mut out = String::new();
    s.read_to_string(&mut out).await?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::MsHistogram;

    #[test]
    fn histogram_percentiles_are_bin_accurate_and_bounded() {
        let mut h = MsHistogram::default();
        assert_eq!(h.percentile(0.5), 0.0);
        for k in 1..=1000 {
            h.record(k as f64 * 0.1); // 0.1 .. 100 ms
        }
        assert!(
            (h.percentile(0.5) - 50.0).abs() <= 0.011,
            "{}",
            h.percentile(0.5)
        );
        assert!(
            (h.percentile(0.99) - 99.0).abs() <= 0.011,
            "{}",
            h.percentile(0.99)
        );
        h.record(f64::NAN);
        h.record(-3.0);
        h.record(1e9);
        assert_eq!(h.count, 1003);
        assert!(h.percentile(1.0) > 500.0);
    }
}
