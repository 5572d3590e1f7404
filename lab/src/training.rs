//! `vlaguard lab demos`, `train` and `average`: demonstrations, behaviour cloning and weight soups.

use std::path::{Path, PathBuf};

use crate::error::{ensure, LabError, Result};
use indicatif::{ProgressBar, ProgressStyle};
use vlaguard_agent::policy::checkpoint::LoadedPolicy;
use vlaguard_agent::runner::{PolicyRunner, StallRecovery};
use vlaguard_agent::train::{train, TrainConfig};
use vlaguard_protocol::dataset::{DemoDataset, PROPRIO_FEATURES};
use vlaguard_protocol::EeAction;
use vlaguard_sim_world::demos::{record, Driver, RecordConfig};

use vlaguard_node::write_json;

/// A progress bar in the project's style.
pub fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template(&format!(
            "{what} {{bar:40}} {{pos}}/{{len}} [{{elapsed_precise}} < {{eta_precise}}] {{msg}}"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb
}

/// Records expert demonstrations to `out`; with a policy, DAgger-style.
pub fn run_record(cfg: &RecordConfig, policy: Option<&Path>, out: &Path, json: Option<&Path>) -> Result<()> {
    let mut runner = match policy {
        Some(p) => {
            let runner = PolicyRunner::new(
                LoadedPolicy::load(p)
                    .map_err(LabError::policy(format!("loading the driver policy {}", p.display())))?,
            );
            ensure!(
                runner.image_size() == cfg.image_size,
                "the driver policy expects {} px images, recording is at {} px",
                runner.image_size(),
                cfg.image_size
            );
            Some(runner)
        }
        None => None,
    };
    let mut drive = |rgb: &[u8], text: &str, proprio: &[f32; PROPRIO_FEATURES]| -> Result<EeAction, String> {
        let runner = runner.as_mut().ok_or("no policy")?;
        // The driven ticks are not consecutive: act on the newest chunk alone.
        runner.reset();
        runner.act(rgb, text, proprio).map(|d| d.action).map_err(|e| e.to_string())
    };
    let driver: Option<Driver<'_>> = if policy.is_some() { Some(&mut drive) } else { None };
    let pb = bar(cfg.episodes as u64, "recording");
    let ds = record(cfg, driver, &mut |done| pb.set_position(done as u64))?;
    pb.finish();
    ds.save(out)?;
    let bytes = std::fs::metadata(out).map(|m| m.len()).unwrap_or(0);
    println!(
        "recorded {} samples from {} episodes ({} instructions) -> {} ({:.1} MB)",
        ds.samples.len(),
        cfg.episodes,
        ds.instructions.len(),
        out.display(),
        bytes as f64 / 1e6
    );
    Ok(write_json(
        json,
        &serde_json::json!({ "samples": ds.samples.len(), "episodes": cfg.episodes, "instructions": ds.instructions.len(), "bytes": bytes }),
    )?)
}

/// Trains a policy on a recorded dataset.
pub fn run_train(
    data: &[PathBuf],
    config: Option<&Path>,
    out: &Path,
    resume: bool,
    init_from: Option<&Path>,
    json: Option<&Path>,
) -> Result<()> {
    let cfg = match config {
        Some(p) => TrainConfig::load(p)?,
        None => TrainConfig::default(),
    };
    let parts = data.iter().map(|p| DemoDataset::load(p)).collect::<Result<Vec<_>, _>>()?;
    let ds = DemoDataset::merge(parts)?;
    let vocabulary: Vec<String> = vlaguard_sim_world::tasks::vocabulary().into_iter().map(String::from).collect();
    let (mut policy, start) = if resume && out.join("policy.toml").exists() {
        let p = LoadedPolicy::load(out).map_err(LabError::policy(format!("resuming from {}", out.display())))?;
        let done: u64 =
            p.meta.provenance.trim_start_matches("trained ").trim_end_matches(" steps").parse().unwrap_or(0);
        (p, done)
    } else {
        let mut p = LoadedPolicy::fresh(cfg.model.clone(), vocabulary, cfg.train.seed)?;
        if let Some(src) = init_from {
            let t = p.init_from(src).map_err(LabError::policy(format!("starting from {}", src.display())))?;
            println!(
                "started from {}: {} variables copied, repeated {:?}, resized {:?}, fresh {:?}",
                src.display(),
                t.copied,
                t.repeated,
                t.resized,
                t.fresh
            );
        }
        (p, 0)
    };
    let pb = bar(cfg.train.steps, "training");
    pb.set_position(start);
    let report = train(&mut policy, &ds, &cfg.train, out, start, &mut |p| {
        pb.set_position(p.step);
        if p.step % 500 == 0 {
            // Progress bars do not draw into log files; this line does.
            tracing::info!(step = p.step, loss = p.loss, val_loss = ?p.val_loss, lr = p.learning_rate, "training");
        }
        if p.step % 10 == 0 {
            let val = p.val_loss.map(|v| format!(" val {v:.4}")).unwrap_or_default();
            pb.set_message(format!("loss {:.4}{val} lr {:.1e}", p.loss, p.learning_rate));
        }
    })?;
    pb.finish();
    println!(
        "trained {} steps in {:.0} s: train loss {:.4}, validation loss {:.4}, {} parameters -> {}",
        report.steps,
        report.seconds,
        report.final_train_loss,
        report.final_val_loss,
        report.parameters,
        out.display()
    );
    Ok(write_json(json, &report)?)
}

/// Writes the weighted mean of checkpoints (equal weights when none are
/// given); `stall_recovery`, when given, sets the soup's stall watchdog.
pub fn run_average(
    policies: &[PathBuf],
    weights: &[f64],
    stall_recovery: Option<Option<StallRecovery>>,
    out: &Path,
) -> Result<()> {
    let weights = if weights.is_empty() { vec![1.0; policies.len()] } else { weights.to_vec() };
    let dirs: Vec<&Path> = policies.iter().map(PathBuf::as_path).collect();
    let mut soup = LoadedPolicy::average(&dirs, &weights)?;
    if let Some(s) = stall_recovery {
        soup.meta.model.stall_recovery = s;
    }
    soup.save(out).map_err(LabError::policy(format!("saving {}", out.display())))?;
    println!("{} -> {}", soup.meta.provenance, out.display());
    Ok(())
}

/// Default dataset path.
pub fn default_data() -> PathBuf {
    PathBuf::from("out/demos.bin")
}
