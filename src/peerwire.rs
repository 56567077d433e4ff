//! The peer-exchange wire format (SPEC section 3.3): how daemons tell each
//! other where their vehicles are. Sans-IO: bytes in, bytes out, the time
//! passed in.
//!
//! Each message is one MAVLink 2 `LOCAL_POSITION_NED` (#32) frame describing
//! one vehicle **in the fleet frame** (NED metres, m/s): system id = the
//! vehicle's sysid, component id = [`PEER_COMPONENT_ID`] (191),
//! `time_boot_ms` = milliseconds since the *sending daemon* started. With a
//! key configured the frames are MAVLink 2 signed (SHA-256 based, 48-bit
//! signature, 48-bit timestamp in 10 microsecond units since
//! 2015-01-01 00:00 UTC). The README section "Peers: the wire format" is the
//! normative description for other implementations.
//!
//! Decoding never panics and never lets a non-finite number through: every
//! frame of a datagram yields either a [`PeerReport`] or a [`Reject`] whose
//! reason the caller counts ([`WireStats`]).
//!
//! The MAVLink framing, CRC and the signature hash are those of
//! rust-mavlink ([`MAVLinkV2MessageRaw`]); the replay policy is implemented
//! here because the crate's [`mavlink::SigningData`] reads the system clock
//! itself and hides its reasons for a rejection (its readers skip a badly
//! signed frame silently).

use std::collections::{BTreeMap, BTreeSet};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::Duration;

use mavlink::dialects::common::{MavMessage, LOCAL_POSITION_NED_DATA};
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, MessageData};
use nalgebra::Vector3;
use thiserror::Error;

/// Component id of every peer-exchange frame (`MAV_COMP_ID_ONBOARD_COMPUTER`).
pub const PEER_COMPONENT_ID: u8 = 191;

/// Default UDP port of the peer exchange.
pub const DEFAULT_PEER_PORT: u16 = 15600;

/// MAVLink 2 start-of-frame marker.
const STX_V2: u8 = 0xFD;
/// Incompatibility flag: the frame carries a signature.
const IFLAG_SIGNED: u8 = 0x01;
/// STX, len, incompat, compat, seq, sysid, compid, msgid (3 bytes).
const HEADER_LEN: usize = 10;
/// CRC-16/MCRF4XX, little-endian.
const CRC_LEN: usize = 2;
/// link id (1) + timestamp (6) + signature (6).
const SIGNATURE_LEN: usize = 13;
/// The size of the buffer [`MAVLinkV2MessageRaw`] holds.
const MAX_FRAME: usize = mavlink::consts::MAX_FRAME_SIZE;

/// Seconds from the Unix epoch to 2015-01-01 00:00:00 UTC, the signing epoch.
pub const SIGNING_EPOCH_UNIX_S: u64 = 1_420_070_400;

/// A signed frame opening a new stream (no earlier frame from that link id,
/// sysid and component) is refused if its timestamp is older than this
/// before the receiver's clock (the MAVLink signing rule: one minute).
pub const NEW_STREAM_WINDOW: Duration = Duration::from_secs(60);

/// The largest signing timestamp (48 bits).
const TIMESTAMP_MASK: u64 = (1 << 48) - 1;

/// A signing timestamp: 10 microsecond units since 2015-01-01 00:00 UTC,
/// from a time since the Unix epoch (saturating at 0 before 2015).
pub fn signing_timestamp(now_unix: Duration) -> u64 {
    let since_2015 = now_unix.saturating_sub(Duration::from_secs(SIGNING_EPOCH_UNIX_S));
    let units = since_2015.as_micros() / 10;
    u64::try_from(units).unwrap_or(u64::MAX).min(TIMESTAMP_MASK)
}

/// The sending side of MAVLink 2 signing: the secret key, this daemon's link
/// id, and the last timestamp used (timestamps strictly increase per link).
#[derive(Clone)]
pub struct Signer {
    key: [u8; 32],
    link_id: u8,
    last_timestamp: Option<u64>,
}

impl std::fmt::Debug for Signer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // The key is never printed.
        f.debug_struct("Signer")
            .field("link_id", &self.link_id)
            .field("last_timestamp", &self.last_timestamp)
            .finish_non_exhaustive()
    }
}

impl Signer {
    /// A signer with a 32-byte secret key and a link id (one per daemon).
    pub fn new(key: [u8; 32], link_id: u8) -> Self {
        Self {
            key,
            link_id,
            last_timestamp: None,
        }
    }

    /// This signer's link id.
    pub fn link_id(&self) -> u8 {
        self.link_id
    }

    /// The timestamp for the next frame: the wall clock (`now_unix`, time
    /// since the Unix epoch) in signing units, but always at least one more
    /// than the previous one, so that a clock step backwards or a burst of
    /// frames in the same 10 microseconds never repeats a timestamp.
    pub fn next_timestamp(&mut self, now_unix: Duration) -> u64 {
        let clock = signing_timestamp(now_unix);
        let ts = match self.last_timestamp {
            Some(last) => clock.max(last.saturating_add(1)).min(TIMESTAMP_MASK),
            None => clock,
        };
        self.last_timestamp = Some(ts);
        ts
    }
}

/// Why a frame could not be encoded.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum EncodeError {
    /// System id 0 is the MAVLink broadcast address, never a vehicle.
    #[error("system id 0 is not a vehicle")]
    InvalidSysid,
    /// A position or velocity component is NaN, infinite, or too large for
    /// the f32 fields of `LOCAL_POSITION_NED`.
    #[error("position or velocity is not finite in f32: pos {pos:?}, vel {vel:?}")]
    NonFinite {
        /// The position, NED metres.
        pos: [f64; 3],
        /// The velocity, NED m/s.
        vel: [f64; 3],
    },
}

/// One vehicle's state as a daemon shares it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeerMessage {
    /// The vehicle's MAVLink system id (1..=255).
    pub sysid: u8,
    /// Milliseconds since the sending daemon started.
    pub time_boot_ms: u32,
    /// Position, fleet frame, NED metres.
    pub pos: Vector3<f64>,
    /// Velocity, fleet frame, NED m/s.
    pub vel: Vector3<f64>,
}

/// Appends one peer frame for `msg` to `out`, with MAVLink sequence number
/// `seq`, signed with `signer` at wall-clock time `now_unix` (time since the
/// Unix epoch; unused without a signer).
pub fn encode_into(
    out: &mut Vec<u8>,
    msg: &PeerMessage,
    seq: u8,
    signer: Option<&mut Signer>,
    now_unix: Duration,
) -> Result<(), EncodeError> {
    let PeerMessage {
        sysid,
        time_boot_ms,
        pos,
        vel,
    } = *msg;
    if sysid == 0 {
        return Err(EncodeError::InvalidSysid);
    }
    // `as f32` saturates to +-inf for values beyond f32's range; the check
    // below then refuses them.
    let f = [
        pos.x as f32,
        pos.y as f32,
        pos.z as f32,
        vel.x as f32,
        vel.y as f32,
        vel.z as f32,
    ];
    if !f.iter().all(|v| v.is_finite()) {
        return Err(EncodeError::NonFinite {
            pos: [pos.x, pos.y, pos.z],
            vel: [vel.x, vel.y, vel.z],
        });
    }
    let msg = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms,
        x: f[0],
        y: f[1],
        z: f[2],
        vx: f[3],
        vy: f[4],
        vz: f[5],
    });
    let header = MavHeader {
        system_id: u32::from(sysid),
        component_id: PEER_COMPONENT_ID,
        sequence: seq,
    };
    let mut raw = MAVLinkV2MessageRaw::new();
    match signer {
        Some(signer) => {
            raw.serialize_message_for_signing(header, &msg);
            let ts = signer.next_timestamp(now_unix);
            raw.signature_timestamp_bytes_mut()
                .copy_from_slice(&ts.to_le_bytes()[..6]);
            *raw.signature_link_id_mut() = signer.link_id;
            let mut sig = [0u8; 6];
            raw.calculate_signature(&signer.key, &mut sig);
            raw.signature_value_mut().copy_from_slice(&sig);
        }
        None => raw.serialize_message(header, &msg),
    }
    out.extend_from_slice(raw.raw_bytes());
    Ok(())
}

/// One peer frame as a new buffer (see [`encode_into`]); formationd sends
/// each frame in its own UDP datagram.
pub fn encode(
    msg: &PeerMessage,
    seq: u8,
    signer: Option<&mut Signer>,
    now_unix: Duration,
) -> Result<Vec<u8>, EncodeError> {
    let mut out = Vec::with_capacity(64);
    encode_into(&mut out, msg, seq, signer, now_unix)?;
    Ok(out)
}

/// What a receiver accepts.
#[derive(Clone, Default)]
pub struct PeerPolicy {
    /// With a key, only frames signed with it are accepted.
    pub key: Option<[u8; 32]>,
    /// With a roster, only these system ids are accepted.
    pub roster: Option<BTreeSet<u8>>,
}

impl std::fmt::Debug for PeerPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PeerPolicy")
            .field("key", &self.key.map(|_| "<secret>"))
            .field("roster", &self.roster)
            .finish()
    }
}

/// The receiving side's memory of signed streams, for replay protection:
/// the last accepted timestamp per (link id, system id, component id).
#[derive(Debug, Clone, Default)]
pub struct ReplayGuard {
    streams: BTreeMap<(u8, u8, u8), u64>,
}

impl ReplayGuard {
    /// An empty guard (every stream new).
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of streams remembered.
    pub fn len(&self) -> usize {
        self.streams.len()
    }

    /// True when no stream is remembered.
    pub fn is_empty(&self) -> bool {
        self.streams.is_empty()
    }

    /// Checks a signed frame's timestamp and, if `accept` is called later,
    /// records it. Returns the rejection if the timestamp is a replay or
    /// too old.
    fn check(&self, key: (u8, u8, u8), ts: u64, now_ts: u64) -> Result<(), Reject> {
        let (_, sysid, _) = key;
        match self.streams.get(&key) {
            Some(&last) if ts <= last => Err(Reject::Replayed { sysid }),
            Some(_) => Ok(()),
            None => {
                let window = signing_timestamp_units(NEW_STREAM_WINDOW);
                if ts.saturating_add(window) < now_ts {
                    Err(Reject::StaleTimestamp { sysid })
                } else {
                    Ok(())
                }
            }
        }
    }

    fn accept(&mut self, key: (u8, u8, u8), ts: u64, now_ts: u64) {
        self.streams.insert(key, ts);
        // A stream whose last timestamp is more than the new-stream window
        // behind the clock can be forgotten without weakening anything:
        // every frame it could still refuse as a replay (timestamp <= last)
        // is also refused as too old for a new stream. This bounds memory.
        let window = signing_timestamp_units(NEW_STREAM_WINDOW);
        self.streams
            .retain(|_, last| last.saturating_add(window) >= now_ts);
    }
}

/// A duration in signing units (10 microseconds).
fn signing_timestamp_units(d: Duration) -> u64 {
    u64::try_from(d.as_micros() / 10).unwrap_or(u64::MAX)
}

/// One decoded peer message: a vehicle's state in the fleet frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeerReport {
    /// The vehicle's MAVLink system id (1..=255).
    pub sysid: u8,
    /// Milliseconds since the sending daemon started.
    pub time_boot_ms: u32,
    /// Position, fleet frame, NED metres (finite).
    pub pos: Vector3<f64>,
    /// Velocity, fleet frame, NED m/s (finite).
    pub vel: Vector3<f64>,
    /// True when the frame's signature was verified against the configured
    /// key (false when no key is configured, even for a signed frame).
    pub verified: bool,
}

/// Why a frame of a datagram was dropped. Each is an expected event, counted
/// by [`WireStats`]; none is an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Reject {
    /// Bytes that do not form a MAVLink 2 frame: truncated, garbage, a
    /// MAVLink 1 frame, or unknown incompatibility flags. One reject per run
    /// of unusable bytes.
    Malformed,
    /// A `LOCAL_POSITION_NED` frame whose CRC does not match.
    BadCrc,
    /// A well-formed frame that is not a peer message: another message id,
    /// or `LOCAL_POSITION_NED` from a component other than 191.
    NotPeerMessage {
        /// The frame's message id.
        msgid: u32,
        /// The frame's component id.
        compid: u8,
    },
    /// System id 0, or one not in the configured roster.
    OffRoster {
        /// The frame's system id.
        sysid: u8,
    },
    /// A key is configured but the frame is not signed.
    Unsigned {
        /// The frame's system id.
        sysid: u8,
    },
    /// The signature does not match the configured key.
    BadSignature {
        /// The frame's system id.
        sysid: u8,
    },
    /// Signed timestamp not newer than the last one accepted on its stream.
    Replayed {
        /// The frame's system id.
        sysid: u8,
    },
    /// A new stream whose timestamp is more than [`NEW_STREAM_WINDOW`] behind
    /// the receiver's clock.
    StaleTimestamp {
        /// The frame's system id.
        sysid: u8,
    },
    /// A position or velocity field is NaN or infinite.
    NonFinite {
        /// The frame's system id.
        sysid: u8,
    },
}

/// Counters of decoded frames, one per outcome.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WireStats {
    /// Frames decoded into a [`PeerReport`].
    pub accepted: u64,
    /// [`Reject::Malformed`].
    pub malformed: u64,
    /// [`Reject::BadCrc`].
    pub bad_crc: u64,
    /// [`Reject::NotPeerMessage`].
    pub not_peer_message: u64,
    /// [`Reject::OffRoster`].
    pub off_roster: u64,
    /// [`Reject::Unsigned`].
    pub unsigned: u64,
    /// [`Reject::BadSignature`].
    pub bad_signature: u64,
    /// [`Reject::Replayed`].
    pub replayed: u64,
    /// [`Reject::StaleTimestamp`].
    pub stale_timestamp: u64,
    /// [`Reject::NonFinite`].
    pub non_finite: u64,
}

impl WireStats {
    /// Counts one outcome of [`decode`].
    pub fn record(&mut self, outcome: &Result<PeerReport, Reject>) {
        let c = match outcome {
            Ok(_) => &mut self.accepted,
            Err(Reject::Malformed) => &mut self.malformed,
            Err(Reject::BadCrc) => &mut self.bad_crc,
            Err(Reject::NotPeerMessage { .. }) => &mut self.not_peer_message,
            Err(Reject::OffRoster { .. }) => &mut self.off_roster,
            Err(Reject::Unsigned { .. }) => &mut self.unsigned,
            Err(Reject::BadSignature { .. }) => &mut self.bad_signature,
            Err(Reject::Replayed { .. }) => &mut self.replayed,
            Err(Reject::StaleTimestamp { .. }) => &mut self.stale_timestamp,
            Err(Reject::NonFinite { .. }) => &mut self.non_finite,
        };
        *c = c.saturating_add(1);
    }

    /// Total rejected frames.
    pub fn rejected(&self) -> u64 {
        [
            self.malformed,
            self.bad_crc,
            self.not_peer_message,
            self.off_roster,
            self.unsigned,
            self.bad_signature,
            self.replayed,
            self.stale_timestamp,
            self.non_finite,
        ]
        .iter()
        .fold(0u64, |a, b| a.saturating_add(*b))
    }
}

/// The structure of a candidate frame at the start of a slice.
enum Framing {
    /// A complete MAVLink 2 frame of this many bytes (CRC not yet checked).
    Frame(usize),
    /// Not a usable frame here.
    Bad,
}

fn frame_at(buf: &[u8]) -> Framing {
    if buf.len() < HEADER_LEN + CRC_LEN || buf[0] != STX_V2 {
        return Framing::Bad;
    }
    let len = usize::from(buf[1]);
    let incompat = buf[2];
    if incompat & !IFLAG_SIGNED != 0 {
        return Framing::Bad;
    }
    let sig = if incompat & IFLAG_SIGNED != 0 {
        SIGNATURE_LEN
    } else {
        0
    };
    let total = HEADER_LEN + len + CRC_LEN + sig;
    if total > buf.len() || total > MAX_FRAME {
        return Framing::Bad;
    }
    Framing::Frame(total)
}

/// Decodes every frame of one datagram, in order. `now_unix` is the
/// receiver's wall clock (time since the Unix epoch), used only to judge
/// signing timestamps of new streams; `replay` remembers signed streams
/// between calls.
///
/// A datagram may hold several frames back to back. After bytes that do not
/// form a usable frame the decoder resynchronises on the next `0xFD` and
/// reports one [`Reject::Malformed`] (or [`Reject::BadCrc`]) for the run.
pub fn decode(
    datagram: &[u8],
    policy: &PeerPolicy,
    replay: &mut ReplayGuard,
    now_unix: Duration,
) -> Vec<Result<PeerReport, Reject>> {
    let mut out = Vec::new();
    let mut i = 0;
    // Whether the bytes just skipped have already produced a reject.
    let mut in_bad_run = false;
    while i < datagram.len() {
        let rest = &datagram[i..];
        let n = match frame_at(rest) {
            Framing::Frame(n) => n,
            Framing::Bad => {
                if !in_bad_run {
                    out.push(Err(Reject::Malformed));
                    in_bad_run = true;
                }
                i += 1 + rest[1..]
                    .iter()
                    .position(|&b| b == STX_V2)
                    .unwrap_or(rest.len() - 1);
                continue;
            }
        };
        let mut bytes = [0u8; MAX_FRAME];
        bytes[..n].copy_from_slice(&rest[..n]);
        let raw = MAVLinkV2MessageRaw::from_bytes_unparsed(bytes);
        match decode_frame(&raw, policy, replay, now_unix) {
            FrameOutcome::Done(r) => {
                out.push(r);
                in_bad_run = false;
                i += n;
            }
            FrameOutcome::BadCrc => {
                if !in_bad_run {
                    out.push(Err(Reject::BadCrc));
                    in_bad_run = true;
                }
                i += 1 + rest[1..]
                    .iter()
                    .position(|&b| b == STX_V2)
                    .unwrap_or(rest.len() - 1);
            }
        }
    }
    out
}

enum FrameOutcome {
    /// The frame was consumed (accepted or rejected for a reason of its own).
    Done(Result<PeerReport, Reject>),
    /// The CRC does not match: the bytes may not be a frame at all.
    BadCrc,
}

fn decode_frame(
    raw: &MAVLinkV2MessageRaw,
    policy: &PeerPolicy,
    replay: &mut ReplayGuard,
    now_unix: Duration,
) -> FrameOutcome {
    let msgid = raw.message_id();
    let compid = raw.component_id();
    if msgid != LOCAL_POSITION_NED_DATA::ID {
        // Skipped by its declared length; its CRC is not ours to check.
        return FrameOutcome::Done(Err(Reject::NotPeerMessage { msgid, compid }));
    }
    if !raw.has_valid_crc_with_extra_crc(LOCAL_POSITION_NED_DATA::EXTRA_CRC) {
        return FrameOutcome::BadCrc;
    }
    if compid != PEER_COMPONENT_ID {
        return FrameOutcome::Done(Err(Reject::NotPeerMessage { msgid, compid }));
    }
    // Without IFLAG_SYSID32 (refused in framing) the sysid is one byte.
    let Ok(sysid) = u8::try_from(raw.system_id()) else {
        return FrameOutcome::Done(Err(Reject::Malformed));
    };
    let on_roster = sysid != 0 && policy.roster.as_ref().is_none_or(|r| r.contains(&sysid));
    if !on_roster {
        return FrameOutcome::Done(Err(Reject::OffRoster { sysid }));
    }
    let signed = raw.incompatibility_flags() & IFLAG_SIGNED != 0;
    let mut verified = false;
    if let Some(key) = &policy.key {
        if !signed {
            return FrameOutcome::Done(Err(Reject::Unsigned { sysid }));
        }
        let stream = (raw.signature_link_id(), sysid, compid);
        let ts = raw.signature_timestamp();
        let now_ts = signing_timestamp(now_unix);
        if let Err(r) = replay.check(stream, ts, now_ts) {
            return FrameOutcome::Done(Err(r));
        }
        let mut sig = [0u8; 6];
        raw.calculate_signature(key, &mut sig);
        if sig != raw.signature_value() {
            return FrameOutcome::Done(Err(Reject::BadSignature { sysid }));
        }
        replay.accept(stream, ts, now_ts);
        verified = true;
    }
    let data = match LOCAL_POSITION_NED_DATA::deser(MavlinkVersion::V2, raw.payload()) {
        Ok(d) => d,
        Err(_) => return FrameOutcome::Done(Err(Reject::Malformed)),
    };
    let f = [data.x, data.y, data.z, data.vx, data.vy, data.vz];
    if !f.iter().all(|v| v.is_finite()) {
        return FrameOutcome::Done(Err(Reject::NonFinite { sysid }));
    }
    FrameOutcome::Done(Ok(PeerReport {
        sysid,
        time_boot_ms: data.time_boot_ms,
        pos: Vector3::new(f64::from(data.x), f64::from(data.y), f64::from(data.z)),
        vel: Vector3::new(f64::from(data.vx), f64::from(data.vy), f64::from(data.vz)),
        verified,
    }))
}

/// Why a signing key could not be loaded.
#[derive(Debug, Error)]
pub enum KeyError {
    /// The file could not be opened or read.
    #[error("signing key {path}: {source}")]
    Io {
        /// The key file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file can be read by its group or by others.
    #[error(
        "signing key {path}: mode {mode:04o} lets group or others read it; \
         run `chmod 600 {path}`"
    )]
    Permissions {
        /// The key file.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// The contents are neither 64 hexadecimal characters nor 32 raw bytes.
    #[error(
        "signing key {path}: {reason}; expected 64 hexadecimal characters \
         (optionally followed by a newline) or exactly 32 raw bytes"
    )]
    Format {
        /// The key file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The key is all zeros (a placeholder, not a secret).
    #[error("signing key {path}: the key is all zeros")]
    AllZero {
        /// The key file.
        path: PathBuf,
    },
}

/// The largest key file read; anything bigger is refused as malformed.
const MAX_KEY_FILE: u64 = 1024;

/// Loads a 32-byte signing key from `path`.
///
/// The file must not be readable by group or others (Unix permission bits
/// `& 0o077 == 0`), and holds either 64 hexadecimal characters (upper or
/// lower case, surrounding ASCII whitespace such as a final newline
/// ignored) or exactly 32 raw bytes. An all-zero key is refused.
pub fn load_key(path: &Path) -> Result<[u8; 32], KeyError> {
    let io = |source| KeyError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let meta = file.metadata().map_err(io)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = meta.permissions().mode() & 0o7777;
        if mode & 0o077 != 0 {
            return Err(KeyError::Permissions {
                path: path.to_path_buf(),
                mode,
            });
        }
    }
    let format = |reason: String| KeyError::Format {
        path: path.to_path_buf(),
        reason,
    };
    if !meta.is_file() {
        return Err(format("not a regular file".into()));
    }
    let mut bytes = Vec::new();
    file.take(MAX_KEY_FILE + 1)
        .read_to_end(&mut bytes)
        .map_err(io)?;
    let key = parse_key(&bytes).map_err(format)?;
    if key == [0u8; 32] {
        return Err(KeyError::AllZero {
            path: path.to_path_buf(),
        });
    }
    Ok(key)
}

/// Parses key file contents: 64 hex characters (whitespace around them
/// ignored) or 32 raw bytes.
fn parse_key(bytes: &[u8]) -> Result<[u8; 32], String> {
    let trimmed = bytes.trim_ascii();
    if trimmed.len() == 64 && trimmed.iter().all(u8::is_ascii_hexdigit) {
        let mut key = [0u8; 32];
        for (k, pair) in key.iter_mut().zip(trimmed.chunks_exact(2)) {
            *k = (hex_val(pair[0]) << 4) | hex_val(pair[1]);
        }
        return Ok(key);
    }
    if bytes.len() == 32 {
        let mut key = [0u8; 32];
        key.copy_from_slice(bytes);
        return Ok(key);
    }
    Err(format!(
        "{} bytes{}",
        bytes.len(),
        if trimmed.len() == 64 {
            " with a character that is not hexadecimal"
        } else {
            ""
        }
    ))
}

fn hex_val(c: u8) -> u8 {
    match c {
        b'0'..=b'9' => c - b'0',
        b'a'..=b'f' => c - b'a' + 10,
        b'A'..=b'F' => c - b'A' + 10,
        _ => 0,
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    const T0: Duration = Duration::from_secs(1_760_000_000);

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

    fn key() -> [u8; 32] {
        let mut k = [0u8; 32];
        for (i, b) in k.iter_mut().enumerate() {
            *b = i as u8 * 7 + 1;
        }
        k
    }

    #[test]
    fn signing_timestamp_units_and_epoch() {
        assert_eq!(
            signing_timestamp(Duration::from_secs(SIGNING_EPOCH_UNIX_S)),
            0
        );
        assert_eq!(signing_timestamp(Duration::from_secs(1)), 0);
        assert_eq!(
            signing_timestamp(Duration::from_secs(SIGNING_EPOCH_UNIX_S + 1)),
            100_000
        );
        assert_eq!(
            signing_timestamp(
                Duration::from_secs(SIGNING_EPOCH_UNIX_S) + Duration::from_micros(25)
            ),
            2
        );
    }

    #[test]
    fn signer_timestamps_strictly_increase_even_if_clock_steps_back() {
        let mut s = Signer::new(key(), 3);
        let a = s.next_timestamp(T0);
        let b = s.next_timestamp(T0);
        let c = s.next_timestamp(T0 - Duration::from_secs(5));
        assert!(a < b && b < c, "{a} {b} {c}");
        assert_eq!(c, a + 2);
    }

    #[test]
    fn unsigned_roundtrip() {
        let pos = Vector3::new(1.5, -2.25, -10.0);
        let vel = Vector3::new(0.5, 0.0, -1.0);
        let bytes = enc(7, 1234, &pos, &vel, 9, None, T0).unwrap();
        assert_eq!(bytes[0], STX_V2);
        let out = decode(&bytes, &PeerPolicy::default(), &mut ReplayGuard::new(), T0);
        assert_eq!(
            out,
            vec![Ok(PeerReport {
                sysid: 7,
                time_boot_ms: 1234,
                pos,
                vel,
                verified: false
            })]
        );
    }

    #[test]
    fn encode_refuses_bad_input() {
        let z = Vector3::zeros();
        assert_eq!(
            enc(0, 0, &z, &z, 0, None, T0),
            Err(EncodeError::InvalidSysid)
        );
        assert!(matches!(
            enc(1, 0, &Vector3::new(f64::NAN, 0.0, 0.0), &z, 0, None, T0),
            Err(EncodeError::NonFinite { .. })
        ));
        assert!(matches!(
            enc(1, 0, &z, &Vector3::new(0.0, 1e300, 0.0), 0, None, T0),
            Err(EncodeError::NonFinite { .. })
        ));
    }

    #[test]
    fn parse_key_formats() {
        let hex = b"000102030405060708090a0b0c0d0e0f101112131415161718191A1B1C1D1E1F\n";
        let k = parse_key(hex).unwrap();
        assert_eq!(k[0], 0);
        assert_eq!(k[10], 10);
        assert_eq!(k[31], 0x1f);
        let raw: Vec<u8> = (100..132).collect();
        assert_eq!(parse_key(&raw).unwrap()[0], 100);
        assert!(parse_key(b"abc").is_err());
        let mut bad = hex.to_vec();
        bad[5] = b'g';
        assert!(parse_key(&bad).is_err());
    }

    #[test]
    fn replay_guard_prunes_only_streams_that_cannot_matter() {
        let mut g = ReplayGuard::new();
        let now = signing_timestamp(T0);
        g.accept((1, 1, 191), now, now);
        assert_eq!(g.len(), 1);
        let later = now + signing_timestamp_units(NEW_STREAM_WINDOW) + 1;
        g.accept((1, 2, 191), later, later);
        assert_eq!(g.len(), 1, "the old stream is forgotten");
        // And its old timestamps are still refused, as too old.
        assert_eq!(
            g.check((1, 1, 191), now, later),
            Err(Reject::StaleTimestamp { sysid: 1 })
        );
    }
}
