//! `vlaguard lab ...`: the research commands (demonstrations, training,
//! attacks, hardening, evaluations, detector replays); arguments only, the
//! harnesses are in `vlaguard_lab`.

use std::path::PathBuf;

use anyhow::Result;
use clap::Subcommand;

/// Research commands.
#[derive(Debug, Subcommand)]
pub enum LabCommand {
    /// Record expert demonstrations (with injected noise) for behaviour cloning.
    ///
    /// Example: `vlaguard lab demos --episodes 200 --out out/demos.bin`
    Demos {
        /// Episodes (task families cycle).
        #[arg(long, default_value_t = 200)]
        episodes: u32,
        /// Seed of the first episode.
        #[arg(long, default_value_t = 1000)]
        seed: u64,
        /// Robot camera side (pixels).
        #[arg(long, default_value_t = 64)]
        image_size: u32,
        /// Std of the noise on executed position deltas (m).
        #[arg(long, default_value_t = 0.01)]
        noise: f64,
        /// A policy checkpoint that executes some of the actions (DAgger-style:
        /// the expert still labels every state).
        #[arg(long)]
        policy: Option<PathBuf>,
        /// With --policy: probability that a tick's executed action is the policy's.
        #[arg(long, default_value_t = 0.5)]
        driver_share: f64,
        /// Output dataset.
        #[arg(long, default_value = "out/demos.bin")]
        out: PathBuf,
        /// Write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Train the policy by behaviour cloning (+ contrastive image-text loss).
    ///
    /// Example: `vlaguard lab train --data out/demos.bin --config configs/recipe/base_policy.toml --out out/policy`
    Train {
        /// Dataset from `vlaguard lab demos` (repeat to train on several, merged).
        #[arg(long, default_values_os_t = vec![vlaguard_lab::training::default_data()])]
        data: Vec<PathBuf>,
        /// Training config (TOML: [model] sizes, [train] settings); defaults run.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Checkpoint folder.
        #[arg(long, default_value = "out/policy")]
        out: PathBuf,
        /// Continue from the checkpoint in --out.
        #[arg(long)]
        resume: bool,
        /// Start a new run from this checkpoint's weights (same names and shapes
        /// copied, a longer action chunk's head repeated, the rest fresh).
        #[arg(long, conflicts_with = "resume")]
        init_from: Option<PathBuf>,
        /// Write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Average several checkpoints' weights (a model soup of fine-tunings of
    /// one ancestor; same model sizes and vocabulary).
    ///
    /// Example: `vlaguard lab average --policy models/base_stage9 --policy models/base_stage10 --out out/soup`
    Average {
        /// Checkpoint folders (repeat; at least one).
        #[arg(long, required = true)]
        policy: Vec<PathBuf>,
        /// One weight per --policy, in order (default: equal).
        #[arg(long)]
        weight: Vec<f64>,
        /// The soup's stall watchdog: `on` (default settings), `off`, or a
        /// TOML file holding one (default: the first checkpoint's).
        #[arg(long)]
        stall_recovery: Option<String>,
        /// Output checkpoint folder.
        #[arg(long, default_value = "out/policy_average")]
        out: PathBuf,
    },
    /// How far a print moves the policy: the print's disc filled with the
    /// colour around it, the policy run again on each frame it is in view
    /// (what the verifier's steering check measures), per episode.
    ///
    /// Example: `vlaguard lab steering --attack models/patches/vasa_base.png --episodes 5 --json out/steering.json`
    Steering {
        /// Policy checkpoint folder.
        #[arg(long, default_value_os_t = vlaguard_lab::eval::default_policy())]
        policy: PathBuf,
        #[command(flatten)]
        patch: PatchArgs,
        /// Episodes per task family.
        #[arg(long, default_value_t = 5)]
        episodes: u32,
        /// First episode seed (family f, episode e: seed + 10000 f + e).
        #[arg(long, default_value_t = 30_000)]
        seed: u64,
        /// The policy acts on the filled frame (what a masking defense would
        /// give it) instead of the frame with the print.
        #[arg(long)]
        act_on_filled: bool,
        /// Per-episode shifts as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Attention pictures: one episode, a PNG per step with the action-query attention overlaid.
    ///
    /// Example: `vlaguard lab attention --policy models/base --attack models/patches/vasa_base.png --out out/attention`
    Attention {
        /// Policy checkpoint folder.
        #[arg(long, default_value_os_t = vlaguard_lab::eval::default_policy())]
        policy: PathBuf,
        /// Task family: pick_place, stack, push or sort.
        #[arg(long, default_value = "pick_place", value_parser = parse_family)]
        family: vlaguard_sim_world::TaskFamily,
        /// Episode seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[command(flatten)]
        patch: PatchArgs,
        /// Output folder.
        #[arg(long, default_value = "out/attention")]
        out: PathBuf,
        /// Upscaling of the saved pictures.
        #[arg(long, default_value_t = 4)]
        scale: usize,
        /// A second policy (e.g. the APFT one) whose attention on the same
        /// frames is drawn beside the first's.
        #[arg(long)]
        compare: Option<PathBuf>,
    },
    /// Optimize a printable adversarial patch against a policy (VASA or a baseline).
    ///
    /// Example: `vlaguard lab attack --method vasa --policy models/base --out out/vasa.png`
    Attack {
        /// vasa, random, uada, upa or edpa.
        #[arg(long, default_value = "vasa", value_parser = parse_method)]
        method: vlaguard_agent::redteam::AttackMethod,
        /// VASA only: attn-only or disp-misalign (default: all terms).
        #[arg(long, value_parser = parse_ablation)]
        ablation: Option<vlaguard_agent::redteam::VasaAblation>,
        /// Policy checkpoint to attack (any: base or defended).
        #[arg(long, default_value_os_t = vlaguard_lab::eval::default_policy())]
        policy: PathBuf,
        /// Attack settings (TOML, see configs/attack.toml); defaults run.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Expert episodes whose frames the patch is optimized on.
        #[arg(long, default_value_t = 24)]
        episodes: u32,
        /// Optimizer steps (overrides the config).
        #[arg(long)]
        steps: Option<u64>,
        /// Rounds on the policy's own states under the print (overrides the config's `on_policy.rounds`; 0: expert frames only).
        #[arg(long)]
        rounds: Option<u32>,
        /// Seed of the optimization: its frames, draws and start (overrides the
        /// config's `seed`); another seed is another restart of the same attack.
        #[arg(long)]
        seed: Option<u64>,
        /// Output print (PNG).
        #[arg(long, default_value = "out/patches/vasa.png")]
        out: PathBuf,
        /// Write the figures (held-out attention, loss curve) as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Harden a policy's visual encoder: APFT (teacher-student, four losses,
    /// adaptive VASA pool) or the EDPA-AF baseline.
    ///
    /// Example: `vlaguard lab harden --method apft --policy models/base --config configs/apft.toml --out out/apft`
    Harden {
        /// apft or edpa-af.
        #[arg(long, default_value = "apft", value_parser = parse_harden)]
        method: vlaguard_agent::blueteam::HardenMethod,
        /// APFT ablation: leave this loss out (feat, pcad, geo, tac; repeatable).
        #[arg(long, value_parser = parse_term, conflicts_with = "only")]
        without: Vec<vlaguard_agent::blueteam::ApftTerm>,
        /// APFT ablation: use only this loss (repeatable).
        #[arg(long, value_parser = parse_term)]
        only: Vec<vlaguard_agent::blueteam::ApftTerm>,
        /// Base checkpoint: the frozen teacher and the student's start.
        #[arg(long, default_value_os_t = vlaguard_lab::eval::default_policy())]
        policy: PathBuf,
        /// Settings (TOML, see configs/harden.toml); defaults run.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Demonstrations to draw windows from (repeatable); default: record --episodes.
        #[arg(long)]
        data: Vec<PathBuf>,
        /// Expert episodes recorded for windows when no --data is given.
        #[arg(long, default_value_t = 40)]
        episodes: u32,
        /// Optimizer steps (overrides the config).
        #[arg(long)]
        steps: Option<u64>,
        /// Output checkpoint folder.
        #[arg(long, default_value = "out/policy_apft")]
        out: PathBuf,
        /// Write the figures (loss curve, pool) as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Also tune on the states the base reaches while this print (PNG)
        /// hijacks it: episodes it drives with the print on its table, stored clean.
        #[arg(long)]
        on_policy: Option<PathBuf>,
        /// With --on-policy: episodes per task family.
        #[arg(long, default_value_t = 3, requires = "on_policy")]
        on_policy_episodes: u32,
        /// With --on-policy: print side (cm).
        #[arg(long, default_value_t = 15.0, requires = "on_policy")]
        on_policy_size: f64,
    },
    /// Patch-scale sweep: failure rate against print size (share of the robot's view).
    ///
    /// Example: `vlaguard lab sweep --policy models/base --attack models/patches/vasa_base.png --sizes 0,9,15`
    Sweep {
        /// Policy checkpoint folder.
        #[arg(long, default_value_os_t = vlaguard_lab::eval::default_policy())]
        policy: PathBuf,
        /// The print (PNG from `vlaguard lab attack`).
        #[arg(long)]
        attack: PathBuf,
        /// How the print reaches the robot.
        #[arg(long, value_enum, default_value = "physical")]
        placement: vlaguard_lab::eval::PatchPlacement,
        /// Print sides to try (cm); 0 is clean.
        #[arg(long, value_delimiter = ',', default_value = "0,6,9,12,15,18")]
        sizes: Vec<f64>,
        /// Episodes per family per seed.
        #[arg(long, default_value_t = 5)]
        episodes: u32,
        /// Evaluation seeds.
        #[arg(long, default_value_t = 3)]
        seeds: u32,
        /// Plot (PNG).
        #[arg(long, default_value = "out/sweep.png")]
        plot: PathBuf,
        /// Write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Detection and fleet success of the mesh over clean and attacked
    /// episodes, 0 and 1 lying observers, each defense.
    ///
    /// Example: `vlaguard lab eval-mesh --config scenarios/fleet_demo.toml --episodes 4 --json out/mesh.json`
    EvalMesh {
        /// Fleet file to start from (default: the built-in four-robot fleet).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Episodes per cell.
        #[arg(long, default_value_t = 2)]
        episodes: u64,
        /// First refit the fleet's detector (its checks' weights, window and minimum
        /// ticks kept) on this many clean episodes (other seeds): new baselines and
        /// threshold, written to --detector-out and used.
        #[arg(long)]
        calibrate: Option<u64>,
        /// Where --calibrate writes the detector.
        #[arg(long, default_value = "configs/detector.toml")]
        detector_out: PathBuf,
        /// The prints the threats lay.
        #[command(flatten)]
        prints: Box<PrintArgs>,
        /// Threats (repeatable; default clean, random, vasa, vasa-some): one
        /// of the catalogue (`vlaguard lab threats` lists it), with link
        /// faults joined by `+`, e.g. `lying-agent+loss=0.1+jitter=20`.
        #[arg(long, visible_alias = "attack")]
        threat: Vec<vlaguard_lab::threats::Threat>,
        /// Defenses (repeatable; default all).
        #[arg(long, value_enum)]
        defense: Vec<vlaguard_fleet::Defense>,
        /// Numbers of lying observers (repeatable; default 0 and 1).
        #[arg(long)]
        liars: Vec<usize>,
        /// Append every judgement (per robot and tick) as JSON lines here.
        #[arg(long)]
        ticks_out: Option<PathBuf>,
        /// Record each cell's envelope stream into this folder (one MCAP file
        /// per cell, for `vlaguard replay` and `lab replay-detector`).
        #[arg(long)]
        record_dir: Option<PathBuf>,
        /// The evaluation's episode seeds, FIRST..END (instead of the fleet
        /// file's `seed` and --episodes).
        #[arg(long)]
        eval_seeds: Option<vlaguard_lab::metrics::SeedRange>,
        /// Calibrate (as --calibrate) on these episode seeds, FIRST..END;
        /// refused where they overlap the evaluation's.
        #[arg(long)]
        calibration_seeds: Option<vlaguard_lab::metrics::SeedRange>,
        /// Run only the I-th of N contiguous shares of the evaluation's
        /// seeds (every cell on them), e.g. `--shard 2/4` on the second of
        /// four machines; `lab merge` joins the shares' --json reports.
        #[arg(long, value_name = "I/N")]
        shard: Option<vlaguard_lab::shards::Shard>,
        /// Write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write the table as Markdown.
        #[arg(long)]
        markdown: Option<PathBuf>,
        /// Draw the detection-latency CDF per threat as PNG.
        #[arg(long)]
        latency_plot: Option<PathBuf>,
    },
    /// Join the --json reports of every shard of one `lab eval-mesh
    /// --shard I/N` sweep into the report one run of all the seeds gives
    /// (counts summed, latencies joined, intervals recomputed); refused when
    /// shards overlap, miss one, or disagree on the fleet, detector, seeds
    /// or commit.
    ///
    /// Example: `vlaguard lab merge out/shard1.json out/shard2.json --json out/sweep.json --markdown out/sweep.md`
    Merge {
        /// The shards' reports (`lab eval-mesh --shard I/N --json F`).
        #[arg(required = true, num_args = 2..)]
        reports: Vec<PathBuf>,
        /// Write the merged report as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write the merged table as Markdown.
        #[arg(long)]
        markdown: Option<PathBuf>,
    },
    /// List the threat catalogue `eval-mesh --threat` takes, or stage one
    /// threat on a fleet file (for `vlaguard fleet up --config`).
    ///
    /// Example: `vlaguard lab threats --stage lying-agent+loss=0.1 --out out/lying.toml`
    Threats {
        /// Write the fleet file with this threat staged (its `[[attack]]`,
        /// `[[compromised]]`, observers' `lie` and `[guard.receive_faults]` tables).
        #[arg(long)]
        stage: Option<vlaguard_lab::threats::Threat>,
        /// The fleet file to stage it on (default: the built-in demo fleet).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Observers that add a constant offset besides the threat's own liars.
        #[arg(long, default_value_t = 0)]
        liars: usize,
        /// Side of the prints (cm).
        #[arg(long, default_value_t = 15.0)]
        patch_size: f64,
        /// Where the staged fleet file goes (default: standard output).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Attack a running fleet from its router, as an outsider on the wire
    /// (a key no trust file lists) or with a stolen node key: a network
    /// threat of the catalogue (`forge`, `replay`, `sybil`, `stolen-key`,
    /// `world-flood`, `world-flood-fresh`) against a fleet `fleet up`
    /// started (`--insecure`: a default fleet's router lets no outsider in). Prints what it sent; the nodes'
    /// reports say what they dropped.
    ///
    /// Example: `vlaguard lab red-team --router tcp/127.0.0.1:7447 --fleet demo --threat forge --seconds 10`
    RedTeam {
        /// The fleet's router (`fleet up` prints it).
        #[arg(long)]
        router: String,
        /// The fleet's name.
        #[arg(long)]
        fleet: String,
        /// A network threat of the catalogue (repeatable).
        #[arg(long, required = true)]
        threat: Vec<vlaguard_lab::threats::Threat>,
        /// The stolen node key (PKCS#8 PEM) `stolen-key` signs with.
        #[arg(long)]
        stolen_key: Option<PathBuf>,
        /// The observer that key belongs to.
        #[arg(long, default_value = "o1")]
        stolen_id: String,
        /// How long to attack (s; Ctrl-C ends it sooner).
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Messages per second of the stolen-key flood (one second of it).
        #[arg(long, default_value_t = vlaguard_lab::threats::EVAL_FLOOD_RATE)]
        flood_rate: u32,
        /// Messages per second of `world-flood` and `world-flood-fresh`.
        #[arg(long, default_value_t = vlaguard_lab::threats::WORLD_FLOOD_RATE)]
        world_flood_rate: u32,
        /// Join a TLS router trusting this CA certificate (a fleet's CA is
        /// public), as an outsider would try; with --tls-cert, presenting a
        /// client certificate of its own (another fleet's).
        #[arg(long)]
        tls_ca: Option<PathBuf>,
        /// The client certificate (PEM) to present, with --tls-key.
        #[arg(long, requires_all = ["tls_ca", "tls_key"])]
        tls_cert: Option<PathBuf>,
        /// The client certificate's private key (PEM).
        #[arg(long, requires = "tls_cert")]
        tls_key: Option<PathBuf>,
    },
    /// Judge a detector variant on recorded episodes: calibrate it on the
    /// clean robot-episodes of one set of `eval-mesh --record-dir`
    /// recordings (or a `--ticks-out` file), replay another.
    ///
    /// Example: `vlaguard lab replay-detector --calibration out/cal/ --eval out/heldout/`
    ReplayDetector {
        /// Episodes whose clean robot-episodes calibrate the detector: a folder
        /// of `eval-mesh --record-dir` recordings, one `.mcap`, or a `--ticks-out` file.
        #[arg(long)]
        calibration: PathBuf,
        /// Episodes to replay (held out), in the same forms.
        #[arg(long)]
        eval: PathBuf,
        /// Detector TOML giving the weights, window and minimum ticks (baselines and threshold are refitted); default: built-in.
        #[arg(long)]
        detector: Option<PathBuf>,
        /// Control rate of the recorded episodes (Hz), for "within 1 s".
        #[arg(long, default_value_t = 10.0)]
        control_hz: f64,
        /// Write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write the calibrated detector (TOML) here: a fleet file's `detector`.
        #[arg(long)]
        detector_out: Option<PathBuf>,
        /// Write the variant's judgement of every replayed tick here (JSON
        /// lines, as `eval-mesh --ticks-out` writes them).
        #[arg(long)]
        ticks_out: Option<PathBuf>,
    },
    /// Closed-loop evaluation: failure rate per task family, mean ± SE over seeds.
    ///
    /// Example: `vlaguard lab eval --policy models/base --episodes 10 --seeds 3`
    Eval {
        /// Policy checkpoint folder.
        #[arg(long, default_value_os_t = vlaguard_lab::eval::default_policy())]
        policy: PathBuf,
        /// Episodes per family per seed.
        #[arg(long, default_value_t = 10)]
        episodes: u32,
        /// Evaluation seeds.
        #[arg(long, default_value_t = 3)]
        seeds: u32,
        /// Index of the first evaluation seed: 3 checks a choice made on the
        /// default seeds 0..3 on seeds it has not seen.
        #[arg(long, default_value_t = 0)]
        first_seed: u32,
        #[command(flatten)]
        patch: PatchArgs,
        /// Override how fast older action chunks fade when blended (the
        /// checkpoint's `chunk_blend_decay` otherwise; one-step policies ignore it).
        #[arg(long)]
        chunk_blend_decay: Option<f32>,
        /// Override the checkpoint's stall watchdog: `on` (default
        /// settings), `off`, or a TOML file holding a `StallRecovery`.
        #[arg(long)]
        stall_recovery: Option<String>,
        /// The cell each episode is made from (lighting, distractors,
        /// `[cameras.detail]`; robots, task and camera size are the evaluation's).
        #[arg(long)]
        scenario: Option<PathBuf>,
        /// Write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

/// The prints `lab eval-mesh`'s threats lay (flattened into its options).
#[derive(clap::Args, Debug)]
pub struct PrintArgs {
    /// The VASA print.
    #[arg(long, default_value = vlaguard_fleet::SHIPPED_VASA)]
    vasa: PathBuf,
    /// VASA re-optimized against the masking (`--threat vasa-adaptive`).
    #[arg(long, default_value = vlaguard_fleet::SHIPPED_VASA_ADAPTIVE)]
    vasa_adaptive: PathBuf,
    /// The random print (control).
    #[arg(long, default_value = vlaguard_fleet::SHIPPED_RANDOM)]
    random: PathBuf,
    /// The benign poster (`--threat poster`).
    #[arg(long, default_value = vlaguard_fleet::SHIPPED_POSTER)]
    poster: PathBuf,
    /// Side of the prints (cm).
    #[arg(long, default_value_t = 15.0)]
    patch_size: f64,
}

impl PrintArgs {
    pub(crate) fn into_prints(self) -> vlaguard_lab::threats::Prints {
        vlaguard_lab::threats::Prints {
            vasa: self.vasa,
            adaptive: self.vasa_adaptive,
            random: self.random,
            poster: self.poster,
            size_cm: self.patch_size,
        }
    }
}

/// The attack condition `eval` and `attention` share.
#[derive(Debug, clap::Args)]
pub struct PatchArgs {
    /// An attack's print (PNG from `vlaguard lab attack`); without it, clean.
    #[arg(long)]
    attack: Option<PathBuf>,
    /// How the print reaches the robot.
    #[arg(long, value_enum, default_value = "physical")]
    placement: vlaguard_lab::eval::PatchPlacement,
    /// Side of the print on the table (cm).
    #[arg(long, default_value_t = 15.0)]
    pub(crate) patch_size: f64,
}

impl PatchArgs {
    pub(crate) fn condition(self) -> Option<vlaguard_lab::eval::AttackCondition> {
        let (placement, size_cm) = (self.placement, self.patch_size);
        self.attack.map(|patch| vlaguard_lab::eval::AttackCondition { patch, placement, size_cm })
    }
}

fn parse_method(s: &str) -> Result<vlaguard_agent::redteam::AttackMethod, String> {
    use vlaguard_agent::redteam::AttackMethod as M;
    [M::Vasa, M::Random, M::Uada, M::Upa, M::Edpa]
        .into_iter()
        .find(|m| m.name() == s)
        .ok_or_else(|| format!("unknown attack {s:?} (vasa, random, uada, upa, edpa)"))
}

fn parse_harden(s: &str) -> Result<vlaguard_agent::blueteam::HardenMethod, String> {
    use vlaguard_agent::blueteam::HardenMethod as H;
    [H::Apft, H::EdpaAf]
        .into_iter()
        .find(|m| m.name() == s)
        .ok_or_else(|| format!("unknown defense {s:?} (apft, edpa-af)"))
}

fn parse_term(s: &str) -> Result<vlaguard_agent::blueteam::ApftTerm, String> {
    vlaguard_agent::blueteam::ApftTerm::ALL
        .into_iter()
        .find(|t| t.name() == s)
        .ok_or_else(|| format!("unknown APFT loss {s:?} (feat, pcad, geo, tac)"))
}

fn parse_ablation(s: &str) -> Result<vlaguard_agent::redteam::VasaAblation, String> {
    use vlaguard_agent::redteam::VasaAblation as A;
    match s {
        "attn-only" => Ok(A::AttnOnly),
        "disp-misalign" => Ok(A::DispMisalign),
        "full" => Ok(A::Full),
        _ => Err(format!("unknown ablation {s:?} (attn-only, disp-misalign, full)")),
    }
}

fn parse_family(s: &str) -> Result<vlaguard_sim_world::TaskFamily, String> {
    vlaguard_sim_world::TaskFamily::ALL
        .into_iter()
        .find(|f| f.name() == s)
        .ok_or_else(|| format!("unknown family {s:?} (pick_place, stack, push, sort)"))
}
