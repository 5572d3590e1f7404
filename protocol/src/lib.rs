//! The contract between VLAGuard Mesh nodes: typed messages in a versioned
//! envelope, the key-expression scheme they travel on, a size-limited codec,
//! and the Zenoh configuration every node opens its session with.
//!
//! Nodes depend on this crate and never on each other, so that an agent, an
//! observer or the consensus service can be replaced or restarted alone.

pub mod codec;
pub mod control;
pub mod dataset;
pub mod envelope;
pub mod geometry;
pub mod guard;
pub mod identity;
pub mod keys;
pub mod messages;
pub mod net;
pub mod runtime;
pub mod transport;
pub mod vote;

pub use codec::{decode, encode, open, seal, DecodeError, EncodeError, Limits};
pub use envelope::{Envelope, NodeId, RecordedEnvelope, Role, PROTOCOL_VERSION};
pub use guard::{
    admit_recording, Admitted, AdmittedRecording, Bounds, DropCounts, DropReason, Guard, GuardConfig, Partition,
    ReceiveFaults, SignatureChecks,
};
pub use identity::{FleetIdentity, IdentityError, NodeKey, TrustFile, TrustStore};
pub use keys::{Key, KeyError, KeyInfo, Topic};
pub use messages::*;
pub use net::{NetError, ZenohConfigBuilder, ZenohMode};
pub use runtime::{Inbox, NodeIdentity, NodeRuntime};
pub use vote::{quorum, ReplicaVotes};
