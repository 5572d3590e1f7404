//! The on-disk demonstration dataset: what `sim_world` records from its
//! experts and the agent's training reads. Compact (RGB8 frames, f32
//! features), versioned, and size-checked on load like any network input.

use std::io::{Read, Write};
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::messages::{EeAction, GripperCommand, Proprio};

const MAGIC: &[u8; 4] = b"VLGD";
const VERSION: u16 = 2;
/// Largest dataset file accepted (bytes).
pub const MAX_DATASET_BYTES: usize = 4 << 30;

/// Proprioception features per sample: 5 arm joints, 2 fingers, gripper opening.
pub const PROPRIO_FEATURES: usize = 8;
/// Action label per sample: position delta / 0.025 m (3), yaw delta / 0.25 rad, gripper (1 = close).
pub const ACTION_FEATURES: usize = 5;

/// One (frame, instruction, proprioception, expert action) sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoSample {
    /// Episode index within the dataset.
    pub episode: u32,
    /// Tick within the episode.
    pub tick: u32,
    /// Task family index (pick_place, stack, push, sort).
    pub family: u8,
    /// Index into [`DemoDataset::instructions`].
    pub instruction: u32,
    /// Robot camera image, RGB8, `image_size` square.
    #[serde(with = "serde_bytes")]
    pub image: Vec<u8>,
    /// Proprioception features.
    pub proprio: [f32; PROPRIO_FEATURES],
    /// The expert's action for this state (normalized).
    pub action: [f32; ACTION_FEATURES],
    /// Where in the image (x, y as fractions of its side) the object the
    /// expert is working on appears; [-1, -1] when none or out of view.
    /// Training teaches the action queries to look there.
    pub focus: [f32; 2],
}

/// The `focus` of a sample with nothing to look at.
pub const NO_FOCUS: [f32; 2] = [-1.0, -1.0];

/// A recorded dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoDataset {
    /// Image side (pixels).
    pub image_size: u32,
    /// Instruction texts.
    pub instructions: Vec<String>,
    /// Samples, in episode order.
    pub samples: Vec<DemoSample>,
    /// How it was recorded (seed, episodes, noise), free text.
    pub provenance: String,
}

/// Problems reading or writing a dataset.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// File system.
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    /// Not a dataset, another version, or corrupt.
    #[error("{path} is not a valid dataset: {message}")]
    Invalid { path: String, message: String },
}

impl DemoDataset {
    /// Writes the dataset.
    pub fn save(&self, path: &Path) -> Result<(), DatasetError> {
        let io = |e: std::io::Error| DatasetError::Io { path: path.display().to_string(), message: e.to_string() };
        let body = bincode::serde::encode_to_vec(self, bincode::config::standard())
            .map_err(|e| DatasetError::Invalid { path: path.display().to_string(), message: e.to_string() })?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let mut f = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
        f.write_all(MAGIC).map_err(io)?;
        f.write_all(&VERSION.to_le_bytes()).map_err(io)?;
        f.write_all(&body).map_err(io)?;
        f.flush().map_err(io)
    }

    /// Reads and checks a dataset.
    pub fn load(path: &Path) -> Result<Self, DatasetError> {
        let p = path.display().to_string();
        let io = |e: std::io::Error| DatasetError::Io { path: p.clone(), message: e.to_string() };
        let invalid = |m: String| DatasetError::Invalid { path: p.clone(), message: m };
        let len = std::fs::metadata(path).map_err(io)?.len() as usize;
        if len > MAX_DATASET_BYTES {
            return Err(invalid(format!("{len} bytes exceeds {MAX_DATASET_BYTES}")));
        }
        let mut bytes = Vec::with_capacity(len);
        std::fs::File::open(path).map_err(io)?.read_to_end(&mut bytes).map_err(io)?;
        if bytes.len() < 6 || &bytes[..4] != MAGIC {
            return Err(invalid("bad magic bytes".into()));
        }
        let version = u16::from_le_bytes([bytes[4], bytes[5]]);
        if version != VERSION {
            return Err(invalid(format!("version {version}, expected {VERSION}")));
        }
        let (ds, used): (DemoDataset, usize) = bincode::serde::decode_from_slice(
            &bytes[6..],
            bincode::config::standard().with_limit::<MAX_DATASET_BYTES>(),
        )
        .map_err(|e| invalid(e.to_string()))?;
        if used != bytes.len() - 6 {
            return Err(invalid("trailing bytes".into()));
        }
        let img = (ds.image_size * ds.image_size * 3) as usize;
        for (i, s) in ds.samples.iter().enumerate() {
            if s.image.len() != img || s.instruction as usize >= ds.instructions.len() {
                return Err(invalid(format!("sample {i} has a bad image size or instruction index")));
            }
            if s.proprio.iter().chain(&s.action).chain(&s.focus).any(|v| !v.is_finite()) {
                return Err(invalid(format!("sample {i} holds a non-finite number")));
            }
        }
        Ok(ds)
    }
}

impl DemoDataset {
    /// One dataset from several (expert demonstrations plus DAgger rounds,
    /// say): episodes are renumbered to stay distinct, instructions shared.
    pub fn merge(parts: Vec<DemoDataset>) -> Result<Self, DatasetError> {
        let mut parts = parts.into_iter();
        let Some(mut merged) = parts.next() else {
            return Err(DatasetError::Invalid { path: "(merge)".into(), message: "no datasets to merge".into() });
        };
        for part in parts {
            if part.image_size != merged.image_size {
                return Err(DatasetError::Invalid {
                    path: "(merge)".into(),
                    message: format!("images of {} px and {} px cannot be mixed", merged.image_size, part.image_size),
                });
            }
            if part.samples.iter().any(|s| s.instruction as usize >= part.instructions.len()) {
                return Err(DatasetError::Invalid {
                    path: "(merge)".into(),
                    message: "a sample's instruction index is out of range".into(),
                });
            }
            let base = merged.samples.iter().map(|s| s.episode + 1).max().unwrap_or(0);
            let remap: Vec<u32> = part
                .instructions
                .iter()
                .map(|text| match merged.instructions.iter().position(|t| t == text) {
                    Some(i) => i as u32,
                    None => {
                        merged.instructions.push(text.clone());
                        (merged.instructions.len() - 1) as u32
                    }
                })
                .collect();
            merged.samples.extend(part.samples.into_iter().map(|mut s| {
                s.episode += base;
                s.instruction = remap[s.instruction as usize];
                s
            }));
            merged.provenance = format!("{} + {}", merged.provenance, part.provenance);
        }
        Ok(merged)
    }
}

/// Position deltas are stored divided by this (m).
pub const POSITION_SCALE: f64 = 0.025;
/// Yaw deltas are stored divided by this (rad).
pub const YAW_SCALE: f64 = 0.25;

/// The policy's proprioception features from a `Proprio` message.
pub fn proprio_features(p: &Proprio) -> [f32; PROPRIO_FEATURES] {
    let mut f = [0f32; PROPRIO_FEATURES];
    for (k, v) in p.joint_positions.iter().take(PROPRIO_FEATURES - 1).enumerate() {
        f[k] = *v as f32;
    }
    // Finger slides are ~0-0.045 m: scale them to ~0-1 like the opening.
    for v in &mut f[5..7] {
        *v /= 0.045;
    }
    f[PROPRIO_FEATURES - 1] = p.gripper_opening as f32;
    f
}

/// The normalized label of an action.
pub fn action_label(a: &EeAction) -> [f32; ACTION_FEATURES] {
    [
        (a.delta_position[0] as f64 / POSITION_SCALE) as f32,
        (a.delta_position[1] as f64 / POSITION_SCALE) as f32,
        (a.delta_position[2] as f64 / POSITION_SCALE) as f32,
        (a.delta_yaw as f64 / YAW_SCALE) as f32,
        if a.gripper == GripperCommand::Close { 1.0 } else { 0.0 },
    ]
}

/// The action a normalized prediction stands for (gripper closes above 0.5 / logit 0).
pub fn action_from_prediction(pred: &[f32; ACTION_FEATURES], gripper_is_logit: bool) -> EeAction {
    let close = if gripper_is_logit { pred[4] > 0.0 } else { pred[4] > 0.5 };
    EeAction {
        delta_position: [
            (pred[0] as f64 * POSITION_SCALE) as f32,
            (pred[1] as f64 * POSITION_SCALE) as f32,
            (pred[2] as f64 * POSITION_SCALE) as f32,
        ],
        delta_yaw: (pred[3] as f64 * YAW_SCALE) as f32,
        gripper: if close { GripperCommand::Close } else { GripperCommand::Open },
    }
}
