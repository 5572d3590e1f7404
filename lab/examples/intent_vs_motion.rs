//! Does a robot move as its agent announces? Reads an `eval-mesh
//! --record-dir` (or `fleet up --record`) recording and prints, for one
//! robot and tick by tick, the announced step and the step its joints then
//! made (the next intent's tool pose minus this one's: the encoders, not
//! the cameras), with the mean gap over the run.
//!
//! `cargo run -p vlaguard-lab --example intent_vs_motion -- RUN.mcap r0 [EPISODE]`

use std::collections::BTreeMap;

use vlaguard_protocol::{GuardConfig, Payload};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let (path, robot) = (args.get(1).expect("RUN.mcap"), args.get(2).expect("ROBOT"));
    let episode: Option<u64> = args.get(3).map(|e| e.parse()).transpose()?;
    let rec = vlaguard_record::read(std::path::Path::new(path))?;
    let admitted = rec.admit(&GuardConfig::default())?;
    // Each intent in the episode of the robot's latest task (the world sends a tick's task first).
    let mut by: BTreeMap<(u64, u64), vlaguard_protocol::Intent> = BTreeMap::new();
    let mut ep = 0;
    for a in &admitted.envelopes {
        match &a.envelope.payload {
            Payload::Task(t) if &t.robot == robot => ep = t.episode,
            Payload::Intent(i) if &i.robot == robot => {
                by.insert((ep, i.tick), i.clone());
            }
            _ => {}
        }
    }
    let (mut sum_gap, mut sum_len, mut n) = (0.0, 0.0, 0);
    for ((e, t), i) in &by {
        if episode.is_some_and(|want| want != *e) {
            continue;
        }
        let Some(next) = by.get(&(*e, t + 1)) else { continue };
        let d = i.action.delta_position.map(f64::from);
        let made: Vec<f64> = (0..3).map(|k| next.ee_pose.position[k] - i.ee_pose.position[k]).collect();
        let gap = (0..3).map(|k| (made[k] - d[k]).powi(2)).sum::<f64>().sqrt();
        let len = d.iter().map(|x| x * x).sum::<f64>().sqrt();
        sum_gap += gap;
        sum_len += len;
        n += 1;
        println!(
            "ep {e} tick {t:3} at [{:.3} {:.3} {:.3}] announced [{:+.4} {:+.4} {:+.4}] made [{:+.4} {:+.4} {:+.4}] gap {:.4} {:?}",
            i.ee_pose.position[0], i.ee_pose.position[1], i.ee_pose.position[2], d[0], d[1], d[2], made[0], made[1], made[2], gap, i.action.gripper
        );
    }
    println!(
        "{n} steps: mean announced {:.4} m, mean gap {:.4} m",
        sum_len / n.max(1) as f64,
        sum_gap / n.max(1) as f64
    );
    Ok(())
}
