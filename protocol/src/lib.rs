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
pub mod keys;
pub mod messages;
pub mod net;

pub use codec::{decode, encode, DecodeError, EncodeError, Limits};
pub use envelope::{Envelope, NodeId, Role, Signature, PROTOCOL_VERSION};
pub use keys::{Key, KeyError, KeyInfo, Topic};
pub use messages::*;
pub use net::{NetError, ZenohConfigBuilder, ZenohMode};
