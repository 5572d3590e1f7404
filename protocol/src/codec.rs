//! The wire format: `b"VLGM"`, the protocol version (u16, little endian),
//! the bincode encoding of the [`Envelope`], then the sender's 64-byte
//! ed25519 signature over the key expression it is published on and every
//! byte before the signature ([`seal`], [`open`]). Binding the key means a
//! signed message cannot be re-published on another robot's key.
//!
//! Decoding is defensive: a message from the network may be oversized,
//! truncated, of another version, or garbage, and each gives a typed
//! [`DecodeError`] without panicking or allocating more than the input allows.

use bincode::config::Config;

use crate::envelope::{Envelope, PROTOCOL_VERSION};
use crate::keys::{self, KeyInfo, Topic};
use crate::messages::Payload;

const MAGIC: &[u8; 4] = b"VLGM";
const HEADER_LEN: usize = MAGIC.len() + 2;
/// Hard ceiling on what bincode may read or claim, whatever [`Limits`] says.
const BINCODE_LIMIT: usize = 64 << 20;
/// Largest camera side accepted, in pixels.
pub const MAX_IMAGE_SIDE: u32 = 4096;

fn config() -> impl Config {
    bincode::config::standard().with_limit::<BINCODE_LIMIT>()
}

/// Size limits a receiver enforces before decoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Largest encoded message accepted on a key that carries an image (a
    /// camera frame, or world control placing a patch), in bytes: the most
    /// any message may be.
    pub max_frame_bytes: usize,
    /// Largest accepted on every other key. Only those two carry pixels;
    /// without this, a forged intent of 8 MiB would be decoded in full
    /// before its signature is looked at.
    pub max_message_bytes: usize,
}

impl Default for Limits {
    /// 8 MiB where there are images (a 1280x720 RGB frame, a 4 MiB patch
    /// image, and their envelopes); 256 KiB for the rest, eight times the
    /// fullest evidence a message may carry (`an_imageless_key_takes_no_frame_sized_message`).
    fn default() -> Self {
        Self { max_frame_bytes: 8 << 20, max_message_bytes: 256 << 10 }
    }
}

impl Limits {
    /// The largest message accepted on a key of `topic`.
    pub fn for_topic(&self, topic: Topic) -> usize {
        match topic {
            Topic::RobotFrame | Topic::CameraFrame | Topic::WorldControl => self.max_frame_bytes,
            _ => self.max_message_bytes.min(self.max_frame_bytes),
        }
    }
}

/// Why bytes could not become an [`Envelope`].
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum DecodeError {
    /// Larger than the receiver's limit.
    #[error("message of {len} bytes exceeds the {max}-byte limit")]
    Oversized { len: usize, max: usize },
    /// Ends before the message does.
    #[error("message is truncated")]
    Truncated,
    /// Does not start with the VLAGuard magic bytes.
    #[error("not a VLAGuard message (bad magic bytes)")]
    BadMagic,
    /// Another protocol version.
    #[error("protocol version {got} is not supported (this node speaks {PROTOCOL_VERSION})")]
    UnsupportedVersion { got: u16 },
    /// Bytes left over after the message.
    #[error("{0} unexpected bytes after the message")]
    TrailingBytes(usize),
    /// The body does not decode.
    #[error("malformed message: {0}")]
    Malformed(String),
    /// Decodes, but breaks an invariant (sizes, ids, numbers).
    #[error("invalid message: {0}")]
    Invalid(String),
}

/// Why an envelope could not be encoded.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    /// Breaks an invariant a receiver would reject it for.
    #[error("refusing to encode an invalid message: {0}")]
    Invalid(String),
    /// bincode failed.
    #[error("encoding failed: {0}")]
    Bincode(#[from] bincode::error::EncodeError),
}

/// Encodes an envelope for the wire, after checking it is valid.
pub fn encode(envelope: &Envelope) -> Result<Vec<u8>, EncodeError> {
    validate(envelope).map_err(EncodeError::Invalid)?;
    let mut out = Vec::with_capacity(HEADER_LEN + 64);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&envelope.version.to_le_bytes());
    let body = bincode::serde::encode_to_vec(envelope, config())?;
    out.extend_from_slice(&body);
    Ok(out)
}

/// Decodes and validates one message.
pub fn decode(bytes: &[u8], limits: &Limits) -> Result<Envelope, DecodeError> {
    if bytes.len() > limits.max_frame_bytes {
        return Err(DecodeError::Oversized { len: bytes.len(), max: limits.max_frame_bytes });
    }
    if bytes.len() < HEADER_LEN {
        return Err(if MAGIC.starts_with(bytes) { DecodeError::Truncated } else { DecodeError::BadMagic });
    }
    if &bytes[..MAGIC.len()] != MAGIC {
        return Err(DecodeError::BadMagic);
    }
    let version = u16::from_le_bytes([bytes[4], bytes[5]]);
    if version != PROTOCOL_VERSION {
        return Err(DecodeError::UnsupportedVersion { got: version });
    }
    let body = &bytes[HEADER_LEN..];
    let (envelope, used): (Envelope, usize) = bincode::serde::decode_from_slice(body, config()).map_err(map_bincode)?;
    if used != body.len() {
        return Err(DecodeError::TrailingBytes(body.len() - used));
    }
    if envelope.version != version {
        return Err(DecodeError::Invalid(format!("header says version {version}, envelope says {}", envelope.version)));
    }
    validate(&envelope).map_err(DecodeError::Invalid)?;
    Ok(envelope)
}

/// Decodes a message received on `key` and checks that the key belongs to
/// the envelope's fleet and that the sender's role may publish on it.
pub fn decode_on_key(key: &str, bytes: &[u8], limits: &Limits) -> Result<(KeyInfo, Envelope), DecodeError> {
    let info = keys::parse(key).map_err(|e| DecodeError::Invalid(e.to_string()))?;
    let max = limits.for_topic(info.topic);
    if bytes.len() > max {
        return Err(DecodeError::Oversized { len: bytes.len(), max });
    }
    let envelope = decode(bytes, limits)?;
    if envelope.fleet != info.fleet {
        return Err(DecodeError::Invalid(format!(
            "fleet {:?} sent on a key of fleet {:?}",
            envelope.fleet, info.fleet
        )));
    }
    let expected = info.topic.publisher_role();
    if envelope.sender.role != expected {
        return Err(DecodeError::Invalid(format!(
            "a {} published on {key}, which only a {expected} may use",
            envelope.sender.role
        )));
    }
    Ok((info, envelope))
}

/// Length of the signature every sealed message ends with.
pub const SIGNATURE_LEN: usize = ed25519_dalek::SIGNATURE_LENGTH;

/// The bytes a signature covers: the key (length-prefixed) and the message.
fn signed_bytes(key: &str, message: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(4 + key.len() + message.len());
    out.extend_from_slice(&(key.len() as u32).to_le_bytes());
    out.extend_from_slice(key.as_bytes());
    out.extend_from_slice(message);
    out
}

/// Encodes `envelope` for publication on `key` and signs it with `signer`.
pub fn seal(envelope: &Envelope, key: &str, signer: &ed25519_dalek::SigningKey) -> Result<Vec<u8>, EncodeError> {
    use ed25519_dalek::Signer;
    let mut bytes = encode(envelope)?;
    let started = std::time::Instant::now();
    let signature = signer.sign(&signed_bytes(key, &bytes));
    SIGN.add(started);
    bytes.extend_from_slice(&signature.to_bytes());
    Ok(bytes)
}

/// Process-wide totals of signature work (signing, verifying), so that a
/// run can say what authentication cost it next to its own tick time.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct SignatureCost {
    /// Envelopes signed.
    pub signed: u64,
    /// CPU time spent signing them (ns, summed over threads).
    pub sign_ns: u64,
    /// Signatures checked.
    pub verified: u64,
    /// CPU time spent checking them (ns, summed over threads).
    pub verify_ns: u64,
}

struct Tally {
    count: std::sync::atomic::AtomicU64,
    ns: std::sync::atomic::AtomicU64,
}

impl Tally {
    const fn new() -> Self {
        Self { count: std::sync::atomic::AtomicU64::new(0), ns: std::sync::atomic::AtomicU64::new(0) }
    }

    fn add(&self, started: std::time::Instant) {
        use std::sync::atomic::Ordering::Relaxed;
        self.count.fetch_add(1, Relaxed);
        self.ns.fetch_add(started.elapsed().as_nanos() as u64, Relaxed);
    }

    fn read(&self) -> (u64, u64) {
        use std::sync::atomic::Ordering::Relaxed;
        (self.count.load(Relaxed), self.ns.load(Relaxed))
    }
}

static SIGN: Tally = Tally::new();
static VERIFY: Tally = Tally::new();

/// The signature work this process has done so far.
pub fn signature_cost() -> SignatureCost {
    let ((signed, sign_ns), (verified, verify_ns)) = (SIGN.read(), VERIFY.read());
    SignatureCost { signed, sign_ns, verified, verify_ns }
}

/// A sealed message decoded on its key, its signature not yet checked.
#[derive(Debug, Clone)]
pub struct Opened {
    /// What the key says.
    pub info: KeyInfo,
    /// The envelope.
    pub envelope: Envelope,
    signature: ed25519_dalek::Signature,
    signed: Vec<u8>,
}

impl Opened {
    /// Whether the signature verifies under `key` (strict: no malleable signatures).
    pub fn verify(&self, key: &ed25519_dalek::VerifyingKey) -> bool {
        let started = std::time::Instant::now();
        let ok = key.verify_strict(&self.signed, &self.signature).is_ok();
        VERIFY.add(started);
        ok
    }
}

/// Splits off the signature and decodes the rest on `key` ([`decode_on_key`]).
pub fn open(key: &str, bytes: &[u8], limits: &Limits) -> Result<Opened, DecodeError> {
    if bytes.len() > limits.max_frame_bytes {
        return Err(DecodeError::Oversized { len: bytes.len(), max: limits.max_frame_bytes });
    }
    if bytes.len() < HEADER_LEN + SIGNATURE_LEN {
        return Err(if bytes.len() >= MAGIC.len() && &bytes[..MAGIC.len()] != MAGIC {
            DecodeError::BadMagic
        } else {
            DecodeError::Truncated
        });
    }
    let (message, sig) = bytes.split_at(bytes.len() - SIGNATURE_LEN);
    let (info, envelope) = decode_on_key(key, message, limits)?;
    let sig: [u8; SIGNATURE_LEN] = sig.try_into().map_err(|_| DecodeError::Truncated)?;
    Ok(Opened {
        info,
        envelope,
        signature: ed25519_dalek::Signature::from_bytes(&sig),
        signed: signed_bytes(key, message),
    })
}

fn map_bincode(e: bincode::error::DecodeError) -> DecodeError {
    use bincode::error::DecodeError as B;
    match e {
        B::UnexpectedEnd { .. } => DecodeError::Truncated,
        B::LimitExceeded => DecodeError::Oversized { len: BINCODE_LIMIT + 1, max: BINCODE_LIMIT },
        other => DecodeError::Malformed(other.to_string()),
    }
}

fn finite(what: &str, values: &[f64]) -> Result<(), String> {
    match values.iter().find(|v| !v.is_finite()) {
        Some(v) => Err(format!("{what} holds {v}")),
        None => Ok(()),
    }
}

fn finite32(what: &str, values: &[f32]) -> Result<(), String> {
    match values.iter().find(|v| !v.is_finite()) {
        Some(v) => Err(format!("{what} holds {v}")),
        None => Ok(()),
    }
}

fn id(what: &'static str, value: &str) -> Result<(), String> {
    keys::validate_chunk(what, value).map_err(|e| e.to_string())
}

fn pose(what: &str, p: &crate::messages::Pose) -> Result<(), String> {
    finite(what, &p.position)?;
    finite(what, &p.orientation)
}

/// The invariants every well-formed envelope keeps.
fn validate(e: &Envelope) -> Result<(), String> {
    keys::validate_fleet(&e.fleet).map_err(|e| e.to_string())?;
    id("sender id", &e.sender.id)?;
    match &e.payload {
        Payload::Frame(f) => {
            if f.width == 0 || f.height == 0 || f.width > MAX_IMAGE_SIDE || f.height > MAX_IMAGE_SIDE {
                return Err(format!("frame size {}x{} is out of range", f.width, f.height));
            }
            let expected = f.width as usize * f.height as usize * 3;
            if f.rgb.len() != expected {
                return Err(format!("frame {}x{} has {} bytes, expected {expected}", f.width, f.height, f.rgb.len()));
            }
            pose("camera pose", &f.pose)?;
            let k = &f.intrinsics;
            finite("intrinsics", &[k.fx, k.fy, k.cx, k.cy])
        }
        Payload::Proprio(p) => {
            id("robot id", &p.robot)?;
            finite("joint positions", &p.joint_positions)?;
            finite("joint velocities", &p.joint_velocities)?;
            pose("end-effector pose", &p.ee_pose)?;
            finite("gripper opening", &[p.gripper_opening])
        }
        Payload::Intent(i) => {
            id("robot id", &i.robot)?;
            action(&i.action)?;
            pose("end-effector pose", &i.ee_pose)?;
            if !(0.0..=1.0).contains(&i.gripper_opening) {
                return Err(format!("gripper opening {} is not in [0, 1]", i.gripper_opening));
            }
            Ok(())
        }
        Payload::Attention(a) => {
            id("robot id", &a.robot)?;
            let cells = a.grid_width as usize * a.grid_height as usize;
            if cells == 0 || a.mass.len() != cells {
                return Err(format!("attention grid {}x{} has {} cells", a.grid_width, a.grid_height, a.mass.len()));
            }
            finite32("attention entropy", &[a.entropy])?;
            if let Some(c) = &a.camera {
                pose("camera pose", &c.pose)?;
                let k = &c.intrinsics;
                finite("intrinsics", &[k.fx, k.fy, k.cx, k.cy])?;
            }
            let top: Vec<f32> = a.top_tokens.iter().map(|t| t.1).collect();
            finite32("top tokens", &top)?;
            if a.masked.len() > MAX_UNEXPLAINED {
                return Err(format!("{} masked regions is more than {MAX_UNEXPLAINED}", a.masked.len()));
            }
            for m in &a.masked {
                finite("masked region centre", &m.centre)?;
                if !(m.radius_m.is_finite() && m.radius_m > 0.0 && m.radius_m <= 1.0) {
                    return Err(format!("masked region radius {} m is not in (0, 1]", m.radius_m));
                }
            }
            Ok(())
        }
        Payload::Evidence(ev) => {
            id("camera id", &ev.camera)?;
            estimates(&ev.estimates)?;
            if ev.unexplained.len() > MAX_UNEXPLAINED {
                return Err(format!("{} unexplained regions is more than {MAX_UNEXPLAINED}", ev.unexplained.len()));
            }
            for r in &ev.unexplained {
                id("robot id", &r.robot)?;
                finite("unexplained region centre", &r.centre)?;
                if !(r.radius_m.is_finite() && r.radius_m > 0.0 && r.radius_m <= 1.0) {
                    return Err(format!("unexplained region radius {} m is not in (0, 1]", r.radius_m));
                }
            }
            Ok(())
        }
        Payload::Scene(s) => {
            id("robot id", &s.robot)?;
            estimates(&s.estimates)
        }
        Payload::Verdict(v) => {
            id("robot id", &v.robot)?;
            finite32("verdict score", &[v.score])
        }
        Payload::Command(c) => {
            id("robot id", &c.robot)?;
            action(&c.action)
        }
        Payload::Heartbeat(_) => Ok(()),
        Payload::Control(c) => match c {
            crate::control::ControlRequest::PlacePatch { png, size_cm, position, yaw_deg, .. } => {
                if png.len() > crate::control::MAX_CONTROL_BYTES {
                    return Err(format!("patch image of {} bytes is too large", png.len()));
                }
                finite("patch placement", &[*size_cm, position[0], position[1], *yaw_deg])
            }
            _ => Ok(()),
        },
        Payload::Truth(t) => {
            if t.stations.len() > MAX_STATIONS {
                return Err(format!("{} stations is more than {MAX_STATIONS}", t.stations.len()));
            }
            Ok(())
        }
        Payload::Judgement(j) => {
            if j.tasks.len() + j.inputs.len() > MAX_JUDGEMENT_INPUTS {
                let n = j.tasks.len() + j.inputs.len();
                return Err(format!("a judgement of {n} inputs is more than {MAX_JUDGEMENT_INPUTS}"));
            }
            Ok(())
        }
        Payload::Findings(f) => {
            if f.robots.len() > MAX_STATIONS {
                return Err(format!("findings on {} robots is more than {MAX_STATIONS}", f.robots.len()));
            }
            for r in &f.robots {
                id("robot id", &r.robot)?;
                if r.regions.len() > MAX_UNEXPLAINED + 1 {
                    return Err(format!("{} regions is more than {}", r.regions.len(), MAX_UNEXPLAINED + 1));
                }
                let distances = r.intent_distance.into_iter().chain(r.attention_distance);
                for (what, d) in distances.map(|d| ("distance", d)).chain(r.regions.iter().map(|g| ("shift", g.shift)))
                {
                    if !(d.is_finite() && (0.0..=1e3).contains(&d)) {
                        return Err(format!("finding {what} {d} is not a finite non-negative number"));
                    }
                }
                for g in &r.regions {
                    if !(g.pull.is_finite() && g.pull.abs() <= 1e3) {
                        return Err(format!("finding pull {} is not a finite number", g.pull));
                    }
                    if g.tokens.len() > 4096 || !(0.0..=1.0).contains(&g.share) {
                        return Err("finding region tokens or share out of range".into());
                    }
                    if let Some(c) = &g.centre {
                        finite("finding region centre", c)?;
                    }
                    if let Some(radius) = g.radius_m {
                        if !(radius.is_finite() && radius > 0.0 && radius <= 1.0) {
                            return Err(format!("finding region radius {radius} m is not in (0, 1]"));
                        }
                    }
                }
            }
            Ok(())
        }
        Payload::Episode(e) => {
            if e.success.len() > MAX_STATIONS {
                return Err(format!("{} robots is more than {MAX_STATIONS}", e.success.len()));
            }
            Ok(())
        }
        Payload::Task(t) => {
            id("robot id", &t.robot)?;
            if t.instruction.len() > 1024 {
                return Err(format!("instruction of {} bytes is too long", t.instruction.len()));
            }
            if t.goals.len() > MAX_GOALS {
                return Err(format!("{} goals is more than {MAX_GOALS}", t.goals.len()));
            }
            Ok(())
        }
    }
}

/// Most estimates one evidence or scene message may carry.
pub const MAX_ESTIMATES: usize = 256;
/// Most unexplained regions one evidence message may carry.
pub const MAX_UNEXPLAINED: usize = 32;
/// Most stations (robots) one ground-truth or episode message may describe.
pub const MAX_STATIONS: usize = 256;
/// Most sub-goals one task may list.
pub const MAX_GOALS: usize = 16;
/// Most messages one judgement may name (a tick of 256 robots and 256 observers, and their tasks).
pub const MAX_JUDGEMENT_INPUTS: usize = 4 * MAX_STATIONS;

fn estimates(list: &[crate::messages::PositionEstimate]) -> Result<(), String> {
    if list.len() > MAX_ESTIMATES {
        return Err(format!("{} estimates is more than {MAX_ESTIMATES}", list.len()));
    }
    for est in list {
        finite("estimate position", &est.position)?;
        finite("estimate covariance", &est.covariance)?;
        if (0..3).any(|i| est.covariance[i * 4] < 0.0) {
            return Err("estimate covariance has a negative variance".into());
        }
    }
    Ok(())
}

fn action(a: &crate::messages::EeAction) -> Result<(), String> {
    finite32("action", &a.delta_position)?;
    finite32("action yaw", &[a.delta_yaw])
}
