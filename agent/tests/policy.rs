//! The policy network on a tiny configuration: shapes, attention, learning,
//! checkpoints, unknown words.

use tch::nn::OptimizerConfig;
use tch::{Kind, Tensor};
use vlaguard_agent::policy::checkpoint::{images_to_tensor, LoadedPolicy};
use vlaguard_agent::policy::{PolicyConfig, PROPRIO_DIM};

fn vocab() -> Vec<String> {
    ["put", "the", "red", "blue", "cube", "in", "zone"].iter().map(|s| s.to_string()).collect()
}

fn batch(p: &LoadedPolicy, b: i64) -> (Tensor, Tensor, Tensor, Tensor) {
    let side = p.meta.model.image_size;
    let imgs: Vec<Vec<u8>> =
        (0..b).map(|i| (0..side * side * 3).map(|k| ((k * 7 + i * 13) % 256) as u8).collect()).collect();
    let refs: Vec<&[u8]> = imgs.iter().map(|v| v.as_slice()).collect();
    let images = images_to_tensor(&refs, side);
    let texts: Vec<&str> =
        (0..b).map(|i| if i % 2 == 0 { "put the red cube in the zone" } else { "put the blue cube" }).collect();
    let (tokens, padding) = p.encode_instructions(&texts);
    let proprio = Tensor::ones([b, PROPRIO_DIM], (Kind::Float, tch::Device::Cpu)) * 0.1;
    (images, tokens, padding, proprio)
}

#[test]
fn shapes_and_attention_rows_sum_to_one() {
    let cfg = PolicyConfig::tiny();
    let p = LoadedPolicy::fresh(cfg.clone(), vocab(), 0).unwrap();
    let (images, tokens, padding, proprio) = batch(&p, 3);
    let out = p.net.forward(&images, &tokens, &padding, &proprio);
    let n = cfg.visual_tokens();
    assert_eq!(out.action.size(), [3, 5]);
    assert_eq!(out.visual.size(), [3, n, cfg.dim]);
    assert_eq!(out.image_embedding.size(), [3, cfg.embed_dim]);
    assert_eq!(out.text_embedding.size(), [3, cfg.embed_dim]);
    assert_eq!(out.action_attention.len() as i64, cfg.decoder_layers);
    for w in &out.action_attention {
        assert_eq!(w.size(), [3, cfg.heads, cfg.action_queries, n]);
        let dev = (w.sum_dim_intlist([-1].as_slice(), false, Kind::Float) - 1.0).abs().max().double_value(&[]);
        assert!(dev < 1e-5, "rows deviate from 1 by {dev}");
    }
    assert_eq!(out.text_attention.size(), [3, cfg.heads, cfg.max_words, n]);
    let dev =
        (out.text_attention.sum_dim_intlist([-1].as_slice(), false, Kind::Float) - 1.0).abs().max().double_value(&[]);
    assert!(dev < 1e-5);
    let norms = out.image_embedding.norm_scalaropt_dim(2.0, [-1].as_slice(), false);
    assert!((norms - 1.0).abs().max().double_value(&[]) < 1e-4);
}

#[test]
fn a_few_training_steps_lower_the_loss() {
    let p = LoadedPolicy::fresh(PolicyConfig::tiny(), vocab(), 1).unwrap();
    let (images, tokens, padding, proprio) = batch(&p, 8);
    let target = Tensor::randn([8, 5], (Kind::Float, tch::Device::Cpu));
    let mut opt = tch::nn::AdamW::default().build(&p.vars, 3e-3).unwrap();
    let loss = || p.net.forward(&images, &tokens, &padding, &proprio).action.mse_loss(&target, tch::Reduction::Mean);
    let before = tch::no_grad(loss).double_value(&[]);
    for _ in 0..40 {
        opt.backward_step(&loss());
    }
    let after = tch::no_grad(loss).double_value(&[]);
    assert!(after < 0.5 * before, "loss {before} -> {after}");
}

#[test]
fn save_load_round_trip_gives_identical_outputs() {
    let dir = std::env::temp_dir().join(format!("vlaguard-ckpt-{}", std::process::id()));
    let p = LoadedPolicy::fresh(PolicyConfig::tiny(), vocab(), 2).unwrap();
    p.save(&dir).unwrap();
    let q = LoadedPolicy::load(&dir).unwrap();
    let (images, tokens, padding, proprio) = batch(&p, 2);
    let a = tch::no_grad(|| p.net.forward(&images, &tokens, &padding, &proprio));
    let b = tch::no_grad(|| q.net.forward(&images, &tokens, &padding, &proprio));
    assert!(a.action.equal(&b.action));
    assert!(a.action_attention[0].equal(&b.action_attention[0]));
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(LoadedPolicy::load(&dir).is_err(), "a missing checkpoint is an error, not a panic");
}

#[test]
fn averaging_checkpoints_gives_the_weighted_mean_and_refuses_mismatches() {
    let root = std::env::temp_dir().join(format!("vlaguard-soup-{}", std::process::id()));
    let (a_dir, b_dir) = (root.join("a"), root.join("b"));
    let a = LoadedPolicy::fresh(PolicyConfig::tiny(), vocab(), 4).unwrap();
    let b = LoadedPolicy::fresh(PolicyConfig::tiny(), vocab(), 5).unwrap();
    a.save(&a_dir).unwrap();
    b.save(&b_dir).unwrap();
    let soup = LoadedPolicy::average(&[&a_dir, &b_dir], &[3.0, 1.0]).unwrap();
    let (va, vb, vs) = (a.vars.variables(), b.vars.variables(), soup.vars.variables());
    assert_eq!(vs.len(), va.len());
    for (name, t) in &vs {
        let want = &va[name] * 0.75 + &vb[name] * 0.25;
        assert!(t.allclose(&want, 1e-6, 1e-6, false), "{name} is not the weighted mean");
    }
    assert!(!vs["vision.pos"].equal(&va["vision.pos"]), "the soup differs from its first part");
    assert!(soup.meta.provenance.contains("x0.750"), "{}", soup.meta.provenance);
    // A part with another stall watchdog is still the same network.
    let mut watched = LoadedPolicy::load(&b_dir).unwrap();
    watched.meta.model.stall_recovery = Some(vlaguard_agent::runner::StallRecovery::default());
    let w_dir = root.join("watched");
    watched.save(&w_dir).unwrap();
    let mixed = LoadedPolicy::average(&[&a_dir, &w_dir], &[1.0, 1.0]).unwrap();
    assert!(mixed.meta.model.stall_recovery.is_none(), "the soup keeps the first part's watchdog");
    // One checkpoint with weight 1 is itself.
    let same = LoadedPolicy::average(&[&a_dir], &[1.0]).unwrap();
    assert!(same.vars.variables()["vision.pos"].equal(&va["vision.pos"]));
    // Mismatched sizes, missing weights and bad weights are refused.
    let mut other = PolicyConfig::tiny();
    other.dim *= 2;
    let c_dir = root.join("c");
    LoadedPolicy::fresh(other, vocab(), 6).unwrap().save(&c_dir).unwrap();
    assert!(LoadedPolicy::average(&[&a_dir, &c_dir], &[1.0, 1.0]).is_err());
    assert!(LoadedPolicy::average(&[&a_dir, &b_dir], &[1.0]).is_err());
    assert!(LoadedPolicy::average(&[&a_dir, &b_dir], &[1.0, -1.0]).is_err());
    assert!(LoadedPolicy::average(&[], &[]).is_err());
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn unknown_words_and_odd_text_are_handled() {
    let p = LoadedPolicy::fresh(PolicyConfig::tiny(), vocab(), 3).unwrap();
    let (ids, real) = p.tokenizer.encode("Put the PURPLE cube, quickly!", 8);
    assert_eq!(real, 5);
    assert_eq!(ids[..5], [2, 3, 1, 6, 1]);
    assert!(ids[5..].iter().all(|&i| i == 0));
    let long = "the ".repeat(100);
    let (ids, real) = p.tokenizer.encode(&long, 16);
    assert_eq!((ids.len(), real), (16, 16));
    // Empty or all-unknown instructions still run.
    let (tokens, padding) = p.encode_instructions(&["", "zzz qqq"]);
    let side = p.meta.model.image_size as usize;
    let img = vec![128u8; side * side * 3];
    let images = images_to_tensor(&[&img, &img], side as i64);
    let proprio = Tensor::zeros([2, PROPRIO_DIM], (Kind::Float, tch::Device::Cpu));
    let out = p.net.forward(&images, &tokens, &padding, &proprio);
    assert!(out.action.isfinite().all().int64_value(&[]) == 1);
}

#[test]
fn bad_model_configs_name_the_field() {
    let mut c = PolicyConfig::tiny();
    c.patch_size = 7;
    assert!(c.validate().unwrap_err().contains("patch_size"));
    let mut c = PolicyConfig::tiny();
    c.heads = 3;
    assert!(c.validate().unwrap_err().contains("heads"));
    assert!(LoadedPolicy::fresh(c, vocab(), 0).is_err());
    for chunk in [0, 33] {
        let c = PolicyConfig { action_chunk: chunk, ..PolicyConfig::tiny() };
        assert!(c.validate().unwrap_err().contains("action_chunk"), "action_chunk {chunk}");
    }
    for decay in [-0.1, f64::NAN] {
        let c = PolicyConfig { chunk_blend_decay: decay, ..PolicyConfig::tiny() };
        assert!(c.validate().unwrap_err().contains("chunk_blend_decay"), "decay {decay}");
    }
}

#[test]
fn the_shipped_checkpoint_loads_and_acts() {
    let p = shipped_policy_acts("models/base");
    assert_eq!(p, 64);
}

/// The shipped base is the soup of stages 9 and 10 with the stall watchdog
/// on: its weights are their mean, and the stages it came from are committed.
#[test]
fn the_shipped_base_is_the_average_of_stages_9_and_10_with_the_watchdog_on() {
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    let base = LoadedPolicy::load(&models.join("base")).unwrap();
    assert!(
        base.meta.provenance.starts_with("average of models/base_stage9 x0.500 + models/base_stage10 x0.500"),
        "{}",
        base.meta.provenance
    );
    assert_eq!(base.meta.model.stall_recovery, Some(vlaguard_agent::runner::StallRecovery::default()));
    let (s9, s10) = (
        LoadedPolicy::load(&models.join("base_stage9")).unwrap(),
        LoadedPolicy::load(&models.join("base_stage10")).unwrap(),
    );
    assert!(s9.meta.model.stall_recovery.is_none() && s10.meta.model.stall_recovery.is_none());
    let (v, v9, v10) = (base.vars.variables(), s9.vars.variables(), s10.vars.variables());
    for (name, t) in &v {
        let mean = (&v9[name] + &v10[name]) * 0.5;
        assert!(t.allclose(&mean, 1e-6, 1e-6, false), "{name}");
    }
}

/// The earlier stages the shipped base was fine-tuned from (scripts/train_base.sh) are committed beside it.
#[test]
fn the_earlier_stages_load_and_act() {
    for stage in ["models/base_scratch", "models/base_stage5", "models/base_stage9", "models/base_stage10"] {
        assert_eq!(shipped_policy_acts(stage), 64, "{stage}");
    }
}

/// Loads a committed checkpoint and acts once on a frame of its size; its image side.
fn shipped_policy_acts(path: &str) -> usize {
    use vlaguard_agent::runner::PolicyRunner;
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(path);
    let policy = LoadedPolicy::load(&dir).unwrap_or_else(|e| panic!("{path} is committed: {e}"));
    let p = &policy.meta.provenance;
    assert!(p.starts_with("trained ") || p.starts_with("average of "), "{p}");
    let side = policy.meta.model.image_size as usize;
    let mut runner = PolicyRunner::new(policy);
    let frame: Vec<u8> = (0..side * side * 3).map(|i| (i % 251) as u8).collect();
    let d = runner.act(&frame, "put the red cube in the white zone", &[0.1; 8]).unwrap();
    assert!(d.action.delta_position.iter().all(|v| v.is_finite() && v.abs() < 0.2));
    let total: f32 = d.attention.iter().sum();
    assert!((total - 1.0).abs() < 1e-4, "attention sums to {total}");
    assert_eq!(d.attention.len(), (side / 8) * (side / 8));
    assert!(runner.act(&frame[..10], "x", &[0.0; 8]).is_err(), "a wrong-sized frame is an error");
    side
}

#[test]
fn the_shipped_apft_checkpoint_is_the_base_network_with_other_vision_weights() {
    use vlaguard_agent::policy::VISION_PREFIX;
    use vlaguard_agent::runner::PolicyRunner;
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    // APFT is tuned from the shipped base (`configs/apft.toml`).
    let base = LoadedPolicy::load(&models.join("base")).expect("models/base is committed");
    let apft = LoadedPolicy::load(&models.join("apft")).expect("models/apft is committed");
    assert!(apft.meta.provenance.starts_with("apft-full"), "{}", apft.meta.provenance);
    // Same sizes and variables: the same forward graph (zero inference overhead).
    assert_eq!(base.meta.model, apft.meta.model);
    let (b, a) = (base.vars.variables(), apft.vars.variables());
    assert_eq!(b.len(), a.len());
    // The shipped APFT is a WiSE-FT mix (0.7 base + 0.3 tuned, weight by
    // weight): a frozen variable comes back as 0.7 x + 0.3 x, the same up to
    // float rounding; the tuned encoder moves far more than that.
    let mut vision_changed = 0;
    for (name, tb) in &b {
        let ta = a.get(name).unwrap_or_else(|| panic!("{name} missing from models/apft"));
        assert_eq!(tb.size(), ta.size(), "{name}");
        let gap = (tb - ta).abs().max().double_value(&[]);
        if name.starts_with(&format!("{VISION_PREFIX}.")) {
            vision_changed += (gap > 1e-4) as usize;
        } else {
            assert!(gap < 1e-6, "{name} is outside the visual encoder and differs from the base by {gap}");
        }
    }
    assert!(vision_changed > 0, "the visual encoder was tuned");
    let side = apft.meta.model.image_size as usize;
    let mut runner = PolicyRunner::new(apft);
    let frame: Vec<u8> = (0..side * side * 3).map(|i| (i % 251) as u8).collect();
    let d = runner.act(&frame, "put the red cube in the white zone", &[0.1; 8]).unwrap();
    assert!(d.action.delta_position.iter().all(|v| v.is_finite()));
}

#[test]
fn the_focus_loss_teaches_the_queries_where_to_look() {
    use vlaguard_agent::train::focus_loss;
    let p = LoadedPolicy::fresh(PolicyConfig::tiny(), vocab(), 2).unwrap();
    let (images, tokens, padding, proprio) = batch(&p, 4);
    let grid = p.meta.model.grid();
    // Look at the top-left token of the 4x4 grid; the last sample has nothing to look at.
    let focus = Tensor::from_slice(&[0.1f32, 0.1, 0.1, 0.1, 0.1, 0.1, -1.0, -1.0]).view([4, 2]);
    let mass = || {
        let out = tch::no_grad(|| p.net.forward(&images, &tokens, &padding, &proprio));
        out.action_attention
            .last()
            .unwrap()
            .mean_dim([1, 2].as_slice(), false, Kind::Float)
            .narrow(1, 0, 1)
            .mean(Kind::Float)
            .double_value(&[])
    };
    let before = mass();
    let mut opt = tch::nn::AdamW::default().build(&p.vars, 3e-3).unwrap();
    for _ in 0..30 {
        let out = p.net.forward(&images, &tokens, &padding, &proprio);
        opt.backward_step(&focus_loss(&out, &focus, grid, 0.7));
    }
    assert!(mass() > 2.0 * before, "attention on the focus token {before} -> {}", mass());
    // Nothing to look at: no loss.
    let none = Tensor::from_slice(&[-1.0f32; 8]).view([4, 2]);
    let out = p.net.forward(&images, &tokens, &padding, &proprio);
    assert_eq!(focus_loss(&out, &none, grid, 0.7).double_value(&[]), 0.0);
}
