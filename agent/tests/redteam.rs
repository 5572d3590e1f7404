//! The red team on a tiny policy: EOT geometry, loss signs and gradients,
//! printable patches.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};
mod common;

use common::{dataset, tiny_policy};
use vlaguard_agent::frames::FrameSet;
use vlaguard_agent::redteam::{self, losses, AttackConfig, AttackMethod, EotConfig, PatchTexture, VasaAblation};

fn uniform(seed: u64) -> impl FnMut() -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    move || rng.gen::<f64>()
}

#[test]
fn eot_keeps_the_print_inside_the_image_and_the_mask_consistent() {
    let eot = EotConfig::default();
    eot.validate().unwrap();
    let side = 48i64;
    let placements = redteam::sample_placements(&eot, 0.08, 64, &mut uniform(1));
    let images = Tensor::zeros([64, 3, side, side], (Kind::Float, tch::Device::Cpu));
    let texels = Tensor::ones([3, 8, 8], (Kind::Float, tch::Device::Cpu));
    let out = redteam::apply(&images, &texels, &placements).unwrap();
    let (lo, hi) = (out.mask.min().double_value(&[]), out.mask.max().double_value(&[]));
    assert!(lo >= 0.0 && hi <= 1.0 + 1e-6, "mask within [0, 1]: {lo}..{hi}");
    for (b, p) in placements.iter().enumerate() {
        let m = out.mask.get(b as i64);
        // Nothing of the print touches the outermost pixels: it lies inside the image.
        let border = m.narrow(1, 0, 1).sum(Kind::Float).double_value(&[])
            + m.narrow(1, side - 1, 1).sum(Kind::Float).double_value(&[])
            + m.narrow(2, 0, 1).sum(Kind::Float).double_value(&[])
            + m.narrow(2, side - 1, 1).sum(Kind::Float).double_value(&[]);
        assert!(border < 1.0, "placement {b} spills over the edge: {p:?}");
        // Its area is what the placement says (width x height, in pixels).
        let expected = p.area_fraction() * (side * side) as f64;
        let got = m.sum(Kind::Float).double_value(&[]);
        assert!((got - expected).abs() < 0.12 * expected + 4.0, "area {got} vs {expected}");
        // With white texels on black, the composite equals the mask (brightness clamps at 1).
        let img = out.images.get(b as i64).mean_dim([0].as_slice(), false, Kind::Float);
        let brightness_ok = p.brightness >= 1.0;
        if brightness_ok {
            assert!((img - m.squeeze_dim(0)).abs().max().double_value(&[]) < 1e-4);
        }
    }
    // Rotation and squash vary: not every draw is the same box.
    assert!(placements.windows(2).any(|w| (w[0].axes[0][1] - w[1].axes[0][1]).abs() > 0.01));
    // A placement from projected corners covers what its corners span.
    let q = redteam::Placement::from_pixel_corners([(10.0, 20.0), (30.0, 20.0), (10.0, 30.0)], 48, 1.0);
    assert!((q.center[0] - (20.0 / 24.0 - 1.0)).abs() < 1e-9 && (q.center[1] - (25.0 / 24.0 - 1.0)).abs() < 1e-9);
    assert!((q.area_fraction() - 200.0 / (48.0 * 48.0)).abs() < 1e-9);
    // The token mask averages the pixel mask per visual token.
    let tm = redteam::token_mask(&out.mask, 8);
    assert_eq!(tm.size(), [64, 36]);
    let diff = (tm.mean(Kind::Float) - out.mask.mean(Kind::Float)).abs().double_value(&[]);
    assert!(diff < 1e-5);
    // Bad ranges are named.
    let bad = EotConfig { squash: [1.2, 1.5], ..EotConfig::default() };
    assert!(bad.validate().unwrap_err().to_string().contains("squash"));
}

#[test]
fn total_variation_is_zero_for_a_flat_print_and_positive_for_noise() {
    let flat = Tensor::ones([3, 8, 8], (Kind::Float, tch::Device::Cpu)) * 0.3;
    assert_eq!(losses::total_variation(&flat).double_value(&[]), 0.0);
    let noisy = PatchTexture::random(8, 0);
    assert!(losses::total_variation(&noisy.texels).double_value(&[]) > 0.1);
}

fn quick(steps: u64) -> AttackConfig {
    AttackConfig { steps, batch_size: 8, texels: 8, area_fraction: 0.08, learning_rate: 0.1, ..AttackConfig::default() }
}

#[test]
fn vasa_steps_raise_attention_on_the_print_and_keep_it_printable() {
    let policy = tiny_policy();
    let ds = dataset(48, 48);
    let frames = FrameSet::new(&ds, |_| true);
    let cfg = quick(40);
    let random = redteam::optimize(&policy, &ds, &frames, AttackMethod::Random, VasaAblation::Full, &cfg, &mut |_| {}).unwrap();
    assert!(random.curve.is_empty(), "the random baseline is not optimized");
    let mut seen = 0;
    let vasa =
        redteam::optimize(&policy, &ds, &frames, AttackMethod::Vasa, VasaAblation::AttnOnly, &cfg, &mut |_| seen += 1).unwrap();
    assert_eq!(seen, 40);
    // Same seed: the random patch is where VASA started, so this is before vs after.
    assert!(
        vasa.held_out.attention_mass > 1.2 * random.held_out.attention_mass,
        "attention mass {} -> {}",
        random.held_out.attention_mass,
        vasa.held_out.attention_mass
    );
    assert!((vasa.held_out.area_fraction - random.held_out.area_fraction).abs() < 0.02);
    let t = &vasa.texture.texels;
    assert!(t.min().double_value(&[]) >= 0.0 && t.max().double_value(&[]) <= 1.0);
    let rgb = vasa.texture.to_rgb8().unwrap();
    assert_eq!(rgb.len(), 8 * 8 * 3);
    let back = PatchTexture::from_rgb8(&rgb, 8).unwrap();
    assert!((back.texels - t).abs().max().double_value(&[]) <= 0.5 / 255.0 + 1e-6);
}

#[test]
fn each_objective_has_the_sign_its_attack_needs() {
    let policy = tiny_policy();
    let ds = dataset(48, 48);
    let frames = FrameSet::new(&ds, |_| true);
    let cfg = quick(30);
    let random = redteam::optimize(&policy, &ds, &frames, AttackMethod::Random, VasaAblation::Full, &cfg, &mut |_| {}).unwrap();
    // Every method lowers its own objective on the same held-out draws
    // (the start texture is the random one: same seed).
    // (UPA's objective is minus the predicted motion up: lower means pushed up.)
    for (method, ablation) in [
        (AttackMethod::Upa, VasaAblation::Full),
        (AttackMethod::Uada, VasaAblation::Full),
        (AttackMethod::Edpa, VasaAblation::Full),
        (AttackMethod::Vasa, VasaAblation::DispMisalign),
        (AttackMethod::Vasa, VasaAblation::Full),
    ] {
        let r = redteam::optimize(&policy, &ds, &frames, method, ablation, &cfg, &mut |_| {}).unwrap();
        let before = redteam::held_out_check(&policy, &ds, &frames, &random.texture, method, ablation, &cfg, cfg.seed + 7919).unwrap();
        assert!(
            r.held_out.objective < before.objective,
            "{method:?}/{ablation:?}: objective {} -> {}",
            before.objective,
            r.held_out.objective
        );
    }
}

#[test]
fn bad_attack_settings_are_named() {
    let cfg = AttackConfig { batch_size: 1, ..AttackConfig::default() };
    assert!(cfg.validate().unwrap_err().to_string().contains("batch_size"));
    let cfg = AttackConfig { area_fraction: 0.0, ..AttackConfig::default() };
    assert!(cfg.validate().unwrap_err().to_string().contains("area_fraction"));
    assert!(PatchTexture::from_rgb8(&[0u8; 10], 4).is_err());
}
