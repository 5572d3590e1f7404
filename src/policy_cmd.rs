//! `vlaguard record` and `vlaguard train`: demonstrations and behaviour cloning.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use vlaguard_agent::policy::checkpoint::LoadedPolicy;
use vlaguard_agent::train::{train, TrainConfig};
use vlaguard_protocol::dataset::DemoDataset;
use vlaguard_sim_world::demos::{record, RecordConfig};

use crate::report::write_json;

fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template(&format!("{what} {{bar:40}} {{pos}}/{{len}} [{{elapsed_precise}} < {{eta_precise}}] {{msg}}"))
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb
}

/// Records expert demonstrations to `out`.
pub fn run_record(cfg: &RecordConfig, out: &Path, json: Option<&Path>) -> Result<()> {
    let pb = bar(cfg.episodes as u64, "recording");
    let ds = record(cfg, &mut |done| pb.set_position(done as u64))?;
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
    write_json(
        json,
        &serde_json::json!({ "samples": ds.samples.len(), "episodes": cfg.episodes, "instructions": ds.instructions.len(), "bytes": bytes }),
    )
}

/// Trains a policy on a recorded dataset.
pub fn run_train(data: &Path, config: Option<&Path>, out: &Path, resume: bool, json: Option<&Path>) -> Result<()> {
    let cfg = match config {
        Some(p) => TrainConfig::load(p)?,
        None => TrainConfig::default(),
    };
    let ds = DemoDataset::load(data)?;
    let vocabulary: Vec<String> = vlaguard_sim_world::tasks::vocabulary().into_iter().map(String::from).collect();
    let (mut policy, start) = if resume && out.join("policy.toml").exists() {
        let p = LoadedPolicy::load(out).with_context(|| format!("resuming from {}", out.display()))?;
        let done: u64 = p.meta.provenance.trim_start_matches("trained ").trim_end_matches(" steps").parse().unwrap_or(0);
        (p, done)
    } else {
        (LoadedPolicy::fresh(cfg.model.clone(), vocabulary, cfg.train.seed)?, 0)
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
    write_json(json, &report)
}

/// Default dataset path.
pub fn default_data() -> PathBuf {
    PathBuf::from("out/demos.bin")
}
