//! SITL plus daemon (fleet shape) over real loopback UDP at N vehicles and
//! 20 Hz: CPU per second of flight, peak memory, tick duration and
//! lateness, late ticks. A bench binary that prints a table:
//!
//!     cargo bench --bench sitl_daemon                 # 8, 100 and 250 vehicles, 30 s each
//!     cargo bench --bench sitl_daemon -- 250 60       # one size, 60 s
//!
//! CPU and memory are the whole process (SITL fleet and daemon together),
//! read from /proc/self.
#![allow(clippy::unwrap_used, missing_docs)]

use std::time::{Duration, Instant};

use formationd::daemon::Daemon;
use formationd::demo::{demo_config, free_bases};
use formationd::link::{self, RunOptions, Watch};
use formationd_sitl::{Fleet, FleetConfig, Personality};

struct StopAt(Duration);

impl Watch for StopAt {
    fn tick(&mut self, now: Duration, _daemon: &Daemon) -> bool {
        now >= self.0
    }
}

/// Process CPU time (user + system), seconds, from /proc/self/stat.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap();
    // Fields after the command name in parentheses.
    let rest = &stat[stat.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap();
    ticks / 100.0
}

/// Peak resident memory, MB, from /proc/self/status.
fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|kb| kb.parse::<f64>().ok())
        .map(|kb| kb / 1024.0)
        .unwrap_or(f64::NAN)
}

fn run(n: usize, seconds: u64) {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let (listen, send) = free_bases(n).expect("free ports");
    let fleet_cfg = FleetConfig {
        vehicles: n,
        personality: Personality::Px4,
        listen_base: listen,
        send_base: send,
        ..FleetConfig::default()
    };
    let r = fleet_cfg.reference;
    let mut config = demo_config(
        n,
        listen,
        send,
        formationd::config::FleetOrigin {
            lat: r.lat_deg,
            lon: r.lon_deg,
            alt: r.alt_m,
        },
    )
    .unwrap();
    // A sphere sized for the team (a quarter of its capacity, SPEC 6).
    let r_star = (3.0 * (n as f64).sqrt() / 2.0).max(20.0);
    config.formation.shape.r_star = r_star;
    config.centre.motion = formationd::config::CentreMotion::Static(formationd::field::Vec3::new(
        0.0,
        2.5 * (n as f64 - 1.0),
        -(r_star + 10.0),
    ));
    if let Some(f) = config.flight.as_mut() {
        f.daemon.status_interval = 1e6;
    }
    let (cpu0, t0) = (cpu_seconds(), Instant::now());
    let report = rt.block_on(async {
        let fleet = Fleet::spawn(fleet_cfg).await.unwrap();
        let rep = link::run(
            &config,
            RunOptions::default(),
            std::future::pending(),
            StopAt(Duration::from_secs(seconds)),
        )
        .await
        .unwrap();
        let _ = fleet.shutdown().await;
        rep
    });
    let wall = t0.elapsed().as_secs_f64();
    let cpu = cpu_seconds() - cpu0;
    println!(
        "| {n} | {seconds} | {:.3} | {:.1} | {:.3} / {:.3} | {:.2} / {:.2} | {:.1} / {:.1} | {} of {} | {:.1} |",
        cpu / wall,
        peak_rss_mb(),
        report.tick_ms.0,
        report.tick_ms.1,
        report.lateness_ms.0,
        report.lateness_ms.1,
        report.pos_to_setpoint_ms.0,
        report.pos_to_setpoint_ms.1,
        report.late_ticks,
        report.ticks,
        report.setpoint_rate,
    );
}

fn main() {
    // `cargo bench` passes --bench; ignore flags.
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let sizes: Vec<usize> = match args.first() {
        Some(n) => vec![n.parse().expect("vehicles")],
        None => vec![8, 100, 250],
    };
    let seconds: u64 = args
        .get(1)
        .map(|s| s.parse().expect("seconds"))
        .unwrap_or(30);
    println!("| vehicles | seconds | CPU (cores) | peak RSS (MB) | tick ms p50 / p99 | lateness ms p50 / p99 | position to setpoint ms p50 / p99 | late ticks | setpoints Hz/vehicle |");
    println!("|---|---|---|---|---|---|---|---|---|");
    for n in sizes {
        run(n, seconds);
    }
}
