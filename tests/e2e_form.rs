//! End to end over real loopback UDP with the real binaries: `formationd
//! sitl` as one child process, `formationd run CONFIG` as another, the
//! operator's view through the control socket (`formationd ctl`).
//!
//! Each test: the fleet takes off (engage = auto) and forms (`ctl status`
//! says `formed: true`, with every vehicle in OFFBOARD/GUIDED and in the
//! band of the demo formation); then SIGTERM makes the daemon command hold on
//! every vehicle and exit 0, and the vehicles' own heartbeats, read on the
//! ports the daemon has left, say they are holding, armed, in the air.
#![allow(clippy::unwrap_used)]

mod common_e2e;

use std::time::{Duration, Instant};

use common_e2e::*;

/// Metres: the demo formation (config/demo.toml) for the band check.
const R_STAR: f64 = 20.0;
const DR: f64 = 2.0;
const CENTRE: [f64; 3] = [0.0, 17.5, 30.0];

fn in_band(p: [f64; 3]) -> bool {
    let r = ((p[0] - CENTRE[0]).powi(2) + (p[1] - CENTRE[1]).powi(2) + (p[2] - CENTRE[2]).powi(2))
        .sqrt();
    let tol = 0.01 * R_STAR;
    // ctl prints positions to 1 cm: allow that rounding.
    (R_STAR - DR - tol - 0.02..=R_STAR + DR + tol + 0.02).contains(&r)
}

fn take_off_form_and_hold(n: usize, personality: &str) {
    let _serial = serial();
    let t0 = Instant::now();
    let dir = TempDir::new(&format!("form-{personality}"));
    let ports = Ports::find(n, 0);
    let links = fleet_links(n, ports);
    let sock = dir.path().join("ctl.sock");
    let config = write_config(
        dir.path(),
        "fleet.toml",
        &daemon_config(&sock, &links, None),
    );

    let sitl = start_sitl(dir.path(), n, personality, ports, &[]);
    let daemon = Proc::formationd(
        "daemon",
        dir.path(),
        &["run".into(), config.display().to_string()],
    );

    // Forming takes about 21 s of simulated flight (take-off to 5 m, then
    // up to the band at 10..50 m, v_max 5 m/s); the test stays under 30 s.
    let formed = poll_until(
        Duration::from_secs(27),
        &format!("{n} {personality} vehicles formed"),
        || {
            sitl.assert_running();
            daemon.assert_running();
            let s = parse_status(&ctl(&sock, "status")?)?;
            s.formed.then_some(s)
        },
        || format!("{}{}", daemon.logs(), sitl.logs()),
    );
    let formed_at = t0.elapsed();

    // What formed means, checked independently of the daemon's verdict.
    assert_eq!(formed.vehicles.len(), n, "{formed:?}");
    let offboard = if personality == "px4" {
        "OFFBOARD"
    } else {
        "GUIDED"
    };
    for v in &formed.vehicles {
        assert_eq!(v.link, "Up", "{v:?}");
        assert_eq!(v.mode, offboard, "{v:?}");
        assert!(v.armed, "{v:?}");
        assert_eq!(v.phase, "Field", "{v:?}");
        let p = v.position.unwrap_or_else(|| panic!("no position: {v:?}"));
        assert!(in_band(p), "{} not in the band at {p:?}", v.name);
    }
    for (k, a) in formed.vehicles.iter().enumerate() {
        for b in &formed.vehicles[k + 1..] {
            let (pa, pb) = (a.position.unwrap(), b.position.unwrap());
            let d = ((pa[0] - pb[0]).powi(2) + (pa[1] - pb[1]).powi(2) + (pa[2] - pb[2]).powi(2))
                .sqrt();
            assert!(d >= 3.0, "{} and {} are {d:.2} m apart", a.name, b.name);
        }
    }

    // The operator's tool reads the same socket.
    let (ok, text) = ctl_bin(&sock, &["status"]);
    assert!(ok, "formationd ctl status failed: {text}");
    assert_eq!(text.lines().count(), n + 1, "{text}");
    assert!(text.lines().any(|l| l.starts_with("formed: ")), "{text}");

    // SIGTERM: hold on every engaged vehicle, acks awaited, exit 0.
    daemon.terminate();
    let status = daemon.wait_exit(Duration::from_secs(6));
    assert!(status.success(), "daemon exit {status}\n{}", daemon.logs());
    let log = daemon.stderr();
    assert!(
        log.contains("shutting down: holding engaged vehicles"),
        "{}",
        daemon.logs()
    );
    assert_eq!(
        log.matches("shutdown: commanding hold").count(),
        n,
        "one hold per vehicle\n{}",
        daemon.logs()
    );
    assert!(
        !log.contains("not every hold was acknowledged"),
        "{}",
        daemon.logs()
    );
    assert!(
        daemon.stdout().contains("formed at"),
        "run summary: {}",
        daemon.stdout()
    );
    assert!(!sock.exists(), "control socket left behind");

    // The vehicles themselves: holding, still armed (in the air).
    let hbs = heartbeats(&links, Duration::from_secs(4));
    for (v, hb) in links.iter().zip(&hbs) {
        let hb = hb.unwrap_or_else(|| panic!("no heartbeat from system {}", v.sysid));
        assert!(hb.armed, "system {} disarmed after shutdown", v.sysid);
        if personality == "px4" {
            assert_eq!(hb.autopilot, 12);
            assert!(
                px4_is_loiter(hb.custom_mode),
                "system {} not in AUTO.LOITER: custom_mode {:#x}",
                v.sysid,
                hb.custom_mode
            );
        } else {
            // GUIDED would stay GUIDED without setpoints: BRAKE is only
            // there because the daemon commanded it.
            assert_eq!(hb.autopilot, 3);
            assert_eq!(
                hb.custom_mode, ARDUPILOT_BRAKE,
                "system {} not in BRAKE",
                v.sysid
            );
        }
    }
    sitl.assert_running();
    // Reported, not asserted (see the e2e report): pairs closer than
    // dr_avoid while forming, as the daemon's separation monitor logs them.
    let close: Vec<&str> = log.lines().filter(|l| l.contains("separation:")).collect();
    eprintln!(
        "{n} {personality}: formed after {:.1} s, test {:.1} s; {} separation warnings{}",
        formed_at.as_secs_f64(),
        t0.elapsed().as_secs_f64(),
        close.len(),
        close
            .first()
            .map(|l| format!(", first: {l}"))
            .unwrap_or_default()
    );
}

#[test]
fn px4_fleet_of_8_takes_off_forms_and_holds_on_sigterm() {
    take_off_form_and_hold(8, "px4");
}

#[test]
fn ardupilot_fleet_of_6_takes_off_forms_and_holds_on_sigterm() {
    take_off_form_and_hold(6, "ardupilot");
}
