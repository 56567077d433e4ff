//! One daemon per vehicle (the field-trial shape, SPEC 3.3): four
//! `formationd run` processes, each with ONE `[[vehicle]]` and a `[peers]`
//! block sending its vehicle's fleet-frame position to the other three over
//! loopback UDP, against one 4-vehicle `formationd sitl`.
//!
//! A per-vehicle daemon's `formed` is computed over its team: its own
//! vehicle plus the peers it hears (active, not stale), every one in the
//! band and no pair closer than dr_avoid (src/daemon.rs `handle_tick`). The
//! test waits until all four daemons say `formed: true` in the same polling
//! round, checks that each heard its three peers, and that the vehicles are
//! spread as one team (without peers each daemon would fly its vehicle
//! straight into the band next to its neighbours on the spawn line, 5 m
//! apart). Then SIGTERM: each daemon holds its vehicle and exits 0.
#![allow(clippy::unwrap_used)]

mod common_e2e;

use std::net::{Ipv4Addr, SocketAddr};
use std::time::{Duration, Instant};

use common_e2e::*;

const N: usize = 4;

#[test]
fn four_per_vehicle_daemons_share_positions_and_form_as_one_team() {
    let _serial = serial();
    let t0 = Instant::now();
    let dir = TempDir::new("peers");
    let ports = Ports::find(N, N);
    let links = fleet_links(N, ports);
    let peer = |k: usize| SocketAddr::from((Ipv4Addr::LOCALHOST, ports.extra_base + k as u16));

    let sitl = start_sitl(dir.path(), N, "px4", ports, &[]);
    let mut socks = Vec::new();
    let mut daemons = Vec::new();
    for (k, link) in links.iter().enumerate() {
        let sock = dir.path().join(format!("ctl{k}.sock"));
        let others: Vec<SocketAddr> = (0..N).filter(|j| *j != k).map(peer).collect();
        let text = daemon_config(&sock, std::slice::from_ref(link), Some((peer(k), others)));
        let path = write_config(dir.path(), &format!("vehicle-{}.toml", k + 1), &text);
        daemons.push(Proc::formationd(
            &format!("daemon{}", k + 1),
            dir.path(),
            &["run".into(), path.display().to_string()],
        ));
        socks.push(sock);
    }
    let logs = || {
        let mut s = sitl.logs();
        for d in &daemons {
            s += &d.logs();
        }
        s
    };

    let statuses = poll_until(
        Duration::from_secs(27),
        "all four daemons formed",
        || {
            sitl.assert_running();
            let mut all = Vec::new();
            for (d, sock) in daemons.iter().zip(&socks) {
                d.assert_running();
                let s = parse_status(&ctl(sock, "status")?)?;
                if !s.formed {
                    return None;
                }
                all.push(s);
            }
            Some(all)
        },
        logs,
    );
    let formed_at = t0.elapsed();

    // Each daemon flies one vehicle, engaged, in the band.
    let mut pos = Vec::new();
    for (k, s) in statuses.iter().enumerate() {
        assert_eq!(s.vehicles.len(), 1, "{s:?}");
        let v = &s.vehicles[0];
        assert_eq!(v.sysid as usize, k + 1);
        assert_eq!(
            (v.mode.as_str(), v.phase.as_str()),
            ("OFFBOARD", "Field"),
            "{v:?}"
        );
        pos.push(v.position.unwrap());
    }
    // Spread as one team: every pair well apart (auto r_spacing for 4 is
    // about 35 m; the spawn line is 5 m).
    let mut min_pair = f64::INFINITY;
    for a in 0..N {
        for b in a + 1..N {
            let d = (0..3)
                .map(|i| (pos[a][i] - pos[b][i]).powi(2))
                .sum::<f64>()
                .sqrt();
            min_pair = min_pair.min(d);
        }
    }
    assert!(
        min_pair >= 10.0,
        "vehicles only {min_pair:.1} m apart: not spread as a team\n{pos:?}"
    );

    for d in &daemons {
        d.terminate();
    }
    for d in &daemons {
        let status = d.wait_exit(Duration::from_secs(6));
        assert!(status.success(), "exit {status}\n{}", d.logs());
        let log = d.stderr();
        // The status line (every 10 s) counts the peers heard.
        assert!(
            log.contains("peers: 3 known"),
            "a daemon did not hear its three peers\n{}",
            d.logs()
        );
        assert_eq!(
            log.matches("shutdown: commanding hold").count(),
            1,
            "{}",
            d.logs()
        );
        assert!(
            !log.contains("not every hold was acknowledged"),
            "{}",
            d.logs()
        );
    }
    sitl.assert_running();
    eprintln!(
        "4 per-vehicle daemons: formed after {:.1} s, smallest pair {min_pair:.1} m, test {:.1} s",
        formed_at.as_secs_f64(),
        t0.elapsed().as_secs_f64()
    );
}
