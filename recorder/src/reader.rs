//! Reading trial logs: one linear pass over the file's records that keeps
//! going as long as anything is readable, so a truncated or damaged file
//! gives what it holds and a list of problems, never a panic.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;

use mcap::read::LinearReader;
use mcap::records::Record as McapRecord;
use serde::Serialize;

use handful_core::msg::AnyMessage;
use handful_core::topic::{RobotName, Topic};

use crate::format::{
    Gap, SessionInfo, TrialRecord, GAP_METADATA, PICK_METADATA, SESSION_METADATA, TRIAL_METADATA,
};

/// One decoded message with the robot whose channel it came on.
#[derive(Clone, Debug, PartialEq)]
pub struct Record {
    pub robot: RobotName,
    pub msg: AnyMessage,
}

#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{path}: {error}")]
    Open { path: String, error: std::io::Error },
    #[error("{0}: empty file")]
    Empty(String),
    #[error("{0}: not an MCAP file (no MCAP magic at the start)")]
    NotMcap(String),
}

/// A channel as the file declares it, with what was read on it.
#[derive(Clone, Debug, Serialize)]
pub struct ChannelInfo {
    pub id: u16,
    pub topic: String,
    pub schema: String,
    pub messages: u64,
    pub first_ns: Option<u64>,
    pub last_ns: Option<u64>,
}

/// Everything a pass over one file found.
#[derive(Clone, Debug, Default, Serialize)]
pub struct LogScan {
    pub session: Option<SessionInfo>,
    /// The last `handful.trial` record of each robot and trial.
    pub trials: BTreeMap<(String, u64), TrialRecord>,
    pub channels: BTreeMap<u16, ChannelInfo>,
    /// Runs of messages the recorder marked as not received.
    pub gaps: Vec<Gap>,
    /// The `handful.pick` records, in file order (one per round of a pick
    /// protocol; docs/format.md).
    pub picks: Vec<BTreeMap<String, String>>,
    pub messages: u64,
    /// The file ended with its footer and magic.
    pub complete: bool,
    pub problems: Vec<String>,
}

struct Channel {
    /// None for a channel whose topic is not one of handful's.
    topic: Option<(RobotName, Topic)>,
    /// A robot's Foxglove channel: its robot and whether it is the scene
    /// (else the transforms).
    foxglove: Option<(RobotName, bool)>,
    /// The suffix of a channel after its topic (a re-estimation's model
    /// version), when the scan takes such channels.
    suffix: Option<String>,
}

/// Streams `path` and scans it.
pub fn scan_file(path: &Path, on_record: &mut dyn FnMut(Record)) -> Result<LogScan, ReadError> {
    scan_file_topics(path, &|_| true, on_record)
}

/// Like [`scan_file`], decoding only the messages of the topics `want`
/// accepts (the others are still counted).
pub fn scan_file_topics(
    path: &Path,
    want: &dyn Fn(Topic) -> bool,
    on_record: &mut dyn FnMut(Record),
) -> Result<LogScan, ReadError> {
    scan_file_raw(path, &mut decoding(want, on_record))
}

/// Streams `path` through [`scan_raw_from`], in constant memory.
pub fn scan_file_raw(
    path: &Path,
    on_raw: &mut dyn FnMut(RawMessage) -> bool,
) -> Result<LogScan, ReadError> {
    scan_records(
        open(path)?,
        &path.display().to_string(),
        on_raw,
        true,
        false,
    )
}

/// Like [`scan_file_raw`], also giving the messages of channels with a
/// suffix after their topic (a re-estimation's `estimate/count/<model
/// version>`), the suffix in [`RawMessage::suffix`].
pub fn scan_file_raw_suffixed(
    path: &Path,
    on_raw: &mut dyn FnMut(RawMessage) -> bool,
) -> Result<LogScan, ReadError> {
    scan_records(open(path)?, &path.display().to_string(), on_raw, true, true)
}

/// One message of a robot's Foxglove channel, as stored.
#[derive(Clone, Copy, Debug)]
pub struct FoxgloveRaw<'a> {
    pub robot: &'a RobotName,
    /// The scene channel (else the transforms).
    pub scene: bool,
    pub log_time: u64,
    pub data: &'a [u8],
}

/// A message of [`scan_file_raw_with_foxglove`]: one of handful's
/// topics, or of a robot's Foxglove channel.
pub enum AnyRaw<'a> {
    Ours(RawMessage<'a>),
    Foxglove(FoxgloveRaw<'a>),
}

/// Like [`scan_file_raw`], also handing over the messages of the
/// robots' Foxglove channels ([`crate::foxglove`]) as stored, in file
/// order with the others. `on` says of handful's messages whether it
/// could use them, as `scan_file_raw`'s `on_raw` does.
pub fn scan_file_raw_with_foxglove(
    path: &Path,
    on: &mut dyn FnMut(AnyRaw) -> bool,
) -> Result<LogScan, ReadError> {
    // One handler for both kinds, called for one message at a time.
    let on = std::cell::RefCell::new(on);
    let mut ours = |m: RawMessage| (*on.borrow_mut())(AnyRaw::Ours(m));
    let mut foxglove = |f: FoxgloveRaw| {
        (*on.borrow_mut())(AnyRaw::Foxglove(f));
    };
    scan_records_with(
        open(path)?,
        &path.display().to_string(),
        &mut ours,
        Some(&mut foxglove),
        true,
        false,
    )
}

fn open(path: &Path) -> Result<BufReader<File>, ReadError> {
    File::open(path)
        .map(BufReader::new)
        .map_err(|error| ReadError::Open {
            path: path.display().to_string(),
            error,
        })
}

/// Checks that `path` opens and starts like an MCAP file, before anything
/// is made from it.
pub fn check_file(path: &Path) -> Result<(), ReadError> {
    let name = path.display().to_string();
    let mut file = File::open(path).map_err(|error| ReadError::Open {
        path: name.clone(),
        error,
    })?;
    let mut magic = [0u8; 8];
    let n = read_up_to(&mut file, &mut magic).map_err(|error| ReadError::Open {
        path: name.clone(),
        error,
    })?;
    match n {
        0 => Err(ReadError::Empty(name)),
        _ if n < magic.len() || magic[..] != mcap::MAGIC[..] => Err(ReadError::NotMcap(name)),
        _ => Ok(()),
    }
}

/// Scans an MCAP file's bytes, handing every decodable message to
/// `on_record` in file order.
pub fn scan(
    bytes: &[u8],
    name: &str,
    on_record: &mut dyn FnMut(Record),
) -> Result<LogScan, ReadError> {
    scan_topics(bytes, name, &|_| true, on_record)
}

/// Like [`scan`], decoding only the messages of the topics `want` accepts.
pub fn scan_topics(
    bytes: &[u8],
    name: &str,
    want: &dyn Fn(Topic) -> bool,
    on_record: &mut dyn FnMut(Record),
) -> Result<LogScan, ReadError> {
    scan_raw(bytes, name, &mut decoding(want, on_record))
}

/// A raw-message callback that decodes the wanted topics for `on_record`.
fn decoding<'a>(
    want: &'a dyn Fn(Topic) -> bool,
    on_record: &'a mut dyn FnMut(Record),
) -> impl FnMut(RawMessage) -> bool + 'a {
    move |m| {
        if !want(m.topic) {
            return true;
        }
        match m.decode() {
            Some(r) => {
                on_record(r);
                true
            }
            None => false,
        }
    }
}

/// A message as stored: its channel's robot and topic, and the JSON bytes.
pub struct RawMessage<'a> {
    pub robot: &'a RobotName,
    pub topic: Topic,
    /// The channel's suffix after the topic ([`scan_file_raw_suffixed`]).
    pub suffix: Option<&'a str>,
    pub log_time: u64,
    pub data: &'a [u8],
}

impl RawMessage<'_> {
    /// Decodes it against its topic's message type.
    pub fn decode(&self) -> Option<Record> {
        let msg = AnyMessage::from_json(self.topic, self.data).ok()?;
        Some(Record {
            robot: self.robot.clone(),
            msg,
        })
    }
}

/// The core pass: every message undecoded, in file order. `on_raw` says
/// whether it could use the message (false counts it as undecodable).
pub fn scan_raw(
    bytes: &[u8],
    name: &str,
    on_raw: &mut dyn FnMut(RawMessage) -> bool,
) -> Result<LogScan, ReadError> {
    scan_raw_from(bytes, name, on_raw)
}

/// Longest record the streaming reader accepts: a chunk is 128 KiB of
/// messages; anything near this is damage.
const MAX_RECORD: usize = 64 << 20;

fn read_up_to(input: &mut dyn Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match input.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// [`scan_raw`] over any reader, in constant memory: one record (at most
/// a chunk) at a time.
pub fn scan_raw_from(
    input: impl Read,
    name: &str,
    on_raw: &mut dyn FnMut(RawMessage) -> bool,
) -> Result<LogScan, ReadError> {
    scan_records(input, name, on_raw, true, false)
}

/// The session record of the trial log at `path`, read without opening
/// its chunks: the session is a metadata record outside them, so this
/// reads the file's bytes and decompresses none (a tool that must know
/// the session before it streams the messages, as re-estimation does).
/// The last one if there are several, as [`scan_file`] gives it.
pub fn read_session(path: &Path) -> Result<Option<SessionInfo>, ReadError> {
    Ok(read_summary(path)?.session)
}

/// What the trial log at `path` says outside its chunks: the session,
/// and for a file closed properly its summary's channels (with no
/// message counts), read as [`read_session`] reads.
pub fn read_summary(path: &Path) -> Result<LogScan, ReadError> {
    let name = path.display().to_string();
    scan_records(open(path)?, &name, &mut |_| true, false, false)
}

/// The scan behind [`scan_raw_from`]; `open_chunks` false skips the
/// chunks (and so every message) unread.
fn scan_records(
    input: impl Read,
    name: &str,
    on_raw: &mut dyn FnMut(RawMessage) -> bool,
    open_chunks: bool,
    suffixed: bool,
) -> Result<LogScan, ReadError> {
    scan_records_with(input, name, on_raw, None, open_chunks, suffixed)
}

fn scan_records_with(
    mut input: impl Read,
    name: &str,
    on_raw: &mut dyn FnMut(RawMessage) -> bool,
    mut on_foxglove: Option<&mut dyn FnMut(FoxgloveRaw)>,
    open_chunks: bool,
    suffixed: bool,
) -> Result<LogScan, ReadError> {
    // Channels with a suffix only for the scans that take them.
    let mut only_plain = |m: RawMessage| m.suffix.is_some() || on_raw(m);
    let on_raw: &mut dyn FnMut(RawMessage) -> bool =
        if suffixed { on_raw } else { &mut only_plain };
    let open_err = |error| ReadError::Open {
        path: name.to_string(),
        error,
    };
    let mut magic = [0u8; 8];
    let n = read_up_to(&mut input, &mut magic).map_err(open_err)?;
    if n == 0 {
        return Err(ReadError::Empty(name.into()));
    }
    if n < magic.len() || magic[..] != mcap::MAGIC[..] {
        return Err(ReadError::NotMcap(name.into()));
    }
    let mut out = LogScan::default();
    let mut schemas: BTreeMap<u16, String> = BTreeMap::new();
    let mut channels: BTreeMap<u16, Channel> = BTreeMap::new();
    let mut reader = mcap::sans_io::LinearReader::new_with_options(
        mcap::sans_io::LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_emit_chunks(true)
            .with_record_length_limit(MAX_RECORD),
    );
    let mut undecodable = 0u64;
    // One zstd context for every chunk (making one per chunk showed in
    // profiles of long files).
    let mut unzstd = zstd::bulk::Decompressor::new().map_err(open_err)?;
    while let Some(event) = reader.next_event() {
        let rec = match event {
            Ok(mcap::sans_io::LinearReadEvent::ReadRequest(need)) => {
                let buf = reader.insert(need);
                let got = read_up_to(&mut input, buf).map_err(open_err)?;
                reader.notify_read(got);
                continue;
            }
            Ok(mcap::sans_io::LinearReadEvent::Record { opcode, .. })
                if !open_chunks && opcode == mcap::records::op::CHUNK =>
            {
                continue;
            }
            Ok(mcap::sans_io::LinearReadEvent::Record { opcode, data }) => {
                mcap::read::parse_record(opcode, data).map(|r| r.into_owned())
            }
            Err(e) => Err(e),
        };
        let rec = match rec {
            Ok(r) => r,
            Err(e) => {
                out.problems.push(format!(
                    "stopped after {} messages: {e} (truncated or damaged; `handful recover` rewrites what is readable)",
                    out.messages
                ));
                break;
            }
        };
        match rec {
            McapRecord::Chunk { header, data } => {
                // A damaged header can claim any size, and the decoder
                // would try to allocate it: check it against the data.
                if let Err(why) = plausible_chunk(&header, data.len()) {
                    out.problems.push(format!("skipped a chunk: {why}"));
                    continue;
                }
                let content = match decompress(&header, &data, &mut unzstd) {
                    Ok(c) => c,
                    Err(why) => {
                        out.problems.push(format!("skipped a chunk: {why}"));
                        continue;
                    }
                };
                // Records inside are bounded by the chunk's own length.
                for r in LinearReader::sans_magic(&content) {
                    match r {
                        Ok(r) => handle(
                            r,
                            &mut schemas,
                            &mut channels,
                            &mut out,
                            &mut undecodable,
                            on_raw,
                            &mut on_foxglove,
                        ),
                        Err(e) => {
                            out.problems.push(format!("chunk cut short: {e}"));
                            break;
                        }
                    }
                }
            }
            McapRecord::Footer(_) => out.complete = true,
            r => handle(
                r,
                &mut schemas,
                &mut channels,
                &mut out,
                &mut undecodable,
                on_raw,
                &mut on_foxglove,
            ),
        }
    }
    if !out.complete && out.problems.is_empty() {
        out.problems
            .push("no footer: the file was not closed (truncated?)".into());
    }
    if undecodable > 0 {
        out.problems.push(format!(
            "{undecodable} messages did not decode against their schema"
        ));
    }
    Ok(out)
}

/// Largest chunk the reader will decompress.
const MAX_CHUNK: u64 = 1 << 30;

fn plausible_chunk(h: &mcap::records::ChunkHeader, stored: usize) -> Result<(), String> {
    let stored = stored as u64;
    let ok = match h.compression.as_str() {
        "" => h.uncompressed_size == stored,
        "zstd" | "lz4" => {
            h.uncompressed_size <= MAX_CHUNK.min(stored.saturating_mul(1024) + (1 << 20))
        }
        other => return Err(format!("unknown compression {other:?}")),
    };
    if ok {
        Ok(())
    } else {
        Err(format!(
            "header claims {} bytes uncompressed from {stored} stored ({})",
            h.uncompressed_size, h.compression
        ))
    }
}

/// A chunk's records, decompressed into at most its declared size.
fn decompress(
    h: &mcap::records::ChunkHeader,
    data: &[u8],
    unzstd: &mut zstd::bulk::Decompressor,
) -> Result<Vec<u8>, String> {
    use std::io::Read;
    let size = h.uncompressed_size as usize;
    let out = match h.compression.as_str() {
        "" => data.to_vec(),
        "zstd" => unzstd
            .decompress(data, size)
            .map_err(|e| format!("zstd: {e}"))?,
        "lz4" => {
            let mut out = Vec::with_capacity(size);
            lz4::Decoder::new(data)
                .and_then(|d| d.take(size as u64 + 1).read_to_end(&mut out))
                .map_err(|e| format!("lz4: {e}"))?;
            out
        }
        other => return Err(format!("unknown compression {other:?}")),
    };
    if out.len() != size {
        return Err(format!(
            "{} bytes decompressed, header says {size}",
            out.len()
        ));
    }
    Ok(out)
}

#[allow(clippy::too_many_arguments)]
fn handle(
    rec: McapRecord<'_>,
    schemas: &mut BTreeMap<u16, String>,
    channels: &mut BTreeMap<u16, Channel>,
    out: &mut LogScan,
    undecodable: &mut u64,
    on_raw: &mut dyn FnMut(RawMessage) -> bool,
    on_foxglove: &mut Option<&mut dyn FnMut(FoxgloveRaw)>,
) {
    match rec {
        McapRecord::Schema { header, .. } => {
            schemas.entry(header.id).or_insert(header.name);
        }
        McapRecord::Channel(c) => {
            // The summary section repeats every channel: keep the first.
            if out.channels.contains_key(&c.id) {
                return;
            }
            let schema = schemas.get(&c.schema_id).cloned().unwrap_or_default();
            let foxglove = crate::foxglove::parse_channel(&c.topic, &schema);
            out.channels.insert(
                c.id,
                ChannelInfo {
                    id: c.id,
                    topic: c.topic.clone(),
                    schema,
                    messages: 0,
                    first_ns: None,
                    last_ns: None,
                },
            );
            channels.insert(
                c.id,
                match Topic::parse_key_with_suffix(&c.topic) {
                    Some((robot, topic, suffix)) => Channel {
                        topic: Some((robot, topic)),
                        foxglove: None,
                        suffix,
                    },
                    None => Channel {
                        topic: None,
                        foxglove,
                        suffix: None,
                    },
                },
            );
        }
        McapRecord::Message { header, data } => {
            out.messages += 1;
            if let Some(info) = out.channels.get_mut(&header.channel_id) {
                info.messages += 1;
                info.first_ns = Some(
                    info.first_ns
                        .map_or(header.log_time, |t| t.min(header.log_time)),
                );
                info.last_ns = Some(
                    info.last_ns
                        .map_or(header.log_time, |t| t.max(header.log_time)),
                );
            }
            let Some(channel) = channels.get(&header.channel_id) else {
                return;
            };
            let (Some((robot, topic)), suffix) = (&channel.topic, &channel.suffix) else {
                if let (Some((robot, scene)), Some(f)) = (&channel.foxglove, on_foxglove) {
                    f(FoxgloveRaw {
                        robot,
                        scene: *scene,
                        log_time: header.log_time,
                        data: &data,
                    });
                }
                return;
            };
            let raw = RawMessage {
                robot,
                topic: *topic,
                suffix: suffix.as_deref(),
                log_time: header.log_time,
                data: &data,
            };
            if !on_raw(raw) {
                *undecodable += 1;
            }
        }
        McapRecord::Metadata(m) => match m.name.as_str() {
            SESSION_METADATA => match SessionInfo::from_metadata(&m.metadata) {
                Ok(s) => out.session = Some(s),
                Err(e) => out.problems.push(e.to_string()),
            },
            TRIAL_METADATA => match TrialRecord::from_metadata(&m.metadata) {
                Ok(t) => {
                    out.trials.insert((t.robot.to_string(), t.trial_id), t);
                }
                Err(e) => out.problems.push(e.to_string()),
            },
            GAP_METADATA => match Gap::from_metadata(&m.metadata) {
                Ok(g) => out.gaps.push(g),
                Err(e) => out.problems.push(e.to_string()),
            },
            PICK_METADATA => out.picks.push(m.metadata.clone()),
            _ => {}
        },
        _ => {}
    }
}
