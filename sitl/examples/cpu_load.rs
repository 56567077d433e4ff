//! Load client for measuring the SITL's CPU use (not a test).
//!
//! ```text
//! cargo build --release -p formationd --bin formationd
//! cargo run --release -p formationd-sitl --example cpu_load -- \
//!     200 20000 21000 50 30 ./target/release/formationd
//! ```
//!
//! Arguments: vehicles, listen_base, send_base, rate_hz, seconds, and the
//! `formationd` binary. It starts `formationd sitl` (PX4 personality) with
//! those bases, binds `send_base + i` (where PX4 vehicles send), asks every
//! vehicle for LOCAL_POSITION_NED at `rate_hz` with
//! MAV_CMD_SET_MESSAGE_INTERVAL (again each second until it arrives),
//! counts what arrives for `seconds` after a 3 s warm-up, and reads the
//! fleet process's CPU time from `/proc/PID/stat` at the start and end of
//! that window.
#![allow(clippy::unwrap_used)]

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use formationd_sitl::codec;
use formationd_sitl::MavMessage;
use mavlink::dialects::common::{MavCmd, COMMAND_LONG_DATA};
use mavlink::MavHeader;

fn cpu_ticks(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which is in parentheses).
    let rest = s.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the whole line: 12 and 13 here.
    let utime: u64 = f.get(11)?.parse().ok()?;
    let stime: u64 = f.get(12)?.parse().ok()?;
    Some(utime + stime)
}

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let arg = |i: usize, d: u64| a.get(i).and_then(|s| s.parse().ok()).unwrap_or(d);
    let n = arg(1, 200) as u16;
    let listen_base = arg(2, 20_000) as u16;
    let send_base = arg(3, 21_000) as u16;
    let rate_hz = arg(4, 50) as f32;
    let seconds = arg(5, 30);
    let bin = a
        .get(6)
        .cloned()
        .unwrap_or_else(|| "./target/release/formationd".into());

    let socks: Vec<UdpSocket> = (0..n)
        .map(|i| {
            let s = UdpSocket::bind(("127.0.0.1", send_base + i)).unwrap();
            s.set_nonblocking(true).unwrap();
            s
        })
        .collect();
    let mut child = std::process::Command::new(&bin)
        .args(["sitl", "--vehicles", &n.to_string()])
        .args(["--listen-base", &listen_base.to_string()])
        .args(["--send-base", &send_base.to_string()])
        .args(["--seconds", &(seconds + 10).to_string()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start formationd sitl");
    let pid = Some(child.id());
    let header = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    let request = |i: u16| {
        let mut b = Vec::new();
        let m = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            param1: 32.0,
            param2: 1e6 / rate_hz,
            target_system: (i + 1) as u8,
            target_component: 1,
            ..Default::default()
        });
        codec::encode_v2(&mut b, header, &m);
        let _ = socks[usize::from(i)].send_to(&b, ("127.0.0.1", listen_base + i));
    };
    let mut counts = vec![0u64; usize::from(n)];
    let mut buf = [0u8; 2048];
    let warmup = Duration::from_secs(3);
    let t0 = Instant::now();
    let mut next_request = t0;
    let mut window: Option<(Instant, Option<u64>)> = None;
    loop {
        let now = Instant::now();
        if now >= next_request {
            for i in 0..n {
                if window.is_none() || counts[usize::from(i)] == 0 {
                    request(i);
                }
            }
            next_request = now + Duration::from_secs(1);
        }
        if window.is_none() && now - t0 >= warmup {
            counts.iter_mut().for_each(|c| *c = 0);
            window = Some((now, pid.and_then(cpu_ticks)));
        }
        if let Some((w0, _)) = window {
            if now - w0 >= Duration::from_secs(seconds) {
                break;
            }
        }
        let mut idle = true;
        for (i, s) in socks.iter().enumerate() {
            while let Ok((len, _)) = s.recv_from(&mut buf) {
                idle = false;
                codec::decode_datagram(&buf[..len], |_, m| {
                    if matches!(m, MavMessage::LOCAL_POSITION_NED(_)) && window.is_some() {
                        counts[i] += 1;
                    }
                });
            }
        }
        if idle {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    let (w0, c0) = window.unwrap();
    let elapsed = w0.elapsed().as_secs_f64();
    let total: u64 = counts.iter().sum();
    let min = counts.iter().min().copied().unwrap_or(0) as f64 / elapsed;
    let max = counts.iter().max().copied().unwrap_or(0) as f64 / elapsed;
    println!(
        "{n} vehicles, {elapsed:.1} s: {total} LOCAL_POSITION_NED, {:.1} Hz per vehicle on average (min {min:.1}, max {max:.1}; asked {rate_hz})",
        total as f64 / elapsed / f64::from(n)
    );
    if let (Some(pid), Some(c0)) = (pid, c0) {
        if let Some(c1) = cpu_ticks(pid) {
            // Linux reports in clock ticks of 1/100 s (USER_HZ).
            let cpu_s = (c1 - c0) as f64 / 100.0;
            println!(
                "fleet pid {pid}: {cpu_s:.2} s CPU in {elapsed:.1} s = {:.1} % of one core",
                100.0 * cpu_s / elapsed
            );
        }
    }
    let _ = child.kill();
    let _ = child.wait();
}
