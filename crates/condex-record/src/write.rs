//! Writing: [`McapFile`] (one thread, synchronous) and [`Recorder`] (a writer thread behind a
//! bounded queue, so the bus side never waits on the disk).
//!
//! Nothing is lost silently. A message the queue has no room for (the disk is slower than the
//! cell) is counted as a backlog drop; a gap in a publisher's sequence numbers (the recorder
//! fell behind the bus) is counted as a bus drop; a failed write (a full disk) ends the
//! recording with an error naming the file. Every count goes into the file itself, as the
//! `condex.recorder` metadata record, and into [`RecordStats`].

use crate::RecordError;
use crate::encode::{ChannelSpec, PROFILE};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::time::{Duration, Instant};

/// How a recording is written.
#[derive(Clone, Debug, PartialEq)]
pub struct WriteSettings {
    /// Uncompressed bytes per chunk (the unit zstd compresses and a reader seeks to).
    pub chunk_size: u64,
    /// zstd level (1 = fastest; 0 = zstd's default, 3).
    pub zstd_level: u32,
    /// A chunk is closed and flushed at least this often, so a killed recorder loses at most
    /// this much.
    pub flush_interval: Duration,
    /// Messages the writer thread may fall behind by before new ones are dropped (counted).
    pub queue_messages: usize,
}

impl Default for WriteSettings {
    fn default() -> Self {
        Self { chunk_size: 4 << 20, zstd_level: 1, flush_interval: Duration::from_secs(1), queue_messages: 4096 }
    }
}

/// A handle to a channel of the recording (its index in the catalogue given at creation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ChannelKey(pub usize);

/// One encoded message for a channel.
#[derive(Debug)]
pub struct Encoded {
    pub channel: ChannelKey,
    /// Receive time, CLOCK_REALTIME ns (Foxglove's timeline).
    pub log_time_ns: u64,
    /// The message's own stamp (the publisher's CLOCK_MONOTONIC ns).
    pub publish_time_ns: u64,
    /// The publisher's sequence number (the message header's `seq`, truncated to 32 bits).
    pub sequence: u32,
    pub data: Vec<u8>,
}

/// Per-channel counts.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ChannelStats {
    pub written: u64,
    pub bytes: u64,
    /// Dropped because the writer's queue was full.
    pub dropped_backlog: u64,
    /// Missing from the bus: gaps in a publisher's sequence numbers.
    pub dropped_bus: u64,
    /// Received but not recordable in this channel (e.g. a raw frame in another unit).
    pub refused: u64,
}

impl ChannelStats {
    /// Everything of this channel that is not in the file.
    pub fn dropped(&self) -> u64 {
        self.dropped_backlog + self.dropped_bus + self.refused
    }
}

/// What a finished recording holds.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct RecordStats {
    pub path: PathBuf,
    pub channels: BTreeMap<String, ChannelStats>,
    pub file_bytes: u64,
}

impl RecordStats {
    pub fn written(&self) -> u64 {
        self.channels.values().map(|c| c.written).sum()
    }

    pub fn dropped(&self) -> u64 {
        self.channels.values().map(ChannelStats::dropped).sum()
    }

    pub fn message_bytes(&self) -> u64 {
        self.channels.values().map(|c| c.bytes).sum()
    }
}

/// Realtime now, ns since the epoch.
pub fn realtime_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

/// An MCAP file being written on the calling thread.
pub struct McapFile {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    specs: Vec<ChannelSpec>,
    ids: Vec<u16>,
    stats: Vec<ChannelStats>,
    last_flush: Instant,
    flush_interval: Duration,
}

impl McapFile {
    /// Creates `path` (its folder too) and writes the header, schemas, channels and the
    /// `metadata` records (e.g. the cell's config, for replay).
    pub fn create(
        path: &Path,
        specs: &[ChannelSpec],
        settings: &WriteSettings,
        metadata: &[(String, BTreeMap<String, String>)],
    ) -> Result<Self, RecordError> {
        let io = |source| RecordError::Io { path: path.to_owned(), source };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        // A recording is never overwritten (a reused run id or --record path).
        if std::fs::metadata(path).is_ok_and(|m| m.is_file()) {
            return Err(RecordError::Exists { path: path.to_owned() });
        }
        let file = File::create(path).map_err(io)?;
        let writer = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(concat!("condex-record/", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(settings.zstd_level)
            // The writer runs on its own thread already; zstd's workers would compete with
            // the cell's control loops for two cores.
            .compression_threads(0)
            .chunk_size(Some(settings.chunk_size))
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(|e| RecordError::write(path, e))?;
        let mut f = Self {
            path: path.to_owned(),
            writer,
            specs: specs.to_vec(),
            ids: Vec::new(),
            stats: vec![ChannelStats::default(); specs.len()],
            last_flush: Instant::now(),
            flush_interval: settings.flush_interval,
        };
        let mut schemas: BTreeMap<String, u16> = BTreeMap::new();
        for spec in specs {
            let (name, encoding, data, message_encoding) = spec.schema();
            let schema_id = match schemas.get(&name) {
                Some(id) => *id,
                None => {
                    let id = f.writer.add_schema(&name, &encoding, &data).map_err(|e| RecordError::write(path, e))?;
                    schemas.insert(name, id);
                    id
                }
            };
            let id = f
                .writer
                .add_channel(schema_id, &spec.topic, &message_encoding, &spec.metadata())
                .map_err(|e| RecordError::write(path, e))?;
            f.ids.push(id);
        }
        for (name, m) in metadata {
            f.writer
                .write_metadata(&mcap::records::Metadata { name: name.clone(), metadata: m.clone() })
                .map_err(|e| RecordError::write(path, e))?;
        }
        // The declarations on disk at once: a recorder killed before its first flush still
        // leaves a file that names its channels.
        f.flush()?;
        Ok(f)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn write(&mut self, m: &Encoded) -> Result<(), RecordError> {
        let id = *self.ids.get(m.channel.0).ok_or(RecordError::UnknownChannel { index: m.channel.0 })?;
        let header =
            mcap::records::MessageHeader { channel_id: id, sequence: m.sequence, log_time: m.log_time_ns, publish_time: m.publish_time_ns };
        self.writer.write_to_known_channel(&header, &m.data).map_err(|e| RecordError::write(&self.path, e))?;
        let s = &mut self.stats[m.channel.0];
        s.written += 1;
        s.bytes += m.data.len() as u64;
        if self.last_flush.elapsed() >= self.flush_interval {
            self.flush()?;
        }
        Ok(())
    }

    /// Closes the current chunk and flushes it to the file.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.last_flush = Instant::now();
        self.writer.flush().map_err(|e| RecordError::write(&self.path, e))
    }

    /// Writes the counts (`condex.recorder` metadata), the summary and the footer.
    pub fn finish(mut self, mut stats: Vec<ChannelStats>, extra: &BTreeMap<String, String>) -> Result<RecordStats, RecordError> {
        for (s, w) in stats.iter_mut().zip(&self.stats) {
            s.written = w.written;
            s.bytes = w.bytes;
        }
        let mut channels = BTreeMap::new();
        for (spec, s) in self.specs.iter().zip(&stats) {
            channels.insert(spec.topic.clone(), s.clone());
        }
        let mut metadata = extra.clone();
        metadata.insert("channels".into(), serde_json::to_string(&channels).expect("counts serialize"));
        metadata.insert("dropped".into(), stats.iter().map(ChannelStats::dropped).sum::<u64>().to_string());
        self.writer
            .write_metadata(&mcap::records::Metadata { name: "condex.recorder".into(), metadata })
            .map_err(|e| RecordError::write(&self.path, e))?;
        self.writer.finish().map_err(|e| RecordError::write(&self.path, e))?;
        let file =
            self.writer.into_inner().into_inner().map_err(|e| RecordError::Io { path: self.path.clone(), source: e.into_error() })?;
        file.sync_all().map_err(|source| RecordError::Io { path: self.path.clone(), source })?;
        let file_bytes = file.metadata().map(|m| m.len()).unwrap_or(0);
        Ok(RecordStats { path: self.path, channels, file_bytes })
    }
}

/// Tracks one topic's publishers' sequence numbers to count what the bus dropped.
#[derive(Debug, Default)]
pub struct GapCounter {
    last: BTreeMap<u128, u64>,
}

impl GapCounter {
    /// The number of messages missing before `seq` from `publisher` (0 for its first).
    pub fn observe(&mut self, publisher: u128, seq: u64) -> u64 {
        let gap = match self.last.get(&publisher) {
            Some(&prev) if seq > prev => seq - prev - 1,
            _ => 0,
        };
        self.last.insert(publisher, seq);
        gap
    }
}

/// A recording written on its own thread.
pub struct Recorder {
    path: PathBuf,
    tx: Option<SyncSender<Encoded>>,
    thread: Option<std::thread::JoinHandle<Result<McapFile, RecordError>>>,
    stats: Vec<ChannelStats>,
    topics: Vec<String>,
}

impl Recorder {
    /// Creates the file (errors here name it) and starts the writer thread.
    pub fn start(
        path: &Path,
        specs: &[ChannelSpec],
        settings: &WriteSettings,
        metadata: &[(String, BTreeMap<String, String>)],
    ) -> Result<Self, RecordError> {
        let file = McapFile::create(path, specs, settings, metadata)?;
        let (tx, rx) = sync_channel(settings.queue_messages.max(1));
        let thread = std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || writer_loop(file, rx))
            .map_err(|source| RecordError::Io { path: path.to_owned(), source })?;
        Ok(Self {
            path: path.to_owned(),
            tx: Some(tx),
            thread: Some(thread),
            stats: vec![ChannelStats::default(); specs.len()],
            topics: specs.iter().map(|s| s.topic.clone()).collect(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Queues a message. `Ok(false)`: the queue was full and it was dropped (counted). An
    /// error: the writer failed (e.g. the disk is full); the recording is over.
    pub fn submit(&mut self, m: Encoded) -> Result<bool, RecordError> {
        let channel = m.channel.0;
        if channel >= self.stats.len() {
            return Err(RecordError::UnknownChannel { index: channel });
        }
        let Some(tx) = &self.tx else { return Err(self.writer_error()) };
        match tx.try_send(m) {
            Ok(()) => Ok(true),
            Err(TrySendError::Full(_)) => {
                let s = &mut self.stats[channel];
                s.dropped_backlog += 1;
                if s.dropped_backlog.is_power_of_two() {
                    tracing::error!(topic = %self.topics[channel], dropped = s.dropped_backlog, file = %self.path.display(), "the recorder's writer is behind (slow disk?): messages dropped");
                }
                Ok(false)
            }
            Err(TrySendError::Disconnected(_)) => {
                self.tx = None;
                Err(self.writer_error())
            }
        }
    }

    /// Counts `n` messages of `channel` that never reached the recorder.
    pub fn count_bus_drops(&mut self, channel: ChannelKey, n: u64) {
        if let (true, Some(s)) = (n > 0, self.stats.get_mut(channel.0)) {
            s.dropped_bus += n;
            tracing::warn!(topic = %self.topics[channel.0], missing = n, total = s.dropped_bus, "sequence gap: the recorder missed messages on the bus");
        }
    }

    /// Counts a message of `channel` that arrived but cannot be recorded in it.
    pub fn count_refused(&mut self, channel: ChannelKey) {
        if let Some(s) = self.stats.get_mut(channel.0) {
            s.refused += 1;
        }
    }

    fn writer_error(&mut self) -> RecordError {
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(Err(e))) => e,
            Some(Ok(Ok(_))) | None => RecordError::Stopped { path: self.path.clone() },
            Some(Err(_)) => RecordError::Stopped { path: self.path.clone() },
        }
    }

    /// Drains the queue and finalizes the file (summary, footer, counts).
    pub fn finish(mut self, extra: &BTreeMap<String, String>) -> Result<RecordStats, RecordError> {
        drop(self.tx.take());
        let file = match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r?,
            _ => return Err(RecordError::Stopped { path: self.path.clone() }),
        };
        file.finish(std::mem::take(&mut self.stats), extra)
    }
}

fn writer_loop(mut file: McapFile, rx: Receiver<Encoded>) -> Result<McapFile, RecordError> {
    loop {
        match rx.recv_timeout(file.flush_interval) {
            Ok(m) => file.write(&m)?,
            Err(RecvTimeoutError::Timeout) => file.flush()?,
            Err(RecvTimeoutError::Disconnected) => return Ok(file),
        }
    }
}
