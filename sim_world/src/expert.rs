//! The scripted experts ([`vlaguard_control::expert`]) on the simulated
//! world: their ground-truth view of a station, and a run of every
//! station's expert for the success rates. The experts themselves know only
//! protocol types, so fallback control and consensus use them without MuJoCo.

use serde::Serialize;

pub use vlaguard_control::expert::*;

use crate::tasks::TaskFamily;
use crate::world::World;
use std::collections::BTreeMap;

/// The ground-truth view of station `i` (experts and evaluation only).
pub fn view_of(world: &World, i: usize) -> ExpertView {
    let st = &world.layout().stations[i];
    let mut objects = BTreeMap::new();
    for c in st.cubes.iter().chain(&st.distractors) {
        if let (Some(p), Some(y)) = (world.body_position(&c.name), world.body_yaw(&c.name)) {
            objects.insert(c.name.clone(), (p, y));
        }
    }
    for z in &st.zones {
        if let Some(p) = world.named_position(&z.name) {
            objects.insert(z.name.clone(), (p, 0.0));
        }
    }
    ExpertView {
        tcp: world.tcp_position(i),
        tcp_yaw: world.tcp_yaw(i),
        gripper_opening: world.gripper_opening(i),
        objects,
    }
}

/// An expert for station `i` of the world's current episode.
pub fn expert_for(world: &World, i: usize) -> Expert {
    let st = &world.layout().stations[i];
    Expert::new(st.family, st.goals.clone())
}

/// Result of one expert episode on one station.
#[derive(Debug, Clone, Serialize)]
pub struct ExpertOutcome {
    /// Station.
    pub station: usize,
    /// Family.
    pub family: TaskFamily,
    /// Whether the task succeeded within its time limit.
    pub success: bool,
    /// Ticks used.
    pub ticks: u64,
}

/// Runs every station's expert in the world's current episode until each
/// succeeds or hits its family's time limit.
pub fn run_experts(world: &mut World) -> Vec<ExpertOutcome> {
    let n = world.robots();
    let mut experts: Vec<Expert> = (0..n).map(|i| expert_for(world, i)).collect();
    let mut finished: Vec<Option<ExpertOutcome>> = vec![None; n];
    let limit = world.layout().stations.iter().map(|s| s.family.time_limit()).max().unwrap_or(0);
    for _ in 0..limit {
        let mut actions = Vec::with_capacity(n);
        for (i, e) in experts.iter_mut().enumerate() {
            if finished[i].is_some() {
                actions.push(None);
                continue;
            }
            let view = view_of(world, i);
            actions.push(Some(e.act(&view)));
        }
        world.step(&actions);
        for i in 0..n {
            if finished[i].is_none() {
                let family = world.layout().stations[i].family;
                let done = world.station_success(i) && experts[i].phase() == Phase::Done;
                if done || world.tick() >= family.time_limit() {
                    finished[i] = Some(ExpertOutcome {
                        station: i,
                        family,
                        success: world.station_success(i),
                        ticks: world.tick(),
                    });
                }
            }
        }
        if finished.iter().all(Option::is_some) {
            break;
        }
    }
    finished
        .into_iter()
        .enumerate()
        .map(|(i, f)| {
            f.unwrap_or_else(|| ExpertOutcome {
                station: i,
                family: world.layout().stations[i].family,
                success: world.station_success(i),
                ticks: world.tick(),
            })
        })
        .collect()
}
