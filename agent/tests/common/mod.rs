//! Shared fixtures of the agent crate's tests: a tiny policy and a small
//! synthetic dataset (episodes of 8 consecutive ticks).
#![allow(dead_code)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vlaguard_agent::policy::checkpoint::LoadedPolicy;
use vlaguard_agent::policy::PolicyConfig;
use vlaguard_protocol::dataset::{DemoDataset, DemoSample};

/// The words of the test instructions.
pub fn vocab() -> Vec<String> {
    ["put", "the", "red", "blue", "cube", "in", "zone"].iter().map(|s| s.to_string()).collect()
}

/// Frames with a few coloured blocks on a grey table.
pub fn dataset(side: u32, n: u32) -> DemoDataset {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let samples = (0..n)
        .map(|i| {
            let mut image = vec![140u8; (side * side * 3) as usize];
            for _ in 0..3 {
                let (x0, y0, c) = (rng.gen_range(0..side - 5), rng.gen_range(0..side - 5), rng.gen_range(0..3));
                for y in y0..y0 + 5 {
                    for x in x0..x0 + 5 {
                        image[((y * side + x) * 3 + c) as usize] = 250;
                    }
                }
            }
            DemoSample {
                episode: i / 8,
                tick: i % 8,
                family: 0,
                instruction: i % 2,
                image,
                proprio: [0.1; 8],
                action: [0.2, -0.1, 0.0, 0.0, 0.0],
                focus: [0.5, 0.5],
            }
        })
        .collect();
    DemoDataset {
        image_size: side,
        instructions: vec!["put the red cube in the zone".into(), "put the blue cube in the zone".into()],
        samples,
        provenance: "test".into(),
    }
}

/// A tiny policy, the same weights on every call.
pub fn tiny_policy() -> LoadedPolicy {
    // libtorch's initialisation draws from one process-wide generator: build
    // one policy at a time so every test gets the same weights.
    static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = INIT.lock().unwrap_or_else(|e| e.into_inner());
    let cfg = PolicyConfig { image_size: 48, ..PolicyConfig::tiny() };
    LoadedPolicy::fresh(cfg, vocab(), 4).unwrap()
}
