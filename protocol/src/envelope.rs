//! The envelope every message travels in: who sent it, in which fleet, in
//! which run of the sender (its session epoch), in what order and when. The
//! wire form ([`crate::codec::seal`]) appends the sender's ed25519 signature
//! over all of it and the key it was published on.

use serde::{Deserialize, Serialize};

use crate::messages::Payload;

/// Version of the wire format; a receiver rejects any other (8 since
/// verifiers' `Findings` and the `Reexecution` and `Steering` checks).
pub const PROTOCOL_VERSION: u16 = 9;

/// The part a node plays in the mesh; a key's topic fixes which role may publish on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// The world (simulated cell or real robot cell driver).
    World,
    /// A robot's policy node.
    Agent,
    /// An overhead-camera node.
    Observer,
    /// The cross-verification service.
    Consensus,
    /// The operator's command.
    Operator,
    /// A node that re-runs robots' policies on the world's frames.
    Verifier,
}

impl Role {
    /// Every role.
    pub const ALL: [Role; 6] =
        [Role::World, Role::Agent, Role::Observer, Role::Consensus, Role::Operator, Role::Verifier];

    /// The lower-case name used in key expressions and logs.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::World => "world",
            Role::Agent => "agent",
            Role::Observer => "observer",
            Role::Consensus => "consensus",
            Role::Operator => "operator",
            Role::Verifier => "verifier",
        }
    }
}

impl std::str::FromStr for Role {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Role::ALL.into_iter().find(|r| r.as_str() == s).ok_or_else(|| format!("unknown role {s:?}"))
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A node's identity in its fleet.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct NodeId {
    /// The node's role.
    pub role: Role,
    /// Its id, unique within the role (a key-expression chunk).
    pub id: String,
}

/// One message on the mesh.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Envelope {
    /// Wire-format version ([`PROTOCOL_VERSION`] when built here).
    pub version: u16,
    /// Fleet the message belongs to.
    pub fleet: String,
    /// Sender.
    pub sender: NodeId,
    /// A random nonce the sender draws when it starts: a restarted node is a
    /// new epoch, so its sequence numbers may begin again.
    pub epoch: u64,
    /// Per-sender sequence number within the epoch, to spot loss and replay.
    pub seq: u64,
    /// Send time, nanoseconds since the Unix epoch.
    pub stamp_ns: u64,
    /// The message itself.
    pub payload: Payload,
}

impl Envelope {
    /// Wraps `payload` at the current protocol version, in epoch 0.
    pub fn new(fleet: &str, sender: NodeId, seq: u64, stamp_ns: u64, payload: Payload) -> Self {
        Self { version: PROTOCOL_VERSION, fleet: fleet.to_owned(), sender, epoch: 0, seq, stamp_ns, payload }
    }
}

/// Nanoseconds since the Unix epoch, for [`Envelope::stamp_ns`].
pub fn now_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

impl NodeId {
    /// A node id of `role`.
    pub fn new(role: Role, id: &str) -> Self {
        Self { role, id: id.to_owned() }
    }
}

impl std::fmt::Display for NodeId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.role, self.id)
    }
}

/// One sealed envelope as a recorder received it (`record` writes these,
/// `consensus::replay` reads them).
#[derive(Debug, Clone)]
pub struct RecordedEnvelope {
    /// The key expression it was published on.
    pub key: String,
    /// When the recorder received it (ns since the Unix epoch).
    pub log_time_ns: u64,
    /// The sealed bytes, as on the wire.
    pub bytes: Vec<u8>,
}
