//! `vlaguard lab harden`: APFT or EDPA-AF fine-tuning of a policy's visual
//! encoder, on clean trajectory windows from the world, against a pool of
//! prints re-optimized against the student as it trains.

use std::path::{Path, PathBuf};

use crate::error::{LabError, Result};
use serde::Serialize;
use vlaguard_agent::blueteam::{self, ApftTerms, HardenConfig, HardenMethod, HardenReport};
use vlaguard_agent::frames::FrameSet;
use vlaguard_agent::policy::checkpoint::LoadedPolicy;
use vlaguard_protocol::dataset::DemoDataset;
use vlaguard_sim_world::patch::PatchPixels;

use vlaguard_node::write_json;

/// Hardening frames come from episodes seeded here: apart from the
/// demonstrations (1000 on), the attacks (500,000 on) and the evaluation (1,000,000 on).
pub const HARDEN_SEED_BASE: u64 = 700_000;

/// Episodes the base drives under a print for `--on-policy` start here (families 10,000 apart).
pub const HARDEN_ON_POLICY_SEED_BASE: u64 = 750_000;

/// States the base reaches while a print hijacks it, added to the windows.
pub struct OnPolicyArgs<'a> {
    /// The print (PNG), lying on the table where the attacks put it.
    pub print: &'a Path,
    /// Episodes per task family.
    pub episodes: u32,
    /// Print side (cm).
    pub size_cm: f64,
}

/// Options of one hardening run.
pub struct HardenArgs<'a> {
    /// Defense.
    pub method: HardenMethod,
    /// APFT terms on.
    pub terms: ApftTerms,
    /// Base checkpoint (teacher and starting student).
    pub policy: &'a Path,
    /// Settings file (defaults when none).
    pub config: Option<&'a Path>,
    /// Demonstration files; without any, `episodes` expert episodes are recorded.
    pub data: &'a [PathBuf],
    /// Expert episodes to record when no data is given.
    pub episodes: u32,
    /// Overrides the config's steps.
    pub steps: Option<u64>,
    /// Output checkpoint folder.
    pub out: &'a Path,
    /// JSON report.
    pub json: Option<&'a Path>,
    /// Also draw windows from episodes the base drives under a print (none: clean demonstrations only).
    pub on_policy: Option<OnPolicyArgs<'a>>,
}

#[derive(Serialize)]
struct HardenJson<'a> {
    base: String,
    out: String,
    label: String,
    config: &'a HardenConfig,
    frames: i64,
    /// Frames of `frames` from episodes the base drove under the `--on-policy` print.
    on_policy_frames: i64,
    report: &'a HardenReport,
}

/// Tunes a copy of the base policy and saves it beside its config.
pub fn run(a: &HardenArgs<'_>) -> Result<()> {
    let mut cfg = match a.config {
        Some(p) => HardenConfig::load(p)?,
        None => HardenConfig::default(),
    };
    if let Some(s) = a.steps {
        cfg.steps = s;
    }
    cfg.validate()?;
    let teacher = LoadedPolicy::load(a.policy).map_err(LabError::policy(format!("loading {}", a.policy.display())))?;
    let mut student = LoadedPolicy::load(a.policy)?;
    let ds = if a.data.is_empty() {
        crate::attack::record_frames(a.episodes, HARDEN_SEED_BASE + cfg.seed, teacher.meta.model.image_size as u32)?
    } else {
        let parts = a.data.iter().map(|p| DemoDataset::load(p).map_err(LabError::from)).collect::<Result<Vec<_>>>()?;
        DemoDataset::merge(parts)?
    };
    let (ds, on_policy_frames) = match &a.on_policy {
        None => (ds, 0),
        Some(o) => {
            let print = PatchPixels::load(o.print)
                .map_err(|e| LabError::failed(format!("--on-policy print {}", o.print.display()), e))?;
            let pb = crate::training::bar(o.episodes as u64 * 4, "on-policy episodes under the print");
            // Every tick (stride 1): windows need consecutive frames. The frames are stored clean.
            let rec = crate::eval::record_attacked_frames(
                a.policy,
                &print,
                o.size_cm,
                o.episodes,
                HARDEN_ON_POLICY_SEED_BASE + cfg.seed,
                1,
                &mut |d| pb.set_position(d as u64),
            )?;
            pb.finish_and_clear();
            let added = rec.dataset.samples.len() as i64;
            println!(
                "on-policy: the base drove {} episodes under {} ({} cm), {} failed; {added} frames added to {}",
                rec.episodes,
                o.print.display(),
                o.size_cm,
                rec.failures,
                ds.samples.len()
            );
            (DemoDataset::merge(vec![ds, rec.dataset])?, added)
        }
    };
    let frames = FrameSet::new(&ds, |_| true);
    let label = match a.method {
        HardenMethod::Apft => format!("apft-{}", a.terms.label()),
        HardenMethod::EdpaAf => "edpa-af".to_string(),
    };
    let pb = crate::training::bar(cfg.steps, &format!("{label} tuning"));
    let report = blueteam::harden(&teacher, &mut student, &ds, &frames, a.method, a.terms, &cfg, &mut |s| {
        pb.set_position(s.step);
        if s.step % 10 == 0 {
            pb.set_message(format!("loss {:.4} attention on patch {:.3}", s.loss, s.attention_mass));
        }
        if s.step % 100 == 0 {
            tracing::info!(step = s.step, loss = s.loss, terms = ?s.terms, attention_mass = s.attention_mass, "harden");
        }
    })?;
    pb.finish_and_clear();
    let alpha = cfg.interpolation;
    if alpha < 1.0 {
        student = blueteam::interpolate(&teacher, &student, alpha, [a.policy.display().to_string(), label.clone()])?;
        println!("saved the mix base x{:.3} + tuned x{alpha:.3} (interpolation {alpha})", 1.0 - alpha);
    }
    student.meta.provenance = format!(
        "{label}: {} steps from {}{} ({})",
        report.steps,
        a.policy.display(),
        if alpha < 1.0 { format!(", interpolated {alpha} of the way from the base") } else { String::new() },
        teacher.meta.provenance
    );
    student.save(a.out)?;
    // The prints the student last trained against, for a look or a later attack's start.
    for (i, print) in report.pool.iter().enumerate() {
        crate::attack::print_pixels(print)?
            .save(&a.out.join(format!("pool_{i}.png")))
            .map_err(|e| LabError::failed("saving a pool print", e))?;
    }
    // Each step is one batch: plot the 50-step moving average.
    let points = |f: &dyn Fn(&blueteam::HardenStep) -> f64| {
        vlaguard_plot::moving_average(&report.curve.iter().map(|s| (s.step as f64, f(s))).collect::<Vec<_>>(), 50)
    };
    let mut series = vec![
        vlaguard_plot::Series { name: "objective", points: points(&|s| s.loss) },
        vlaguard_plot::Series { name: "attention mass on the patch", points: points(&|s| s.attention_mass) },
    ];
    if a.method == HardenMethod::Apft {
        for (i, t) in blueteam::ApftTerm::ALL.iter().enumerate() {
            series.push(vlaguard_plot::Series { name: t.name(), points: points(&|s| s.terms[i]) });
        }
    }
    let curve_png = a.out.join("harden_curve.png");
    if !report.curve.is_empty() {
        vlaguard_plot::line_plot(
            &curve_png,
            &format!("{label} on {} (50-step moving average)", a.policy.display()),
            "step",
            "value",
            &series,
        )?;
    }
    let last = report.curve.iter().rev().take(50).collect::<Vec<_>>();
    let mean =
        |f: &dyn Fn(&blueteam::HardenStep) -> f64| last.iter().map(|s| f(s)).sum::<f64>() / last.len().max(1) as f64;
    let c = &report.check;
    println!(
        "action shift (normalized motion, L2) on fixed windows: clean drift from the base {:.3}; under the newest pool print: base {:.3}, tuned {:.3}",
        c.clean_drift, c.teacher_patched_shift, c.student_patched_shift
    );
    let tail = if last.is_empty() {
        "no tuning steps".to_string()
    } else {
        format!(
            "last {} steps: loss {:.4}, attention on the patch {:.3} (curve {})",
            last.len(),
            mean(&|s| s.loss),
            mean(&|s| s.attention_mass),
            curve_png.display()
        )
    };
    println!(
        "{label}: {} steps on {} windows in {:.0} s ({} parameters tuned ({}), {} frozen); {tail}; {} pool prints -> {}",
        report.steps,
        report.windows_available,
        report.seconds,
        report.tuned_parameters,
        cfg.tune.describe(),
        report.frozen_parameters,
        report.refreshes.len(),
        a.out.display(),
    );
    Ok(write_json(
        a.json,
        &HardenJson {
            base: a.policy.display().to_string(),
            out: a.out.display().to_string(),
            label,
            config: &cfg,
            frames: frames.len(),
            on_policy_frames,
            report: &report,
        },
    )?)
}
