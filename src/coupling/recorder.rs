//! MCAP recording of every exchange with a circulation, and reading it back.
//!
//! [`Recorder`] wraps any [`Circulation`] (in process, FMU, remote) and is one itself: each
//! call becomes a request on `/cusp/to_circulation` and a reply on `/cusp/from_circulation`
//! (JSON with a JSON Schema, so Foxglove plots `pressures.<port>` as is), with log time =
//! simulated time. The layout is specified in docs/protocol.md §6.
//!
//! Crash safety: chunks are compressed (lz4 by default) and closed + flushed to the file every
//! `flush_every` exchanges (default 1). Measured (BENCHMARKS.md, co-simulation): a one-exchange chunk
//! costs ≈ 20 µs with lz4 but ≈ 170 µs with zstd (a fresh zstd context per chunk), so zstd
//! pays off only with `flush_every` ≫ 1 (64: ≈ 4 µs per step, 5× smaller files). A process that dies mid-run leaves a file without
//! summary or footer; [`read_recording`] reads such a file linearly up to the last complete
//! record and says that it stopped early.

use crate::error::{Error, Result};
use lpn::protocol::{self, ErrorReply, PortValues, ProtocolError, Reply, Request, PROTOCOL_VERSION, REPLY_SCHEMA, REQUEST_SCHEMA};
use lpn::{Circulation, LpnError, PortInfo, Snapshot};
use mcap::records::MessageHeader;
use std::borrow::Cow;
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// Topic of requests (solver → circulation).
pub const TOPIC_REQUEST: &str = "/cusp/to_circulation";
/// Topic of replies (circulation → solver).
pub const TOPIC_REPLY: &str = "/cusp/from_circulation";
/// Name of the metadata record describing the run.
pub const METADATA_NAME: &str = "cusp";

/// How a recording is written.
#[derive(Debug, Clone)]
pub struct RecorderOptions {
    /// Close the chunk and flush the file every this many exchanges (≥ 1). 1 = a crash loses
    /// nothing that was exchanged; larger values compress better and cost less per step.
    pub flush_every: u32,
    /// Chunk compression (lz4 by default: cheap for small chunks; zstd for large `flush_every`).
    pub compression: Option<mcap::Compression>,
    /// Extra key/values for the `cusp` metadata record (e.g. `scheme`, `scene`).
    pub metadata: BTreeMap<String, String>,
    /// Files to store in the recording: `(name, media type, bytes)`, e.g. the model and scene.
    pub attachments: Vec<(String, String, Vec<u8>)>,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions { flush_every: 1, compression: Some(mcap::Compression::Lz4), metadata: BTreeMap::new(), attachments: Vec::new() }
    }
}

impl RecorderOptions {
    /// Attach a file from disk under `<prefix>/<file name>` (prefix `model` or `scene`).
    pub fn attach_file(mut self, prefix: &str, path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        let name = path.file_name().map_or_else(|| "file".to_string(), |n| n.to_string_lossy().into_owned());
        let media = match path.extension().and_then(|e| e.to_str()) {
            Some("toml") => "application/toml",
            Some("json") => "application/json",
            Some("fmu") => "application/zip",
            _ => "application/octet-stream",
        };
        self.attachments.push((format!("{prefix}/{name}"), media.to_string(), bytes));
        self.metadata.insert(format!("{prefix}_file"), name);
        Ok(self)
    }
}

impl RecorderOptions {
    /// Attach a circulation model and every file it reads (an lpn model's tables), each as
    /// `model/<its path relative to the model's folder>` (see [`model_key`]), so that the
    /// recording alone replays: `cusp replay FILE` needs no `--model`. The text attached is the
    /// text the model was built from. `model_file` in the metadata names the model's own entry.
    pub fn attach_model(mut self, path: &Path) -> Result<Self> {
        let composed = path.extension().is_some_and(|e| e == "toml") && crate::coupling::compose::circulation_table(path)?.is_some();
        let files: Vec<(PathBuf, Vec<u8>)> = match path.extension().and_then(|e| e.to_str()) {
            // A file with a `[circulation]` table: it and every file of its models.
            Some("toml") if composed => {
                let mut v = Vec::new();
                for p in crate::coupling::compose::sources(path)? {
                    let bytes = std::fs::read(&p).map_err(|e| Error::io(&p, e))?;
                    v.push((p, bytes));
                }
                v
            }
            Some("toml") => lpn::Model::from_file(path)?.sources().into_iter().map(|(p, t)| (p, t.into_bytes())).collect(),
            _ => vec![(path.to_path_buf(), std::fs::read(path).map_err(|e| Error::io(path, e))?)],
        };
        let base = path.parent().unwrap_or_else(|| Path::new(""));
        self.metadata.insert("model_file".into(), model_key(base, path));
        for (p, bytes) in files {
            self.attachments.push((format!("model/{}", model_key(base, &p)), media_type(&p).into(), bytes));
        }
        Ok(self)
    }
}

fn media_type(path: &Path) -> &'static str {
    match path.extension().and_then(|e| e.to_str()) {
        Some("toml") => "application/toml",
        Some("json") => "application/json",
        Some("fmu") => "application/zip",
        Some("csv") => "text/csv",
        _ => "application/octet-stream",
    }
}

/// The name under which a model's file is stored: its path relative to `base` (the model's
/// folder), written with `/`, `.` dropped and `..` kept, so that the name the model file uses
/// (`table = "lv_pressure.csv"`, `"../tables/lv.csv"`) finds it again on replay. A path outside
/// `base` (an absolute table path) keeps its own components.
pub fn model_key(base: &Path, file: &Path) -> String {
    use std::path::Component;
    let rel = file.strip_prefix(base).unwrap_or(file);
    let parts: Vec<String> = rel
        .components()
        .filter_map(|c| match c {
            Component::Normal(n) => Some(n.to_string_lossy().into_owned()),
            Component::ParentDir => Some("..".to_string()),
            Component::CurDir | Component::RootDir | Component::Prefix(_) => None,
        })
        .collect();
    parts.join("/")
}

struct Sink {
    writer: Option<mcap::Writer<BufWriter<File>>>,
    path: PathBuf,
    req_channel: u16,
    rep_channel: u16,
    req_seq: u32,
    rep_seq: u32,
    since_flush: u32,
    flush_every: u32,
    /// A write failure inside `save` (which cannot fail), reported by the next call.
    failed: Option<String>,
    messages: u64,
}

fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

fn log_time(t_ns: i64) -> u64 {
    // MCAP log times are unsigned; a run starting before t = 0 is clamped to 0.
    t_ns.max(0) as u64
}

impl Sink {
    fn write(&mut self, request: &Request, req_t: i64, reply: &Reply, rep_t: i64) -> std::result::Result<(), String> {
        if let Some(e) = self.failed.take() {
            return Err(e);
        }
        let w = self.writer.as_mut().ok_or("the recording is already finished")?;
        let publish = now_ns();
        let req = protocol::encode(request);
        let rep = protocol::encode(reply);
        let err = |e: mcap::McapError| format!("writing {}: {e}", self.path.display());
        w.write_to_known_channel(&MessageHeader { channel_id: self.req_channel, sequence: self.req_seq, log_time: log_time(req_t), publish_time: publish }, &req).map_err(err)?;
        w.write_to_known_channel(&MessageHeader { channel_id: self.rep_channel, sequence: self.rep_seq, log_time: log_time(rep_t), publish_time: publish }, &rep).map_err(err)?;
        self.req_seq = self.req_seq.wrapping_add(1);
        self.rep_seq = self.rep_seq.wrapping_add(1);
        self.messages += 2;
        self.since_flush += 1;
        if self.since_flush >= self.flush_every {
            self.since_flush = 0;
            w.flush().map_err(err)?;
        }
        Ok(())
    }
}

/// A circulation whose every exchange is written to an MCAP file.
pub struct Recorder<C: Circulation> {
    inner: C,
    sink: RefCell<Sink>,
    ports: Vec<PortInfo>,
    position: Option<(u64, i64)>,
    /// A resumed recording already starts with the run's `initialize`: the fresh circulation's
    /// own (before it is restored to the checkpoint) is not recorded again.
    skip_initialize: bool,
}

/// What a finished recording holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordStats {
    pub messages: u64,
    pub bytes: u64,
}

impl<C: Circulation> Recorder<C> {
    /// Start a recording at `path` around `inner`.
    pub fn create(path: impl AsRef<Path>, inner: C, opts: RecorderOptions) -> Result<Recorder<C>> {
        let path = path.as_ref().to_path_buf();
        let file = File::create(&path).map_err(|e| Error::io(&path, e))?;
        let err = |e: mcap::McapError| Error::Output(format!("recording {}: {e}", path.display()));
        let mut w = mcap::WriteOptions::new()
            .profile("cusp")
            .library(concat!("cusp ", env!("CARGO_PKG_VERSION")))
            .compression(opts.compression)
            .chunk_size(Some(1 << 20))
            .create(BufWriter::new(file))
            .map_err(err)?;
        let req_schema = w.add_schema("cusp.Request", "jsonschema", REQUEST_SCHEMA.as_bytes()).map_err(err)?;
        let rep_schema = w.add_schema("cusp.Reply", "jsonschema", REPLY_SCHEMA.as_bytes()).map_err(err)?;
        let none = BTreeMap::new();
        let req_channel = w.add_channel(req_schema, TOPIC_REQUEST, "json", &none).map_err(err)?;
        let rep_channel = w.add_channel(rep_schema, TOPIC_REPLY, "json", &none).map_err(err)?;
        let mut meta = opts.metadata.clone();
        meta.insert("protocol".into(), PROTOCOL_VERSION.into());
        meta.insert("model".into(), inner.name().into());
        meta.insert("ports".into(), serde_json::to_string(inner.ports()).unwrap_or_default());
        meta.insert("cusp_version".into(), env!("CARGO_PKG_VERSION").into());
        w.write_metadata(&mcap::records::Metadata { name: METADATA_NAME.into(), metadata: meta }).map_err(err)?;
        for (name, media_type, data) in &opts.attachments {
            w.attach(&mcap::Attachment { log_time: 0, create_time: now_ns(), name: name.clone(), media_type: media_type.clone(), data: Cow::Borrowed(data) }).map_err(err)?;
        }
        w.flush().map_err(err)?;
        let ports = inner.ports().to_vec();
        let sink = Sink {
            writer: Some(w),
            path,
            req_channel,
            rep_channel,
            req_seq: 0,
            rep_seq: 0,
            since_flush: 0,
            flush_every: opts.flush_every.max(1),
            failed: None,
            messages: 0,
        };
        Ok(Recorder { inner, sink: RefCell::new(sink), ports, position: None, skip_initialize: false })
    }

    /// Continue the recording at `path` after a checkpoint: its first `keep` exchanges (those up
    /// to the checkpoint; later ones belong to the interrupted run) are copied, with their log
    /// times, into a new file that then replaces `path`, and recording goes on from there. The
    /// next `initialize` is not recorded (the copy starts with one); the `restore` to the
    /// checkpoint's snapshot that follows is, so a replay of the whole file repeats the run.
    /// `opts.metadata` gains `resumed_at_exchange`.
    pub fn resume(path: impl AsRef<Path>, inner: C, mut opts: RecorderOptions, keep: u64) -> Result<Recorder<C>> {
        let path = path.as_ref().to_path_buf();
        let old = read_recording(&path).map_err(|e| Error::Output(format!("resuming the recording: {e}")))?;
        let have = old.exchanges().count() as u64;
        if have < keep {
            return Err(Error::Output(format!(
                "resuming the recording {}: it holds {have} complete exchanges, the checkpoint was taken after {keep}{}; move it away (or set `circulation.record = false`) to resume without it",
                path.display(),
                old.stopped_early.as_deref().map_or(String::new(), |e| format!(" (reading stopped early: {e})"))
            )));
        }
        opts.metadata.insert("resumed_at_exchange".into(), keep.to_string());
        let tmp = path.with_extension("mcap.resuming");
        let mut rec = Recorder::create(&tmp, inner, opts)?;
        {
            let sink = rec.sink.get_mut();
            for (req, rep) in old.exchanges().take(keep as usize) {
                sink.write(&req.message, req.log_time as i64, &rep.message, rep.log_time as i64).map_err(Error::Output)?;
            }
            if let Some(w) = sink.writer.as_mut() {
                w.flush().map_err(|e| Error::Output(format!("recording {}: {e}", tmp.display())))?;
            }
            std::fs::rename(&tmp, &path).map_err(|e| Error::io(&path, e))?;
            sink.path = path;
        }
        rec.skip_initialize = true;
        Ok(rec)
    }

    /// The wrapped circulation.
    pub fn inner(&self) -> &C {
        &self.inner
    }

    /// The wrapped circulation, mutably (calls made through it are not recorded).
    pub fn inner_mut(&mut self) -> &mut C {
        &mut self.inner
    }

    /// Write the summary and footer and return the wrapped circulation.
    pub fn finish(self) -> Result<(C, RecordStats)> {
        let mut sink = self.sink.into_inner();
        let path = sink.path.clone();
        let messages = sink.messages;
        if let Some(mut w) = sink.writer.take() {
            w.finish().map_err(|e| Error::Output(format!("finishing {}: {e}", path.display())))?;
        }
        let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        Ok((self.inner, RecordStats { messages, bytes }))
    }

    fn record(&self, req: &Request, req_t: i64, reply: &Reply, rep_t: i64) -> std::result::Result<(), LpnError> {
        let mut sink = self.sink.borrow_mut();
        let path = sink.path.display().to_string();
        sink.write(req, req_t, reply, rep_t).map_err(|m| LpnError::Io { path, source: std::io::Error::other(m) })
    }

    fn pressures_reply(&self, step: u64, t_ns: i64, p: &[f64]) -> Reply {
        let pressures = PortValues::from_ports(&self.ports, p).unwrap_or_default();
        Reply::Pressures { step, t_ns, pressures, observables: self.inner.observables().into_iter().filter(|(_, v)| v.is_finite()).collect() }
    }
}

fn error_reply(e: &LpnError) -> Reply {
    match e {
        LpnError::Protocol(p) => Reply::Error(p.to_reply()),
        other => Reply::Error(ProtocolError::ModelFailed(other.to_string()).to_reply()),
    }
}

impl<C: Circulation> Circulation for Recorder<C> {
    fn name(&self) -> &str {
        self.inner.name()
    }

    fn ports(&self) -> &[PortInfo] {
        &self.ports
    }

    fn initialize(&mut self, t0_ns: i64) -> std::result::Result<Vec<f64>, LpnError> {
        if std::mem::take(&mut self.skip_initialize) {
            let p = self.inner.initialize(t0_ns)?;
            self.position = Some((0, t0_ns));
            return Ok(p);
        }
        let req = Request::Initialize { t0_ns };
        match self.inner.initialize(t0_ns) {
            Ok(p) => {
                self.record(&req, t0_ns, &self.pressures_reply(0, t0_ns, &p), t0_ns)?;
                self.position = Some((0, t0_ns));
                Ok(p)
            }
            Err(e) => {
                let _ = self.record(&req, t0_ns, &error_reply(&e), t0_ns);
                Err(e)
            }
        }
    }

    fn advance(&mut self, t_ns: i64, dt_ns: i64, flows: &[f64]) -> std::result::Result<Vec<f64>, LpnError> {
        let step = self.position.map_or(1, |p| p.0 + 1);
        let req = Request::Step { step, t_ns, dt_ns, flows: PortValues::from_ports(&self.ports, flows)? };
        let t_end = t_ns.saturating_add(dt_ns);
        match self.inner.advance(t_ns, dt_ns, flows) {
            Ok(p) => {
                self.record(&req, t_ns, &self.pressures_reply(step, t_end, &p), t_end)?;
                self.position = Some((step, t_end));
                Ok(p)
            }
            Err(e) => {
                let _ = self.record(&req, t_ns, &error_reply(&e), t_ns);
                Err(e)
            }
        }
    }

    fn save(&self) -> Snapshot {
        let t = self.position.map_or(0, |p| p.1);
        // The refusal is recorded as the circulation's answer; the empty snapshot restores nowhere.
        if let Err(e) = self.inner.can_roll_back() {
            if let Err(w) = self.record(&Request::Save {}, t, &error_reply(&e), t) {
                self.sink.borrow_mut().failed = Some(w.to_string());
            }
            return Snapshot { model: String::new(), t_ns: t, step: self.position.map_or(0, |p| p.0), values: Vec::new() };
        }
        let snapshot = self.inner.save();
        let rep = Reply::Saved { snapshot: snapshot.clone() };
        if let Err(e) = self.record(&Request::Save {}, t, &rep, t) {
            self.sink.borrow_mut().failed = Some(e.to_string());
        }
        snapshot
    }

    fn restore(&mut self, snapshot: &Snapshot) -> std::result::Result<(), LpnError> {
        let req = Request::Restore { snapshot: snapshot.clone() };
        match self.inner.can_roll_back().and_then(|()| self.inner.restore(snapshot)) {
            Ok(()) => {
                self.record(&req, snapshot.t_ns, &Reply::Restored { step: snapshot.step, t_ns: snapshot.t_ns }, snapshot.t_ns)?;
                self.position = Some((snapshot.step, snapshot.t_ns));
                Ok(())
            }
            Err(e) => {
                let t = self.position.map_or(0, |p| p.1);
                let _ = self.record(&req, t, &error_reply(&e), t);
                Err(e)
            }
        }
    }

    fn flush(&mut self) -> std::result::Result<(), LpnError> {
        self.inner.flush()?;
        let sink = self.sink.get_mut();
        if let Some(e) = sink.failed.take() {
            return Err(LpnError::Io { path: sink.path.display().to_string(), source: std::io::Error::other(e) });
        }
        sink.since_flush = 0;
        match sink.writer.as_mut() {
            Some(w) => w.flush().map_err(|e| LpnError::Io { path: sink.path.display().to_string(), source: std::io::Error::other(e.to_string()) }),
            None => Ok(()),
        }
    }

    fn can_roll_back(&self) -> std::result::Result<(), LpnError> {
        self.inner.can_roll_back()
    }

    fn observables(&self) -> Vec<(String, f64)> {
        self.inner.observables()
    }
}

/// A boxed circulation as a [`Circulation`] (to record a transport chosen at run time).
pub struct Dyn(pub Box<dyn Circulation>);

impl Circulation for Dyn {
    fn name(&self) -> &str {
        self.0.name()
    }
    fn ports(&self) -> &[PortInfo] {
        self.0.ports()
    }
    fn initialize(&mut self, t0_ns: i64) -> std::result::Result<Vec<f64>, LpnError> {
        self.0.initialize(t0_ns)
    }
    fn advance(&mut self, t_ns: i64, dt_ns: i64, flows: &[f64]) -> std::result::Result<Vec<f64>, LpnError> {
        self.0.advance(t_ns, dt_ns, flows)
    }
    fn save(&self) -> Snapshot {
        self.0.save()
    }
    fn restore(&mut self, snapshot: &Snapshot) -> std::result::Result<(), LpnError> {
        self.0.restore(snapshot)
    }
    fn flush(&mut self) -> std::result::Result<(), LpnError> {
        self.0.flush()
    }
    fn can_roll_back(&self) -> std::result::Result<(), LpnError> {
        self.0.can_roll_back()
    }
    fn observables(&self) -> Vec<(String, f64)> {
        self.0.observables()
    }
}

/// One message of a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorded<T> {
    pub log_time: u64,
    pub sequence: u32,
    pub message: T,
}

/// A recording read back: its exchanges in file order, its metadata and attachments.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    pub requests: Vec<Recorded<Request>>,
    pub replies: Vec<Recorded<Reply>>,
    /// The `cusp` metadata record.
    pub metadata: BTreeMap<String, String>,
    /// `(name, bytes)` of every attachment.
    pub attachments: Vec<(String, Vec<u8>)>,
    /// The file ends with a footer (the writer finished).
    pub complete: bool,
    /// Why reading stopped before the end of the file (a crashed writer), if it did.
    pub stopped_early: Option<String>,
}

impl Recording {
    /// Requests paired with their replies, in exchange order.
    pub fn exchanges(&self) -> impl Iterator<Item = (&Recorded<Request>, &Recorded<Reply>)> {
        self.requests.iter().zip(self.replies.iter())
    }

    /// The attachment whose name starts with `prefix/` (e.g. `model`).
    pub fn attachment(&self, prefix: &str) -> Option<(&str, &[u8])> {
        let p = format!("{prefix}/");
        self.attachments.iter().find(|(n, _)| n.starts_with(&p)).map(|(n, d)| (n.as_str(), d.as_slice()))
    }
}

/// Read a recording, complete or cut short by a crash. Messages on other topics are ignored;
/// a message on a cusp topic that is not a protocol message is an error naming its position.
pub fn read_recording(path: impl AsRef<Path>) -> Result<Recording> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let mut rec = Recording::default();
    let mut topics: BTreeMap<u16, String> = BTreeMap::new();
    // Chunks are inflated here, not by the mcap crate's reader: a chunk whose compressed bytes
    // end before its records do made that reader loop for ever inside the decompressor. Each
    // chunk is inflated to at most the size its header claims (checked against the memory this
    // process may take) and its CRC checked; a bad chunk ends the readable part of the file.
    let outer = mcap::read::LinearReader::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
        .map_err(|e| Error::Output(format!("{}: not an MCAP file: {e}", path.display())))?;
    let mut in_summary = false;
    let mut handle = |record: mcap::records::Record<'_>, rec: &mut Recording, in_summary: &mut bool| -> Result<()> {
        use mcap::records::Record;
        match record {
            Record::Channel(c) if !*in_summary => {
                topics.insert(c.id, c.topic);
            }
            Record::Message { header, data } => {
                let topic = topics.get(&header.channel_id).map(String::as_str);
                let pos = |what: &str, e: ProtocolError| Error::Output(format!("{}: {what} #{} (log time {} ns) is not a protocol message: {e}", path.display(), header.sequence, header.log_time));
                match topic {
                    Some(TOPIC_REQUEST) => {
                        let m = protocol::decode_request(&data).map_err(|e| pos("request", e))?;
                        rec.requests.push(Recorded { log_time: header.log_time, sequence: header.sequence, message: m });
                    }
                    Some(TOPIC_REPLY) => {
                        let m = protocol::decode_reply(&data).map_err(|e| pos("reply", e))?;
                        rec.replies.push(Recorded { log_time: header.log_time, sequence: header.sequence, message: m });
                    }
                    _ => {}
                }
            }
            Record::Metadata(m) if m.name == METADATA_NAME => rec.metadata = m.metadata,
            Record::Attachment { header, data, .. } => rec.attachments.push((header.name, data.into_owned())),
            Record::DataEnd(_) => *in_summary = true,
            Record::Footer(_) => rec.complete = true,
            _ => {}
        }
        Ok(())
    };
    'outer: for record in outer {
        let record = match record {
            Ok(r) => r,
            Err(e) => {
                rec.stopped_early = Some(format!("{e}"));
                break;
            }
        };
        match record {
            mcap::records::Record::Chunk { header, data } => {
                let inner = match inflate_chunk(&header, &data) {
                    Ok(b) => b,
                    Err(e) => {
                        rec.stopped_early = Some(e);
                        break;
                    }
                };
                for r in mcap::read::LinearReader::sans_magic(&inner) {
                    match r {
                        Ok(r) => handle(r, &mut rec, &mut in_summary)?,
                        Err(e) => {
                            rec.stopped_early = Some(format!("{e}"));
                            break 'outer;
                        }
                    }
                }
            }
            r => handle(r, &mut rec, &mut in_summary)?,
        }
    }
    if rec.replies.len() > rec.requests.len() {
        return Err(Error::Output(format!("{}: {} replies but only {} requests", path.display(), rec.replies.len(), rec.requests.len())));
    }
    Ok(rec)
}

/// The records of a chunk, inflated: at most `uncompressed_size` bytes (which must fit this
/// process's memory), exactly that many, with the CRC the header gives (0: none).
fn inflate_chunk(h: &mcap::records::ChunkHeader, data: &[u8]) -> std::result::Result<Vec<u8>, String> {
    use std::io::Read as _;
    let want = h.uncompressed_size;
    let at = format!("chunk of messages {}–{} ns", h.message_start_time, h.message_end_time);
    crate::memory::check_fits(&format!("a {at} ({want} bytes uncompressed)"), want)?;
    let want = usize::try_from(want).map_err(|_| format!("{at}: {want} bytes uncompressed is more than this platform can address"))?;
    let out = match h.compression.as_str() {
        "" => data.to_vec(),
        "zstd" => zstd::bulk::decompress(data, want).map_err(|e| format!("{at}: zstd: {e}"))?,
        "lz4" => {
            let mut v = Vec::with_capacity(want.min(1 << 26));
            let d = lz4::Decoder::new(data).map_err(|e| format!("{at}: lz4: {e}"))?;
            d.take(want as u64 + 1).read_to_end(&mut v).map_err(|e| format!("{at}: lz4: {e}"))?;
            v
        }
        other => return Err(format!("{at}: compression `{other}` is not one cusp reads (none, zstd, lz4)")),
    };
    if out.len() != want {
        return Err(format!("{at}: inflates to {} bytes, its header says {want}", out.len()));
    }
    if h.uncompressed_crc != 0 && crc32fast::hash(&out) != h.uncompressed_crc {
        return Err(format!("{at}: CRC mismatch (the chunk is damaged)"));
    }
    Ok(out)
}

/// Error replies in a recording, for reports.
pub fn recorded_errors(rec: &Recording) -> Vec<&ErrorReply> {
    rec.replies.iter().filter_map(|r| if let Reply::Error(e) = &r.message { Some(e) } else { None }).collect()
}
