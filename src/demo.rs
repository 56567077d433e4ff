//! `formationd demo`: the bundled SITL fleet and the daemon (fleet shape)
//! in one process over loopback UDP, with the formation of
//! `config/demo.toml`. It ends when the formation has stayed formed for
//! [`HOLD_FORMED`], or after the time limit, and prints a report.
//!
//! Each simulated vehicle has its own estimator origin (a line 5 m apart),
//! and the daemon shifts them into the fleet frame from their
//! `GPS_GLOBAL_ORIGIN`: the demo exercises the shared-frame path.

use std::future::Future;
use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::time::Duration;

use formationd_sitl::{Fleet, FleetConfig, Personality};

use crate::config::{Config, Connection, FleetOrigin, Flight, VehicleEntry};
use crate::daemon::Daemon;
use crate::link::{self, LinkError, RunOptions, RunReport, Watch};
use crate::progress::Progress;

/// The built-in formation (the same text as `config/demo.toml`).
pub const DEMO_CONFIG: &str = include_str!("../config/demo.toml");

/// The demo ends once the formation has stayed formed this long.
pub const HOLD_FORMED: Duration = Duration::from_secs(3);

/// What can stop the demo.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// The built-in configuration does not load (a bug).
    #[error("built-in demo configuration: {0}")]
    Config(#[from] crate::config::ConfigError),
    /// The SITL fleet could not start.
    #[error("SITL fleet: {0}")]
    Sitl(#[from] formationd_sitl::SitlError),
    /// The daemon could not start.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// No free ports were found.
    #[error("no free loopback UDP port range for {0} vehicles was found")]
    NoPorts(usize),
    /// Writing the report failed.
    #[error("report: {0}")]
    Report(String),
}

/// Options of `formationd demo`.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// Number of vehicles.
    pub vehicles: usize,
    /// Which autopilot the fleet imitates.
    pub personality: Personality,
    /// Give up after this long, seconds.
    pub seconds: f64,
    /// Write log, figures and report here.
    pub report: Option<PathBuf>,
}

/// What the demo showed.
#[derive(Debug, Clone)]
pub struct DemoOutcome {
    /// The daemon's measurements.
    pub run: RunReport,
    /// Personality flown.
    pub personality: Personality,
    /// dr_avoid of the formation, metres.
    pub dr_avoid: f64,
}

impl DemoOutcome {
    /// The formation formed (SPEC section 0) and was formed at the end.
    pub fn success(&self) -> bool {
        self.run.formed_at.is_some() && self.run.formed_at_end
    }

    /// The report for people.
    pub fn render(&self) -> String {
        let r = &self.run;
        let mut s = String::new();
        s += &format!(
            "demo: {} {:?} vehicles, {:.1} s\n",
            r.vehicles, self.personality, r.seconds
        );
        s += &match r.formed_at {
            Some(t) => format!("time to form: {t:.1} s\n"),
            None => "time to form: did not form\n".to_string(),
        };
        s += &format!(
            "vehicles in the band at the end: {} of {}\n",
            r.in_band, r.vehicles
        );
        s += &match r.min_pair {
            Some(d) => format!(
                "smallest pair distance while engaged: {d:.2} m (dr_avoid {} m)\n",
                self.dr_avoid
            ),
            None => "smallest pair distance while engaged: -\n".to_string(),
        };
        s += &format!(
            "setpoint rate: {:.1} Hz per vehicle; {} ticks, {} late; tick lateness p50 {:.2} ms, p99 {:.2} ms\n",
            r.setpoint_rate, r.ticks, r.late_ticks, r.lateness_ms.0, r.lateness_ms.1
        );
        s += &format!(
            "position to setpoint: p50 {:.2} ms, p99 {:.2} ms\n",
            r.pos_to_setpoint_ms.0, r.pos_to_setpoint_ms.1
        );
        s += if self.success() {
            "result: formed\n"
        } else {
            "result: NOT formed\n"
        };
        s
    }
}

/// Whether `n` consecutive UDP ports from `base` are free on loopback now.
fn ports_free(base: u16, n: usize) -> bool {
    let mut held = Vec::new();
    for i in 0..n {
        let Some(port) = base.checked_add(i as u16) else {
            return false;
        };
        match UdpSocket::bind(SocketAddr::from((Ipv4Addr::LOCALHOST, port))) {
            Ok(s) => held.push(s),
            Err(_) => return false,
        }
    }
    true
}

/// Two free, non-overlapping port ranges of `n` ports on loopback.
pub fn free_bases(n: usize) -> Option<(u16, u16)> {
    // Start somewhere that depends on the process, so parallel demos and
    // tests do not race for the same range.
    let seed = std::process::id() as u64
        ^ (std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.subsec_nanos() as u64)
            .unwrap_or(0));
    let span = 2 * n as u64 + 8;
    for k in 0..200u64 {
        let base = 20_000 + ((seed.wrapping_mul(2654435761).wrapping_add(k * 7919)) % 30_000);
        let base = base - base % span;
        let listen = base as u16;
        let send = (base + n as u64 + 4) as u16;
        if ports_free(listen, n) && ports_free(send, n) {
            return Some((listen, send));
        }
    }
    None
}

/// The demo's configuration for a fleet on these ports.
pub fn demo_config(
    vehicles: usize,
    listen_base: u16,
    send_base: u16,
    origin: FleetOrigin,
) -> Result<Config, DemoError> {
    let mut config = Config::parse(DEMO_CONFIG, Path::new("config/demo.toml (built in)"))?;
    let flight = config.flight.get_or_insert_with(|| Flight {
        daemon: crate::config::DaemonSettings {
            rate_hz: crate::config::DEFAULT_RATE_HZ,
            engage_auto: true,
            takeoff_alt: crate::config::DEFAULT_TAKEOFF_ALT,
            climb_speed: crate::config::DEFAULT_CLIMB_SPEED,
            position_timeout: crate::config::DEFAULT_POSITION_TIMEOUT,
            hold_after: crate::config::DEFAULT_HOLD_AFTER,
            link_timeout: crate::config::DEFAULT_LINK_TIMEOUT,
            control_socket: None,
            status_interval: crate::config::DEFAULT_STATUS_INTERVAL,
            log: None,
            tlog: None,
        },
        fleet_origin: None,
        vehicles: Vec::new(),
        peers: None,
    });
    flight.fleet_origin = Some(origin);
    flight.vehicles = (0..vehicles)
        .map(|i| VehicleEntry {
            name: format!("v{}", i + 1),
            sysid: (i + 1) as u8,
            connection: Connection::UdpOut {
                remote: SocketAddr::from((Ipv4Addr::LOCALHOST, listen_base + i as u16)),
                local_port: send_base + i as u16,
            },
            offset: None,
            key_file: None,
            link_id: 0,
            breach_action: crate::safety::BreachAction::default(),
        })
        .collect();
    Ok(config)
}

struct DemoWatch {
    progress: Progress,
    formed_since: Option<Duration>,
    deadline: Duration,
}

impl Watch for DemoWatch {
    fn tick(&mut self, now: Duration, daemon: &Daemon) -> bool {
        let engaged = daemon.vehicles().iter().filter(|v| v.engaged()).count();
        let n = daemon.vehicles().len();
        self.progress.set(
            now.as_millis() as u64,
            &format!(
                "{engaged}/{n} engaged{}",
                if daemon.formed() { ", formed" } else { "" }
            ),
        );
        if daemon.formed() {
            let since = *self.formed_since.get_or_insert(now);
            if now.saturating_sub(since) >= HOLD_FORMED {
                self.progress.finish("formed");
                return true;
            }
        } else {
            self.formed_since = None;
        }
        if now >= self.deadline {
            self.progress.finish("time is up");
            return true;
        }
        false
    }
}

/// Run the demo until done or `shutdown`.
pub async fn run(
    opts: DemoOptions,
    shutdown: impl Future<Output = ()>,
) -> Result<DemoOutcome, DemoError> {
    let n = opts.vehicles;
    let (listen_base, send_base) = free_bases(n).ok_or(DemoError::NoPorts(n))?;
    let fleet_cfg = FleetConfig {
        vehicles: n,
        personality: opts.personality,
        listen_base,
        send_base,
        ..FleetConfig::default()
    };
    let reference = fleet_cfg.reference;
    let origin = FleetOrigin {
        lat: reference.lat_deg,
        lon: reference.lon_deg,
        alt: reference.alt_m,
    };
    let mut config = demo_config(n, listen_base, send_base, origin)?;
    let fleet = Fleet::spawn(fleet_cfg).await?;
    tracing::info!(
        "demo: {n} {:?} vehicles on 127.0.0.1:{listen_base}.. (daemon ports {send_base}..)",
        opts.personality
    );
    let log_path = opts.report.as_ref().map(|d| d.join("log.csv"));
    if let Some(dir) = &opts.report {
        std::fs::create_dir_all(dir)
            .map_err(|e| DemoError::Report(format!("{}: {e}", dir.display())))?;
        if let Some(flight) = config.flight.as_mut() {
            flight.daemon.log = log_path.clone();
            flight.daemon.tlog = Some(dir.join("tlog"));
        }
    }
    let watch = DemoWatch {
        progress: Progress::new((opts.seconds * 1000.0) as u64, "demo"),
        formed_since: None,
        deadline: Duration::from_secs_f64(opts.seconds.max(1.0)),
    };
    let run = link::run(&config, RunOptions::default(), shutdown, watch).await;
    let _ = fleet.shutdown().await;
    let run = run?;
    let outcome = DemoOutcome {
        run,
        personality: opts.personality,
        dr_avoid: config.formation.dr_avoid,
    };
    if let (Some(dir), Some(log)) = (&opts.report, log_path) {
        let f = &config.formation;
        let info = crate::report::ReportInfo {
            title: format!("formationd demo: {n} {:?} vehicles", opts.personality),
            parameters: vec![
                ("r_star".into(), format!("{} m", f.shape.r_star)),
                (
                    "dr_in, dr_out".into(),
                    format!("{} m, {} m", f.shape.dr_in, f.shape.dr_out),
                ),
                ("dr_avoid".into(), format!("{} m", f.dr_avoid)),
                ("r_spacing".into(), format!("{}", f.r_spacing)),
                ("gain".into(), format!("{} m/s per unit", f.gain)),
                ("v_max".into(), format!("{} m/s", f.v_max)),
            ],
            summary: outcome
                .render()
                .lines()
                .filter_map(|l| l.split_once(": "))
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
            log,
        };
        crate::report::write_report(dir, &info).map_err(|e| DemoError::Report(e.to_string()))?;
    }
    Ok(outcome)
}
