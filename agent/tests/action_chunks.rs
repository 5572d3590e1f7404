//! Action chunks (labels from an episode's next ticks, the runner's blend of
//! overlapping chunks) and starting a changed policy from a checkpoint's
//! weights (a chunked head, a larger image); averaged weights in training.

mod common;

use tch::Tensor;
use vlaguard_agent::frames::FrameSet;
use vlaguard_agent::policy::checkpoint::{images_to_tensor, LoadedPolicy};
use vlaguard_agent::policy::PolicyConfig;
use vlaguard_agent::runner::PolicyRunner;
use vlaguard_protocol::dataset::action_from_prediction;

#[test]
fn chunk_labels_are_the_episodes_next_ticks_and_stop_at_its_end() {
    let mut ds = common::dataset(16, 12); // episodes 0 (ticks 0..7) and 1 (ticks 0..3)
    for (i, s) in ds.samples.iter_mut().enumerate() {
        s.action = [i as f32, 0.0, 0.0, 0.0, 1.0];
    }
    let set = FrameSet::new(&ds, |_| true);
    let (labels, mask) = set.chunk_targets(3);
    assert_eq!(labels.size(), [12, 3, 5]);
    let first = |i: i64, j: i64| labels.double_value(&[i, j, 0]);
    let m = |i: i64, j: i64| mask.double_value(&[i, j]);
    // Sample 2 (episode 0, tick 2): ticks 2, 3, 4.
    assert_eq!((first(2, 0), first(2, 1), first(2, 2)), (2.0, 3.0, 4.0));
    // Sample 6 (tick 6 of 0..7): tick 7 exists, the third step would be episode 1's first tick.
    assert_eq!((m(6, 0), m(6, 1), m(6, 2)), (1.0, 1.0, 0.0));
    assert_eq!(first(6, 2), 0.0, "a missing step's label is zeroed");
    // Episode 1's last sample has only itself.
    assert_eq!((m(11, 0), m(11, 1), m(11, 2)), (1.0, 0.0, 0.0));
}

fn chunked_policy(k: i64) -> LoadedPolicy {
    let cfg = PolicyConfig { image_size: 48, action_chunk: k, ..PolicyConfig::tiny() };
    LoadedPolicy::fresh(cfg, common::vocab(), 7).unwrap()
}

/// The raw chunk [K][5] the network predicts for one observation.
fn raw_chunk(p: &LoadedPolicy, rgb: &[u8], text: &str, proprio: &[f32; 8]) -> Vec<Vec<f32>> {
    let (tokens, padding) = p.encode_instructions(&[text]);
    let images = images_to_tensor(&[rgb], 48);
    let out = tch::no_grad(|| p.net.forward(&images, &tokens, &padding, &Tensor::from_slice(proprio).view([1, 8])));
    let k = p.meta.model.action_chunk;
    (0..k).map(|j| Vec::<f32>::try_from(out.action_chunk.get(0).get(j)).unwrap()).collect()
}

#[test]
fn the_runner_blends_overlapping_chunks_and_forgets_them_on_reset() {
    let policy = chunked_policy(4);
    let frames: Vec<Vec<u8>> = (0..2).map(|i| vec![(60 + 90 * i) as u8; 48 * 48 * 3]).collect();
    let text = "put the red cube in the zone";
    let proprio = [0.1f32; 8];
    let c0 = raw_chunk(&policy, &frames[0], text, &proprio);
    let c1 = raw_chunk(&policy, &frames[1], text, &proprio);
    let decay = 0.5f32;
    let mut runner = PolicyRunner::new(policy).with_chunk_blend_decay(decay);
    let to_action = |v: &[f32]| {
        let mut a = [0f32; 5];
        a.copy_from_slice(v);
        action_from_prediction(&a, true)
    };
    // Tick 0: only the first chunk's step 0.
    let d0 = runner.act(&frames[0], text, &proprio).unwrap();
    assert_eq!(d0.action, to_action(&c0[0]));
    // Tick 1: the new chunk's step 0 (weight 1) with the old chunk's step 1 (weight e^-decay).
    let d1 = runner.act(&frames[1], text, &proprio).unwrap();
    let w = (-decay).exp();
    let blended: Vec<f32> = (0..5).map(|i| (c1[0][i] + w * c0[1][i]) / (1.0 + w)).collect();
    let expect = to_action(&blended);
    for (got, want) in d1.action.delta_position.iter().zip(expect.delta_position) {
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
    }
    assert_ne!(d1.action, to_action(&c1[0]), "the older chunk must count");
    // After a reset the history is gone: tick 0 again.
    runner.reset();
    let d2 = runner.act(&frames[1], text, &proprio).unwrap();
    assert_eq!(d2.action, to_action(&c1[0]));
}

#[test]
fn a_chunked_policy_starts_from_a_one_step_checkpoint() {
    let one_step = chunked_policy(1);
    let dir = std::env::temp_dir().join(format!("vlaguard_chunk_init_{}", std::process::id()));
    one_step.save(&dir).unwrap();
    let mut chunked = chunked_policy(3);
    let t = chunked.init_from(&dir).unwrap();
    assert_eq!(t.repeated, vec!["action.head_out.bias".to_string(), "action.head_out.weight".to_string()]);
    assert!(t.fresh.is_empty(), "fresh: {:?}", t.fresh);
    // Every chunk step starts as the one-step policy's action.
    let rgb = vec![120u8; 48 * 48 * 3];
    let text = "put the blue cube in the zone";
    let proprio = [0.2f32; 8];
    let one = raw_chunk(&one_step, &rgb, text, &proprio);
    for step in raw_chunk(&chunked, &rgb, text, &proprio) {
        for (a, b) in step.iter().zip(&one[0]) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }
    // A checkpoint over other words is refused by name.
    let other =
        LoadedPolicy::fresh(PolicyConfig { image_size: 48, ..PolicyConfig::tiny() }, vec!["push".into()], 1).unwrap();
    let other_dir = dir.with_extension("other");
    other.save(&other_dir).unwrap();
    let err = chunked.init_from(&other_dir).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(err.contains("vocabulary"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&other_dir);
}

#[test]
fn a_policy_for_larger_images_starts_from_a_smaller_ones_weights() {
    let small =
        LoadedPolicy::fresh(PolicyConfig { image_size: 32, ..PolicyConfig::tiny() }, common::vocab(), 3).unwrap();
    let dir = std::env::temp_dir().join(format!("vlaguard_grid_init_{}", std::process::id()));
    small.save(&dir).unwrap();
    let mut large =
        LoadedPolicy::fresh(PolicyConfig { image_size: 48, ..PolicyConfig::tiny() }, common::vocab(), 4).unwrap();
    let t = large.init_from(&dir).unwrap();
    // 4x4 visual tokens become 6x6: their position embeddings are resized, the rest copied.
    assert_eq!(t.resized, vec!["vision.pos".to_string()]);
    assert!(t.fresh.is_empty() && t.repeated.is_empty(), "{t:?}");
    let vars = (small.vars.variables(), large.vars.variables());
    let (a, b) = (&vars.0["vision.pos"], &vars.1["vision.pos"]);
    assert_eq!(b.size(), [1, 36, a.size()[2]]);
    let (ma, mb) = (a.mean(tch::Kind::Float).double_value(&[]), b.mean(tch::Kind::Float).double_value(&[]));
    assert!((ma - mb).abs() < 0.01, "a bilinear resize keeps the mean: {ma} vs {mb}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Sum of squared differences between two policies' variables.
fn distance(a: &LoadedPolicy, b: &LoadedPolicy) -> f64 {
    let bv = b.vars.variables();
    a.vars.variables().iter().map(|(n, t)| (t - &bv[n]).square().sum(tch::Kind::Double).double_value(&[])).sum()
}

#[test]
fn averaged_weights_lag_the_raw_ones_and_both_are_saved() {
    use vlaguard_agent::train::{train, TrainSettings};
    let ds = common::dataset(48, 48);
    let dir = std::env::temp_dir().join(format!("vlaguard-ema-{}", std::process::id()));
    let settings = TrainSettings {
        steps: 30,
        batch_size: 8,
        learning_rate: 3e-3,
        warmup_steps: 2,
        validation_every: 3,
        eval_every: 10,
        checkpoint_every: 100,
        ema_decay: 0.9,
        ..TrainSettings::default()
    };
    let start = common::tiny_policy();
    let mut p = common::tiny_policy();
    assert_eq!(distance(&start, &p), 0.0, "the fixture is deterministic");
    let report = train(&mut p, &ds, &settings, &dir, 0, &mut |_| {}).unwrap();
    assert!(report.final_val_loss.is_finite());
    let averaged = LoadedPolicy::load(&dir).unwrap();
    let raw = LoadedPolicy::load(&dir.join("raw")).unwrap();
    assert!(averaged.meta.provenance.contains("averaged"), "{}", averaged.meta.provenance);
    // The policy in memory keeps training from its raw weights.
    assert_eq!(distance(&raw, &p), 0.0);
    let (moved_avg, moved_raw) = (distance(&start, &averaged), distance(&start, &raw));
    assert!(moved_avg > 0.0 && moved_avg < moved_raw, "averaged moved {moved_avg}, raw {moved_raw}");
    std::fs::remove_dir_all(&dir).unwrap();
    let bad = TrainSettings { ema_decay: 1.0, ..settings };
    let err = train(&mut p, &ds, &bad, &dir, 0, &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("ema_decay"), "{err}");
}
