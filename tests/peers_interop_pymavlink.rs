//! Interop with an independent MAVLink implementation (pymavlink, Python):
//! its signed `LOCAL_POSITION_NED` frames are accepted by our decoder, and
//! ours are accepted by its signature check, byte for byte with the same key.
//!
//! `test.sh` sets `FORMATIOND_PYTHON` to an interpreter with pymavlink;
//! without it the test fails and says what to install.
#![allow(clippy::unwrap_used)]

mod interop_python;

use std::process::Command;
use std::time::Duration;

use formationd::peerwire::{
    decode, encode, signing_timestamp, PeerMessage, PeerPolicy, PeerReport, Reject, ReplayGuard,
    Signer, SIGNING_EPOCH_UNIX_S,
};
use nalgebra::Vector3;

const SCRIPT: &str = r#"
import sys
from pymavlink.dialects.v20 import common as m
key = bytes(range(32))
cmd = sys.argv[1]
if cmd == "sign":
    ts = int(sys.argv[2])
    mav = m.MAVLink(None, srcSystem=9, srcComponent=191)
    mav.signing.secret_key = key
    mav.signing.link_id = 3
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = ts
    msg = mav.local_position_ned_encode(4242, 1.5, -2.0, -7.25, 0.25, -0.5, 0.0)
    print(msg.pack(mav).hex())
elif cmd == "verify":
    rx = m.MAVLink(None)
    rx.signing.secret_key = bytes.fromhex(sys.argv[3]) if len(sys.argv) > 3 else key
    rx.robust_parsing = True
    for o in rx.parse_buffer(bytes.fromhex(sys.argv[2])) or []:
        if o.get_type() == "LOCAL_POSITION_NED":
            print("ok", o.get_srcSystem(), o.get_srcComponent(), o.get_signed(),
                  o.time_boot_ms, o.x, o.y, o.z, o.vx, o.vy, o.vz)
        else:
            print("rejected", o.get_type())
"#;

fn key() -> [u8; 32] {
    let mut k = [0u8; 32];
    for (i, b) in k.iter_mut().enumerate() {
        *b = i as u8;
    }
    k
}

/// Runs the script with the interop interpreter; its trimmed output.
fn python(args: &[&str]) -> String {
    let py = interop_python::python();
    let out = Command::new(py)
        .arg("-c")
        .arg(SCRIPT)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "python failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap().trim().to_string()
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

/// The wall-clock time whose signing timestamp is `ts`.
fn unix_of(ts: u64) -> Duration {
    Duration::from_secs(SIGNING_EPOCH_UNIX_S) + Duration::from_micros(ts * 10)
}

#[test]
fn pymavlink_signed_frames_are_accepted_and_tampering_is_caught() {
    let ts: u64 = 123_456_789_012;
    let out = python(&["sign", &ts.to_string()]);
    let frame = unhex(&out);
    let policy = PeerPolicy {
        key: Some(key()),
        roster: None,
    };
    let got = decode(&frame, &policy, &mut ReplayGuard::new(), unix_of(ts));
    assert_eq!(
        got,
        vec![Ok(PeerReport {
            sysid: 9,
            time_boot_ms: 4242,
            pos: Vector3::new(1.5, -2.0, -7.25),
            vel: Vector3::new(0.25, -0.5, 0.0),
            verified: true,
        })]
    );
    let mut bad = frame.clone();
    let n = bad.len();
    bad[n - 3] ^= 0x40;
    assert_eq!(
        decode(&bad, &policy, &mut ReplayGuard::new(), unix_of(ts)),
        vec![Err(Reject::BadSignature { sysid: 9 })]
    );
}

#[test]
fn our_signed_frames_pass_pymavlink_signature_check() {
    let mut signer = Signer::new(key(), 11);
    let now = Duration::from_secs(1_760_000_000);
    let msg = PeerMessage {
        sysid: 23,
        time_boot_ms: 98_765,
        pos: Vector3::new(12.5, -3.25, -20.0),
        vel: Vector3::new(1.0, 0.0, -0.5),
    };
    let bytes = encode(&msg, 5, Some(&mut signer), now).unwrap();
    assert_eq!(signing_timestamp(now), signer.next_timestamp(now) - 1);
    let out = python(&["verify", &hex(&bytes)]);
    assert_eq!(out, "ok 23 191 True 98765 12.5 -3.25 -20.0 1.0 0.0 -0.5");
    // With another key pymavlink refuses the same bytes.
    let out = python(&["verify", &hex(&bytes), &hex(&[9u8; 32])]);
    assert_eq!(out, "rejected BAD_DATA");
}
