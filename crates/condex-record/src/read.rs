//! Reading: one walk over a recording's records, in file order (for a recording the condex
//! recorder wrote, that is receive order), that names the byte offset of whatever it cannot
//! read. [`info`], [`recover`] and replay are built on [`walk`].

use crate::RecordError;
use crate::encode::{META_LAYOUT, META_TYPE};
use mcap::records::{MessageHeader, Record};
use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

/// A channel as the file declares it.
#[derive(Clone, Debug, PartialEq)]
pub struct ChannelInfo {
    pub id: u16,
    pub topic: String,
    pub schema_id: u16,
    pub schema_name: String,
    pub schema_encoding: String,
    pub message_encoding: String,
    pub metadata: BTreeMap<String, String>,
}

impl ChannelInfo {
    /// The condex message type of the channel, after checking its layout version against
    /// this build's (`None` for a channel of another kind, e.g. a Foxglove view).
    pub fn condex_type(&self, path: &Path) -> Result<Option<&str>, RecordError> {
        let Some(t) = self.metadata.get(META_TYPE) else { return Ok(None) };
        let expected = condex_msgs::wire::LAYOUT_VERSION;
        match self.metadata.get(META_LAYOUT).map(|v| v.parse::<u32>()) {
            Some(Ok(v)) if v == expected => Ok(Some(t.as_str())),
            got => Err(RecordError::Layout {
                path: path.to_owned(),
                topic: self.topic.clone(),
                got: match got {
                    Some(Ok(v)) => v.to_string(),
                    Some(Err(_)) => format!("{:?}", self.metadata[META_LAYOUT]),
                    None => "none".into(),
                },
                expected,
            }),
        }
    }
}

/// What [`walk`] hands its visitor.
pub enum Event<'a> {
    Header {
        profile: &'a str,
        library: &'a str,
    },
    Schema {
        id: u16,
        name: &'a str,
        encoding: &'a str,
        data: &'a [u8],
    },
    Channel(&'a ChannelInfo),
    Message {
        channel: &'a ChannelInfo,
        header: &'a MessageHeader,
        data: &'a [u8],
    },
    Metadata {
        name: &'a str,
        metadata: &'a BTreeMap<String, String>,
    },
    /// A chunk that failed its check (its CRC, its decompression or its records' bounds): none
    /// of its records was handed out, and the walk goes on with the next record.
    DamagedChunk(&'a Damage),
}

/// The schema and channel declarations of a complete file's summary section (empty where the
/// file has none, or it does not read): what stands in for declarations in a damaged chunk.
#[derive(Default)]
struct Summary {
    schemas: BTreeMap<u16, (mcap::records::SchemaHeader, Vec<u8>)>,
    channels: BTreeMap<u16, mcap::records::Channel>,
}

impl Summary {
    fn of(buf: &[u8]) -> Self {
        let mut summary = Self::default();
        // The footer: opcode 0x02, length 20 (summary start, summary offset start, CRC),
        // then the end magic.
        let footer_len = 9 + 20;
        let Some(footer) = buf.len().checked_sub(mcap::MAGIC.len() + footer_len) else { return summary };
        if buf[footer] != 0x02 || buf[footer + 1..footer + 9] != 20u64.to_le_bytes() {
            return summary;
        }
        let start = u64::from_le_bytes(buf[footer + 9..footer + 17].try_into().expect("8 bytes"));
        if start == 0 || start >= footer as u64 {
            return summary;
        }
        let mut at = start as usize;
        while at + 9 <= footer {
            let op = buf[at];
            let len = u64::from_le_bytes(buf[at + 1..at + 9].try_into().expect("8 bytes"));
            if len > (footer - at - 9) as u64 {
                break;
            }
            match parse_record(op, &buf[at + 9..at + 9 + len as usize]) {
                Ok(Record::Schema { header, data }) => {
                    summary.schemas.insert(header.id, (header, data.into_owned()));
                }
                Ok(Record::Channel(c)) => {
                    summary.channels.insert(c.id, c);
                }
                Ok(_) => {}
                Err(_) => break,
            }
            at += 9 + len as usize;
        }
        summary
    }
}

/// A channel record with its schema's name and encoding.
fn channel_info(c: &mcap::records::Channel, schemas: &BTreeMap<u16, (String, String)>) -> Result<ChannelInfo, String> {
    let (schema_name, schema_encoding) = if c.schema_id == 0 {
        (String::new(), String::new())
    } else {
        schemas
            .get(&c.schema_id)
            .cloned()
            .ok_or_else(|| format!("channel {:?} names schema {}, which the file has not declared", c.topic, c.schema_id))?
    };
    Ok(ChannelInfo {
        id: c.id,
        topic: c.topic.clone(),
        schema_id: c.schema_id,
        schema_name,
        schema_encoding,
        message_encoding: c.message_encoding.clone(),
        metadata: c.metadata.clone(),
    })
}

/// The largest uncompressed chunk a reader accepts (the recorder writes 4 MiB ones): a
/// damaged chunk header must not make it allocate gigabytes.
pub const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// The records of one chunk, decompressed and checked against its CRC before any is parsed,
/// each record's length checked against the chunk's end: a damaged chunk is an error, never
/// an allocation from a corrupt length.
fn chunk_records<'c>(header: &mcap::records::ChunkHeader, compressed: &[u8], scratch: &'c mut Vec<u8>) -> Result<Vec<Record<'c>>, String> {
    if header.uncompressed_size > MAX_CHUNK_BYTES {
        return Err(format!(
            "its header says {} bytes uncompressed, more than the {MAX_CHUNK_BYTES} a chunk may hold",
            header.uncompressed_size
        ));
    }
    let size = header.uncompressed_size as usize;
    match header.compression.as_str() {
        "" => {
            scratch.clear();
            scratch.extend_from_slice(compressed);
        }
        "zstd" => {
            // Into the reused buffer, at most `size` bytes: its spare capacity bounds the output.
            scratch.clear();
            scratch.reserve(size);
            zstd::bulk::Decompressor::new()
                .and_then(|mut d| d.decompress_to_buffer(compressed, scratch))
                .map_err(|e| format!("zstd: {e}"))?;
        }
        other => return Err(format!("compression {other:?} is not one this reader decodes (zstd or none)")),
    }
    if scratch.len() != size {
        return Err(format!("it decompresses to {} bytes, its header says {size}", scratch.len()));
    }
    if header.uncompressed_crc != 0 {
        let crc = crc32fast::hash(scratch);
        if crc != header.uncompressed_crc {
            return Err(format!("CRC {crc:#010x} of its data, {:#010x} in its header", header.uncompressed_crc));
        }
    }
    let data: &'c [u8] = scratch;
    let mut records = Vec::new();
    let mut at = 0usize;
    while at < data.len() {
        if data.len() - at < 9 {
            return Err(format!("a record header at byte {at} of the chunk is cut off"));
        }
        let op = data[at];
        let len = u64::from_le_bytes(data[at + 1..at + 9].try_into().expect("8 bytes"));
        let start = at + 9;
        if len > (data.len() - start) as u64 {
            return Err(format!("a record of {len} bytes at byte {at} runs past the chunk's end"));
        }
        let body = &data[start..start + len as usize];
        records.push(parse_record(op, body).map_err(|e| format!("record (opcode {op:#04x}) at byte {at} does not parse: {e}"))?);
        at = start + len as usize;
    }
    Ok(records)
}

/// How a walk ended.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum End {
    /// The footer and end magic were there.
    Complete,
    /// The visitor stopped it.
    Stopped,
}

/// Where a walk could not go on: everything before `offset` was handed to the visitor.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Damage {
    pub offset: u64,
    pub what: String,
}

/// Maps `path` and hands every schema, channel, message and metadata record to `visit`, in
/// file order. A damaged chunk is handed over as [`Event::DamagedChunk`] (by its offset) and
/// skipped. `Ok(Err(damage))`: the file is truncated or corrupt at `damage.offset` outside a
/// chunk (where no record after it can be found); the visitor has seen everything before it.
pub fn walk(path: &Path, mut visit: impl FnMut(Event<'_>) -> ControlFlow<()>) -> Result<Result<End, Damage>, RecordError> {
    // A FIFO would hang the open, a device never end.
    condex_files::regular_file_len(path).map_err(|source| RecordError::Io { path: path.to_owned(), source })?;
    let file = std::fs::File::open(path).map_err(|source| RecordError::Io { path: path.to_owned(), source })?;
    // SAFETY: the map is read-only and lives for this call; a recording being appended to
    // while we read only grows (we read up to the length at map time).
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|source| RecordError::Io { path: path.to_owned(), source })?;
    let buf: &[u8] = &map;
    if buf.len() < mcap::MAGIC.len() || &buf[..mcap::MAGIC.len()] != mcap::MAGIC {
        return Err(RecordError::NotMcap { path: path.to_owned(), bytes: buf.len() as u64 });
    }
    let mut channels: BTreeMap<u16, ChannelInfo> = BTreeMap::new();
    let mut schemas: BTreeMap<u16, (String, String)> = BTreeMap::new();
    let mut offset = mcap::MAGIC.len();
    let damage = |offset: usize, what: String| Ok(Err(Damage { offset: offset as u64, what }));
    // One chunk's decompressed bytes, reused.
    let mut scratch: Vec<u8> = Vec::new();
    let summary = Summary::of(buf);
    loop {
        if offset == buf.len() {
            return damage(offset, "the file ends without a footer (the recorder did not finish it)".into());
        }
        if buf.len() - offset < 9 {
            return damage(offset, format!("a record header is cut off ({} of 9 bytes)", buf.len() - offset));
        }
        let op = buf[offset];
        let len = u64::from_le_bytes(buf[offset + 1..offset + 9].try_into().expect("8 bytes"));
        let body_start = offset + 9;
        if len > (buf.len() - body_start) as u64 {
            return damage(offset, format!("a record of {len} bytes runs past the end of the file ({} bytes)", buf.len()));
        }
        let body = &buf[body_start..body_start + len as usize];
        if op == 0 {
            // Opcode 0 is reserved: zeros where records should be (a torn write, a power loss).
            return damage(offset, "zeros where a record should start (opcode 0x00 is reserved)".into());
        }
        let record = match parse_record(op, body) {
            Ok(r) => r,
            // A chunk whose own header is damaged (its length still fits the file): skipped
            // like one whose data is.
            Err(e) if op == mcap::records::op::CHUNK => {
                let d = Damage { offset: offset as u64, what: format!("a damaged chunk (its header does not parse: {e})") };
                if visit(Event::DamagedChunk(&d)).is_break() {
                    return Ok(Ok(End::Stopped));
                }
                offset = body_start + len as usize;
                continue;
            }
            Err(e) => return damage(offset, format!("record (opcode {op:#04x}) does not parse: {e}")),
        };
        let mut flow = ControlFlow::Continue(());
        let mut handle = |record: Record<'_>, flow: &mut ControlFlow<()>| -> Result<(), String> {
            match record {
                Record::Header(h) => *flow = visit(Event::Header { profile: &h.profile, library: &h.library }),
                Record::Schema { header, data } => {
                    schemas.insert(header.id, (header.name.clone(), header.encoding.clone()));
                    *flow = visit(Event::Schema { id: header.id, name: &header.name, encoding: &header.encoding, data: &data });
                }
                Record::Channel(c) => {
                    let info = channel_info(&c, &schemas)?;
                    if let std::collections::btree_map::Entry::Vacant(slot) = channels.entry(info.id) {
                        *flow = visit(Event::Channel(&info));
                        slot.insert(info);
                    }
                }
                Record::Message { header, data } => {
                    if !channels.contains_key(&header.channel_id)
                        && let Some(c) = summary.channels.get(&header.channel_id)
                    {
                        // Declared in a damaged chunk: the summary's copy of the declaration
                        // (and of its schema) stands in.
                        if c.schema_id != 0
                            && !schemas.contains_key(&c.schema_id)
                            && let Some((h, data)) = summary.schemas.get(&c.schema_id)
                        {
                            schemas.insert(h.id, (h.name.clone(), h.encoding.clone()));
                            *flow = visit(Event::Schema { id: h.id, name: &h.name, encoding: &h.encoding, data });
                            if flow.is_break() {
                                return Ok(());
                            }
                        }
                        let info = channel_info(c, &schemas)?;
                        *flow = visit(Event::Channel(&info));
                        channels.insert(info.id, info);
                        if flow.is_break() {
                            return Ok(());
                        }
                    }
                    let channel = channels
                        .get(&header.channel_id)
                        .ok_or_else(|| format!("a message on channel {}, which the file has not declared", header.channel_id))?;
                    *flow = visit(Event::Message { channel, header: &header, data: &data });
                }
                Record::Metadata(m) => *flow = visit(Event::Metadata { name: &m.name, metadata: &m.metadata }),
                _ => {}
            }
            Ok(())
        };
        match record {
            Record::Chunk { header, data } => {
                // Nothing of a chunk reaches the visitor before the whole chunk proved intact.
                match chunk_records(&header, &data, &mut scratch) {
                    Ok(inner) => {
                        for inner in inner {
                            if let Err(what) = handle(inner, &mut flow) {
                                return damage(offset, what);
                            }
                            if flow.is_break() {
                                return Ok(Ok(End::Stopped));
                            }
                        }
                    }
                    Err(what) => {
                        let d = Damage { offset: offset as u64, what: format!("a damaged chunk ({what})") };
                        flow = visit(Event::DamagedChunk(&d));
                    }
                }
            }
            Record::Footer(_) => {
                let end = body_start + len as usize;
                return if buf.len() - end == mcap::MAGIC.len() && &buf[end..] == mcap::MAGIC {
                    Ok(Ok(End::Complete))
                } else {
                    damage(end, "the footer is not followed by the end magic".into())
                };
            }
            other => {
                if let Err(what) = handle(other, &mut flow) {
                    return damage(offset, what);
                }
            }
        }
        if flow.is_break() {
            return Ok(Ok(End::Stopped));
        }
        offset = body_start + len as usize;
    }
}

/// One channel's line of [`Info`].
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct TopicInfo {
    pub topic: String,
    pub schema: String,
    pub messages: u64,
    pub bytes: u64,
}

/// `condex record info`: what a recording holds.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Info {
    pub path: PathBuf,
    pub file_bytes: u64,
    pub profile: String,
    pub library: String,
    pub topics: Vec<TopicInfo>,
    pub messages: u64,
    /// Log times (CLOCK_REALTIME ns) of the first and last message.
    pub start_ns: u64,
    pub end_ns: u64,
    /// The recorder's own counts (`condex.recorder` metadata), if it wrote them.
    pub recorder: Option<BTreeMap<String, String>>,
}

impl Info {
    pub fn duration_s(&self) -> f64 {
        self.end_ns.saturating_sub(self.start_ns) as f64 * 1e-9
    }

    /// Messages the recorder counted as dropped (from its metadata).
    pub fn dropped(&self) -> Option<u64> {
        self.recorder.as_ref()?.get("dropped")?.parse().ok()
    }
}

/// Reads the whole file. A truncated or corrupt file, or one with a damaged chunk, is an error
/// naming the offset.
pub fn info(path: &Path) -> Result<Info, RecordError> {
    let file_bytes = std::fs::metadata(path).map_err(|source| RecordError::Io { path: path.to_owned(), source })?.len();
    let mut info = Info {
        path: path.to_owned(),
        file_bytes,
        profile: String::new(),
        library: String::new(),
        topics: Vec::new(),
        messages: 0,
        start_ns: u64::MAX,
        end_ns: 0,
        recorder: None,
    };
    let mut index: BTreeMap<u16, usize> = BTreeMap::new();
    let mut damaged: Vec<Damage> = Vec::new();
    let end = walk(path, |e| {
        match e {
            Event::Header { profile, library } => {
                info.profile = profile.to_string();
                info.library = library.to_string();
            }
            Event::Channel(c) => {
                index.insert(c.id, info.topics.len());
                info.topics.push(TopicInfo { topic: c.topic.clone(), schema: c.schema_name.clone(), messages: 0, bytes: 0 });
            }
            Event::Message { channel, header, data } => {
                let t = &mut info.topics[index[&channel.id]];
                t.messages += 1;
                t.bytes += data.len() as u64;
                info.messages += 1;
                info.start_ns = info.start_ns.min(header.log_time);
                info.end_ns = info.end_ns.max(header.log_time);
            }
            Event::Metadata { name: "condex.recorder", metadata } => info.recorder = Some(metadata.clone()),
            Event::DamagedChunk(d) => damaged.push(d.clone()),
            _ => {}
        }
        ControlFlow::Continue(())
    })?;
    if let Err(d) = end {
        return Err(RecordError::Damaged { path: path.to_owned(), offset: d.offset, what: d.what, readable: info.messages });
    }
    if let Some(first) = damaged.first() {
        return Err(RecordError::DamagedChunks {
            path: path.to_owned(),
            count: damaged.len(),
            offset: first.offset,
            what: first.what.clone(),
            readable: info.messages,
        });
    }
    if info.messages == 0 {
        info.start_ns = 0;
    }
    Ok(info)
}

/// What [`recover`] saved.
#[derive(Clone, Debug, PartialEq)]
pub struct Recovered {
    pub out: PathBuf,
    pub messages: u64,
    /// Where the input stopped being readable, and why (`None`: the input was complete).
    pub damage: Option<Damage>,
    /// The damaged chunks skipped on the way (their messages are lost; the rest is saved).
    pub skipped: Vec<Damage>,
}

/// Copies every readable message of `input` into a complete new file `out`: everything but
/// the damaged chunks (skipped, each named by its offset), up to where the file stops being
/// readable (after a kill -9, the last complete chunk).
pub fn recover(input: &Path, out: &Path) -> Result<Recovered, RecordError> {
    if input.canonicalize().ok().is_some_and(|i| out.canonicalize().ok() == Some(i)) {
        return Err(RecordError::SamePath { path: out.to_owned() });
    }
    let file = std::fs::File::create(out).map_err(|source| RecordError::Io { path: out.to_owned(), source })?;
    let mut writer = mcap::WriteOptions::new()
        .profile(crate::encode::PROFILE)
        .compression(Some(mcap::Compression::Zstd))
        .compression_threads(0)
        .create(std::io::BufWriter::new(file))
        .map_err(|e| RecordError::write(out, e))?;
    let mut schema_ids: BTreeMap<u16, u16> = BTreeMap::new();
    let mut channel_ids: BTreeMap<u16, u16> = BTreeMap::new();
    let mut messages = 0u64;
    let mut skipped = Vec::new();
    let mut failure: Option<RecordError> = None;
    let end = walk(input, |e| {
        let r = (|| -> Result<(), mcap::McapError> {
            match e {
                Event::Schema { id, name, encoding, data } => {
                    schema_ids.insert(id, writer.add_schema(name, encoding, data)?);
                }
                Event::Channel(c) => {
                    let schema = if c.schema_id == 0 { 0 } else { schema_ids[&c.schema_id] };
                    channel_ids.insert(c.id, writer.add_channel(schema, &c.topic, &c.message_encoding, &c.metadata)?);
                }
                Event::Message { channel, header, data } => {
                    let h = MessageHeader { channel_id: channel_ids[&channel.id], ..*header };
                    writer.write_to_known_channel(&h, data)?;
                    messages += 1;
                }
                Event::Metadata { name, metadata } => {
                    writer.write_metadata(&mcap::records::Metadata { name: name.to_string(), metadata: metadata.clone() })?;
                }
                Event::DamagedChunk(d) => skipped.push(d.clone()),
                Event::Header { .. } => {}
            }
            Ok(())
        })();
        match r {
            Ok(()) => ControlFlow::Continue(()),
            Err(e) => {
                failure = Some(RecordError::write(out, e));
                ControlFlow::Break(())
            }
        }
    })?;
    if let Some(e) = failure {
        return Err(e);
    }
    writer.finish().map_err(|e| RecordError::write(out, e))?;
    drop(writer);
    Ok(Recovered { out: out.to_owned(), messages, damage: end.err(), skipped })
}

/// `mcap::parse_record`, with the attachment records it would panic on refused first: mcap
/// 0.26 slices an attachment's body up to 4 bytes before its end without checking that its
/// header and length fit (found by `fuzz/run.sh mcap`).
fn parse_record(op: u8, body: &[u8]) -> Result<mcap::records::Record<'_>, ParseError> {
    if op == mcap::records::op::ATTACHMENT && !attachment_fits(body) {
        return Err(ParseError::ShortAttachment(body.len()));
    }
    mcap::parse_record(op, body).map_err(ParseError::Mcap)
}

#[derive(Debug, thiserror::Error)]
enum ParseError {
    #[error(transparent)]
    Mcap(mcap::McapError),
    #[error("an attachment record of {0} bytes cannot hold its header, data length and CRC")]
    ShortAttachment(usize),
}

/// Whether an attachment's header (two u64 times, two length-prefixed strings), its data
/// length and its CRC fit in `body`.
fn attachment_fits(body: &[u8]) -> bool {
    let mut pos = 16usize;
    for _ in 0..2 {
        let Some(len) = body.get(pos..pos + 4).map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")) as usize) else { return false };
        pos = match pos.checked_add(4 + len) {
            Some(p) => p,
            None => return false,
        };
    }
    pos.checked_add(8 + 4).is_some_and(|end| end <= body.len())
}
