//! Decode and table together, as the driver wires them: a frame signed with
//! the wrong key, an unsigned frame while a key is configured, a replayed
//! frame, an off-roster sysid and a NaN never reach the snapshot, while the
//! genuine peer does.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeSet;
use std::time::Duration;

use formationd::peers::{PeerParams, PeerSnapshot, PeerTable};
use formationd::peerwire::{
    decode, encode, EncodeError, PeerMessage, PeerPolicy, Reject, ReplayGuard, Signer, WireStats,
    PEER_COMPONENT_ID,
};
use mavlink::dialects::common::{MavMessage, LOCAL_POSITION_NED_DATA};
use mavlink::{MAVLinkV2MessageRaw, MavHeader};
use nalgebra::Vector3;

const KEY: [u8; 32] = [7; 32];
const UNIX_T0: Duration = Duration::from_secs(1_760_000_000);

/// The receiving daemon: policy, replay memory, counters and table.
struct Receiver {
    policy: PeerPolicy,
    replay: ReplayGuard,
    wire: WireStats,
    table: PeerTable,
}

impl Receiver {
    fn new(roster: BTreeSet<u8>) -> Self {
        let mut params = PeerParams::new(2.0);
        params.roster = Some(roster.clone());
        Self {
            policy: PeerPolicy {
                key: Some(KEY),
                roster: Some(roster),
            },
            replay: ReplayGuard::new(),
            wire: WireStats::default(),
            // Vehicle 1 is this daemon's own.
            table: PeerTable::new(params, BTreeSet::from([1])).unwrap(),
        }
    }

    /// One datagram at monotonic time `now` (wall clock `UNIX_T0 + now`).
    fn receive(&mut self, now: Duration, datagram: &[u8]) -> Vec<Result<u8, Reject>> {
        let mut ids = Vec::new();
        for r in decode(datagram, &self.policy, &mut self.replay, UNIX_T0 + now) {
            self.wire.record(&r);
            if let Ok(report) = &r {
                self.table.handle_wire(now, report);
            }
            ids.push(r.map(|p| p.sysid));
        }
        ids
    }
}

fn frame(
    sysid: u8,
    t: u32,
    pos: Vector3<f64>,
    signer: Option<&mut Signer>,
    now: Duration,
) -> Vec<u8> {
    enc(sysid, t, &pos, &Vector3::zeros(), 0, signer, UNIX_T0 + now).unwrap()
}

#[test]
fn only_genuine_peers_reach_the_snapshot() {
    let mut rx = Receiver::new(BTreeSet::from([1, 2, 3]));
    let now = Duration::from_millis(100);
    let mut genuine = Signer::new(KEY, 2);
    let mut wrong_key = Signer::new([8; 32], 9);
    let mut off_roster_signer = Signer::new(KEY, 5);

    // The genuine peer 2.
    let good = frame(
        2,
        100,
        Vector3::new(10.0, 0.0, -5.0),
        Some(&mut genuine),
        now,
    );
    assert_eq!(rx.receive(now, &good), vec![Ok(2)]);
    // Peer 3 spoofed with the wrong key, then unsigned.
    let forged = frame(
        3,
        100,
        Vector3::new(0.0, 0.0, -5.0),
        Some(&mut wrong_key),
        now,
    );
    assert_eq!(
        rx.receive(now, &forged),
        vec![Err(Reject::BadSignature { sysid: 3 })]
    );
    let unsigned = frame(3, 100, Vector3::new(0.0, 0.0, -5.0), None, now);
    assert_eq!(
        rx.receive(now, &unsigned),
        vec![Err(Reject::Unsigned { sysid: 3 })]
    );
    // Peer 2 spoofed unsigned, to drag it somewhere else.
    let hijack = frame(2, 150, Vector3::new(11.0, 0.0, -5.0), None, now);
    assert_eq!(
        rx.receive(now, &hijack),
        vec![Err(Reject::Unsigned { sysid: 2 })]
    );
    // The genuine frame replayed later, to freeze peer 2 in place.
    let later = Duration::from_millis(900);
    assert_eq!(
        rx.receive(later, &good),
        vec![Err(Reject::Replayed { sysid: 2 })]
    );
    // A correctly signed vehicle that is not on the roster.
    let stranger = frame(42, 100, Vector3::zeros(), Some(&mut off_roster_signer), now);
    assert_eq!(
        rx.receive(now, &stranger),
        vec![Err(Reject::OffRoster { sysid: 42 })]
    );
    // A correctly signed NaN.
    let mut raw = MAVLinkV2MessageRaw::new();
    let msg = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: 200,
        x: f32::NAN,
        ..Default::default()
    });
    raw.serialize_message_for_signing(
        MavHeader {
            system_id: 3,
            component_id: PEER_COMPONENT_ID,
            sequence: 0,
        },
        &msg,
    );
    let sd = mavlink::SigningData::from_config(mavlink::SigningConfig::new(KEY, 6, true, false));
    sd.sign_message(&mut raw);
    // (The crate stamps its own wall-clock time; use the real clock here.)
    let wall = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap();
    let mut replay = ReplayGuard::new();
    assert_eq!(
        decode(raw.raw_bytes(), &rx.policy, &mut replay, wall),
        vec![Err(Reject::NonFinite { sysid: 3 })]
    );
    // Our own vehicle's frame, echoed back by the broadcast, is ignored.
    let mut own_signer = Signer::new(KEY, 1);
    let echo = frame(1, 100, Vector3::zeros(), Some(&mut own_signer), now);
    assert_eq!(rx.receive(now, &echo), vec![Ok(1)]);

    let snap = rx.table.snapshot(later);
    assert_eq!(
        snap,
        PeerSnapshot {
            active: vec![(2, Vector3::new(10.0, 0.0, -5.0))],
            obstacles: vec![],
        }
    );
    assert_eq!(rx.table.stats().own_vehicle, 1);
    assert_eq!(
        (
            rx.wire.accepted,
            rx.wire.bad_signature,
            rx.wire.unsigned,
            rx.wire.replayed,
            rx.wire.off_roster
        ),
        (2, 1, 2, 1, 1)
    );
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
