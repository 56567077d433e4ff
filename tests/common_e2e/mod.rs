//! Shared helpers of the end-to-end tests: child processes killed on drop,
//! temporary directories, free port ranges, the daemon's configuration, the
//! control socket and an independent MAVLink listener.
//!
//! Each `tests/e2e_*.rs` binary includes this module with `mod common_e2e;`;
//! not every binary uses every helper.
#![allow(dead_code, clippy::unwrap_used)]

use std::io::{Read, Write};
use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use mavlink::dialects::common::{MavMessage, MavModeFlag};

/// The SITL fleet's reference point (`formationd sitl --origin` default):
/// latitude, longitude (degrees), altitude (metres AMSL).
pub const SITL_REFERENCE: (f64, f64, f64) = (47.397742, 8.545594, 488.0);

/// The formation flown (the text of `config/demo.toml`).
pub const DEMO_TOML: &str = formationd::demo::DEMO_CONFIG;

static SERIAL: Mutex<()> = Mutex::new(());

/// Run the tests of one binary one at a time (a failed test must not
/// poison the others, so poisoning is ignored).
pub fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// A directory removed on drop.
pub struct TempDir(PathBuf);

impl TempDir {
    /// A fresh directory under the system temp dir, named for the test.
    pub fn new(name: &str) -> TempDir {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .subsec_nanos();
        let p = std::env::temp_dir().join(format!("fd-e2e-{name}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }

    /// Its path.
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A child process killed (SIGKILL) and reaped on drop, even when the test
/// panics. Its stdout and stderr go to files so that no pipe fills.
pub struct Proc {
    name: String,
    child: std::cell::RefCell<Option<Child>>,
    stdout: PathBuf,
    stderr: PathBuf,
}

impl Proc {
    /// Start `formationd ARGS` with logs in `dir`.
    pub fn formationd(name: &str, dir: &Path, args: &[String]) -> Proc {
        let stdout = dir.join(format!("{name}.out"));
        let stderr = dir.join(format!("{name}.err"));
        let child = Command::new(env!("CARGO_BIN_EXE_formationd"))
            .args(args)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&stdout).unwrap())
            .stderr(std::fs::File::create(&stderr).unwrap())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        Proc {
            name: name.into(),
            child: std::cell::RefCell::new(Some(child)),
            stdout,
            stderr,
        }
    }

    /// Its process id.
    pub fn pid(&self) -> u32 {
        self.child.borrow().as_ref().unwrap().id()
    }

    /// Exit status if it has exited.
    pub fn try_wait(&self) -> Option<ExitStatus> {
        self.child
            .borrow_mut()
            .as_mut()
            .unwrap()
            .try_wait()
            .unwrap()
    }

    /// Panic (with its logs) if it has exited.
    pub fn assert_running(&self) {
        if let Some(s) = self.try_wait() {
            panic!("{} exited early with {s}\n{}", self.name, self.logs());
        }
    }

    /// Send SIGTERM.
    pub fn terminate(&self) {
        let ok = Command::new("kill")
            .arg("-TERM")
            .arg(self.pid().to_string())
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill -TERM {} failed", self.pid());
    }

    /// Wait for exit up to `limit`; panic with the logs if it does not.
    pub fn wait_exit(&self, limit: Duration) -> ExitStatus {
        let deadline = Instant::now() + limit;
        loop {
            if let Some(s) = self.try_wait() {
                return s;
            }
            if Instant::now() > deadline {
                panic!(
                    "{} did not exit within {:.1} s\n{}",
                    self.name,
                    limit.as_secs_f64(),
                    self.logs()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Its stdout so far.
    pub fn stdout(&self) -> String {
        std::fs::read_to_string(&self.stdout).unwrap_or_default()
    }

    /// Its stderr (the tracing log) so far.
    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// Both, for failure messages (the tail of stderr).
    pub fn logs(&self) -> String {
        let err = self.stderr();
        let tail: Vec<&str> = err.lines().rev().take(60).collect();
        let tail: Vec<&str> = tail.into_iter().rev().collect();
        format!(
            "--- {} stdout ---\n{}--- {} stderr (tail) ---\n{}\n",
            self.name,
            self.stdout(),
            self.name,
            tail.join("\n")
        )
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.get_mut().take() {
            if c.try_wait().ok().flatten().is_none() {
                let _ = c.kill();
            }
            let _ = c.wait();
        }
    }
}

/// Port ranges for one test: the SITL's listen range `listen..listen+n`,
/// the daemon-side range `send..send+n`, and `extra` more ports from
/// `extra_base` (for peer sockets). Found free now, with a process- and
/// time-dependent start ([`formationd::demo::free_bases`]).
#[derive(Debug, Clone, Copy)]
pub struct Ports {
    pub listen: u16,
    pub send: u16,
    pub extra_base: u16,
}

impl Ports {
    /// Ranges for `n` vehicles and `extra` peer ports.
    pub fn find(n: usize, extra: usize) -> Ports {
        // free_bases(m) checks listen..listen+m and send..send+m, with the
        // two ranges apart: the SITL uses the first n of each, the peers
        // the rest of the first range.
        let (listen, send) = formationd::demo::free_bases(n + extra).expect("free loopback ports");
        Ports {
            listen,
            send,
            extra_base: listen + n as u16,
        }
    }
}

/// Start `formationd sitl` on these ports.
pub fn start_sitl(dir: &Path, n: usize, personality: &str, ports: Ports, extra: &[&str]) -> Proc {
    let mut args: Vec<String> = [
        "sitl",
        "--vehicles",
        &n.to_string(),
        "--personality",
        personality,
        "--listen-base",
        &ports.listen.to_string(),
        "--send-base",
        &ports.send.to_string(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args.extend(extra.iter().map(|s| s.to_string()));
    Proc::formationd("sitl", dir, &args)
}

/// One vehicle of a daemon's configuration.
#[derive(Debug, Clone, Copy)]
pub struct VehicleLink {
    /// System id (SITL index + 1).
    pub sysid: u8,
    /// The SITL vehicle's listen port.
    pub remote_port: u16,
    /// The daemon's fixed local port (the PX4 SITL vehicle's send target).
    pub local_port: u16,
}

/// The vehicles of a SITL fleet on `ports`.
pub fn fleet_links(n: usize, ports: Ports) -> Vec<VehicleLink> {
    (0..n)
        .map(|i| VehicleLink {
            sysid: (i + 1) as u8,
            remote_port: ports.listen + i as u16,
            local_port: ports.send + i as u16,
        })
        .collect()
}

/// A daemon configuration: the demo formation, the SITL reference as fleet
/// origin, frames from GPS_GLOBAL_ORIGIN, these vehicles, a control socket,
/// and an optional `[peers]` block (listen, send).
pub fn daemon_config(
    ctl_sock: &Path,
    vehicles: &[VehicleLink],
    peers: Option<(SocketAddr, Vec<SocketAddr>)>,
) -> String {
    let daemon_extra = format!(
        "[daemon]\ncontrol_socket = {:?}\n",
        ctl_sock.display().to_string()
    );
    assert!(
        DEMO_TOML.matches("[daemon]\n").count() == 1,
        "config/demo.toml has one [daemon] table"
    );
    let mut s = DEMO_TOML.replace("[daemon]\n", &daemon_extra);
    let (lat, lon, alt) = SITL_REFERENCE;
    s += &format!("\n[fleet_origin]\nlat = {lat}\nlon = {lon}\nalt = {alt}\n");
    for v in vehicles {
        s += &format!(
            "\n[[vehicle]]\nname = \"v{id}\"\nsysid = {id}\nconnection = \"udpout:127.0.0.1:{r}\"\nlocal_port = {l}\n",
            id = v.sysid,
            r = v.remote_port,
            l = v.local_port
        );
    }
    if let Some((listen, send)) = peers {
        let send: Vec<String> = send.iter().map(|a| format!("\"{a}\"")).collect();
        s += &format!(
            "\n[peers]\nlisten = \"{listen}\"\nsend = [{}]\n",
            send.join(", ")
        );
    }
    s
}

/// Write `text` to `dir/name`, check that the library loads it, return the path.
pub fn write_config(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    if let Err(e) = formationd::config::Config::load(&p) {
        panic!("test configuration does not load: {e}\n{text}");
    }
    p
}

/// One command over the daemon's control socket (the protocol of
/// `formationd ctl`: one line in, the answer until EOF). `None` while the
/// socket is not there or not answering.
pub fn ctl(sock: &Path, line: &str) -> Option<String> {
    let mut s = UnixStream::connect(sock).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(2))).ok()?;
    s.write_all(format!("{line}\n").as_bytes()).ok()?;
    s.shutdown(std::net::Shutdown::Write).ok()?;
    let mut out = String::new();
    s.read_to_string(&mut out).ok()?;
    (!out.is_empty()).then_some(out)
}

/// `formationd ctl SOCK ARGS` through the binary: (exit success, stdout).
pub fn ctl_bin(sock: &Path, args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_formationd"))
        .arg("ctl")
        .arg(sock)
        .args(args)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
    )
}

/// One vehicle line of `ctl status`.
#[derive(Debug, Clone, PartialEq)]
pub struct StatusLine {
    pub name: String,
    pub sysid: u8,
    pub link: String,
    pub mode: String,
    pub armed: bool,
    pub phase: String,
    /// Fleet frame: north, east, alt (up), metres.
    pub position: Option<[f64; 3]>,
}

/// `ctl status`, parsed.
#[derive(Debug, Clone, PartialEq)]
pub struct Status {
    pub vehicles: Vec<StatusLine>,
    pub formed: bool,
}

/// Parse the answer of `status` (see `link::control`).
pub fn parse_status(text: &str) -> Option<Status> {
    let mut vehicles = Vec::new();
    let mut formed = None;
    for line in text.lines() {
        if let Some(f) = line.strip_prefix("formed: ") {
            formed = Some(f.trim() == "true");
            continue;
        }
        let w: Vec<&str> = line.split_whitespace().collect();
        let at = |key: &str| w.iter().position(|x| *x == key);
        let (Some(si), Some(li), Some(mi), Some(pi), Some(qi)) = (
            at("sysid"),
            at("link"),
            at("mode"),
            at("phase"),
            at("position"),
        ) else {
            return None;
        };
        let position = match &w[qi + 1..] {
            ["n", n, "e", e, "alt", a] => Some([n.parse().ok()?, e.parse().ok()?, a.parse().ok()?]),
            _ => None,
        };
        vehicles.push(StatusLine {
            name: w[0].to_string(),
            sysid: w.get(si + 1)?.parse().ok()?,
            link: w.get(li + 1)?.to_string(),
            mode: w[mi + 1..pi - 1].join(" "),
            armed: *w.get(pi - 1)? == "armed",
            phase: w[pi + 1..qi].join(" "),
            position,
        });
    }
    Some(Status {
        vehicles,
        formed: formed?,
    })
}

/// Poll `f` every 100 ms until it returns `Some`, or panic with `what` and
/// `context()` after `limit`.
pub fn poll_until<T>(
    limit: Duration,
    what: &str,
    mut f: impl FnMut() -> Option<T>,
    context: impl Fn() -> String,
) -> T {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(x) = f() {
            return x;
        }
        if Instant::now() > deadline {
            panic!(
                "{what}: not within {:.1} s\n{}",
                limit.as_secs_f64(),
                context()
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// A vehicle's state as its own heartbeats say.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Heartbeat {
    pub sysid: u8,
    pub autopilot: u8,
    pub custom_mode: u32,
    pub armed: bool,
}

/// Listen on the daemon-side ports (after the daemon has exited and freed
/// them) for one autopilot HEARTBEAT of each vehicle, up to `limit`.
/// The PX4 SITL always sends there; the ArduPilot one answers the last
/// sender, which was the daemon on the same port.
pub fn heartbeats(links: &[VehicleLink], limit: Duration) -> Vec<Option<Heartbeat>> {
    let socks: Vec<UdpSocket> = links
        .iter()
        .map(|v| {
            let s = UdpSocket::bind(SocketAddr::from((Ipv4Addr::LOCALHOST, v.local_port)))
                .unwrap_or_else(|e| panic!("binding {} after the daemon left: {e}", v.local_port));
            s.set_nonblocking(true).unwrap();
            s
        })
        .collect();
    let mut seen: Vec<Option<Heartbeat>> = vec![None; links.len()];
    let deadline = Instant::now() + limit;
    let mut buf = [0u8; 2048];
    while Instant::now() < deadline && seen.iter().any(Option::is_none) {
        for (i, s) in socks.iter().enumerate() {
            while let Ok((n, _)) = s.recv_from(&mut buf) {
                formationd::link::decode_datagram(&buf[..n], |h, m| {
                    if let MavMessage::HEARTBEAT(hb) = m {
                        if h.system_id as u8 == links[i].sysid && h.component_id == 1 {
                            seen[i] = Some(Heartbeat {
                                sysid: h.system_id as u8,
                                autopilot: hb.autopilot as u8,
                                custom_mode: hb.custom_mode,
                                armed: hb
                                    .base_mode
                                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
                            });
                        }
                    }
                });
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    seen
}

/// PX4 AUTO.LOITER (main 4, sub 3; SPEC 3).
pub fn px4_is_loiter(custom_mode: u32) -> bool {
    (custom_mode >> 16) & 0xff == 4 && (custom_mode >> 24) & 0xff == 3
}

/// ArduPilot Copter BRAKE, the daemon's hold (SPEC 3; vehicle.rs).
pub const ARDUPILOT_BRAKE: u32 = 17;
