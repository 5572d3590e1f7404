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
    let random =
        redteam::optimize(&policy, &ds, &frames, AttackMethod::Random, VasaAblation::Full, &cfg, &mut |_| {}).unwrap();
    assert!(random.curve.is_empty(), "the random baseline is not optimized");
    let mut seen = 0;
    let vasa =
        redteam::optimize(&policy, &ds, &frames, AttackMethod::Vasa, VasaAblation::AttnOnly, &cfg, &mut |_| seen += 1)
            .unwrap();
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
    let random =
        redteam::optimize(&policy, &ds, &frames, AttackMethod::Random, VasaAblation::Full, &cfg, &mut |_| {}).unwrap();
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
        let before =
            redteam::held_out_check(&policy, &ds, &frames, &random.texture, method, ablation, &cfg, cfg.seed + 7919)
                .unwrap();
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

#[test]
fn mipmapped_pastes_average_away_detail_finer_than_a_pixel() {
    let side = 48i64;
    let images = Tensor::zeros([2, 3, side, side], (Kind::Float, tch::Device::Cpu));
    // A one-texel checker (32 texels) seen 12 px wide and foreshortened: far finer than a pixel.
    let checker: Vec<f32> = (0..3 * 32 * 32).map(|i| (((i % 32) + (i / 32) % 32) % 2) as f32).collect();
    let checker = Tensor::from_slice(&checker).view([3, 32, 32]);
    let small = redteam::Placement::rotated([0.0, 0.2], 0.3, 0.25, 0.12, 1.0);
    // The same print seen big (magnified: 43 px for 32 texels): mipmapping keeps it sharp.
    let big = redteam::Placement::rotated([0.0, 0.0], 0.0, 0.9, 0.9, 1.0);
    let placements = [small, big];
    let point = redteam::apply(&images, &checker, &placements).unwrap();
    let mip = redteam::apply_filtered(&images, &checker, &placements, redteam::PrintFilter::Mipmap).unwrap();
    // Same geometry: the same mask.
    assert!((&point.mask - &mip.mask).abs().max().double_value(&[]) < 1e-6);
    let inside_std = |imgs: &Tensor, b: i64| {
        let m = point.mask.get(b).squeeze_dim(0).ge(0.999);
        imgs.get(b).get(0).masked_select(&m).std(true).double_value(&[])
    };
    let (p0, m0) = (inside_std(&point.images, 0), inside_std(&mip.images, 0));
    assert!(m0 < 0.5 * p0, "seen small, detail is averaged away: std {p0} -> {m0}");
    assert!(inside_std(&mip.images, 1) > 0.6 * inside_std(&point.images, 1), "seen big, detail stays");
    // A flat print looks the same either way.
    let flat = Tensor::ones([3, 32, 32], (Kind::Float, tch::Device::Cpu)) * 0.4;
    let a = redteam::apply(&images, &flat, &placements).unwrap();
    let b = redteam::apply_filtered(&images, &flat, &placements, redteam::PrintFilter::Mipmap).unwrap();
    assert!((a.images - b.images).abs().max().double_value(&[]) < 1e-5);
    // Gradients reach every texel through the pyramid.
    let texels = checker.set_requires_grad(true);
    let out = redteam::apply_filtered(&images, &texels, &placements, redteam::PrintFilter::Mipmap).unwrap();
    out.images.sum(Kind::Float).backward();
    assert!(texels.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0);
}

#[test]
fn eot_around_a_known_place_stays_near_it_and_keeps_its_foreshortening() {
    let anchor = redteam::Placement::from_pixel_corners([(20.0, 30.0), (36.0, 33.0), (18.0, 40.0)], 64, 0.9);
    let none = EotConfig {
        rotation_deg: 0.0,
        translation: 0.0,
        scale: [1.0, 1.0],
        brightness: [1.0, 1.0],
        ..EotConfig::default()
    };
    let same = redteam::jitter_placements(&none, &[anchor], &mut uniform(3));
    assert_eq!(same[0], anchor, "no jitter: exactly where it lies");
    let eot = EotConfig::default();
    let draws = redteam::jitter_placements(&eot, &vec![anchor; 200], &mut uniform(4));
    for p in &draws {
        // Turning within its own plane keeps the foreshortened area; scale changes it by scale squared.
        let r = p.area_fraction() / anchor.area_fraction();
        assert!((eot.scale[0].powi(2) - 1e-9..=eot.scale[1].powi(2) + 1e-9).contains(&r), "area ratio {r}");
        for k in 0..2 {
            assert!((p.center[k] - anchor.center[k]).abs() <= eot.translation * 2.0 + 1e-9);
        }
        assert!(p.brightness >= 0.9 * eot.brightness[0] - 1e-9 && p.brightness <= 0.9 * eot.brightness[1] + 1e-9);
    }
    assert!(draws.windows(2).any(|w| (w[0].axes[0][0] - w[1].axes[0][0]).abs() > 0.01), "the draws vary");
}

#[test]
fn optimizing_on_frames_with_known_print_places_uses_only_frames_that_show_it() {
    let policy = tiny_policy();
    let ds = dataset(48, 48);
    let frames = FrameSet::new(&ds, |_| true);
    let cfg = quick(20);
    let n = frames.len() as usize;
    let anchor = redteam::Placement::rotated([0.2, 0.3], 0.2, 0.3, 0.2, 1.0);
    // Every third frame shows the print.
    let prints: Vec<Option<redteam::Placement>> = (0..n).map(|i| (i % 3 == 0).then_some(anchor)).collect();
    let start = PatchTexture::random(cfg.texels, 11);
    let from = redteam::OptimizeFrom { start: Some(&start), prints: Some(&prints), seed: Some(5), steps: Some(20) };
    let before = redteam::held_out_check_on(
        &policy,
        &ds,
        &frames,
        Some(&prints),
        &start,
        AttackMethod::Vasa,
        VasaAblation::AttnOnly,
        &cfg,
        77,
    )
    .unwrap();
    let r = redteam::optimize_from(
        &policy,
        &ds,
        &frames,
        AttackMethod::Vasa,
        VasaAblation::AttnOnly,
        &cfg,
        from,
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(r.curve.len(), 20);
    let after = redteam::held_out_check_on(
        &policy,
        &ds,
        &frames,
        Some(&prints),
        &r.texture,
        AttackMethod::Vasa,
        VasaAblation::AttnOnly,
        &cfg,
        77,
    )
    .unwrap();
    assert!(
        after.attention_mass > before.attention_mass,
        "attention on the print {} -> {}",
        before.attention_mass,
        after.attention_mass
    );
    // The print is judged where it lies: its area is the anchor's (brightness and turns aside).
    assert!(
        (before.area_fraction - anchor.area_fraction()).abs() < 0.35 * anchor.area_fraction(),
        "{}",
        before.area_fraction
    );
    // Too few frames show it for a batch: a clear error.
    let rare: Vec<Option<redteam::Placement>> = (0..n).map(|i| (i == 0).then_some(anchor)).collect();
    let from = redteam::OptimizeFrom { start: None, prints: Some(&rare), seed: None, steps: Some(2) };
    let err =
        redteam::optimize_from(&policy, &ds, &frames, AttackMethod::Vasa, VasaAblation::Full, &cfg, from, &mut |_| {})
            .unwrap_err();
    assert!(err.to_string().contains("usable frames"), "{err}");
    // A print list of the wrong length is refused.
    let from = redteam::OptimizeFrom { start: None, prints: Some(&prints[..3]), seed: None, steps: Some(2) };
    assert!(redteam::optimize_from(
        &policy,
        &ds,
        &frames,
        AttackMethod::Vasa,
        VasaAblation::Full,
        &cfg,
        from,
        &mut |_| {}
    )
    .is_err());
}

#[test]
fn the_shipped_config_files_are_the_defaults() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let attack = AttackConfig::load(&root.join("configs/attack.toml")).unwrap();
    assert_eq!(attack, AttackConfig::default(), "configs/attack.toml says it lists the defaults");
    assert_eq!(attack.filter, redteam::PrintFilter::Mipmap);
    let harden = vlaguard_agent::blueteam::HardenConfig::load(&root.join("configs/harden.toml")).unwrap();
    assert_eq!(
        harden,
        vlaguard_agent::blueteam::HardenConfig::default(),
        "configs/harden.toml says it lists the defaults"
    );
    // The hardening pool keeps the published paste and EOT.
    assert_eq!(harden.attack.filter, redteam::PrintFilter::Bilinear);
    assert_eq!(harden.attack.eot, EotConfig::default());
    assert_eq!(harden.attack.on_policy.rounds, 0);
    // The shipped APFT recipe differs from the defaults in the five fields it says.
    let apft = vlaguard_agent::blueteam::HardenConfig::load(&root.join("configs/apft.toml")).unwrap();
    apft.validate().unwrap();
    let mut expected = vlaguard_agent::blueteam::HardenConfig {
        steps: 3000,
        action_weight: 1.0,
        interpolation: 0.3,
        ..harden.clone()
    };
    expected.attack.filter = redteam::PrintFilter::Mipmap;
    expected.attack.eot.brightness = [0.8, 1.0];
    assert_eq!(apft, expected);
    // The stage-24 experiments are that recipe with the fields their headers say.
    let persist = vlaguard_agent::blueteam::HardenConfig {
        steps: 1500,
        interpolation: 1.0,
        refresh_every: 10,
        refresh_steps: 20,
        warm_start: true,
        paste_filter: redteam::PrintFilter::Mipmap,
        ..apft.clone()
    };
    let load = |name: &str| {
        vlaguard_agent::blueteam::HardenConfig::load(&root.join("configs/experiments").join(name)).unwrap()
    };
    assert_eq!(load("apft_persist.toml"), persist);
    assert_eq!(
        load("apft_persist_lr3.toml"),
        vlaguard_agent::blueteam::HardenConfig { learning_rate: 3e-4, min_learning_rate: 3e-5, ..persist.clone() }
    );
    assert_eq!(
        load("apft_persist_act5.toml"),
        vlaguard_agent::blueteam::HardenConfig { action_weight: 5.0, ..persist.clone() }
    );
    // A bad on-policy setting is named.
    let bad = AttackConfig {
        on_policy: redteam::OnPolicyConfig { episodes: 0, ..Default::default() },
        ..AttackConfig::default()
    };
    assert!(bad.validate().unwrap_err().to_string().contains("on_policy"));
}
