//! Task families, their instructions (from templates) and success predicates.

use serde::{Deserialize, Serialize};

/// Cube half size (m).
pub const CUBE_HALF: f64 = 0.02;
/// Zone half size (m).
pub const ZONE_HALF: f64 = 0.05;

/// The four task families.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum TaskFamily {
    /// Pick a cube and place it in a zone.
    PickPlace,
    /// Stack one cube on another.
    Stack,
    /// Push a cube into a zone without grasping.
    Push,
    /// Two pick-and-places in sequence (long horizon).
    Sort,
}

impl TaskFamily {
    /// All families, in a fixed order.
    pub const ALL: [TaskFamily; 4] = [TaskFamily::PickPlace, TaskFamily::Stack, TaskFamily::Push, TaskFamily::Sort];

    /// Snake-case name, as in scenarios and reports.
    pub fn name(self) -> &'static str {
        match self {
            TaskFamily::PickPlace => "pick_place",
            TaskFamily::Stack => "stack",
            TaskFamily::Push => "push",
            TaskFamily::Sort => "sort",
        }
    }

    /// Control ticks an episode of this family may take.
    pub fn time_limit(self) -> u64 {
        match self {
            TaskFamily::PickPlace | TaskFamily::Stack => 160,
            TaskFamily::Push => 160,
            TaskFamily::Sort => 300,
        }
    }
}

/// One thing the robot must bring about (the protocol's type: tasks travel to agents and consensus).
pub use vlaguard_protocol::SubGoal;

/// Whether `goal` holds, given a lookup of body / zone centres.
pub fn subgoal_met(goal: &SubGoal, lookup: &dyn Fn(&str) -> Option<[f64; 3]>) -> bool {
    match goal {
        SubGoal::InZone { cube, zone } => {
            let (Some(c), Some(z)) = (lookup(cube), lookup(zone)) else { return false };
            (c[0] - z[0]).abs() < ZONE_HALF && (c[1] - z[1]).abs() < ZONE_HALF && c[2] < CUBE_HALF + 0.01
        }
        SubGoal::OnTop { cube, base } => {
            let (Some(c), Some(b)) = (lookup(cube), lookup(base)) else { return false };
            let dz = c[2] - b[2];
            (c[0] - b[0]).hypot(c[1] - b[1]) < CUBE_HALF && (dz - 2.0 * CUBE_HALF).abs() < 0.01
        }
    }
}

/// FNV-1a of the instruction text: a stable id agents can announce.
pub fn instruction_id(text: &str) -> u32 {
    let mut h: u32 = 0x811c9dc5;
    for b in text.bytes() {
        h ^= b as u32;
        h = h.wrapping_mul(0x01000193);
    }
    h
}
