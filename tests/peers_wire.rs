//! The peer wire format: compatibility with rust-mavlink's own signing in
//! both directions, an independent SHA-256 check of the signature, every
//! rejection reason, hostile bytes, and key files.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeSet;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use formationd::peerwire::{
    decode, encode, encode_into, load_key, signing_timestamp, EncodeError, KeyError, PeerMessage,
    PeerPolicy, PeerReport, Reject, ReplayGuard, Signer, WireStats, NEW_STREAM_WINDOW,
    PEER_COMPONENT_ID,
};
use mavlink::dialects::common::{
    MavAutopilot, MavMessage, MavModeFlag, MavState, MavType, HEARTBEAT_DATA,
    LOCAL_POSITION_NED_DATA,
};
use mavlink::{
    write_v2_msg_signed, MAVLinkV2MessageRaw, MavHeader, MavlinkReader, MavlinkVersion,
    SigningConfig, SigningData,
};
use nalgebra::Vector3;
use proptest::prelude::*;
use sha2::{Digest, Sha256};

const KEY: [u8; 32] = [
    0x3a, 0x91, 0x07, 0xee, 0x42, 0x5c, 0x18, 0xd3, 0x66, 0x0b, 0xf4, 0x29, 0x8e, 0x71, 0xaa, 0x13,
    0x5f, 0xc0, 0x24, 0x9d, 0x37, 0xe8, 0x02, 0x6b, 0xb5, 0x4e, 0x90, 0x1c, 0x7a, 0xd6, 0x33, 0xf1,
];
/// A fixed wall-clock instant for deterministic tests (2025-10-09).
const T0: Duration = Duration::from_secs(1_760_000_000);

fn wall_now() -> Duration {
    SystemTime::now().duration_since(UNIX_EPOCH).unwrap()
}

fn keyed() -> PeerPolicy {
    PeerPolicy {
        key: Some(KEY),
        roster: None,
    }
}

fn lpn(x: f32, y: f32, z: f32) -> MavMessage {
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: 4242,
        x,
        y,
        z,
        vx: 0.25,
        vy: -0.5,
        vz: 0.0,
    })
}

fn header(sysid: u8, compid: u8) -> MavHeader {
    MavHeader {
        system_id: u32::from(sysid),
        component_id: compid,
        sequence: 17,
    }
}

fn signed(sysid: u8, pos: Vector3<f64>, signer: &mut Signer, now: Duration) -> Vec<u8> {
    enc(sysid, 100, &pos, &Vector3::zeros(), 0, Some(signer), now).unwrap()
}

#[test]
fn frames_signed_by_rust_mavlink_are_accepted() {
    let sd = SigningData::from_config(SigningConfig::new(KEY, 9, true, false));
    let mut buf = Vec::new();
    write_v2_msg_signed(
        &mut buf,
        header(5, PEER_COMPONENT_ID),
        &lpn(1.5, -2.0, -7.25),
        Some(&sd),
    )
    .unwrap();
    let mut guard = ReplayGuard::new();
    let out = decode(&buf, &keyed(), &mut guard, wall_now());
    assert_eq!(
        out,
        vec![Ok(PeerReport {
            sysid: 5,
            time_boot_ms: 4242,
            pos: Vector3::new(1.5, -2.0, -7.25),
            vel: Vector3::new(0.25, -0.5, 0.0),
            verified: true,
        })]
    );
    // The crate's timestamp is the wall clock in 10 us units since 2015.
    let raw = raw_of(&buf);
    let ts = raw.signature_timestamp();
    let now = signing_timestamp(wall_now());
    assert!(ts <= now && now - ts < 100_000 * 10, "ts {ts} now {now}");
    assert_eq!(raw.signature_link_id(), 9);
}

#[test]
fn frames_signed_here_are_accepted_by_rust_mavlink_and_refused_with_another_key() {
    let mut signer = Signer::new(KEY, 4);
    let bytes = enc(
        12,
        777,
        &Vector3::new(10.0, 20.0, -30.0),
        &Vector3::new(1.0, 2.0, 3.0),
        3,
        Some(&mut signer),
        wall_now(),
    )
    .unwrap();
    let sd = SigningData::from_config(SigningConfig::new(KEY, 0, false, false));
    let (h, msg) = MavlinkReader::new(&bytes[..])
        .read_message_signed::<MavMessage>(MavlinkVersion::V2, Some(&sd))
        .unwrap();
    assert_eq!(h.system_id, 12);
    assert_eq!(h.component_id, PEER_COMPONENT_ID);
    assert_eq!(h.sequence, 3);
    let MavMessage::LOCAL_POSITION_NED(d) = msg else {
        panic!("not LOCAL_POSITION_NED: {msg:?}")
    };
    assert_eq!(
        (d.time_boot_ms, d.x, d.y, d.z, d.vx, d.vy, d.vz),
        (777, 10.0, 20.0, -30.0, 1.0, 2.0, 3.0)
    );

    let mut other = KEY;
    other[0] ^= 1;
    let sd = SigningData::from_config(SigningConfig::new(other, 0, false, false));
    // The crate's reader skips a badly signed frame silently and then runs
    // out of bytes: an error, but not one that names the signature.
    assert!(MavlinkReader::new(&bytes[..])
        .read_message_signed::<MavMessage>(MavlinkVersion::V2, Some(&sd))
        .is_err());
}

#[test]
fn signature_is_sha256_of_key_and_frame_per_the_mavlink_spec() {
    let mut signer = Signer::new(KEY, 77);
    let bytes = signed(3, Vector3::new(1.0, 2.0, 3.0), &mut signer, T0);
    let n = bytes.len();
    // Signed frame: 10 header + payload + 2 CRC + 1 link id + 6 timestamp + 6 signature.
    assert_eq!(bytes[2] & 1, 1, "IFLAG_SIGNED");
    assert_eq!(bytes[n - 13], 77, "link id");
    let ts = u64::from_le_bytes([
        bytes[n - 12],
        bytes[n - 11],
        bytes[n - 10],
        bytes[n - 9],
        bytes[n - 8],
        bytes[n - 7],
        0,
        0,
    ]);
    assert_eq!(ts, signing_timestamp(T0));
    // signature = first 48 bits of SHA-256(secret_key + header + payload + CRC + link_id + timestamp)
    let mut h = Sha256::new();
    h.update(KEY);
    h.update(&bytes[..n - 6]);
    let digest = h.finalize();
    assert_eq!(&bytes[n - 6..], &digest[..6]);
}

#[test]
fn unsigned_frames_are_refused_when_keyed_and_accepted_otherwise() {
    let bytes = enc(
        3,
        1,
        &Vector3::new(1.0, 2.0, 3.0),
        &Vector3::zeros(),
        0,
        None,
        T0,
    )
    .unwrap();
    let mut g = ReplayGuard::new();
    assert_eq!(
        decode(&bytes, &keyed(), &mut g, T0),
        vec![Err(Reject::Unsigned { sysid: 3 })]
    );
    let out = decode(&bytes, &PeerPolicy::default(), &mut g, T0);
    assert!(matches!(
        out[..],
        [Ok(PeerReport {
            sysid: 3,
            verified: false,
            ..
        })]
    ));
    // A signed frame is accepted (unverified) by a receiver without a key.
    let mut s = Signer::new(KEY, 1);
    let out = decode(
        &signed(3, Vector3::zeros(), &mut s, T0),
        &PeerPolicy::default(),
        &mut g,
        T0,
    );
    assert!(matches!(
        out[..],
        [Ok(PeerReport {
            verified: false,
            ..
        })]
    ));
}

#[test]
fn wrong_key_and_tampered_signature_are_bad_signatures() {
    let mut other = KEY;
    other[31] ^= 0x80;
    let mut s = Signer::new(other, 1);
    let mut g = ReplayGuard::new();
    let bytes = signed(8, Vector3::zeros(), &mut s, T0);
    assert_eq!(
        decode(&bytes, &keyed(), &mut g, T0),
        vec![Err(Reject::BadSignature { sysid: 8 })]
    );
    let mut s = Signer::new(KEY, 1);
    let mut bytes = signed(8, Vector3::zeros(), &mut s, T0);
    let n = bytes.len();
    bytes[n - 1] ^= 1;
    assert_eq!(
        decode(&bytes, &keyed(), &mut g, T0),
        vec![Err(Reject::BadSignature { sysid: 8 })]
    );
    // A bad signature does not advance the stream: the genuine frame with
    // the same timestamp is still accepted afterwards.
    bytes[n - 1] ^= 1;
    assert!(decode(&bytes, &keyed(), &mut g, T0)[0].is_ok());
}

#[test]
fn replays_and_old_timestamps_are_refused() {
    let mut s = Signer::new(KEY, 2);
    let mut g = ReplayGuard::new();
    let first = signed(4, Vector3::zeros(), &mut s, T0);
    let second = signed(4, Vector3::zeros(), &mut s, T0);
    assert!(decode(&first, &keyed(), &mut g, T0)[0].is_ok());
    assert!(decode(&second, &keyed(), &mut g, T0)[0].is_ok());
    // The same bytes again, and an older frame after a newer one.
    assert_eq!(
        decode(&second, &keyed(), &mut g, T0),
        vec![Err(Reject::Replayed { sysid: 4 })]
    );
    assert_eq!(
        decode(&first, &keyed(), &mut g, T0),
        vec![Err(Reject::Replayed { sysid: 4 })]
    );
    // A new stream (another link id) more than a minute behind our clock.
    let mut late = Signer::new(KEY, 3);
    let old = signed(
        4,
        Vector3::zeros(),
        &mut late,
        T0 - NEW_STREAM_WINDOW - Duration::from_secs(1),
    );
    assert_eq!(
        decode(&old, &keyed(), &mut g, T0),
        vec![Err(Reject::StaleTimestamp { sysid: 4 })]
    );
    // Within the minute it opens a stream.
    let mut ok = Signer::new(KEY, 5);
    let recent = signed(4, Vector3::zeros(), &mut ok, T0 - Duration::from_secs(30));
    assert!(decode(&recent, &keyed(), &mut g, T0)[0].is_ok());
}

#[test]
fn roster_component_and_message_id_are_enforced() {
    let pol = PeerPolicy {
        key: None,
        roster: Some(BTreeSet::from([1, 2, 3])),
    };
    let mut g = ReplayGuard::new();
    let off = enc(9, 1, &Vector3::zeros(), &Vector3::zeros(), 0, None, T0).unwrap();
    assert_eq!(
        decode(&off, &pol, &mut g, T0),
        vec![Err(Reject::OffRoster { sysid: 9 })]
    );
    let on = enc(2, 1, &Vector3::zeros(), &Vector3::zeros(), 0, None, T0).unwrap();
    assert!(decode(&on, &pol, &mut g, T0)[0].is_ok());

    // LOCAL_POSITION_NED from the autopilot (component 1) is not a peer frame.
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(header(2, 1), &lpn(0.0, 0.0, 0.0));
    assert_eq!(
        decode(raw.raw_bytes(), &pol, &mut g, T0),
        vec![Err(Reject::NotPeerMessage {
            msgid: 32,
            compid: 1
        })]
    );
    // Nor is a HEARTBEAT from component 191.
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    });
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(header(2, PEER_COMPONENT_ID), &hb);
    assert_eq!(
        decode(raw.raw_bytes(), &pol, &mut g, T0),
        vec![Err(Reject::NotPeerMessage {
            msgid: 0,
            compid: PEER_COMPONENT_ID
        })]
    );
    // System id 0 is never a vehicle, roster or not.
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(header(0, PEER_COMPONENT_ID), &lpn(0.0, 0.0, 0.0));
    assert_eq!(
        decode(raw.raw_bytes(), &PeerPolicy::default(), &mut g, T0),
        vec![Err(Reject::OffRoster { sysid: 0 })]
    );
}

#[test]
fn non_finite_fields_are_refused_even_when_correctly_signed() {
    let mut g = ReplayGuard::new();
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(header(6, PEER_COMPONENT_ID), &lpn(1.0, bad, 2.0));
        assert_eq!(
            decode(raw.raw_bytes(), &PeerPolicy::default(), &mut g, T0),
            vec![Err(Reject::NonFinite { sysid: 6 })]
        );
    }
    let sd = SigningData::from_config(SigningConfig::new(KEY, 9, true, false));
    let mut buf = Vec::new();
    write_v2_msg_signed(
        &mut buf,
        header(6, PEER_COMPONENT_ID),
        &lpn(f32::NAN, 0.0, 0.0),
        Some(&sd),
    )
    .unwrap();
    assert_eq!(
        decode(&buf, &keyed(), &mut g, wall_now()),
        vec![Err(Reject::NonFinite { sysid: 6 })]
    );
}

#[test]
fn corrupted_truncated_and_foreign_bytes_are_counted_once_per_run() {
    let mut g = ReplayGuard::new();
    let pol = PeerPolicy::default();
    let good = enc(
        1,
        1,
        &Vector3::new(1.0, 1.0, 1.0),
        &Vector3::zeros(),
        0,
        None,
        T0,
    )
    .unwrap();
    // A flipped payload bit fails the CRC.
    let mut bad = good.clone();
    bad[12] ^= 0x10;
    assert_eq!(decode(&bad, &pol, &mut g, T0), vec![Err(Reject::BadCrc)]);
    // Truncated.
    assert_eq!(
        decode(&good[..good.len() - 1], &pol, &mut g, T0),
        vec![Err(Reject::Malformed)]
    );
    // Empty datagram: nothing at all.
    assert_eq!(decode(&[], &pol, &mut g, T0), vec![]);
    // MAVLink 1 frames are not part of the exchange.
    let v1 = [0xFE, 0, 0, 1, 1, 0, 0, 0];
    assert_eq!(decode(&v1, &pol, &mut g, T0), vec![Err(Reject::Malformed)]);
    // Unknown incompatibility flags (here 32-bit system ids, 0x02).
    let mut flagged = good.clone();
    flagged[2] = 0x02;
    assert_eq!(
        decode(&flagged, &pol, &mut g, T0),
        vec![Err(Reject::Malformed)]
    );
    // Several frames in one datagram, with garbage between them.
    let mut dgram = good.clone();
    dgram.extend_from_slice(&[0x00, 0xFD, 0xFD, 0x42, 0x99]);
    let msg = PeerMessage {
        sysid: 2,
        time_boot_ms: 1,
        pos: Vector3::new(2.0, 2.0, 2.0),
        vel: Vector3::zeros(),
    };
    encode_into(&mut dgram, &msg, 1, None, T0).unwrap();
    let msg = PeerMessage {
        sysid: 3,
        time_boot_ms: 1,
        pos: Vector3::new(3.0, 3.0, 3.0),
        vel: Vector3::zeros(),
    };
    encode_into(&mut dgram, &msg, 2, None, T0).unwrap();
    let out = decode(&dgram, &pol, &mut g, T0);
    let ids: Vec<Result<u8, Reject>> = out.iter().map(|r| r.map(|p| p.sysid)).collect();
    assert_eq!(ids, vec![Ok(1), Err(Reject::Malformed), Ok(2), Ok(3)]);
    let mut stats = WireStats::default();
    for r in &out {
        stats.record(r);
    }
    assert_eq!(
        (stats.accepted, stats.malformed, stats.rejected()),
        (3, 1, 1)
    );
}

fn raw_of(bytes: &[u8]) -> MAVLinkV2MessageRaw {
    let mut b = [0u8; mavlink::consts::MAX_FRAME_SIZE];
    b[..bytes.len()].copy_from_slice(bytes);
    MAVLinkV2MessageRaw::from_bytes_unparsed(b)
}

fn temp_path(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("formationd-{}-{name}", std::process::id()))
}

#[cfg(unix)]
fn write_key_file(name: &str, contents: &[u8], mode: u32) -> std::path::PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let p = temp_path(name);
    std::fs::write(&p, contents).unwrap();
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
    p
}

#[cfg(unix)]
#[test]
fn key_files_hex_raw_permissions_and_errors() {
    let hex: String = KEY.iter().map(|b| format!("{b:02x}")).collect();
    let p = write_key_file("hex", format!("{hex}\n").as_bytes(), 0o600);
    assert_eq!(load_key(&p).unwrap(), KEY);
    let p2 = write_key_file("raw", &KEY, 0o400);
    assert_eq!(load_key(&p2).unwrap(), KEY);

    let p3 = write_key_file("open", hex.as_bytes(), 0o644);
    let err = load_key(&p3).unwrap_err();
    assert!(
        matches!(err, KeyError::Permissions { mode: 0o644, .. }),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains(&p3.display().to_string()) && msg.contains("0644"),
        "{msg}"
    );

    let p4 = write_key_file("short", b"0123abcd\n", 0o600);
    let err = load_key(&p4).unwrap_err();
    assert!(matches!(err, KeyError::Format { .. }), "{err:?}");
    assert!(err.to_string().contains(&p4.display().to_string()));

    let p5 = write_key_file("zero", &[b'0'; 64], 0o600);
    assert!(matches!(load_key(&p5), Err(KeyError::AllZero { .. })));

    let missing = temp_path("missing");
    assert!(matches!(load_key(&missing), Err(KeyError::Io { .. })));
    for p in [p, p2, p3, p4, p5] {
        std::fs::remove_file(p).unwrap();
    }
}

proptest! {
    #[test]
    fn arbitrary_bytes_never_panic_or_yield_non_finite(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        let mut g = ReplayGuard::new();
        for pol in [PeerPolicy::default(), keyed()] {
            for r in decode(&bytes, &pol, &mut g, T0).into_iter().flatten() {
                prop_assert!(r.pos.iter().chain(r.vel.iter()).all(|v| v.is_finite()));
            }
        }
    }

    #[test]
    fn mutated_signed_frames_never_pass_as_verified_with_other_content(
        at in 0usize..60, xor in 1u8..=255,
    ) {
        let mut s = Signer::new(KEY, 1);
        let good = signed(7, Vector3::new(5.0, 6.0, 7.0), &mut s, T0);
        let mut bad = good.clone();
        let i = at % bad.len();
        bad[i] ^= xor;
        let mut g = ReplayGuard::new();
        // Only a change the hash does not cover could pass: there is none.
        for r in decode(&bad, &keyed(), &mut g, T0).into_iter().flatten() {
            prop_assert!(false, "mutation at {} accepted: {:?}", i, r);
        }
    }

    #[test]
    fn encode_decode_round_trip(
        sysid in 1u8..=255, t in any::<u32>(),
        p in (-1e4f64..1e4, -1e4f64..1e4, -1e3f64..1e3),
        v in (-50f64..50.0, -50f64..50.0, -50f64..50.0),
        sign in any::<bool>(),
    ) {
        let pos = Vector3::new(p.0, p.1, p.2);
        let vel = Vector3::new(v.0, v.1, v.2);
        let mut s = Signer::new(KEY, 1);
        let bytes = enc(sysid, t, &pos, &vel, 0, sign.then_some(&mut s), T0).unwrap();
        let pol = if sign { keyed() } else { PeerPolicy::default() };
        let out = decode(&bytes, &pol, &mut ReplayGuard::new(), T0);
        prop_assert_eq!(out.len(), 1);
        let r = out[0].unwrap();
        prop_assert_eq!((r.sysid, r.time_boot_ms, r.verified), (sysid, t, sign));
        // f32 on the wire: relative precision 6e-8, at 10 km about 0.5 mm.
        prop_assert!((r.pos - pos).norm() <= 1e-3 && (r.vel - vel).norm() <= 1e-5);
    }
}

/// `encode` with the message's fields spelled out.
fn enc(
    sysid: u8,
    time_boot_ms: u32,
    pos: &Vector3<f64>,
    vel: &Vector3<f64>,
    seq: u8,
    signer: Option<&mut Signer>,
    now_unix: Duration,
) -> Result<Vec<u8>, EncodeError> {
    let msg = PeerMessage {
        sysid,
        time_boot_ms,
        pos: *pos,
        vel: *vel,
    };
    encode(&msg, seq, signer, now_unix)
}

/// The worked example of the README's "Peers: the wire format" section is
/// what this code sends, byte for byte.
#[test]
fn readme_example_frames_are_what_we_send() {
    let msg = PeerMessage {
        sysid: 2,
        time_boot_ms: 1000,
        pos: Vector3::new(10.0, -5.0, -20.0),
        vel: Vector3::new(1.0, 0.0, 0.0),
    };
    let now = Duration::from_secs(1_767_225_600); // 2026-01-01 00:00:00 UTC
    let key: [u8; 32] = std::array::from_fn(|i| i as u8);
    let unsigned = encode(&msg, 0, None, now).unwrap();
    let signed = encode(&msg, 0, Some(&mut Signer::new(key, 1)), now).unwrap();
    let hex = |b: &[u8]| b.iter().map(|x| format!("{x:02x}")).collect::<String>();
    let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md"))
        .unwrap()
        .replace([' ', '\n'], "");
    assert!(
        readme.contains(&hex(&unsigned)),
        "unsigned: {}",
        hex(&unsigned)
    );
    assert!(readme.contains(&hex(&signed)), "signed: {}", hex(&signed));
}
