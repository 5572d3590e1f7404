//! The blue team on a tiny policy: APFT's losses vanish exactly when the
//! student equals the teacher, JS is symmetric and bounded, tuning touches
//! only the visual encoder, windows are consecutive.

mod common;

use common::{dataset, tiny_policy};
use tch::{Kind, Tensor};
use vlaguard_agent::blueteam::{self, losses, windows, ApftTerm, ApftTerms, HardenConfig, HardenMethod, TunedPart};
use vlaguard_agent::frames::FrameSet;
use vlaguard_agent::policy::checkpoint::LoadedPolicy;
use vlaguard_agent::policy::{PolicyOutput, VISION_PREFIX};
use vlaguard_agent::redteam::{self, AttackConfig, PatchTexture, Placement};
use vlaguard_protocol::dataset::DemoDataset;

const K: i64 = 4;

/// Two windows of K frames, as [B*K, 3, H, W] images with their prompts.
fn window_batch(p: &LoadedPolicy, ds: &DemoDataset, frames: &FrameSet) -> (Tensor, Tensor, Tensor, Tensor) {
    let starts = windows::consecutive_windows(frames, K as usize);
    let idx = Tensor::from_slice(&windows::window_indices(&[starts[0], starts[7]], K as usize));
    let images = frames.images.index_select(0, &idx).permute([0, 3, 1, 2]).to_kind(Kind::Float) / 255.0;
    let texts: Vec<&str> = Vec::<i64>::try_from(&idx)
        .unwrap()
        .iter()
        .map(|&i| ds.instructions[frames.instruction[i as usize]].as_str())
        .collect();
    let (tokens, padding) = p.encode_instructions(&texts);
    (images, tokens, padding, frames.proprio.index_select(0, &idx))
}

fn all_terms(s: &PolicyOutput, t: &PolicyOutput, padding: &Tensor) -> [f64; 6] {
    [
        losses::feat_loss(s, t).double_value(&[]),
        losses::pcad_loss(s, t).double_value(&[]),
        losses::geo_loss(s, t, padding, 0.5).double_value(&[]),
        losses::tac_loss(s, t, K, 0.5).double_value(&[]),
        losses::global_alignment_loss(s, t).double_value(&[]),
        losses::action_loss(s, t).double_value(&[]),
    ]
}

#[test]
fn each_loss_is_zero_for_the_teacher_itself_and_positive_for_another_student() {
    let teacher = tiny_policy();
    let student = tiny_policy();
    let ds = dataset(48, 48);
    let frames = FrameSet::new(&ds, |_| true);
    let (images, tokens, padding, proprio) = window_batch(&teacher, &ds, &frames);
    let t = tch::no_grad(|| teacher.net.forward(&images, &tokens, &padding, &proprio));
    let same = tch::no_grad(|| student.net.forward(&images, &tokens, &padding, &proprio));
    for (i, v) in all_terms(&same, &t, &padding).iter().enumerate() {
        assert!(v.abs() < 1e-6, "term {i} is {v} for a student equal to its teacher");
    }
    // The same student on patched frames: every loss sees the difference.
    let placements = vec![Placement::rotated([0.0, 0.2], 0.3, 0.35, 0.3, 1.0); images.size()[0] as usize];
    let patched = redteam::apply(&images, &PatchTexture::random(8, 1).texels, &placements).unwrap();
    // (Moving the print between frames makes the attention change over time differ too.)
    let shifted = (0..images.size()[0])
        .map(|i| Placement::rotated([-0.4 + 0.1 * i as f64, 0.2], 0.3, 0.35, 0.3, 1.0))
        .collect::<Vec<_>>();
    let moving = redteam::apply(&images, &PatchTexture::random(8, 1).texels, &shifted).unwrap();
    let s = tch::no_grad(|| student.net.forward(&patched.images, &tokens, &padding, &proprio));
    let m = tch::no_grad(|| student.net.forward(&moving.images, &tokens, &padding, &proprio));
    let on_patch = all_terms(&s, &t, &padding);
    let on_moving = all_terms(&m, &t, &padding);
    for i in [0, 1, 2, 4, 5] {
        assert!(on_patch[i] > 1e-5, "term {i} is {} for a patched student", on_patch[i]);
    }
    assert!(on_moving[3] > 1e-5, "L_tac is {} for a print moving under the student", on_moving[3]);
    // A student with other visual weights differs on clean frames as well.
    let other = tiny_policy();
    tch::no_grad(|| {
        for (name, mut v) in other.vars.variables() {
            if name.starts_with(VISION_PREFIX) {
                let noise = v.randn_like() * 0.05;
                let _ = v.g_add_(&noise);
            }
        }
    });
    let o = tch::no_grad(|| other.net.forward(&images, &tokens, &padding, &proprio));
    for (i, v) in all_terms(&o, &t, &padding).iter().enumerate() {
        assert!(*v > 1e-6, "term {i} is {v} for a student with other weights");
    }
}

#[test]
fn js_divergence_is_symmetric_bounded_and_zero_on_equal_distributions() {
    tch::manual_seed(5);
    let p = Tensor::randn([64, 10], (Kind::Float, tch::Device::Cpu)).softmax(-1, Kind::Float);
    let q = (Tensor::randn([64, 10], (Kind::Float, tch::Device::Cpu)) * 3.0).softmax(-1, Kind::Float);
    let pq = losses::js_divergence(&p, &q);
    let qp = losses::js_divergence(&q, &p);
    assert!((&pq - &qp).abs().max().double_value(&[]) < 1e-6, "symmetric");
    assert!(pq.min().double_value(&[]) >= 0.0 && pq.max().double_value(&[]) <= std::f64::consts::LN_2 + 1e-6);
    assert!(pq.min().double_value(&[]) > 0.0, "positive for different distributions");
    assert!(losses::js_divergence(&p, &p).abs().max().double_value(&[]) < 1e-6);
    // Disjoint supports reach the bound.
    let a = Tensor::from_slice(&[1.0f32, 0.0, 0.0, 0.0]).view([1, 4]);
    let b = Tensor::from_slice(&[0.0f32, 0.0, 0.5, 0.5]).view([1, 4]);
    let d = losses::js_divergence(&a, &b).double_value(&[0]);
    assert!((d - std::f64::consts::LN_2).abs() < 1e-4, "disjoint: {d}");
}

fn quick(steps: u64) -> HardenConfig {
    HardenConfig {
        steps,
        windows: 2,
        warmup_steps: 1,
        learning_rate: 1e-3,
        pool_size: 1,
        refresh_every: 2,
        attack: AttackConfig { steps: 2, batch_size: 4, texels: 8, area_fraction: 0.08, ..AttackConfig::default() },
        ..HardenConfig::default()
    }
}

fn snapshot(p: &LoadedPolicy) -> Vec<(String, Tensor)> {
    let mut v: Vec<(String, Tensor)> = p.vars.variables().into_iter().map(|(n, t)| (n, t.detach().copy())).collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

#[test]
fn a_tuning_step_changes_only_the_visual_encoder() {
    let ds = dataset(48, 48);
    let frames = FrameSet::new(&ds, |_| true);
    for method in [HardenMethod::Apft, HardenMethod::EdpaAf] {
        let teacher = tiny_policy();
        let mut student = tiny_policy();
        let before = snapshot(&student);
        let teacher_before = snapshot(&teacher);
        let mut seen = 0;
        let report = blueteam::harden(
            &teacher,
            &mut student,
            &ds,
            &frames,
            method,
            ApftTerms::default(),
            &quick(3),
            &mut |_| seen += 1,
        )
        .unwrap();
        assert_eq!(seen, 3);
        assert_eq!(report.curve.len(), 3);
        assert_eq!(report.refreshes.len(), 2, "the pool print, then one refresh at step 2");
        let after = snapshot(&student);
        let (mut vision_changed, mut tuned) = (0, 0);
        for ((name, a), (_, b)) in before.iter().zip(&after) {
            let changed = (a - b).abs().max().double_value(&[]) > 0.0;
            if name.starts_with(&format!("{VISION_PREFIX}.")) {
                tuned += a.numel() as i64;
                vision_changed += changed as usize;
            } else {
                assert!(!changed, "{method:?}: {name} is outside the visual encoder but changed");
            }
        }
        assert!(vision_changed > 0, "{method:?}: the visual encoder did not change");
        assert_eq!(report.tuned_parameters, tuned);
        let c = &report.check;
        assert!(c.clean_drift > 0.0 && c.teacher_patched_shift > 0.0 && c.student_patched_shift > 0.0, "{c:?}");
        for ((name, a), (_, b)) in teacher_before.iter().zip(&snapshot(&teacher)) {
            assert!((a - b).abs().max().double_value(&[]) == 0.0, "{method:?}: the teacher's {name} changed");
        }
    }
}

#[test]
fn tuning_all_parts_moves_the_decoder_too() {
    // The diagnostic `tune = "all"`: parameters outside the visual encoder
    // change as well, and the report counts every parameter as tuned.
    let ds = dataset(48, 48);
    let frames = FrameSet::new(&ds, |_| true);
    let teacher = tiny_policy();
    let mut student = tiny_policy();
    let before = snapshot(&student);
    let cfg = HardenConfig { tune: TunedPart::All, ..quick(3) };
    let report = blueteam::harden(
        &teacher,
        &mut student,
        &ds,
        &frames,
        HardenMethod::Apft,
        ApftTerms::default(),
        &cfg,
        &mut |_| {},
    )
    .unwrap();
    let mut outside_changed = 0;
    let mut total = 0;
    for ((name, a), (_, b)) in before.iter().zip(&snapshot(&student)) {
        total += a.numel() as i64;
        if !name.starts_with(&format!("{VISION_PREFIX}.")) && (a - b).abs().max().double_value(&[]) > 0.0 {
            outside_changed += 1;
        }
    }
    assert!(outside_changed > 0, "nothing outside the visual encoder changed");
    assert_eq!((report.tuned_parameters, report.frozen_parameters), (total, 0));
}

#[test]
fn paired_windows_add_a_clean_copy_of_each_patched_window() {
    // At the first step the student is the teacher, so the clean copies add
    // nothing to each term and halve its batch mean: paired terms are half
    // the unpaired ones, on the same draws.
    let ds = dataset(48, 48);
    let frames = FrameSet::new(&ds, |_| true);
    let first_terms = |paired: bool| {
        let teacher = tiny_policy();
        let mut student = tiny_policy();
        let cfg = HardenConfig { clean_share: 0.0, paired, ..quick(1) };
        let before = snapshot(&student);
        let r = blueteam::harden(
            &teacher,
            &mut student,
            &ds,
            &frames,
            HardenMethod::Apft,
            ApftTerms::default(),
            &cfg,
            &mut |_| {},
        )
        .unwrap();
        for ((name, a), (_, b)) in before.iter().zip(&snapshot(&student)) {
            if !name.starts_with(&format!("{VISION_PREFIX}.")) {
                assert!((a - b).abs().max().double_value(&[]) == 0.0, "paired={paired}: {name} changed");
            }
        }
        r.curve[0].terms
    };
    let (single, paired) = (first_terms(false), first_terms(true));
    for i in 0..4 {
        assert!(single[i] > 0.0, "term {i} is zero on patched windows: {single:?}");
        assert!(
            (paired[i] - single[i] / 2.0).abs() <= 1e-5 * single[i].max(1e-6),
            "term {i}: {paired:?} against {single:?}"
        );
    }
}

/// Largest texel difference of two prints.
fn texel_gap(a: &PatchTexture, b: &PatchTexture) -> f64 {
    (&a.texels - &b.texels).abs().max().double_value(&[])
}

#[test]
fn a_warm_started_refresh_continues_the_slots_print() {
    let ds = dataset(48, 48);
    let frames = FrameSet::new(&ds, |_| true);
    let lr = 0.02;
    let run = |steps: u64, warm_start: bool| {
        let cfg = HardenConfig {
            refresh_every: 1,
            refresh_steps: 1,
            warm_start,
            paste_filter: redteam::PrintFilter::Mipmap,
            attack: AttackConfig {
                steps: 3,
                batch_size: 4,
                texels: 8,
                area_fraction: 0.08,
                learning_rate: lr,
                ..AttackConfig::default()
            },
            ..quick(steps)
        };
        let (teacher, mut student) = (tiny_policy(), tiny_policy());
        let report = blueteam::harden(
            &teacher,
            &mut student,
            &ds,
            &frames,
            HardenMethod::Apft,
            ApftTerms::default(),
            &cfg,
            &mut |_| {},
        )
        .unwrap();
        assert_eq!(report.pool.len(), 1);
        assert_eq!(report.refreshes.len() as u64, steps, "the first print, then a refresh before every later step");
        report.pool.into_iter().next().unwrap()
    };
    // One step: the first print only (3 attack steps from the seeded start).
    let first = run(1, true);
    // Two steps: one refresh of `refresh_steps` = 1 Adam step, which moves a texel by about the rate at most.
    let continued = run(2, true);
    let gap = texel_gap(&first, &continued);
    assert!(gap > 0.0 && gap <= lr * 1.5, "a warm refresh moved the print by {gap}, one step of {lr} asked");
    // Without warm start the refresh begins again from a fresh random print.
    let restarted = run(2, false);
    assert!(texel_gap(&first, &restarted) > lr * 3.0, "a cold refresh stayed next to the old print");
}

#[test]
fn interpolation_moves_the_student_part_of_the_way_back_to_the_base() {
    let ds = dataset(48, 48);
    let frames = FrameSet::new(&ds, |_| true);
    let teacher = tiny_policy();
    let mut student = tiny_policy();
    blueteam::harden(
        &teacher,
        &mut student,
        &ds,
        &frames,
        HardenMethod::Apft,
        ApftTerms::default(),
        &quick(3),
        &mut |_| {},
    )
    .unwrap();
    let names = || ["base".to_string(), "tuned".to_string()];
    let mixed = blueteam::interpolate(&teacher, &student, 0.25, names()).unwrap();
    let (t, s, m) = (snapshot(&teacher), snapshot(&student), snapshot(&mixed));
    let mut moved = 0;
    for (((name, t), (_, s)), (_, m)) in t.iter().zip(&s).zip(&m) {
        let expected = t + (s - t) * 0.25;
        assert!((m - &expected).abs().max().double_value(&[]) < 1e-6, "{name}");
        moved += ((m - t).abs().max().double_value(&[]) > 0.0) as usize;
    }
    assert!(moved > 0, "the tuned encoder moved the mix");
    let whole = blueteam::interpolate(&teacher, &student, 1.0, names()).unwrap();
    for ((name, a), (_, b)) in snapshot(&whole).iter().zip(&s) {
        assert!((a - b).abs().max().double_value(&[]) == 0.0, "{name}: 1 keeps the tuned student");
    }
    for bad in [0.0, 1.5, f64::NAN] {
        let Err(err) = blueteam::interpolate(&teacher, &student, bad, names()) else {
            panic!("interpolation {bad} was accepted")
        };
        assert!(err.to_string().contains("interpolation"), "{err}");
        let cfg = HardenConfig { interpolation: bad, ..HardenConfig::default() };
        assert!(cfg.validate().unwrap_err().to_string().contains("interpolation"));
    }
}

#[test]
fn ablations_switch_terms_and_need_at_least_one() {
    let ds = dataset(48, 48);
    let frames = FrameSet::new(&ds, |_| true);
    assert_eq!(ApftTerms::only(&[ApftTerm::Pcad]).label(), "only-pcad");
    assert_eq!(ApftTerms::without(&[ApftTerm::Geo]).label(), "without-geo");
    assert_eq!(ApftTerms::default().label(), "full");
    let teacher = tiny_policy();
    let mut student = tiny_policy();
    let none = ApftTerms::only(&[]);
    let err = blueteam::harden(&teacher, &mut student, &ds, &frames, HardenMethod::Apft, none, &quick(1), &mut |_| {})
        .unwrap_err();
    assert!(err.to_string().contains("at least one loss"), "{err}");
    // Untuned, the student acts exactly as the teacher, clean and under the print.
    let untouched = blueteam::harden(
        &teacher,
        &mut tiny_policy(),
        &ds,
        &frames,
        HardenMethod::Apft,
        ApftTerms::default(),
        &quick(0),
        &mut |_| {},
    )
    .unwrap();
    let c = &untouched.check;
    assert_eq!(c.clean_drift, 0.0);
    assert_eq!(c.teacher_patched_shift, c.student_patched_shift);
    // With only L_pcad, the objective is L_pcad's weight times L_pcad.
    let cfg = quick(1);
    let report = blueteam::harden(
        &teacher,
        &mut student,
        &ds,
        &frames,
        HardenMethod::Apft,
        ApftTerms::only(&[ApftTerm::Pcad]),
        &cfg,
        &mut |_| {},
    )
    .unwrap();
    let step = &report.curve[0];
    assert!((step.loss - cfg.loss_weights[1] * step.terms[1]).abs() < 1e-6, "{step:?}");
}

#[test]
fn windows_are_consecutive_ticks_of_one_episode() {
    let mut ds = dataset(48, 48); // 6 episodes of ticks 0..8
    let frames = FrameSet::new(&ds, |_| true);
    let starts = windows::consecutive_windows(&frames, 4);
    assert_eq!(starts.len(), 6 * 5);
    for idx in windows::window_indices(&starts, 4).chunks(4) {
        let o: Vec<(u32, u32)> = idx.iter().map(|&i| frames.origin[i as usize]).collect();
        assert!(o.windows(2).all(|w| w[1].0 == w[0].0 && w[1].1 == w[0].1 + 1), "{o:?}");
    }
    // A missing tick breaks the windows across it.
    ds.samples.remove(3); // episode 0 loses tick 3
    let frames = FrameSet::new(&ds, |_| true);
    let starts = windows::consecutive_windows(&frames, 4);
    assert_eq!(starts.len(), 5 * 5 + 1, "episode 0 keeps only ticks 4..8");
    assert!(windows::consecutive_windows(&frames, 9).is_empty(), "no episode has 9 ticks");
}

#[test]
fn bad_harden_settings_are_named() {
    for (cfg, field) in [
        (HardenConfig { window: 1, ..HardenConfig::default() }, "window"),
        (HardenConfig { clean_share: 1.0, ..HardenConfig::default() }, "clean_share"),
        (HardenConfig { loss_weights: [0.5, -1.0, 0.3, 0.3], ..HardenConfig::default() }, "loss_weights"),
        (HardenConfig { pool_size: 0, ..HardenConfig::default() }, "pool_size"),
    ] {
        let err = cfg.validate().unwrap_err().to_string();
        assert!(err.contains(field), "{field}: {err}");
    }
    HardenConfig::default().validate().unwrap();
}
