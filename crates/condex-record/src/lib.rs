//! MCAP recordings of the cell: writing them (zstd chunks, embedded schemas, messages
//! Foxglove displays directly), reading them back, and saving what a killed recorder left.
//!
//! - [`encode`]: how each message is stored (the channel catalogue and its encoders).
//! - [`write`]: [`McapFile`] and the threaded [`Recorder`], which counts every message it
//!   could not write instead of losing it silently.
//! - [`read`]: [`walk`] over a file in order, [`info`], [`recover`]; damage is an error
//!   naming the file and the byte offset.

pub mod encode;
pub mod read;
pub mod time;
pub mod write;

pub use encode::{ChannelSpec, Content, View};
pub use read::{ChannelInfo, Damage, End, Event, Info, Recovered, info, recover, walk};
pub use write::{ChannelKey, ChannelStats, Encoded, GapCounter, McapFile, RecordStats, Recorder, WriteSettings, realtime_ns};

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("writing {path} failed: {what}")]
    Write { path: PathBuf, what: String },
    #[error("{path} is not an MCAP file (it does not start with the MCAP magic; {bytes} bytes)")]
    NotMcap { path: PathBuf, bytes: u64 },
    #[error(
        "{path}: damaged at byte offset {offset}: {what}. {readable} messages before it are readable; `condex record recover {path}` writes them to a complete file"
    )]
    Damaged { path: PathBuf, offset: u64, what: String, readable: u64 },
    #[error(
        "{path}: {count} damaged chunk(s), the first at byte offset {offset}: {what}. The other {readable} messages are readable; `condex record recover {path}` writes them to a complete file"
    )]
    DamagedChunks { path: PathBuf, count: usize, offset: u64, what: String, readable: u64 },
    #[error(
        "{path}: channel {topic:?} holds condex message layout {got}, this build reads layout {expected}; replay it with the condex version that recorded it"
    )]
    Layout { path: PathBuf, topic: String, got: String, expected: u32 },
    #[error("{path}: channel {topic:?}: {what}")]
    Decode { path: PathBuf, topic: String, what: String },
    #[error("{path} exists: a recording is never overwritten; choose another path (or run id)")]
    Exists { path: PathBuf },
    #[error("the recorder writing {path} stopped")]
    Stopped { path: PathBuf },
    #[error("message for channel index {index}, which the recording was not created with")]
    UnknownChannel { index: usize },
    #[error("{path}: recover writes a new file; give an output path other than the input")]
    SamePath { path: PathBuf },
}

impl RecordError {
    fn write(path: &std::path::Path, e: mcap::McapError) -> Self {
        let what = match e {
            mcap::McapError::Io(io) => io.to_string(),
            other => other.to_string(),
        };
        RecordError::Write { path: path.to_owned(), what }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use condex_msgs::{ArmState, GraspOutcome, Pose, RawDepthFrame};
    use std::collections::BTreeMap;
    use std::ops::ControlFlow;
    use std::path::Path;

    fn specs() -> Vec<ChannelSpec> {
        vec![
            ChannelSpec::json::<ArmState>("arm/state"),
            ChannelSpec::raw_depth("camera/raw_depth", 0.001),
            ChannelSpec::json::<GraspOutcome>("grasp/outcome"),
        ]
    }

    fn arm_state(i: u64) -> ArmState {
        let mut s = *condex_msgs::boxed_zeroed::<ArmState>();
        s.header = condex_msgs::Header { seq: i, stamp_ns: 1000 + i, frame_id: condex_msgs::Name::new("base") };
        s.tcp_in_base = Pose::IDENTITY;
        s.q[0] = 0.1 + i as f64 * 1e-3;
        s.q[6] = std::f64::consts::PI / 3.0;
        s
    }

    fn message(channel: usize, i: u64, data: Vec<u8>) -> Encoded {
        Encoded {
            channel: ChannelKey(channel),
            log_time_ns: 1_700_000_000_000_000_000 + i * 1_000_000,
            publish_time_ns: 1000 + i,
            sequence: i as u32,
            data,
        }
    }

    /// Writes `n` arm states and a raw frame every 10th; returns the path.
    fn record(dir: &Path, n: u64, settings: &WriteSettings) -> std::path::PathBuf {
        let path = dir.join("run/cell.mcap");
        let mut rec = Recorder::start(&path, &specs(), settings, &[]).unwrap();
        let mut frame = condex_msgs::boxed_zeroed::<RawDepthFrame>();
        frame.width = 640;
        frame.height = 480;
        for i in 1..=n {
            assert!(rec.submit(message(0, i, encode::json(&arm_state(i)))).unwrap());
            if i % 10 == 0 {
                frame.data.iter_mut().enumerate().for_each(|(k, v)| *v = ((k as u64 * 7 + i) % 1500) as u16);
                rec.submit(message(1, i, encode::raw_depth(&frame, i))).unwrap();
            }
        }
        let stats = rec.finish(&BTreeMap::from([("run_id".to_string(), "t".to_string())])).unwrap();
        assert_eq!(stats.written(), n + n / 10);
        assert_eq!(stats.dropped(), 0);
        path
    }

    #[test]
    fn a_recording_reads_back_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let path = record(dir.path(), 200, &WriteSettings::default());
        let mut states = Vec::new();
        let end = walk(&path, |e| {
            if let Event::Message { channel, header, data } = e {
                assert_eq!(
                    channel.condex_type(&path).unwrap(),
                    Some(if channel.topic == "arm/state" { "ArmState" } else { "RawDepthFrame" })
                );
                if channel.topic == "arm/state" {
                    assert_eq!(header.sequence as usize, states.len() + 1);
                    states.push(serde_json::from_slice::<ArmState>(data).unwrap());
                }
            }
            ControlFlow::Continue(())
        })
        .unwrap();
        assert_eq!(end, Ok(End::Complete));
        assert_eq!(states.len(), 200);
        for (i, s) in states.iter().enumerate() {
            // Bit for bit, padding and all.
            let want = arm_state(i as u64 + 1);
            assert_eq!(condex_msgs::wire::payload_bytes(s), condex_msgs::wire::payload_bytes(&want));
        }
        let info = info(&path).unwrap();
        assert_eq!(info.messages, 220);
        assert_eq!(info.profile, "condex");
        let topics: Vec<_> = info.topics.iter().map(|t| (t.topic.as_str(), t.schema.as_str(), t.messages)).collect();
        assert_eq!(
            topics,
            [
                ("arm/state", "condex.ArmState", 200),
                ("camera/raw_depth", "foxglove.RawImage", 20),
                ("grasp/outcome", "condex.GraspOutcome", 0)
            ]
        );
        assert!((info.duration_s() - 0.199).abs() < 1e-9);
        assert_eq!(info.dropped(), Some(0));
        assert_eq!(info.recorder.unwrap()["run_id"], "t");
        // Never overwritten.
        let again = Recorder::start(&path, &specs(), &WriteSettings::default(), &[]).err().unwrap().to_string();
        assert!(again.contains("never overwritten"), "{again}");
        // zstd: the frames' 614 kB each shrink.
        assert!(info.file_bytes < 20 * 614_400 / 2, "{} bytes", info.file_bytes);
    }

    #[test]
    fn a_truncated_file_names_the_offset_and_recovers_to_the_last_chunk() {
        let dir = tempfile::tempdir().unwrap();
        // Small chunks: several complete ones before the cut.
        let settings = WriteSettings { chunk_size: 256 << 10, ..WriteSettings::default() };
        let path = record(dir.path(), 500, &settings);
        let bytes = std::fs::read(&path).unwrap();
        let cut = dir.path().join("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
        let e = info(&cut).unwrap_err().to_string();
        assert!(e.contains("cut.mcap") && e.contains("damaged at byte offset") && e.contains("condex record recover"), "{e}");
        let out = dir.path().join("recovered.mcap");
        let r = recover(&cut, &out).unwrap();
        let damage = r.damage.unwrap();
        assert!(damage.offset > 8 && damage.offset < (bytes.len() * 2 / 3) as u64, "{damage:?}");
        let fixed = info(&out).unwrap();
        assert_eq!(fixed.messages, r.messages);
        assert!(r.messages > 100 && r.messages < 550, "{} messages saved", r.messages);
        // The saved arm states are the first ones, in order, none missing.
        let arm = fixed.topics.iter().find(|t| t.topic == "arm/state").unwrap().messages;
        let mut seqs = Vec::new();
        walk(&out, |e| {
            if let Event::Message { channel, header, .. } = e
                && channel.topic == "arm/state"
            {
                seqs.push(header.sequence as u64);
            }
            ControlFlow::Continue(())
        })
        .unwrap()
        .unwrap();
        assert_eq!(seqs, (1..=arm).collect::<Vec<_>>());
    }

    /// The (offset, length) of each chunk record of an MCAP file.
    fn chunks(bytes: &[u8]) -> Vec<(usize, usize)> {
        let (mut at, mut found) = (mcap::MAGIC.len(), Vec::new());
        while at + 9 <= bytes.len() {
            let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
            if bytes[at] == 0x06 {
                found.push((at, 9 + len));
            }
            if bytes[at] == 0x02 {
                break; // the footer
            }
            at += 9 + len;
        }
        found
    }

    #[test]
    fn one_flipped_bit_in_a_chunk_skips_that_chunk_and_recovers_every_other_message() {
        let dir = tempfile::tempdir().unwrap();
        let settings = WriteSettings { chunk_size: 256 << 10, ..WriteSettings::default() };
        let path = record(dir.path(), 500, &settings);
        let bytes = std::fs::read(&path).unwrap();
        let total = info(&path).unwrap().messages;
        let chunks = chunks(&bytes);
        assert!(chunks.len() >= 4, "{} chunks", chunks.len());
        let per_chunk_max = total / chunks.len() as u64 * 3;
        // 40 copies, each with one bit flipped inside a chunk's compressed data (past its
        // header's fields), as a damaged disk or transfer leaves them.
        let mut lost_some = 0;
        for k in 0..40u64 {
            let (start, len) = chunks[(k as usize * 7) % chunks.len()];
            let at = start + 9 + 60 + ((k * 2_654_435_761) as usize % (len - 9 - 60));
            let mut copy = bytes.clone();
            copy[at] ^= 1 << (k % 8);
            let bad = dir.path().join(format!("flip{k}.mcap"));
            std::fs::write(&bad, &copy).unwrap();
            let e = info(&bad).unwrap_err().to_string();
            assert!(e.contains("damaged chunk(s)") && e.contains(&format!("byte offset {start}")), "flip at {at}: {e}");
            let out = dir.path().join(format!("flip{k}.recovered.mcap"));
            let r = recover(&bad, &out).unwrap();
            assert_eq!(r.damage, None, "the rest of the file reads");
            assert_eq!(r.skipped.len(), 1, "{:?}", r.skipped);
            assert_eq!(r.skipped[0].offset, start as u64);
            assert!(r.messages <= total && r.messages + per_chunk_max >= total, "{} of {total} saved", r.messages);
            lost_some += (r.messages < total) as u32;
            assert_eq!(info(&out).unwrap().messages, r.messages, "the recovered file is complete");
        }
        // Most chunks hold messages (the first holds the declarations, which the summary
        // stands in for when it is the damaged one).
        assert!(lost_some >= 30, "{lost_some} of 40 copies lost messages");
        // A damaged chunk header (its compression name's length) is skipped the same way.
        let (start, _) = chunks[2];
        let mut copy = bytes.clone();
        copy[start + 9 + 28..start + 9 + 32].copy_from_slice(&u32::MAX.to_le_bytes());
        let torn = dir.path().join("torn-header.mcap");
        std::fs::write(&torn, &copy).unwrap();
        let r = recover(&torn, &dir.path().join("torn-header.recovered.mcap")).unwrap();
        assert_eq!((r.damage, r.skipped.len()), (None, 1), "{:?}", r.skipped);
        assert!(r.skipped[0].what.contains("header does not parse"), "{:?}", r.skipped);
        // A chunk header claiming a huge uncompressed size is refused before any allocation.
        let (start, _) = chunks[1];
        let mut copy = bytes.clone();
        copy[start + 9 + 16..start + 9 + 24].copy_from_slice(&u64::MAX.to_le_bytes());
        let huge = dir.path().join("huge.mcap");
        std::fs::write(&huge, &copy).unwrap();
        let e = info(&huge).unwrap_err().to_string();
        assert!(e.contains("more than the 1073741824 a chunk may hold"), "{e}");
    }

    #[test]
    fn a_corrupt_chunk_and_a_foreign_file_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = record(dir.path(), 100, &WriteSettings::default());
        let mut bytes = std::fs::read(&path).unwrap();
        // Flip bytes in the middle of the (one) chunk's compressed data.
        let mid = bytes.len() / 3;
        for b in &mut bytes[mid..mid + 64] {
            *b ^= 0x5a;
        }
        let bad = dir.path().join("bad.mcap");
        std::fs::write(&bad, &bytes).unwrap();
        let e = info(&bad).unwrap_err().to_string();
        assert!(e.contains("bad.mcap") && e.contains("damaged chunk(s), the first at byte offset"), "{e}");
        let text = dir.path().join("notes.mcap");
        std::fs::write(&text, "hello").unwrap();
        assert!(info(&text).unwrap_err().to_string().contains("is not an MCAP file"));
    }

    #[test]
    fn another_layout_version_is_refused_with_both_named() {
        let mut c = ChannelInfo {
            id: 1,
            topic: "arm/state".into(),
            schema_id: 1,
            schema_name: "condex.ArmState".into(),
            schema_encoding: "jsonschema".into(),
            message_encoding: "json".into(),
            metadata: specs()[0].metadata(),
        };
        c.metadata.insert(encode::META_LAYOUT.into(), "2".into());
        let e = c.condex_type(Path::new("old.mcap")).unwrap_err().to_string();
        assert!(
            e.contains("old.mcap") && e.contains("layout 2") && e.contains(&format!("layout {}", condex_msgs::wire::LAYOUT_VERSION)),
            "{e}"
        );
    }

    #[test]
    fn a_full_disk_is_an_error_naming_the_file() {
        let path = Path::new("/dev/full");
        if !path.exists() {
            return;
        }
        let settings = WriteSettings { flush_interval: std::time::Duration::ZERO, ..WriteSettings::default() };
        let err = match Recorder::start(path, &specs(), &settings, &[]) {
            Err(e) => e,
            Ok(mut rec) => {
                let mut err = None;
                for i in 1..10_000 {
                    if let Err(e) = rec.submit(message(0, i, encode::json(&arm_state(i)))) {
                        err = Some(e);
                        break;
                    }
                    std::thread::sleep(std::time::Duration::from_micros(50));
                }
                err.unwrap_or_else(|| rec.finish(&BTreeMap::new()).unwrap_err())
            }
        };
        let e = err.to_string();
        assert!(e.contains("/dev/full") && e.contains("No space left"), "{e}");
    }

    #[test]
    fn a_writer_that_falls_behind_counts_its_drops() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("slow.mcap");
        // A queue of 2 and a burst of 2000 ready messages: the writer thread cannot even
        // wake up as fast as they come.
        let settings = WriteSettings { queue_messages: 2, ..WriteSettings::default() };
        let burst: Vec<Encoded> = (1..=2000).map(|i| message(0, i, encode::json(&arm_state(i)))).collect();
        let mut rec = Recorder::start(&path, &specs(), &settings, &[]).unwrap();
        let mut queued = 0;
        for m in burst {
            queued += rec.submit(m).unwrap() as u64;
        }
        rec.count_bus_drops(ChannelKey(2), 3);
        let stats = rec.finish(&BTreeMap::new()).unwrap();
        let arm = &stats.channels["arm/state"];
        assert_eq!(arm.written, queued);
        assert_eq!(arm.dropped_backlog, 2000 - queued);
        assert!(arm.dropped_backlog > 0);
        assert_eq!(stats.channels["grasp/outcome"].dropped_bus, 3);
        let info = info(&path).unwrap();
        assert_eq!(info.dropped(), Some(2003 - queued));
        assert_eq!(info.messages, queued);
    }

    #[test]
    fn sequence_gaps_count_per_publisher() {
        let mut g = GapCounter::default();
        assert_eq!(g.observe(1, 5), 0);
        assert_eq!(g.observe(1, 6), 0);
        assert_eq!(g.observe(2, 1), 0);
        assert_eq!(g.observe(1, 9), 2);
        assert_eq!(g.observe(2, 2), 0);
    }
}
