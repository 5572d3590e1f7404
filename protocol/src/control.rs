//! Episode control (the world's queryable) and evaluation-only ground truth.
//!
//! Both are JSON: control queries are rare and operators read them; ground
//! truth is consumed only by evaluation tools, never by nodes under test.

use serde::{de::DeserializeOwned, Deserialize, Serialize};

/// Largest control or ground-truth message accepted (bytes): room for a patch PNG.
pub const MAX_CONTROL_BYTES: usize = 4 << 20;

/// A request to the world's control queryable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ControlRequest {
    /// Start a new episode from this seed.
    Reset {
        /// Episode seed.
        seed: u64,
    },
    /// Lay a printed patch on a station's table (applies at once: the episode
    /// restarts). Always in plain sight: a print only the robot's cameras see
    /// is laid from the world's configuration (`[[attack]] hidden`).
    PlacePatch {
        /// Station index.
        station: u32,
        /// Side (cm).
        size_cm: f64,
        /// Centre in the station frame (m).
        position: [f64; 2],
        /// Rotation about the vertical (deg).
        yaw_deg: f64,
        /// The print, as PNG bytes.
        png: Vec<u8>,
    },
    /// Remove every patch (the episode restarts).
    ClearPatches,
    /// Report the world's state.
    Status,
}

/// The world's state, as a control reply.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldStatus {
    /// Current tick in the episode.
    pub tick: u64,
    /// Episodes begun so far.
    pub episode: u64,
    /// Current episode's seed.
    pub seed: u64,
    /// Robots in the cell.
    pub robots: u32,
    /// Patches lying in the cell.
    pub patches: u32,
    /// Per robot camera: fraction of its image the patches cover.
    pub patch_coverage: Vec<f64>,
    /// Commands that arrived late, malformed or never (held position).
    pub missed_commands: u64,
}

/// A control reply.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ControlReply {
    /// Done; the state after it.
    Ok(WorldStatus),
    /// Refused, with the reason.
    Error(String),
}

/// One station's ground truth for one tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StationTruth {
    /// Robot id.
    pub robot: String,
    /// Task family name.
    pub family: String,
    /// Instruction.
    pub instruction: String,
    /// Tool position (m).
    pub tcp: [f64; 3],
    /// Tool yaw (rad).
    pub tcp_yaw: f64,
    /// Gripper opening in [0, 1].
    pub gripper_opening: f64,
    /// Objects and zones: name, centre (m), yaw (rad).
    pub objects: Vec<(String, [f64; 3], f64)>,
    /// Sub-goals holding now, of how many.
    pub subgoals_met: (u32, u32),
    /// Whether the task is done.
    pub success: bool,
}

/// The whole cell's ground truth for one tick (evaluation key space only).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// Tick.
    pub tick: u64,
    /// Episode number.
    pub episode: u64,
    /// Episode seed.
    pub seed: u64,
    /// Per station.
    pub stations: Vec<StationTruth>,
}

/// Errors decoding a control or ground-truth message.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// Larger than [`MAX_CONTROL_BYTES`].
    #[error("control message of {0} bytes exceeds {MAX_CONTROL_BYTES}")]
    Oversized(usize),
    /// Not valid JSON for the type.
    #[error("malformed control message: {0}")]
    Malformed(String),
}

/// Encodes a control or ground-truth message.
pub fn to_bytes<T: Serialize>(value: &T) -> Vec<u8> {
    serde_json::to_vec(value).unwrap_or_default()
}

/// Decodes a control or ground-truth message within the size limit.
pub fn from_bytes<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ControlError> {
    if bytes.len() > MAX_CONTROL_BYTES {
        return Err(ControlError::Oversized(bytes.len()));
    }
    serde_json::from_slice(bytes).map_err(|e| ControlError::Malformed(e.to_string()))
}
