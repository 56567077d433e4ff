//! `formationd sitl`: the command-line face of [`crate::fleet`] (SPEC
//! section 5).
//!
//! `formationd sitl [--vehicles N] [--personality px4|ardupilot]
//! [--listen-base P] [--send-base P] [--bind ADDR] [--loss-in PCT]
//! [--loss-out PCT] [--latency-ms MS] [--kill ID@T] [--reboot ID@T] ...`
//! runs until Ctrl-C (or `--seconds`). `ID` is a vehicle's system id
//! (index + 1), `T` seconds after start.

use std::future::Future;
use std::net::IpAddr;
use std::time::Duration;

use crate::error::SitlError;
use crate::fleet::{run_fleet, FleetConfig, FleetStats, DEFAULT_LISTEN_BASE, DEFAULT_SEND_BASE};
use crate::geo::GeoPoint;
use crate::vehicle::Personality;

/// Arguments of `formationd sitl`.
#[derive(Debug, Clone, clap::Args)]
pub struct SitlArgs {
    /// Number of vehicles (system ids 1..=N), at most 254.
    #[arg(long, default_value_t = 1)]
    pub vehicles: usize,
    /// Autopilot personality of every vehicle.
    #[arg(long, value_enum, default_value_t = Personality::Px4)]
    pub personality: Personality,
    /// Vehicle i listens on UDP port listen_base + i.
    #[arg(long, default_value_t = DEFAULT_LISTEN_BASE)]
    pub listen_base: u16,
    /// Vehicle i sends to UDP port send_base + i.
    #[arg(long, default_value_t = DEFAULT_SEND_BASE)]
    pub send_base: u16,
    /// Address to bind (and, for PX4, to send to).
    #[arg(long, default_value = "127.0.0.1")]
    pub bind: IpAddr,
    /// Percentage of incoming datagrams dropped.
    #[arg(long, default_value_t = 0.0)]
    pub loss_in: f64,
    /// Percentage of outgoing datagrams dropped.
    #[arg(long, default_value_t = 0.0)]
    pub loss_out: f64,
    /// Latency added in each direction, milliseconds.
    #[arg(long, default_value_t = 0)]
    pub latency_ms: u64,
    /// Kill vehicle ID (system id) T seconds after start, e.g. 2@30 (repeatable).
    #[arg(long, value_parser = parse_id_at)]
    pub kill: Vec<(u8, Duration)>,
    /// Reboot vehicle ID (system id) T seconds after start, e.g. 1@12.5 (repeatable).
    #[arg(long, value_parser = parse_id_at)]
    pub reboot: Vec<(u8, Duration)>,
    /// Default rate of LOCAL_POSITION_NED and GLOBAL_POSITION_INT before
    /// anyone asks, Hz (0 = only on request).
    #[arg(long, default_value_t = 4.0)]
    pub telemetry_hz: f64,
    /// Physics rate, Hz.
    #[arg(long, default_value_t = 100.0)]
    pub physics_hz: f64,
    /// Reference point of the fleet: LAT,LON,ALT (degrees, degrees, metres AMSL).
    #[arg(long, value_parser = parse_origin, default_value = "47.397742,8.545594,488")]
    pub origin: GeoPoint,
    /// Spawn spacing along east, metres.
    #[arg(long, default_value_t = 5.0)]
    pub spacing: f64,
    /// Standard deviation of position noise, metres.
    #[arg(long, default_value_t = 0.0)]
    pub noise: f64,
    /// Seed of noise and loss.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long)]
    pub seconds: Option<f64>,
}

/// Parse `ID@T` (system id, seconds).
pub fn parse_id_at(s: &str) -> Result<(u8, Duration), String> {
    let (id, t) = s
        .split_once('@')
        .ok_or_else(|| format!("{s:?}: expected ID@T, e.g. 2@30"))?;
    let id: u8 = id
        .trim()
        .parse()
        .map_err(|_| format!("{s:?}: ID must be a system id 1..=254"))?;
    let t: f64 = t
        .trim()
        .parse()
        .map_err(|_| format!("{s:?}: T must be seconds"))?;
    if id == 0 {
        return Err(format!("{s:?}: system ids start at 1"));
    }
    if !(0.0..1e9).contains(&t) {
        return Err(format!("{s:?}: T must be a non-negative number of seconds"));
    }
    Ok((id, Duration::from_secs_f64(t)))
}

/// Parse `LAT,LON,ALT`.
pub fn parse_origin(s: &str) -> Result<GeoPoint, String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let [lat, lon, alt] = parts.as_slice() else {
        return Err(format!("{s:?}: expected LAT,LON,ALT"));
    };
    let num = |x: &str| x.parse::<f64>().ok().filter(|v| v.is_finite());
    match (num(lat), num(lon), num(alt)) {
        (Some(lat_deg), Some(lon_deg), Some(alt_m))
            if lat_deg.abs() < 89.0 && lon_deg.abs() <= 180.0 =>
        {
            Ok(GeoPoint {
                lat_deg,
                lon_deg,
                alt_m,
            })
        }
        _ => Err(format!(
            "{s:?}: latitude within +-89, longitude within +-180, all numbers"
        )),
    }
}

impl SitlArgs {
    /// The fleet these arguments describe.
    pub fn fleet_config(&self) -> FleetConfig {
        let mut c = FleetConfig {
            vehicles: self.vehicles,
            personality: self.personality,
            listen_base: self.listen_base,
            send_base: self.send_base,
            bind: self.bind,
            loss_in_pct: self.loss_in,
            loss_out_pct: self.loss_out,
            latency: Duration::from_millis(self.latency_ms),
            kills: self.kill.clone(),
            reboots: self.reboot.clone(),
            reference: self.origin,
            spacing_m: self.spacing,
            seed: self.seed,
            ..FleetConfig::default()
        };
        c.kinematics.physics_hz = self.physics_hz;
        c.telemetry.position_hz = self.telemetry_hz;
        c.noise.position_std_m = self.noise;
        c.noise.seed = self.seed;
        c
    }
}

/// Run the fleet until `shutdown` completes (or `--seconds` elapse).
pub async fn run(
    args: SitlArgs,
    shutdown: impl Future<Output = ()>,
) -> Result<FleetStats, SitlError> {
    let cfg = args.fleet_config();
    cfg.validate()?;
    tracing::info!(
        vehicles = cfg.vehicles,
        personality = ?cfg.personality,
        listen = %cfg.listen_addr(0),
        send_base = cfg.send_base,
        "sitl fleet starting"
    );
    let limit = args
        .seconds
        .filter(|s| s.is_finite() && *s >= 0.0)
        .and_then(|s| Duration::try_from_secs_f64(s).ok());
    let stop = async move {
        match limit {
            Some(d) => {
                tokio::select! {
                    _ = shutdown => {}
                    _ = tokio::time::sleep(d) => {}
                }
            }
            None => shutdown.await,
        }
    };
    let stats = run_fleet(cfg, stop).await?;
    let t = stats.total();
    tracing::info!(
        datagrams_in = t.datagrams_in,
        datagrams_out = t.datagrams_out,
        lost_in = t.lost_in,
        lost_out = t.lost_out,
        frames_ok = t.decode.frames_ok,
        frames_rejected = t.decode.rejected(),
        junk_bytes = t.decode.junk_bytes,
        "sitl fleet stopped"
    );
    Ok(stats)
}

/// The blocking entry point `main` calls: builds a tokio runtime, runs the
/// fleet until Ctrl-C or SIGTERM (or `--seconds`), prints a summary line to
/// stderr.
pub fn main(args: SitlArgs) -> Result<FleetStats, SitlError> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(SitlError::Runtime)?;
    rt.block_on(async move {
        let shutdown = async {
            #[cfg(unix)]
            {
                use tokio::signal::unix::{signal, SignalKind};
                match signal(SignalKind::terminate()) {
                    Ok(mut term) => {
                        tokio::select! {
                            _ = tokio::signal::ctrl_c() => {}
                            _ = term.recv() => {}
                        }
                    }
                    Err(_) => {
                        let _ = tokio::signal::ctrl_c().await;
                    }
                }
            }
            #[cfg(not(unix))]
            {
                let _ = tokio::signal::ctrl_c().await;
            }
        };
        let stats = run(args, shutdown).await?;
        let t = stats.total();
        eprintln!(
            "sitl: {} vehicles, {} datagrams in ({} lost), {} out ({} lost), {} frames ok, {} rejected, {} junk bytes",
            stats.vehicles.len(),
            t.datagrams_in,
            t.lost_in,
            t.datagrams_out,
            t.lost_out,
            t.decode.frames_ok,
            t.decode.rejected(),
            t.decode.junk_bytes
        );
        Ok(stats)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn id_at_parses_and_refuses_nonsense() {
        assert_eq!(parse_id_at("2@30"), Ok((2, Duration::from_secs(30))));
        assert_eq!(
            parse_id_at("1@12.5"),
            Ok((1, Duration::from_millis(12_500)))
        );
        assert!(parse_id_at("0@1").is_err());
        assert!(parse_id_at("2").is_err());
        assert!(parse_id_at("2@-1").is_err());
        assert!(parse_id_at("2@nan").is_err());
        assert!(parse_id_at("300@1").is_err());
    }

    #[test]
    fn origin_parses() {
        let g = parse_origin("47.1, 8.2, 400").expect("valid");
        assert_eq!((g.lat_deg, g.lon_deg, g.alt_m), (47.1, 8.2, 400.0));
        assert!(parse_origin("95,0,0").is_err());
        assert!(parse_origin("1,2").is_err());
    }
}
