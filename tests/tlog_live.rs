//! A live run (the demo's SITL fleet and daemon over loopback UDP) writes a
//! `.tlog` per autopilot link and the fleet CSV log; pymavlink, an
//! independent MAVLink implementation, reads the tlog and finds the
//! expected messages in the expected numbers.
#![allow(clippy::unwrap_used)]

mod interop_python;

use formationd::demo::{self, DemoOptions};
use formationd_sitl::Personality;

const COUNT: &str = r#"
import sys, collections
from pymavlink import mavutil
m = mavutil.mavlink_connection(sys.argv[1], dialect="common", robust_parsing=True)
counts = collections.Counter()
first = last = None
while True:
    msg = m.recv_match()
    if msg is None:
        break
    t = getattr(msg, "_timestamp", None)
    if t is not None:
        first = t if first is None else first
        last = t
    counts[(msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent())] += 1
for (k, s, c), n in sorted(counts.items()):
    print(k, s, c, n)
print("SPAN", last - first)
"#;

#[test]
fn pymavlink_reads_the_tlog_of_a_live_run() {
    let python = interop_python::python();
    let dir = std::env::temp_dir().join(format!("formationd-tlog-live-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let seconds = 10.0;
    rt.block_on(demo::run(
        DemoOptions {
            vehicles: 2,
            personality: Personality::Px4,
            seconds,
            report: Some(dir.clone()),
        },
        std::future::pending(),
    ))
    .unwrap();
    let tlog = dir.join("tlog").join("v1.tlog");
    let out = std::process::Command::new(&python)
        .args(["-c", COUNT, tlog.to_str().unwrap()])
        .env("MAVLINK20", "1")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let count = |kind: &str, sys: u32, comp: u32| -> u64 {
        text.lines()
            .find_map(|l| {
                let w: Vec<&str> = l.split_whitespace().collect();
                (w.len() == 4
                    && w[0] == kind
                    && w[1] == sys.to_string()
                    && w[2] == comp.to_string())
                .then(|| w[3].parse().unwrap())
            })
            .unwrap_or(0)
    };
    let span: f64 = text
        .lines()
        .find_map(|l| l.strip_prefix("SPAN ").map(|x| x.parse().unwrap()))
        .unwrap();
    // The run lasted about `seconds`; the tlog covers it.
    assert!(
        span > seconds - 2.0 && span < seconds + 5.0,
        "span {span}\n{text}"
    );
    // The autopilot's heartbeat at 1 Hz, its positions at the control rate
    // (20 Hz, asked for with SET_MESSAGE_INTERVAL).
    let hb = count("HEARTBEAT", 1, 1) as f64;
    assert!(
        (hb - span).abs() <= 2.0,
        "{hb} heartbeats in {span} s\n{text}"
    );
    let pos = count("LOCAL_POSITION_NED", 1, 1) as f64;
    assert!(
        pos > 0.8 * 20.0 * (span - 1.5) && pos < 1.1 * 20.0 * span,
        "{pos} positions in {span} s\n{text}"
    );
    // Ours: heartbeat at 1 Hz and a setpoint every tick once positions flow.
    let our_hb = count("HEARTBEAT", 1, 191) as f64;
    assert!((our_hb - span).abs() <= 2.0, "{our_hb}\n{text}");
    let sp = count("SET_POSITION_TARGET_LOCAL_NED", 1, 191) as f64;
    assert!(
        sp > 0.8 * 20.0 * (span - 1.5) && sp < 1.1 * 20.0 * span,
        "{sp} setpoints in {span} s\n{text}"
    );
    // Commands were acknowledged, one ack each at most.
    let cmds = count("COMMAND_LONG", 1, 191);
    let acks = count("COMMAND_ACK", 1, 1);
    assert!(
        acks > 0 && acks <= cmds,
        "{acks} acks for {cmds} commands\n{text}"
    );
    // The CSV log is there too, with the shared header.
    let csv = std::fs::read_to_string(dir.join("log.csv")).unwrap();
    assert!(csv.starts_with(formationd::log::LOG_HEADER));
    assert!(csv.lines().count() > 100);
}
