//! The envelope every message travels in: who sent it, in which fleet, in
//! what order, when, and (later) signed by whom.

use serde::{Deserialize, Serialize};

use crate::messages::Payload;

/// Version of the wire format; a receiver rejects any other.
pub const PROTOCOL_VERSION: u16 = 3;

/// The part a node plays in the mesh; a key's topic fixes which role may publish on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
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
}

impl Role {
    /// The lower-case name used in key expressions and logs.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::World => "world",
            Role::Agent => "agent",
            Role::Observer => "observer",
            Role::Consensus => "consensus",
            Role::Operator => "operator",
        }
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A node's identity in its fleet.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct NodeId {
    /// The node's role.
    pub role: Role,
    /// Its id, unique within the role (a key-expression chunk).
    pub id: String,
}

/// Room for a message signature (filled in by the security work).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Signature {
    /// Which key signed.
    pub key_id: String,
    /// The signature bytes.
    pub bytes: Vec<u8>,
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
    /// Per-sender sequence number, to spot loss and replay.
    pub seq: u64,
    /// Send time, nanoseconds since the Unix epoch.
    pub stamp_ns: u64,
    /// The message itself.
    pub payload: Payload,
    /// Signature over the rest, when the fleet signs messages.
    pub signature: Option<Signature>,
}

impl Envelope {
    /// Wraps `payload` at the current protocol version, unsigned.
    pub fn new(fleet: &str, sender: NodeId, seq: u64, stamp_ns: u64, payload: Payload) -> Self {
        Self {
            version: PROTOCOL_VERSION,
            fleet: fleet.to_owned(),
            sender,
            seq,
            stamp_ns,
            payload,
            signature: None,
        }
    }
}

/// Nanoseconds since the Unix epoch, for [`Envelope::stamp_ns`].
pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}
