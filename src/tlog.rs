//! Telemetry logs in the `.tlog` format of MAVProxy and QGroundControl.
//!
//! A `.tlog` is a plain concatenation of records, each the 64-bit big-endian
//! UNIX time in microseconds at which a frame was seen, followed by that
//! MAVLink frame's raw bytes (v1 or v2, as received or sent, signature
//! included). pymavlink's `mavlogdump.py` and QGroundControl's log replay read
//! it. There is no header and no framing beyond the MAVLink frame itself.
//!
//! Time is an argument: the caller passes each frame's timestamp (the driver
//! reads the clock), and the writer flushes its buffer when the timestamps
//! have moved on by [`FLUSH_INTERVAL_MICROS`] since the last flush, on
//! [`TlogWriter::flush`] and when dropped. A crash therefore loses at most
//! about a second of telemetry.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::Path;

/// The buffer is flushed when a frame's timestamp is this far (microseconds)
/// past the last flush.
pub const FLUSH_INTERVAL_MICROS: u64 = 1_000_000;

/// Writes `.tlog` records to a file (or any [`Write`]).
#[derive(Debug)]
pub struct TlogWriter<W: Write = File> {
    out: BufWriter<W>,
    /// Timestamp (UNIX microseconds) of the last flush, or of the first frame.
    last_flush: Option<u64>,
    frames: u64,
}

impl TlogWriter<File> {
    /// Creates (or truncates) the `.tlog` file at `path`.
    pub fn create(path: &Path) -> io::Result<Self> {
        let file = File::create(path).map_err(|e| {
            io::Error::new(e.kind(), format!("cannot create {}: {e}", path.display()))
        })?;
        Ok(Self::new(file))
    }
}

impl<W: Write> TlogWriter<W> {
    /// Writes records to `out` through a buffer.
    pub fn new(out: W) -> Self {
        Self {
            out: BufWriter::with_capacity(64 * 1024, out),
            last_flush: None,
            frames: 0,
        }
    }

    /// Appends one record: `unix_micros` (microseconds since 1970-01-01 UTC) as
    /// 8 big-endian bytes, then `frame_bytes` (one whole MAVLink frame).
    /// Flushes when `unix_micros` is at least [`FLUSH_INTERVAL_MICROS`] past the
    /// last flush. Timestamps that go backwards are written as given (a tlog
    /// records what the clock said) and do not trigger a flush.
    pub fn write_frame(&mut self, unix_micros: u64, frame_bytes: &[u8]) -> io::Result<()> {
        self.out.write_all(&unix_micros.to_be_bytes())?;
        self.out.write_all(frame_bytes)?;
        self.frames += 1;
        match self.last_flush {
            None => self.last_flush = Some(unix_micros),
            Some(last) if unix_micros.saturating_sub(last) >= FLUSH_INTERVAL_MICROS => {
                self.out.flush()?;
                self.last_flush = Some(unix_micros);
            }
            Some(_) => {}
        }
        Ok(())
    }

    /// Number of frames written so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Writes out everything buffered.
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    /// The underlying writer (buffered records not yet flushed are in the buffer).
    pub fn get_ref(&self) -> &W {
        self.out.get_ref()
    }
}

impl<W: Write> Drop for TlogWriter<W> {
    fn drop(&mut self) {
        // Nothing to report an error to here; call flush() to see it.
        let _ = self.out.flush();
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use mavlink::dialects::common::{self, MavMessage};
    use mavlink::{MavHeader, MavlinkVersion};
    use std::cell::RefCell;
    use std::io::Read;
    use std::rc::Rc;

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(common::HEARTBEAT_DATA {
            custom_mode: 6 << 16,
            mavtype: common::MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: common::MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: common::MavModeFlag::empty(),
            system_status: common::MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn position(n: f32) -> MavMessage {
        MavMessage::LOCAL_POSITION_NED(common::LOCAL_POSITION_NED_DATA {
            time_boot_ms: 1234,
            x: n,
            y: -2.5,
            z: -10.0,
            vx: 0.5,
            vy: 0.0,
            vz: 0.0,
        })
    }

    fn frame(seq: u8, msg: &MavMessage) -> Vec<u8> {
        let header = MavHeader {
            system_id: 7,
            component_id: 191,
            sequence: seq,
        };
        let mut bytes = Vec::new();
        mavlink::write_v2_msg(&mut bytes, header, msg).unwrap();
        bytes
    }

    #[test]
    fn file_round_trips_through_the_mavlink_parser() {
        let dir = std::env::temp_dir().join(format!("formationd-tlog-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("roundtrip.tlog");
        let msgs = [heartbeat(), position(1.0), position(2.0)];
        let stamps = [
            1_700_000_000_000_000u64,
            1_700_000_000_050_000,
            1_700_000_001_200_000,
        ];
        {
            let mut w = TlogWriter::create(&path).unwrap();
            for (k, (m, t)) in msgs.iter().zip(stamps).enumerate() {
                w.write_frame(t, &frame(k as u8, m)).unwrap();
            }
            assert_eq!(w.frames(), 3);
        } // dropped: flushed
        let mut file = std::fs::File::open(&path).unwrap();
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes).unwrap();
        let mut rest = &bytes[..];
        for (k, (m, t)) in msgs.iter().zip(stamps).enumerate() {
            let (ts, tail) = rest.split_at(8);
            assert_eq!(u64::from_be_bytes(ts.try_into().unwrap()), t);
            let len = frame(k as u8, m).len();
            let mut reader = mavlink::MavlinkReader::new(&tail[..len]);
            let (header, got) = reader
                .read_message::<MavMessage>(MavlinkVersion::V2)
                .unwrap();
            assert_eq!(header.system_id, 7);
            assert_eq!(header.component_id, 191);
            assert_eq!(header.sequence, k as u8);
            assert_eq!(&got, m);
            rest = &tail[len..];
        }
        assert!(rest.is_empty());
    }

    /// A sink that records what reached it, to see when flushes happen.
    #[derive(Clone, Default)]
    struct Sink(Rc<RefCell<Vec<u8>>>);

    impl Write for Sink {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            self.0.borrow_mut().extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn flushes_once_a_second_of_timestamps_has_passed() {
        let sink = Sink::default();
        let mut w = TlogWriter::new(sink.clone());
        let f = frame(0, &position(1.0));
        let record = 8 + f.len();
        let t0 = 1_700_000_000_000_000u64;
        w.write_frame(t0, &f).unwrap();
        w.write_frame(t0 + 500_000, &f).unwrap();
        w.write_frame(t0 + 999_999, &f).unwrap();
        assert!(sink.0.borrow().is_empty(), "buffered under a second");
        w.write_frame(t0 + 1_000_000, &f).unwrap();
        assert_eq!(sink.0.borrow().len(), 4 * record, "flushed at one second");
        w.write_frame(t0 + 1_500_000, &f).unwrap();
        assert_eq!(
            sink.0.borrow().len(),
            4 * record,
            "next flush is a second later"
        );
        w.write_frame(t0 + 2_000_000, &f).unwrap();
        assert_eq!(sink.0.borrow().len(), 6 * record);
        w.write_frame(t0 + 2_100_000, &f).unwrap();
        w.flush().unwrap();
        assert_eq!(sink.0.borrow().len(), 7 * record, "flush() writes the rest");
        w.write_frame(t0 + 2_200_000, &f).unwrap();
        drop(w);
        assert_eq!(sink.0.borrow().len(), 8 * record, "drop writes the rest");
    }
}
