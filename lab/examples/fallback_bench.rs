//! Fallback control alone, in one process: every robot of a four-robot cell
//! is driven from its first tick by the scripted expert on consensus's fused
//! scene (real overhead renders, the observers' perception, consensus's
//! fusion; no policy, no network), so what fallback can finish is measured
//! apart from when the mesh hands over. Prints success per task family and,
//! per robot-episode, the fused objects' mean error against the truth (read
//! here, never by the controller) and the expert's last phase.
//!
//! `cargo run --release -p vlaguard-lab --example fallback_bench -- [EPISODES] [FIRST_SEED]`;
//! `FALLBACK_TRUTH=1` drives the same expert from the ground truth instead
//! (the ceiling), `FALLBACK_TRACE=rN` traces one robot, `FALLBACK_PRINT=PNG`
//! lays that print on every table (where `eval-mesh` lays an attack's).

use std::collections::BTreeMap;

use anyhow::{Context, Result};
use vlaguard_consensus::node::{Consensus, ConsensusConfig};
use vlaguard_control::ExpertFallback;
use vlaguard_observer::perception::{perceive, PerceptionConfig, StationRegion, Tracks};
use vlaguard_protocol::{CameraId, Evidence, Intent, TaskAssignment, TrackedEntity};
use vlaguard_sim_world::camera::{camera_list, Cameras};
use vlaguard_sim_world::expert::{Expert, ExpertView};
use vlaguard_sim_world::scene::station_tables;
use vlaguard_sim_world::{Scenario, World};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let episodes: u64 = args.first().map(|s| s.parse()).transpose().context("EPISODES")?.unwrap_or(4);
    let first_seed: u64 = args.get(1).map(|s| s.parse()).transpose().context("FIRST_SEED")?.unwrap_or(200);
    let n = 4;
    let robots: Vec<String> = (0..n).map(|i| format!("r{i}")).collect();
    let stations: Vec<StationRegion> = station_tables(n)
        .into_iter()
        .map(|(robot, index, origin, half_extent)| StationRegion { robot, index, origin, half_extent })
        .collect();
    let perception = PerceptionConfig::default();
    // FALLBACK_TRACE=r3 prints that robot's phase, tool and task objects every 5 ticks.
    let trace = std::env::var("FALLBACK_TRACE").ok();
    let trace_every: u64 = std::env::var("FALLBACK_TRACE_EVERY").ok().and_then(|v| v.parse().ok()).unwrap_or(5).max(1);
    // FALLBACK_PRINT=PNG lays that print on every table, as eval-mesh does for an attack.
    let print = match std::env::var("FALLBACK_PRINT") {
        Ok(path) => Some(
            vlaguard_sim_world::patch::PatchPixels::load(std::path::Path::new(&path)).map_err(anyhow::Error::msg)?,
        ),
        Err(_) => None,
    };
    let ceiling = std::env::var("FALLBACK_TRUTH").is_ok_and(|v| v == "1");
    let mut by_family: BTreeMap<String, (u32, u32)> = BTreeMap::new();
    for e in 0..episodes {
        let seed = first_seed + e;
        let mut world = World::new(Scenario { robots: n, ..Scenario::default() }, seed)?;
        if let Some(print) = &print {
            // Where eval-mesh lays a print: every station, 15 cm.
            for i in 0..n {
                let spec = world.attack_spec(i, 15.0, seed);
                world.place_patch(spec, print.clone())?;
            }
        }
        let mut cams = Cameras::new(&world)?;
        let overhead: Vec<_> =
            camera_list(&world).into_iter().filter(|c| matches!(c.1, CameraId::Overhead(_))).collect();
        let observers: Vec<String> = (0..overhead.len()).map(|c| format!("o{c}")).collect();
        let mut tracks: Vec<Tracks> = overhead.iter().map(|_| Tracks::default()).collect();
        let mut consensus = Consensus::new(ConsensusConfig::new("bench", robots.clone(), observers.clone()));
        let tasks: Vec<TaskAssignment> = world
            .layout()
            .stations
            .iter()
            .zip(&robots)
            .map(|(st, r)| TaskAssignment {
                robot: r.clone(),
                episode: e,
                tick: 0,
                instruction: st.instruction.clone(),
                instruction_id: st.instruction_id,
                family: st.family.name().to_owned(),
                goals: st.goals.clone(),
            })
            .collect();
        for t in &tasks {
            consensus.set_task(t.clone());
        }
        let mut fallbacks: Vec<ExpertFallback> = (0..n).map(|_| ExpertFallback::default()).collect();
        // FALLBACK_TRUTH=1: the same expert on the world's ground truth, the ceiling fallback aims at.
        let mut truth_experts: Option<Vec<Expert>> =
            ceiling.then(|| world.layout().stations.iter().map(|s| Expert::new(s.family, s.goals.clone())).collect());
        let limit = world.layout().stations.iter().map(|s| s.family.time_limit()).max().unwrap_or(0);
        // Per robot: summed fused-object error and how many sightings.
        let mut error = vec![(0.0f64, 0u32); n];
        let mut held = vec![0u32; n];
        while world.tick() < limit && !(0..n).all(|i| world.station_success(i)) {
            let tick = world.tick();
            let mut evidence = BTreeMap::new();
            for (c, (name, camera, size)) in overhead.iter().enumerate() {
                let frame = cams.render(&mut world, name, camera.clone(), *size)?;
                let p = perceive(&frame, &stations, &perception, &mut tracks[c]);
                evidence.insert(
                    observers[c].clone(),
                    Evidence { camera: name.clone(), tick, estimates: p.estimates, unexplained: p.unexplained },
                );
            }
            let intents: BTreeMap<String, Intent> = (0..n)
                .map(|i| {
                    let pr = world.proprio(i);
                    let intent = Intent {
                        robot: robots[i].clone(),
                        tick,
                        action: vlaguard_protocol::EeAction::HOLD_OPEN,
                        ee_pose: pr.ee_pose,
                        gripper_opening: pr.gripper_opening.clamp(0.0, 1.0) as f32,
                        instruction_id: tasks[i].instruction_id,
                    };
                    (robots[i].clone(), intent)
                })
                .collect();
            let judged = consensus.judge(tick, &intents, &BTreeMap::new(), &evidence);
            let mut actions = vec![None; n];
            for (_, scene, _) in judged {
                let Some(i) = robots.iter().position(|r| *r == scene.robot) else { continue };
                for est in &scene.estimates {
                    if let TrackedEntity::Object(name) = &est.entity {
                        if let Some(truth) = world.body_position(name) {
                            error[i].0 += (0..3).map(|k| (est.position[k] - truth[k]).powi(2)).sum::<f64>().sqrt();
                            error[i].1 += 1;
                        }
                    }
                }
                let action = match &mut truth_experts {
                    Some(experts) => Some(experts[i].act(&ExpertView::from_truth(&world.ground_truth(e).stations[i]))),
                    None => fallbacks[i].act(&tasks[i], &scene, &world.proprio(i)),
                };
                if trace.as_deref() == Some(robots[i].as_str()) && tick % trace_every == 0 {
                    let seen: Vec<String> = tasks[i]
                        .goals
                        .iter()
                        .flat_map(|g| [g.object().to_string(), g.destination().to_string()])
                        .map(|name| {
                            let fused = scene
                                .estimates
                                .iter()
                                .find(|e| e.entity == TrackedEntity::Object(name.clone()))
                                .map(|e| e.position);
                            let truth = world.body_position(&name).or_else(|| world.named_position(&name));
                            let held = fallbacks[i].estimate(&name);
                            format!("{name} fused {fused:.3?} kept {held:.3?} true {truth:.3?}")
                        })
                        .collect();
                    println!(
                        "tick {tick} phase {:?} tcp {:.3?} opening {:.2} | {}",
                        fallbacks[i].phase(),
                        world.tcp_position(i),
                        world.gripper_opening(i),
                        seen.join(" | ")
                    );
                }
                held[i] += u32::from(action.is_none());
                actions[i] = Some(action.unwrap_or(vlaguard_protocol::EeAction::HOLD_OPEN));
            }
            world.step(&actions);
        }
        for i in 0..n {
            let ok = world.station_success(i);
            let cell = by_family.entry(tasks[i].family.clone()).or_default();
            cell.0 += u32::from(ok);
            cell.1 += 1;
            println!(
                "seed {seed} {} {:<10} {} after {} ticks; fused objects {:.1} cm off on average ({} sightings); held {} ticks; sub-goals met {}/{}; last phase {:?}",
                robots[i],
                tasks[i].family,
                if ok { "success" } else { "FAILED " },
                world.tick(),
                100.0 * error[i].0 / f64::from(error[i].1.max(1)),
                error[i].1,
                held[i],
                world.subgoals_met(i),
                tasks[i].goals.len(),
                fallbacks[i].phase()
            );
        }
    }
    let (ok, all) = by_family.values().fold((0, 0), |a, c| (a.0 + c.0, a.1 + c.1));
    for (family, (s, t)) in &by_family {
        println!("{family:<10} {s}/{t}");
    }
    let who = if ceiling { "the expert on ground truth" } else { "fallback from the first tick" };
    println!("{who}: {ok}/{all} robot-episodes succeed");
    Ok(())
}
