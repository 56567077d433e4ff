//! Interop: `formationd sitl` driven by pymavlink, an independent MAVLink
//! implementation, for both personalities (tests/interop/sitl_interop.py
//! says what is checked).
//!
//! Needs the Python environment `./test.sh` creates (`FORMATIOND_PYTHON`,
//! with pymavlink). Without it this test fails and says so: it never skips.
//! Port bases are picked outside the OS ephemeral range and checked free by
//! binding, so parallel tests cannot collide with them; both personalities
//! run at once to keep the test short.
#![allow(clippy::unwrap_used)]

use std::net::UdpSocket;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const SCRIPT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/interop/sitl_interop.py");
const VEHICLES: u16 = 2;
const SPACING_M: f64 = 5.0;
/// Bound on one interop run (each takes about 20 s).
const RUN_LIMIT: Duration = Duration::from_secs(50);

fn python() -> PathBuf {
    let py = std::env::var_os("FORMATIOND_PYTHON").unwrap_or_else(|| {
        panic!("FORMATIOND_PYTHON is not set: run ./test.sh, which creates the pymavlink environment in .venv")
    });
    let ok = Command::new(&py)
        .args(["-c", "import pymavlink"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(
        ok,
        "{py:?} cannot import pymavlink: run ./test.sh, which installs it into .venv"
    );
    PathBuf::from(py)
}

/// `count` consecutive UDP ports on loopback that are free right now, below
/// the ephemeral range (32768+) that port-0 binds draw from.
fn free_block(count: u16, salt: u32) -> u16 {
    let mut x = std::process::id()
        .wrapping_mul(2_654_435_761)
        .wrapping_add(salt.wrapping_mul(40_503));
    for _ in 0..500 {
        x = x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
        let base = 20_000 + (x >> 8) as u16 % 12_000;
        let held: Vec<_> = (0..count)
            .map_while(|i| UdpSocket::bind(("127.0.0.1", base + i)).ok())
            .collect();
        if held.len() == usize::from(count) {
            return base;
        }
    }
    panic!("no block of {count} free UDP ports found");
}

struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn start(personality: &str, listen_base: u16, send_base: u16) -> (Reaped, Reaped) {
    let sitl = Command::new(env!("CARGO_BIN_EXE_formationd"))
        .args(["sitl", "--personality", personality])
        .args(["--vehicles", &VEHICLES.to_string()])
        .args(["--listen-base", &listen_base.to_string()])
        .args(["--send-base", &send_base.to_string()])
        .args(["--spacing", &SPACING_M.to_string()])
        .args(["--seconds", "58"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start formationd sitl");
    let py = Command::new(python())
        .arg(SCRIPT)
        .args(["--personality", personality])
        .args(["--listen-base", &listen_base.to_string()])
        .args(["--send-base", &send_base.to_string()])
        .args(["--spacing", &SPACING_M.to_string()])
        .env("MAVLINK20", "1")
        .env("MAVLINK_DIALECT", "common")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start the interop script");
    (Reaped(sitl), Reaped(py))
}

fn finish(personality: &str, mut sitl: Reaped, mut py: Reaped, t0: Instant) -> Result<(), String> {
    let status = loop {
        if let Some(s) = py.0.try_wait().unwrap() {
            break Some(s);
        }
        if t0.elapsed() > RUN_LIMIT {
            break None;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let _ = sitl.0.kill();
    let _ = py.0.kill();
    let out = py.0.wait_with_output_lossy();
    let sitl_err = sitl.0.wait_with_output_lossy();
    match status {
        Some(s) if s.success() => Ok(()),
        Some(s) => Err(format!(
            "{personality}: interop script failed ({s}):\n{out}\n--- formationd sitl stderr ---\n{sitl_err}"
        )),
        None => Err(format!("{personality}: interop script did not finish in {RUN_LIMIT:?}:\n{out}")),
    }
}

trait LossyOutput {
    fn wait_with_output_lossy(&mut self) -> String;
}

impl LossyOutput for Child {
    fn wait_with_output_lossy(&mut self) -> String {
        use std::io::Read;
        let mut s = String::new();
        if let Some(mut o) = self.stdout.take() {
            let _ = o.read_to_string(&mut s);
        }
        if let Some(mut e) = self.stderr.take() {
            let _ = e.read_to_string(&mut s);
        }
        let _ = self.wait();
        s
    }
}

#[test]
fn pymavlink_flies_both_personalities() {
    let _ = python();
    // One block of 4 * VEHICLES ports: listen and send ranges of both fleets,
    // VEHICLES apart, so no range overlaps another.
    let base = free_block(4 * VEHICLES, 1);
    let t0 = Instant::now();
    let (px4_sitl, px4_py) = start("px4", base, base + VEHICLES);
    let (ap_sitl, ap_py) = start("ardupilot", base + 2 * VEHICLES, base + 3 * VEHICLES);
    let px4 = finish("px4", px4_sitl, px4_py, t0);
    let ap = finish("ardupilot", ap_sitl, ap_py, t0);
    let errors: Vec<String> = [px4, ap].into_iter().filter_map(Result::err).collect();
    assert!(errors.is_empty(), "{}", errors.join("\n\n"));
}
