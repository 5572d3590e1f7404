//! The envelope stream on disk. A recorder taps every envelope of a fleet
//! off its router, exactly as it crossed the wire (still sealed, so a reader
//! checks every signature again), into an MCAP file: the container that
//! Foxglove and ROS 2 bags use, one channel per key expression, a schema per
//! message type, the receive time as each message's log time and the
//! sender's stamp as its publish time. The fleet's trust file goes in as an
//! attachment and each consensus replica's and observer's configuration as
//! metadata, so a recording replays on its own (`vlaguard replay RUN.mcap`).
//!
//! The payload encoding is this project's own (`vlaguard-sealed`: the wire
//! format of `protocol::codec`, bincode 2 inside a signed envelope); each
//! schema names the Rust type and the protocol version.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use std::sync::Arc;

use serde::de::DeserializeOwned;
use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::{
    admit_recording, AdmittedRecording, GuardConfig, RecordedEnvelope, TrustFile, TrustStore, PROTOCOL_VERSION,
};

/// The MCAP message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "vlaguard-sealed";
/// The schema encoding: a schema's data names the Rust type it decodes to.
pub const SCHEMA_ENCODING: &str = "vlaguard-rust-type";
/// The attachment holding the fleet's trust file.
pub const TRUST_ATTACHMENT: &str = "trust.toml";
/// Metadata record naming the fleet (`fleet`) and the protocol version (`protocol`).
pub const FLEET_METADATA: &str = "vlaguard";
/// Prefix of the metadata records that hold a consensus replica's
/// configuration (`consensus/<id>`, one entry `toml`).
pub const CONSENSUS_METADATA: &str = "consensus/";
/// Prefix of the metadata records that hold an observer's configuration
/// (`observer/<id>`, one entry `toml`).
pub const OBSERVER_METADATA: &str = "observer/";
/// Metadata record of free-form labels (what a run was: an evaluation's
/// cell, its attack and defense), for whoever scores recordings.
pub const TAGS_METADATA: &str = "tags";

/// What a recording carries beside the envelopes, so it replays on its own.
#[derive(Debug, Clone, Default)]
pub struct RecordContext {
    /// The fleet's trust file (TOML).
    pub trust_toml: String,
    /// Each consensus replica's configuration: (id, TOML).
    pub consensus: Vec<(String, String)>,
    /// Each observer's configuration: (id, TOML).
    pub observers: Vec<(String, String)>,
    /// Labels of the run.
    pub tags: BTreeMap<String, String>,
}

/// Why a recording could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be created, written or read.
    #[error("{path}: {message}")]
    Io { path: PathBuf, message: String },
    /// The MCAP layer refused.
    #[error("{path}: MCAP: {message}")]
    Mcap { path: PathBuf, message: String },
    /// A recording without what replay needs (names it).
    #[error("{path}: {message}")]
    Missing { path: PathBuf, message: String },
    /// Zenoh refused the tap.
    #[error("zenoh: {0}")]
    Net(String),
}

/// What a recorder wrote.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RecordSummary {
    /// Envelopes written.
    pub messages: u64,
    /// Channels (key expressions).
    pub channels: u64,
    /// Bytes of envelope data.
    pub bytes: u64,
}

/// Writes envelopes into an MCAP file.
pub struct Recorder {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, u16>,
    sequence: u32,
    summary: RecordSummary,
}

/// The Rust type each topic's payload decodes to (a schema per message).
fn schema_of(key: &str) -> &'static str {
    match keys::parse(key).map(|k| k.topic) {
        Ok(Topic::RobotFrame | Topic::CameraFrame) => "vlaguard_protocol::Frame",
        Ok(Topic::RobotProprio) => "vlaguard_protocol::Proprio",
        Ok(Topic::RobotCommand) => "vlaguard_protocol::Command",
        Ok(Topic::RobotTask) => "vlaguard_protocol::TaskAssignment",
        Ok(Topic::AgentIntent) => "vlaguard_protocol::Intent",
        Ok(Topic::AgentAttention) => "vlaguard_protocol::AttentionSummary",
        Ok(Topic::ObserverEvidence) => "vlaguard_protocol::Evidence",
        Ok(Topic::VerifierFindings) => "vlaguard_protocol::Findings",
        Ok(Topic::Verdict) => "vlaguard_protocol::Verdict",
        Ok(Topic::Scene) => "vlaguard_protocol::SceneEstimate",
        Ok(Topic::Judgement) => "vlaguard_protocol::Judgement",
        Ok(Topic::Health(_)) => "vlaguard_protocol::Heartbeat",
        Ok(Topic::WorldControl) => "vlaguard_protocol::control::ControlRequest",
        Ok(Topic::Eval) => "vlaguard_protocol::control::GroundTruth | vlaguard_protocol::EpisodeSummary",
        Err(_) => "unknown",
    }
}

impl Recorder {
    /// Creates `path` for fleet `fleet`, with what replay needs (its trust
    /// file, each consensus replica's and observer's configuration) and the
    /// run's tags.
    pub fn create(path: &Path, fleet: &str, context: &RecordContext) -> Result<Self, RecordError> {
        let io = |e: std::io::Error| RecordError::Io { path: path.to_owned(), message: e.to_string() };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let file = File::create(path).map_err(io)?;
        let mut writer = mcap::Writer::new(BufWriter::new(file)).map_err(mcap_err(path))?;
        let fleet_meta = BTreeMap::from([
            ("fleet".to_owned(), fleet.to_owned()),
            ("protocol".to_owned(), PROTOCOL_VERSION.to_string()),
        ]);
        writer
            .write_metadata(&mcap::records::Metadata { name: FLEET_METADATA.into(), metadata: fleet_meta })
            .map_err(mcap_err(path))?;
        let configs = context.consensus.iter().map(|c| (CONSENSUS_METADATA, c));
        for (prefix, (id, toml)) in configs.chain(context.observers.iter().map(|o| (OBSERVER_METADATA, o))) {
            let metadata = BTreeMap::from([("toml".to_owned(), toml.clone())]);
            writer
                .write_metadata(&mcap::records::Metadata { name: format!("{prefix}{id}"), metadata })
                .map_err(mcap_err(path))?;
        }
        if !context.tags.is_empty() {
            writer
                .write_metadata(&mcap::records::Metadata { name: TAGS_METADATA.into(), metadata: context.tags.clone() })
                .map_err(mcap_err(path))?;
        }
        writer
            .attach(&mcap::Attachment {
                log_time: vlaguard_protocol::envelope::now_ns(),
                create_time: vlaguard_protocol::envelope::now_ns(),
                name: TRUST_ATTACHMENT.into(),
                media_type: "application/toml".into(),
                data: std::borrow::Cow::Borrowed(context.trust_toml.as_bytes()),
            })
            .map_err(mcap_err(path))?;
        Ok(Self {
            path: path.to_owned(),
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequence: 0,
            summary: RecordSummary::default(),
        })
    }

    /// Appends one envelope received on `key` at `log_time_ns`; `stamp_ns`
    /// is the sender's claimed send time (0 when it did not decode).
    pub fn write(&mut self, key: &str, bytes: &[u8], log_time_ns: u64, stamp_ns: u64) -> Result<(), RecordError> {
        let channel = match self.channels.get(key) {
            Some(&c) => c,
            None => {
                let name = schema_of(key);
                let schema = match self.schemas.get(name) {
                    Some(&s) => s,
                    None => {
                        let data = format!("{name} in a sealed envelope, protocol version {PROTOCOL_VERSION}");
                        let s = self
                            .writer
                            .add_schema(name, SCHEMA_ENCODING, data.as_bytes())
                            .map_err(mcap_err(&self.path))?;
                        self.schemas.insert(name, s);
                        s
                    }
                };
                let c = self
                    .writer
                    .add_channel(schema, key, MESSAGE_ENCODING, &BTreeMap::new())
                    .map_err(mcap_err(&self.path))?;
                self.channels.insert(key.to_owned(), c);
                self.summary.channels += 1;
                c
            }
        };
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: log_time_ns,
            publish_time: stamp_ns,
        };
        self.writer.write_to_known_channel(&header, bytes).map_err(mcap_err(&self.path))?;
        self.summary.messages += 1;
        self.summary.bytes += bytes.len() as u64;
        Ok(())
    }

    /// Writes the summary and index and closes the file.
    pub fn finish(mut self) -> Result<RecordSummary, RecordError> {
        self.writer.finish().map_err(mcap_err(&self.path))?;
        Ok(self.summary)
    }
}

fn mcap_err(path: &Path) -> impl Fn(mcap::McapError) -> RecordError + '_ {
    move |e| RecordError::Mcap { path: path.to_owned(), message: e.to_string() }
}

/// A recording read back.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    /// The file it was read from.
    pub path: PathBuf,
    /// The fleet's name.
    pub fleet: String,
    /// The fleet's trust file (TOML).
    pub trust_toml: String,
    /// Each consensus replica's configuration (TOML), by id.
    pub consensus: BTreeMap<String, String>,
    /// Each observer's configuration (TOML), by id.
    pub observers: BTreeMap<String, String>,
    /// The run's labels.
    pub tags: BTreeMap<String, String>,
    /// Every envelope, in the order they were received.
    pub messages: Vec<RecordedEnvelope>,
    /// The file ends mid-way (its writer was killed before it finished):
    /// everything up to the tear was read, the rest is lost.
    pub torn: bool,
}

impl Recording {
    /// The recorded fleet's trust store (from the recorded trust file).
    pub fn trust_store(&self) -> Result<TrustStore, RecordError> {
        let missing = |message: String| RecordError::Missing { path: self.path.clone(), message };
        let file: TrustFile =
            toml::from_str(&self.trust_toml).map_err(|e| missing(format!("{TRUST_ATTACHMENT}: {e}")))?;
        TrustStore::from_file(&file, &self.path, Some(&self.fleet)).map_err(|e| missing(e.to_string()))
    }

    /// Each recorded consensus replica's configuration, parsed, by id.
    pub fn consensus_configs<T: DeserializeOwned>(&self) -> Result<BTreeMap<String, T>, RecordError> {
        self.parse(CONSENSUS_METADATA, &self.consensus)
    }

    /// Each recorded observer's configuration, parsed, by id.
    pub fn observer_configs<T: DeserializeOwned>(&self) -> Result<BTreeMap<String, T>, RecordError> {
        self.parse(OBSERVER_METADATA, &self.observers)
    }

    fn parse<T: DeserializeOwned>(
        &self,
        prefix: &str,
        texts: &BTreeMap<String, String>,
    ) -> Result<BTreeMap<String, T>, RecordError> {
        texts
            .iter()
            .map(|(id, text)| {
                let cfg = toml::from_str(text).map_err(|e| RecordError::Missing {
                    path: self.path.clone(),
                    message: format!("{prefix}{id}: {e}"),
                })?;
                Ok((id.clone(), cfg))
            })
            .collect()
    }

    /// Every envelope checked as a node of the fleet checks it under
    /// `guard` (see [`vlaguard_protocol::admit_recording`]).
    pub fn admit(&self, guard: &GuardConfig) -> Result<AdmittedRecording, RecordError> {
        Ok(admit_recording(&self.messages, &self.fleet, Arc::new(self.trust_store()?), guard))
    }

    fn take_metadata(&mut self, name: &str, entries: &BTreeMap<String, String>) -> Result<(), String> {
        if name == FLEET_METADATA {
            self.fleet = entries.get("fleet").cloned().unwrap_or_default();
            let version = entries.get("protocol").cloned().unwrap_or_default();
            if version != PROTOCOL_VERSION.to_string() {
                return Err(format!(
                    "recorded with protocol version {version:?}, this build speaks {PROTOCOL_VERSION}"
                ));
            }
        } else if let Some(id) = name.strip_prefix(CONSENSUS_METADATA) {
            let toml = entries.get("toml").cloned().ok_or_else(|| format!("{name}: no `toml`"))?;
            self.consensus.insert(id.to_owned(), toml);
        } else if let Some(id) = name.strip_prefix(OBSERVER_METADATA) {
            let toml = entries.get("toml").cloned().ok_or_else(|| format!("{name}: no `toml`"))?;
            self.observers.insert(id.to_owned(), toml);
        } else if name == TAGS_METADATA {
            self.tags = entries.clone();
        }
        Ok(())
    }

    fn take_trust(&mut self, data: &[u8]) -> Result<(), String> {
        self.trust_toml =
            String::from_utf8(data.to_vec()).map_err(|_| format!("attachment {TRUST_ATTACHMENT} is not UTF-8"))?;
        Ok(())
    }
}

/// Reads the recording at `path`. A file whose writer was killed before
/// it finished (no summary) is read up to where it was torn ([`Recording::torn`]).
pub fn read(path: &Path) -> Result<Recording, RecordError> {
    use mcap::read::Options;
    use mcap::records::Record;
    let bytes = std::fs::read(path).map_err(|e| RecordError::Io { path: path.to_owned(), message: e.to_string() })?;
    let err = mcap_err(path);
    let missing = |message: String| RecordError::Missing { path: path.to_owned(), message };
    let mut rec = Recording { path: path.to_owned(), ..Recording::default() };
    match mcap::Summary::read(&bytes).ok().flatten() {
        Some(summary) => {
            for index in &summary.metadata_indexes {
                let meta = mcap::read::metadata(&bytes, index).map_err(&err)?;
                rec.take_metadata(&meta.name, &meta.metadata).map_err(missing)?;
            }
            for index in summary.attachment_indexes.iter().filter(|i| i.name == TRUST_ATTACHMENT) {
                let a = mcap::read::attachment(&bytes, index).map_err(&err)?;
                rec.take_trust(&a.data).map_err(missing)?;
            }
        }
        None => {
            // No summary: scan the records the writer did get out, up to the tear.
            rec.torn = true;
            for record in
                mcap::read::LinearReader::new_with_options(&bytes, Options::IgnoreEndMagic.into()).map_err(&err)?
            {
                match record {
                    Ok(Record::Metadata(m)) => rec.take_metadata(&m.name, &m.metadata).map_err(missing)?,
                    Ok(Record::Attachment { header, data, .. }) if header.name == TRUST_ATTACHMENT => {
                        rec.take_trust(&data).map_err(missing)?
                    }
                    Ok(_) => {}
                    Err(_) => break,
                }
            }
        }
    }
    if rec.fleet.is_empty() {
        return Err(missing(format!("no `{FLEET_METADATA}` metadata naming the fleet")));
    }
    if rec.trust_toml.is_empty() {
        return Err(missing(format!("no {TRUST_ATTACHMENT} attachment")));
    }
    let options = if rec.torn { Options::IgnoreEndMagic.into() } else { Default::default() };
    for message in mcap::MessageStream::new_with_options(&bytes, options).map_err(&err)? {
        match message {
            Ok(m) => rec.messages.push(RecordedEnvelope {
                key: m.channel.topic.clone(),
                log_time_ns: m.log_time,
                bytes: m.data.into_owned(),
            }),
            Err(_) if rec.torn => break,
            Err(e) => return Err(err(e)),
        }
    }
    // Chunks keep log-time order within themselves; the stream is the receive order.
    rec.messages.sort_by_key(|m| m.log_time_ns);
    Ok(rec)
}

/// A subscription to every envelope of a fleet, declared before the nodes
/// start so the recording holds each node's first message.
pub struct Tap {
    sub: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
}

impl Tap {
    /// Subscribes to `vlaguard/<fleet>/**` on `session`.
    pub fn declare(session: &zenoh::Session, fleet: &str) -> Result<Self, RecordError> {
        use zenoh::Wait;
        let pattern = format!("{}/{fleet}/**", keys::ROOT);
        let sub = session
            .declare_subscriber(pattern.as_str())
            .wait()
            .map_err(|e| RecordError::Net(format!("subscribing to {pattern}: {e}")))?;
        Ok(Self { sub })
    }

    /// Writes every envelope into `recorder` until `stop` is set, then what
    /// is still queued. A message that cannot be written is logged and
    /// counted, never fatal: returns how many were lost that way.
    pub fn run(self, recorder: &mut Recorder, stop: &AtomicBool) -> u64 {
        let mut lost = 0u64;
        let mut write = |sample: zenoh::sample::Sample| {
            let bytes = sample.payload().to_bytes();
            let key = sample.key_expr().as_str();
            // The sender's claimed stamp, unchecked: replay checks everything again.
            let stamp =
                vlaguard_protocol::codec::open(key, &bytes, &Default::default()).map_or(0, |o| o.envelope.stamp_ns);
            if let Err(e) = recorder.write(key, &bytes, vlaguard_protocol::envelope::now_ns(), stamp) {
                lost += 1;
                tracing::warn!("recording: {e}");
            }
        };
        while !stop.load(Ordering::Relaxed) {
            if let Ok(Some(sample)) = self.sub.recv_timeout(Duration::from_millis(50)) {
                write(sample);
            }
        }
        while let Ok(Some(sample)) = self.sub.try_recv() {
            write(sample);
        }
        lost
    }
}
