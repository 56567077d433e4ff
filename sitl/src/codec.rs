//! MAVLink framing for datagrams: decode every frame in a UDP payload,
//! counting and dropping whatever is malformed; encode outgoing messages as
//! MAVLink 2.
//!
//! Incoming frames may be MAVLink 1 (`0xFE`) or MAVLink 2 (`0xFD`); signed
//! MAVLink 2 frames are accepted without checking the signature (the SITL
//! has no key). Frame validation (length, CRC with the message's CRC_EXTRA)
//! is done here; payload decoding uses `mavlink`'s generated
//! [`mavlink::Message::parse`]. Nothing here can panic on any input: every
//! index is checked.

use mavlink::dialects::common::MavMessage;
use mavlink::{MavHeader, MavlinkVersion, Message};

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
/// MAVLink 2 incompatibility flag: the frame carries a 13-byte signature.
const IFLAG_SIGNED: u8 = 0x01;
const SIGNATURE_LEN: usize = 13;

/// What a decode pass found wrong. Each field counts rejected frame
/// candidates (or, for `junk_bytes`, bytes outside any frame).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecodeStats {
    /// Frames decoded into a message.
    pub frames_ok: u64,
    /// Bytes skipped while looking for a start-of-frame marker.
    pub junk_bytes: u64,
    /// A marker whose frame runs past the end of the datagram.
    pub truncated: u64,
    /// A complete frame whose checksum does not match.
    pub bad_crc: u64,
    /// A frame of a message id the common dialect does not know.
    pub unknown_message: u64,
    /// A valid frame whose payload does not decode (e.g. an enum value out of
    /// range), or MAVLink 2 flags this decoder does not support.
    pub bad_payload: u64,
}

impl DecodeStats {
    /// Frames rejected for any reason (not counting junk bytes).
    pub fn rejected(&self) -> u64 {
        self.truncated + self.bad_crc + self.unknown_message + self.bad_payload
    }

    /// Add another pass's counts.
    pub fn add(&mut self, o: &DecodeStats) {
        self.frames_ok += o.frames_ok;
        self.junk_bytes += o.junk_bytes;
        self.truncated += o.truncated;
        self.bad_crc += o.bad_crc;
        self.unknown_message += o.unknown_message;
        self.bad_payload += o.bad_payload;
    }
}

/// The frame checksum: CRC-16/MCRF4XX (X.25) over header and payload, then
/// the message's CRC_EXTRA byte.
fn crc(bytes: &[u8], extra: u8) -> u16 {
    mavlink::calculate_crc(bytes, extra)
}

/// A valid COMMAND_LONG or COMMAND_INT whose command id the common dialect
/// does not know (so it cannot become a [`MavMessage`]). Autopilots answer
/// these with `MAV_RESULT_UNSUPPORTED`; see [`encode_raw_command_ack`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnknownCommand {
    /// Sender.
    pub header: MavHeader,
    /// The command id.
    pub command: u16,
    /// Addressed system.
    pub target_system: u8,
    /// Addressed component.
    pub target_component: u8,
}

/// Decode every frame in one datagram. Valid messages are passed to `sink`
/// in order; everything else is counted in the returned stats. After a bad
/// candidate the scan resumes one byte later, so a valid frame hidden behind
/// garbage is still found.
pub fn decode_datagram(buf: &[u8], sink: impl FnMut(MavHeader, MavMessage)) -> DecodeStats {
    decode_datagram_with(buf, sink, |_| {})
}

/// [`decode_datagram`], also reporting commands with ids outside the dialect
/// to `unknown` (they are counted in `bad_payload` as well).
pub fn decode_datagram_with(
    buf: &[u8],
    mut sink: impl FnMut(MavHeader, MavMessage),
    mut unknown: impl FnMut(UnknownCommand),
) -> DecodeStats {
    let mut st = DecodeStats::default();
    let mut i = 0usize;
    while i < buf.len() {
        let Some(&stx) = buf.get(i) else { break };
        let (version, header_len) = match stx {
            STX_V1 => (MavlinkVersion::V1, 5usize),
            STX_V2 => (MavlinkVersion::V2, 9usize),
            _ => {
                st.junk_bytes += 1;
                i += 1;
                continue;
            }
        };
        let Some(&payload_len) = buf.get(i + 1) else {
            st.truncated += 1;
            break;
        };
        let payload_len = usize::from(payload_len);
        let mut sig_len = 0;
        if version == MavlinkVersion::V2 {
            let Some(&incompat) = buf.get(i + 2) else {
                st.truncated += 1;
                break;
            };
            if incompat & !IFLAG_SIGNED != 0 {
                // Unknown incompatibility flags: MAVLink 2 says drop.
                st.bad_payload += 1;
                i += 1;
                continue;
            }
            if incompat & IFLAG_SIGNED != 0 {
                sig_len = SIGNATURE_LEN;
            }
        }
        let crc_at = i + 1 + header_len + payload_len;
        let frame_end = crc_at + 2 + sig_len;
        if frame_end > buf.len() {
            st.truncated += 1;
            i += 1;
            continue;
        }
        // All indices below are < frame_end <= buf.len().
        let (seq, sysid, compid, msgid) = match version {
            MavlinkVersion::V1 => (buf[i + 2], buf[i + 3], buf[i + 4], u32::from(buf[i + 5])),
            MavlinkVersion::V2 => (
                buf[i + 4],
                buf[i + 5],
                buf[i + 6],
                u32::from_le_bytes([buf[i + 7], buf[i + 8], buf[i + 9], 0]),
            ),
        };
        let expected = u16::from_le_bytes([buf[crc_at], buf[crc_at + 1]]);
        let actual = crc(&buf[i + 1..crc_at], MavMessage::extra_crc(msgid));
        if actual != expected {
            if MavMessage::default_message_from_id(msgid).is_none() {
                st.unknown_message += 1;
            } else {
                st.bad_crc += 1;
            }
            i += 1;
            continue;
        }
        let payload = &buf[i + 1 + header_len..crc_at];
        match MavMessage::parse(version, msgid, payload) {
            Ok(msg) => {
                st.frames_ok += 1;
                let header = MavHeader {
                    system_id: u32::from(sysid),
                    component_id: compid,
                    sequence: seq,
                };
                sink(header, msg);
            }
            Err(mavlink::error::ParserError::UnknownMessage { .. }) => st.unknown_message += 1,
            Err(mavlink::error::ParserError::InvalidEnum {
                enum_type: "MavCmd",
                ..
            }) if msgid == MSG_COMMAND_INT || msgid == MSG_COMMAND_LONG => {
                st.bad_payload += 1;
                // COMMAND_LONG and COMMAND_INT both carry the command at
                // bytes 28..30 and the targets at 30 and 31 (MAVLink 2
                // trailing zeros restored).
                let byte = |k: usize| payload.get(k).copied().unwrap_or(0);
                unknown(UnknownCommand {
                    header: MavHeader {
                        system_id: u32::from(sysid),
                        component_id: compid,
                        sequence: seq,
                    },
                    command: u16::from_le_bytes([byte(28), byte(29)]),
                    target_system: byte(30),
                    target_component: byte(31),
                });
            }
            Err(_) => st.bad_payload += 1,
        }
        i = frame_end;
    }
    st
}

const MSG_COMMAND_INT: u32 = 75;
const MSG_COMMAND_LONG: u32 = 76;
const MSG_COMMAND_ACK: u32 = 77;

/// Append a MAVLink 2 COMMAND_ACK for a command id outside the dialect
/// (which [`MavMessage`] cannot represent), built byte by byte.
pub fn encode_raw_command_ack(out: &mut Vec<u8>, header: MavHeader, command: u16, result: u8) {
    let [lo, hi] = command.to_le_bytes();
    let sysid = u8::try_from(header.system_id).unwrap_or(u8::MAX);
    let mut f = vec![
        STX_V2,
        3,
        0,
        0,
        header.sequence,
        sysid,
        header.component_id,
        MSG_COMMAND_ACK as u8,
        0,
        0,
        lo,
        hi,
        result,
    ];
    // MAVLink 2 drops trailing zero bytes of the payload (keeping one).
    while f.len() > 11 && f.last() == Some(&0) {
        f.pop();
        f[1] -= 1;
    }
    let c = crc(&f[1..], MavMessage::extra_crc(MSG_COMMAND_ACK));
    f.extend_from_slice(&c.to_le_bytes());
    out.extend_from_slice(&f);
}

/// Append `msg` as one MAVLink 2 frame to `out`.
pub fn encode_v2(out: &mut Vec<u8>, header: MavHeader, msg: &MavMessage) {
    // Writing into a Vec cannot fail; a failure would only lose this frame.
    let _ = mavlink::write_v2_msg(out, header, msg);
}

/// Append `msg` as one MAVLink 1 frame to `out` (messages with ids above 255
/// cannot be sent as MAVLink 1 and are skipped).
pub fn encode_v1(out: &mut Vec<u8>, header: MavHeader, msg: &MavMessage) {
    let _ = mavlink::write_v1_msg(out, header, msg);
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA};
    use proptest::prelude::*;

    fn hb() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())
    }

    fn header() -> MavHeader {
        MavHeader {
            system_id: 42,
            component_id: 191,
            sequence: 7,
        }
    }

    fn decode_all(buf: &[u8]) -> (Vec<(MavHeader, MavMessage)>, DecodeStats) {
        let mut v = Vec::new();
        let st = decode_datagram(buf, |h, m| v.push((h, m)));
        (v, st)
    }

    #[test]
    fn v1_and_v2_frames_both_decode_with_their_headers() {
        let mut buf = Vec::new();
        encode_v1(&mut buf, header(), &hb());
        let lp = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            x: 1.5,
            ..Default::default()
        });
        encode_v2(&mut buf, header(), &lp);
        let (msgs, st) = decode_all(&buf);
        assert_eq!(st.frames_ok, 2);
        assert_eq!(st.rejected(), 0);
        assert_eq!(msgs[0].0, header());
        assert_eq!(msgs[1].1, lp);
    }

    #[test]
    fn bad_crc_is_counted_and_the_next_frame_still_decodes() {
        let mut buf = Vec::new();
        encode_v2(&mut buf, header(), &hb());
        let n = buf.len();
        buf[n - 1] ^= 0xff;
        encode_v2(&mut buf, header(), &hb());
        let (msgs, st) = decode_all(&buf);
        assert_eq!(msgs.len(), 1);
        assert_eq!(st.bad_crc, 1);
    }

    #[test]
    fn every_truncation_of_a_frame_is_rejected() {
        let mut full = Vec::new();
        encode_v2(&mut full, header(), &hb());
        for cut in 0..full.len() {
            let (msgs, st) = decode_all(&full[..cut]);
            assert!(msgs.is_empty(), "cut at {cut} decoded");
            if cut > 0 {
                assert!(st.truncated >= 1, "cut at {cut}: {st:?}");
            }
        }
    }

    #[test]
    fn unknown_message_ids_are_counted() {
        // A well-formed v2 frame with message id 0xABCDE, unknown to common.
        let mut f = vec![STX_V2, 1, 0, 0, 0, 1, 1, 0xDE, 0xBC, 0x0A, 0x55];
        let c = crc(&f[1..], 0);
        f.extend_from_slice(&c.to_le_bytes());
        let (msgs, st) = decode_all(&f);
        assert!(msgs.is_empty());
        assert_eq!(st.unknown_message, 1);
    }

    #[test]
    fn signed_frames_are_accepted_and_unknown_flags_refused() {
        let mut f = Vec::new();
        encode_v2(&mut f, header(), &hb());
        // Re-frame as signed: set the flag, recompute CRC, append 13 bytes.
        let len = f.len();
        f.truncate(len - 2);
        f[2] = IFLAG_SIGNED;
        let c = crc(&f[1..], MavMessage::extra_crc(0));
        f.extend_from_slice(&c.to_le_bytes());
        f.extend_from_slice(&[0u8; SIGNATURE_LEN]);
        let (msgs, st) = decode_all(&f);
        assert_eq!(msgs.len(), 1, "{st:?}");
        f[2] = 0x80;
        let (msgs, st) = decode_all(&f);
        assert!(msgs.is_empty());
        assert!(st.bad_payload >= 1);
    }

    #[test]
    fn commands_outside_the_dialect_are_reported_and_acked_raw() {
        // A COMMAND_LONG frame for command 42_999 (not in common).
        let mut payload = vec![0u8; 33];
        payload[28..30].copy_from_slice(&42_999u16.to_le_bytes());
        payload[30] = 3;
        payload[31] = 1;
        let mut f = vec![STX_V2, payload.len() as u8, 0, 0, 9, 255, 190, 76, 0, 0];
        f.extend_from_slice(&payload);
        let c = crc(&f[1..], MavMessage::extra_crc(76));
        f.extend_from_slice(&c.to_le_bytes());
        let mut seen = Vec::new();
        let st = decode_datagram_with(&f, |_, _| panic!("not decodable"), |u| seen.push(u));
        assert_eq!(st.bad_payload, 1);
        assert_eq!(seen.len(), 1);
        assert_eq!(
            (
                seen[0].command,
                seen[0].target_system,
                seen[0].target_component
            ),
            (42_999, 3, 1)
        );
        // The raw ACK is a valid COMMAND_ACK frame carrying that id.
        let mut ack = Vec::new();
        encode_raw_command_ack(
            &mut ack,
            MavHeader {
                system_id: 3,
                component_id: 1,
                sequence: 4,
            },
            42_999,
            3,
        );
        let mut raw = None;
        let st = decode_datagram_with(&ack, |_, _| {}, |_| {});
        // 42_999 is no MavCmd either, so the typed decoder refuses it; check
        // the frame by hand: valid CRC, id 77, payload = command, result.
        assert_eq!(st.bad_crc + st.truncated, 0, "{st:?}");
        if ack[7] == 77 {
            raw = Some((u16::from_le_bytes([ack[10], ack[11]]), ack[12]));
        }
        assert_eq!(raw, Some((42_999, 3)));
        // A known command id through the same encoder decodes as COMMAND_ACK.
        let mut ack = Vec::new();
        encode_raw_command_ack(
            &mut ack,
            MavHeader {
                system_id: 3,
                component_id: 1,
                sequence: 4,
            },
            400,
            3,
        );
        let (msgs, _) = decode_all(&ack);
        assert!(
            matches!(&msgs[0].1, MavMessage::COMMAND_ACK(a) if a.command as u16 == 400 && a.result as u8 == 3)
        );
    }

    proptest! {
        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            let _ = decode_all(&bytes);
        }

        #[test]
        fn random_corruption_of_valid_frames_never_panics(
            flips in proptest::collection::vec((0usize..64, any::<u8>()), 1..8),
            cut in 0usize..64,
        ) {
            let mut buf = Vec::new();
            encode_v2(&mut buf, header(), &hb());
            encode_v1(&mut buf, header(), &hb());
            for (i, b) in flips {
                let n = buf.len();
                buf[i % n] ^= b;
            }
            let n = buf.len();
            let _ = decode_all(&buf[..cut.min(n)]);
        }
    }
}
