//! A `.tlog` written by `TlogWriter` reads back in pymavlink, an independent
//! MAVLink implementation (the one behind `mavlogdump.py`): same messages,
//! same senders, same timestamps.
//!
//! Needs `FORMATIOND_PYTHON` pointing at a Python with pymavlink, as
//! `./test.sh` sets up; without it the test fails and says what to install.
#![allow(clippy::unwrap_used)]

mod interop_python;

use std::process::Command;

use formationd::tlog::TlogWriter;
use mavlink::dialects::common::{self, MavMessage};
use mavlink::MavHeader;

const READER: &str = r#"
import os, sys
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
m = mavutil.mavlink_connection(sys.argv[1], dialect="common")
while True:
    msg = m.recv_match(blocking=False)
    if msg is None:
        break
    extra = ""
    if msg.get_type() == "LOCAL_POSITION_NED":
        extra = " x=%.3f" % msg.x
    print("%s sys=%d comp=%d t=%d%s" % (msg.get_type(), msg.get_srcSystem(),
          msg.get_srcComponent(), round(msg._timestamp * 1e6), extra))
"#;

#[test]
fn pymavlink_reads_our_tlog() {
    let python = interop_python::python();
    let dir = std::env::temp_dir().join(format!("formationd-tlog-py-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("flight.tlog");
    let t0 = 1_765_000_000_000_000u64;
    let mut want = Vec::new();
    {
        let mut w = TlogWriter::create(&path).unwrap();
        for k in 0..30u8 {
            let (sysid, msg) = if k % 3 == 0 {
                (
                    1,
                    MavMessage::HEARTBEAT(common::HEARTBEAT_DATA {
                        custom_mode: 0,
                        mavtype: common::MavType::MAV_TYPE_QUADROTOR,
                        autopilot: common::MavAutopilot::MAV_AUTOPILOT_PX4,
                        base_mode: common::MavModeFlag::empty(),
                        system_status: common::MavState::MAV_STATE_STANDBY,
                        mavlink_version: 3,
                    }),
                )
            } else {
                (
                    2,
                    MavMessage::LOCAL_POSITION_NED(common::LOCAL_POSITION_NED_DATA {
                        time_boot_ms: u32::from(k) * 100,
                        x: f32::from(k) * 0.5,
                        y: 0.0,
                        z: -10.0,
                        vx: 0.0,
                        vy: 0.0,
                        vz: 0.0,
                    }),
                )
            };
            let header = MavHeader {
                system_id: sysid,
                component_id: 1,
                sequence: k,
            };
            let mut frame = Vec::new();
            mavlink::write_v2_msg(&mut frame, header, &msg).unwrap();
            let t = t0 + u64::from(k) * 100_000;
            w.write_frame(t, &frame).unwrap();
            want.push(match msg {
                MavMessage::HEARTBEAT(_) => format!("HEARTBEAT sys=1 comp=1 t={t}"),
                _ => format!(
                    "LOCAL_POSITION_NED sys=2 comp=1 t={t} x={:.3}",
                    f32::from(k) * 0.5
                ),
            });
        }
        w.flush().unwrap();
    }
    let out = Command::new(&python)
        .arg("-c")
        .arg(READER)
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got: Vec<String> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect();
    assert_eq!(got, want);
}
