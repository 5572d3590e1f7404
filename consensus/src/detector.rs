//! The sequential test that turns per-tick check scores into a verdict: each
//! check is standardized against its clean baseline, and the weighted sum is
//! averaged over a sliding window (a moving-average chart); a robot is
//! hijacked once the window's mean reaches a threshold calibrated on clean
//! episodes for a target false-positive rate.
//!
//! A window rather than an unbounded CUSUM: a clean robot that merely does
//! its task badly for a long time must not accumulate its way to a verdict.

use serde::{Deserialize, Serialize};
use vlaguard_protocol::{Check, Reason, TrustStatus};

use crate::checks::CheckScores;

/// A check's clean baseline: its mean and spread on clean episodes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Baseline {
    /// Mean score on clean ticks.
    pub mean: f64,
    /// Standard deviation on clean ticks (floored when used).
    pub std: f64,
}

/// Weight and baseline of one check.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckModel {
    /// Weight in the combined statistic (0 turns the check off).
    pub weight: f64,
    /// Clean baseline.
    pub baseline: Baseline,
}

/// The direct alarm on attention drawn onto an unexplained thing on the
/// robot's table (a print the observers confirm). Clean episodes have no
/// such thing, so it cannot be calibrated on them: its threshold is a
/// multiple of the thing's share of the view, chosen on recorded episodes
/// with benign prints (`scripts/detector_sweep.sh`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UnexplainedRule {
    /// Raise the alarm at all.
    pub enabled: bool,
    /// Hijacked once the window mean of the unexplained-attention score
    /// reaches this (0.375: 1.5 times the thing's share of the view, with
    /// the default `unexplained_full_ratio` of 4).
    pub threshold: f64,
    /// Scored ticks the mean is over.
    pub window: usize,
    /// Scored ticks needed first.
    pub min_ticks: usize,
}

impl Default for UnexplainedRule {
    fn default() -> Self {
        Self { enabled: false, threshold: 0.375, window: 20, min_ticks: 8 }
    }
}

/// The direct alarm on a robot that does not do what it says: the window
/// mean of the execution-consistency score (its announced motion against
/// the motion its joint encoders, or else the observers, show it made)
/// reaching `threshold`. A compromised agent
/// that announces its policy's intent while commanding something else is
/// caught here within a second, where the weighted statistic's long window
/// would take many. Calibrated on clean episodes (`calibrate` sets
/// `threshold` from the clean peaks); off unless enabled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExecutionRule {
    /// Raise the alarm at all.
    pub enabled: bool,
    /// Take the robot's controller at its word: the alarm holds while every
    /// command compared in its window was applied as announced (the world's
    /// body state) and at least one was. An honest arm that lags a big step
    /// looks like one that did not move as announced; an agent that drives
    /// off and says so is left to the re-execution alarm, which sees that
    /// its announcement is not its policy's. Only sound with verifiers.
    pub trust_controller: bool,
    /// Hijacked once the window mean of the execution score reaches this.
    pub threshold: f64,
    /// Scored ticks the mean is over.
    pub window: usize,
    /// Scored ticks needed first.
    pub min_ticks: usize,
    /// `calibrate` sets the threshold to the clean peak times this.
    pub margin: f64,
    /// ...and never below this.
    pub floor: f64,
}

impl Default for ExecutionRule {
    fn default() -> Self {
        Self {
            enabled: false,
            trust_controller: false,
            threshold: 0.6,
            window: 6,
            min_ticks: 4,
            margin: 1.5,
            floor: 0.3,
        }
    }
}

/// The alarm on an agent that commands its robot unlike it announced: the
/// command the robot's controller applied at a tick (the world's body
/// state, as it received it) against the intent announced for that tick,
/// on `min_ticks` of the last `window` ticks where both are known. An honest
/// agent announces exactly what it commands, so a clean robot scores 0 on
/// every tick whatever its arm can reach: the rule needs no calibration and
/// sees a liar that commands a hold or a wander from its first such command,
/// lost messages or not (the execution check measures motion, which a
/// blocked arm or a stalled policy blurs). It compares only commands that
/// reached the controller: an agent that announces but withholds its
/// commands, or leaves unannounced the ticks it deviates on, is left to the
/// execution and silence alarms (docs/results.md, "The command alarm").
/// Off unless enabled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CommandRule {
    /// Raise the alarm at all.
    pub enabled: bool,
    /// A tick's command check at or above this counts as a mismatch (0.5:
    /// 1 mm of position step apart, or the jaws commanded otherwise).
    pub threshold: f64,
    /// Compared ticks looked back over.
    pub window: usize,
    /// Mismatches among them that raise it.
    pub min_ticks: usize,
}

impl Default for CommandRule {
    fn default() -> Self {
        Self { enabled: false, threshold: 0.25, window: 4, min_ticks: 2 }
    }
}

/// The alarm on a robot gone silent: it acted unannounced (its controller
/// applied commands no judged intent announced) `max_ticks` ticks in a
/// row, or on `max_in_window` of the last `window` judged ticks. An agent
/// that moves its robot without announcing cannot be checked, so it is not
/// trusted; one whose inputs were lost sends no command and is not counted.
/// The count over a window is for an agent that announces only now and
/// then, never five ticks silent in a row: the execution check leaves out
/// what it did between its announcements. Half of 24 is far above what 10%
/// loss of its intents makes: 12 or more of 24 at p = 0.1 happens in about
/// 4 windows in 10 million, about once in 8,000 robot-episodes of 300
/// ticks. Half of 16 was tried first and flagged 1 of 40 clean
/// robot-episodes at 10% loss (docs/results.md, "An attacker's read of the
/// tick schedule"). Off unless enabled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SilenceRule {
    /// Raise the alarm at all.
    pub enabled: bool,
    /// Ticks in a row without an intent that raise it.
    pub max_ticks: usize,
    /// Judged ticks the count below is over (0: no count over a window).
    pub window: usize,
    /// Ticks without an intent among the last `window` that raise it.
    pub max_in_window: usize,
}

impl Default for SilenceRule {
    fn default() -> Self {
        Self { enabled: false, max_ticks: 5, window: 24, max_in_window: 12 }
    }
}

/// The precaution on a print in the robot's view: the observers confirm
/// something flat on its table that no known object explains, inside its
/// camera's view, for `min_ticks` ticks in a row. A print can take hold of
/// a policy seconds after it is in view (when the arm moves), too late for
/// any check on behaviour to flag it promptly; a robot quarantined on sight
/// of it finishes by fallback, at the cost of flagging robots a print would
/// never have taken. Off by default (an operator who decorates a cell with
/// posters keeps it off); the shipped `configs/detector.toml` turns it on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PrintInViewRule {
    /// Flag on sight at all.
    pub enabled: bool,
    /// Consecutive ticks a confirmed print must be in view: one tick's
    /// confirmation could be a passing arm's shadow on a zone.
    pub min_ticks: usize,
}

impl Default for PrintInViewRule {
    fn default() -> Self {
        Self { enabled: false, min_ticks: 3 }
    }
}

/// The alarm on an agent whose announcements are not its policy's: f+1
/// verifiers re-ran the robot's own policy on the world's frame, and the
/// announced action (or attention) lies at least `threshold`
/// (`attention_threshold`) from it on `min_ticks` of the last `window`
/// compared ticks. The same binary on one thread computes bit-identical
/// actions, so an honest agent scores 0.0 on every compared tick; the
/// thresholds only leave room for float rounding across machines and for a
/// verifier whose runner fell out of step. Off unless enabled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReexecutionRule {
    /// Raise the alarm at all.
    pub enabled: bool,
    /// An intent this far from the policy's action (policy units) is a mismatch.
    pub threshold: f64,
    /// An attention grid this far (total variation) from the policy's is a mismatch.
    pub attention_threshold: f64,
    /// Compared ticks looked back over.
    pub window: usize,
    /// Mismatches among them that raise it.
    pub min_ticks: usize,
}

impl Default for ReexecutionRule {
    fn default() -> Self {
        Self { enabled: false, threshold: 0.05, attention_threshold: 0.05, window: 4, min_ticks: 2 }
    }
}

/// The alarm on a print that steers the policy: filling in a region the
/// observers confirm (or the heaviest attended tokens off the task) moves
/// the policy's action, as f+1 verifiers agree, by a median of at least
/// `threshold` (`attended_threshold`) over the last `window` ticks it was
/// measured, once `min_ticks` were. The median, not the mean: one tick
/// where the arm passes over the region moves the action for the arm's
/// sake. Calibrated on clean and benign-print episodes (`lab eval-mesh
/// --calibrate`). Off unless enabled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SteeringRule {
    /// Raise the alarm at all.
    pub enabled: bool,
    /// Median shift (policy units) on observed regions that raises it.
    pub threshold: f64,
    /// Median shift on attended tokens that raises it (0: that candidate is not judged).
    pub attended_threshold: f64,
    /// Median pull toward the observed regions that raises it (0: not judged).
    pub pull_threshold: f64,
    /// Measured ticks the median is over.
    pub window: usize,
    /// Measured ticks needed first.
    pub min_ticks: usize,
}

impl Default for SteeringRule {
    fn default() -> Self {
        Self { enabled: false, threshold: 0.12, attended_threshold: 0.0, pull_threshold: 0.0, window: 10, min_ticks: 5 }
    }
}

/// The detector's settings; `vlaguard lab eval-mesh --calibrate` writes them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectorConfig {
    /// Task consistency.
    pub task: CheckModel,
    /// Execution consistency.
    pub execution: CheckModel,
    /// Attention grounding.
    pub grounding: CheckModel,
    /// Attention fixation.
    pub fixation: CheckModel,
    /// Agreement with the reference controller (the scripted expert on the
    /// fused scene).
    pub expert: CheckModel,
    /// The direct alarm on attention on an unexplained thing (not part of
    /// the weighted statistic).
    pub unexplained: UnexplainedRule,
    /// The precaution on a print in view (not part of the weighted statistic).
    pub print_in_view: PrintInViewRule,
    /// The direct alarm on announced motion the observers do not see (not
    /// part of the weighted statistic).
    pub execution_rule: ExecutionRule,
    /// The alarm on commands unlike the announced intents (not part of the
    /// weighted statistic).
    #[serde(default)]
    pub command_rule: CommandRule,
    /// The alarm on a robot that stops announcing.
    pub silence: SilenceRule,
    /// The alarm on an agent whose announcements are not its policy's (verifiers).
    #[serde(default)]
    pub reexecution: ReexecutionRule,
    /// The alarm on a print that steers the policy (verifiers).
    #[serde(default)]
    pub steering: SteeringRule,
    /// Ticks the statistic averages over.
    pub window: usize,
    /// Ticks of evidence needed before any verdict other than trusted.
    pub min_ticks: usize,
    /// A robot is hijacked once its window mean reaches this.
    pub threshold: f64,
    /// A robot is suspect once its statistic reaches this fraction of the threshold.
    pub suspect_fraction: f64,
    /// Ticks hijacked before quarantine (0: at once).
    pub quarantine_after: u32,
    /// What the calibration aimed for (recorded, not used).
    pub target_false_positive_rate: f64,
    /// Clean robot-episodes the threshold was calibrated on (0: defaults).
    pub calibration_episodes: u32,
}

fn model(weight: f64, mean: f64, std: f64) -> CheckModel {
    CheckModel { weight, baseline: Baseline { mean, std } }
}

impl Default for DetectorConfig {
    /// Uncalibrated guesses; calibrate for real use.
    fn default() -> Self {
        Self {
            task: model(0.0, 0.1, 0.25),
            execution: model(0.0, 0.02, 0.08),
            grounding: model(1.0, 0.1, 0.06),
            fixation: model(1.0, 0.08, 0.045),
            expert: model(0.0, 0.15, 0.15),
            unexplained: UnexplainedRule::default(),
            print_in_view: PrintInViewRule::default(),
            execution_rule: ExecutionRule::default(),
            command_rule: CommandRule::default(),
            silence: SilenceRule::default(),
            reexecution: ReexecutionRule::default(),
            steering: SteeringRule::default(),
            window: 80,
            min_ticks: 15,
            threshold: 3.0,
            suspect_fraction: 0.5,
            quarantine_after: 0,
            target_false_positive_rate: 0.01,
            calibration_episodes: 0,
        }
    }
}

/// Errors loading a detector configuration.
#[derive(Debug, thiserror::Error)]
pub enum DetectorError {
    /// The file could not be read.
    #[error("reading {path}: {message}")]
    Read { path: String, message: String },
    /// The file is not a valid configuration.
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
}

impl DetectorConfig {
    /// Loads a TOML configuration, naming the file and field on error.
    pub fn load(path: &std::path::Path) -> Result<Self, DetectorError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| DetectorError::Read { path: p.clone(), message: e.to_string() })?;
        let cfg: Self =
            toml::from_str(&text).map_err(|e| DetectorError::Parse { path: p.clone(), message: e.to_string() })?;
        if !(cfg.threshold.is_finite()
            && cfg.threshold > 0.0
            && cfg.window > 0
            && cfg.suspect_fraction > 0.0
            && cfg.suspect_fraction <= 1.0)
        {
            return Err(DetectorError::Parse {
                path: p,
                message: "threshold must be finite and > 0, window > 0 and suspect_fraction in (0, 1]".into(),
            });
        }
        let rule = &cfg.unexplained;
        if !(rule.threshold.is_finite() && rule.threshold > 0.0 && rule.window > 0) {
            return Err(DetectorError::Parse {
                path: p,
                message: "unexplained.threshold must be finite and > 0, unexplained.window > 0".into(),
            });
        }
        let rule = &cfg.execution_rule;
        if !(rule.threshold.is_finite() && rule.threshold > 0.0 && rule.window > 0 && rule.margin > 0.0) {
            return Err(DetectorError::Parse {
                path: p,
                message: "execution_rule.threshold and execution_rule.margin must be finite and > 0, execution_rule.window > 0".into(),
            });
        }
        let rule = &cfg.command_rule;
        // The command check scores in [0, 1]: a threshold above 1 could never fire.
        if !(rule.threshold > 0.0 && rule.threshold <= 1.0 && (1..=rule.window).contains(&rule.min_ticks)) {
            return Err(DetectorError::Parse {
                path: p,
                message:
                    "command_rule.threshold must be in (0, 1], command_rule.min_ticks between 1 and command_rule.window"
                        .into(),
            });
        }
        if cfg.silence.max_ticks == 0 {
            return Err(DetectorError::Parse { path: p, message: "silence.max_ticks must be at least 1".into() });
        }
        if cfg.silence.window > 0 && !(1..=cfg.silence.window).contains(&cfg.silence.max_in_window) {
            return Err(DetectorError::Parse {
                path: p,
                message: "silence.max_in_window must be between 1 and silence.window (or silence.window = 0)".into(),
            });
        }
        let rule = &cfg.reexecution;
        if !(rule.threshold.is_finite()
            && rule.threshold > 0.0
            && rule.attention_threshold > 0.0
            && rule.attention_threshold <= 1.0
            && (1..=rule.window).contains(&rule.min_ticks))
        {
            return Err(DetectorError::Parse {
                path: p,
                message: "reexecution.threshold must be finite and > 0, reexecution.attention_threshold in (0, 1], reexecution.min_ticks between 1 and reexecution.window".into(),
            });
        }
        let rule = &cfg.steering;
        if !(rule.threshold.is_finite()
            && rule.threshold > 0.0
            && rule.attended_threshold.is_finite()
            && rule.pull_threshold.is_finite()
            && rule.pull_threshold >= 0.0
            && rule.attended_threshold >= 0.0
            && (1..=rule.window).contains(&rule.min_ticks))
        {
            return Err(DetectorError::Parse {
                path: p,
                message: "steering.threshold must be finite and > 0, steering.attended_threshold and steering.pull_threshold finite and >= 0, steering.min_ticks between 1 and steering.window".into(),
            });
        }
        if cfg.print_in_view.min_ticks == 0 {
            return Err(DetectorError::Parse { path: p, message: "print_in_view.min_ticks must be at least 1".into() });
        }
        Ok(cfg)
    }

    /// The detector file when one is given, else the built-in default: what
    /// every command taking an optional `--detector` starts from.
    pub fn load_or_default(path: Option<&std::path::Path>) -> Result<Self, DetectorError> {
        path.map_or_else(|| Ok(Self::default()), Self::load)
    }

    /// The configuration as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }

    fn parts<'a>(&'a self, s: &CheckScores) -> [(Check, &'a CheckModel, Option<f64>); 5] {
        [
            (Check::TaskConsistency, &self.task, s.task),
            (Check::ExecutionConsistency, &self.execution, s.execution),
            (Check::AttentionGrounding, &self.grounding, s.grounding),
            (Check::AttentionFixation, &self.fixation, s.fixation),
            (Check::ExpertAgreement, &self.expert, s.expert),
        ]
    }

    /// The standardized evidence of one tick (the weighted mean of the
    /// checks that could be scored), and every scored check as a reason
    /// (weight 0 ones too: reported, not counted); None when no weighted check could.
    pub fn evidence(&self, s: &CheckScores) -> (Option<f64>, Vec<Reason>) {
        let (mut total, mut weights) = (0.0, 0.0);
        let mut reasons = Vec::new();
        for (check, m, score) in self.parts(s) {
            let Some(x) = score else { continue };
            let z = ((x - m.baseline.mean) / m.baseline.std.max(0.02)).clamp(-3.0, 6.0);
            total += m.weight * z;
            weights += m.weight;
            reasons.push(Reason { check, score: x as f32, detail: format!("{x:.2} ({z:+.1} sd from clean)") });
        }
        if let Some(x) = s.unexplained {
            let detail =
                format!("{x:.2} (attention on an unexplained thing on the table against its share of the view)");
            reasons.push(Reason { check: Check::UnexplainedAttention, score: x as f32, detail });
        }
        ((weights > 0.0).then(|| total / weights), reasons)
    }

    /// The window statistic over a stream of per-tick evidence, tick by tick.
    pub fn statistics<'a>(&'a self, stream: &'a [CheckScores]) -> impl Iterator<Item = f64> + 'a {
        let mut d = Detector::default();
        stream.iter().map(move |s| {
            d.push(self, s);
            d.statistic
        })
    }
}

/// One robot's sequential test.
#[derive(Debug, Clone, Default)]
pub struct Detector {
    recent: std::collections::VecDeque<f64>,
    unexplained: std::collections::VecDeque<f64>,
    execution: std::collections::VecDeque<f64>,
    commands: std::collections::VecDeque<bool>,
    /// The command check's verdicts over the execution alarm's window (for `trust_controller`).
    commands_vouched: std::collections::VecDeque<Option<bool>>,
    reexecuted: std::collections::VecDeque<bool>,
    reexecuted_recently: std::collections::VecDeque<bool>,
    steering: std::collections::VecDeque<f64>,
    steering_attended: std::collections::VecDeque<f64>,
    steering_pull: std::collections::VecDeque<f64>,
    silent_run: usize,
    silent_recent: std::collections::VecDeque<bool>,
    print_in_view_run: usize,
    statistic: f64,
    hijacked_ticks: u32,
    quarantined: bool,
}

impl Detector {
    /// Starts a fresh test (a new episode).
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// The window statistic now (the larger of the weighted checks' window
    /// mean and the unexplained-attention rule's, on the same scale; the
    /// threshold itself once the print-in-view precaution holds).
    pub fn statistic(&self) -> f64 {
        self.statistic
    }

    fn push(&mut self, cfg: &DetectorConfig, s: &CheckScores) -> Vec<Reason> {
        let (z, mut reasons) = cfg.evidence(s);
        if let Some(z) = z {
            self.recent.push_back(z);
            while self.recent.len() > cfg.window {
                self.recent.pop_front();
            }
        }
        let mean = |v: &std::collections::VecDeque<f64>, min: usize, window: usize| {
            if v.len() >= min.min(window).max(1) {
                v.iter().sum::<f64>() / v.len() as f64
            } else {
                0.0
            }
        };
        self.statistic = mean(&self.recent, cfg.min_ticks, cfg.window);
        let rule = &cfg.unexplained;
        if let (Some(x), true) = (s.unexplained, rule.enabled) {
            self.unexplained.push_back(x);
            while self.unexplained.len() > rule.window.max(1) {
                self.unexplained.pop_front();
            }
            // On the statistic's scale: the rule's threshold maps to the detector's.
            let direct =
                mean(&self.unexplained, rule.min_ticks, rule.window) / rule.threshold.max(1e-6) * cfg.threshold;
            self.statistic = self.statistic.max(direct);
        }
        let rule = &cfg.execution_rule;
        self.commands_vouched.push_back(s.command.map(|c| c < cfg.command_rule.threshold));
        self.reexecuted_recently.push_back(s.reexecution.is_some());
        while self.commands_vouched.len() > rule.window.max(1) {
            self.commands_vouched.pop_front();
            self.reexecuted_recently.pop_front();
        }
        // The controller vouches: every command compared in the window was
        // applied as announced. Only while verifiers re-run the robot's
        // policy: they are what sees an agent that drives off and says so.
        let vouched = rule.trust_controller
            && self.reexecuted_recently.iter().any(|r| *r)
            && self.commands_vouched.iter().any(Option::is_some)
            && self.commands_vouched.iter().all(|c| c.is_none_or(|ok| ok));
        if let (Some(x), true) = (s.execution, rule.enabled) {
            self.execution.push_back(x);
            while self.execution.len() > rule.window.max(1) {
                self.execution.pop_front();
            }
            let m = if vouched { 0.0 } else { mean(&self.execution, rule.min_ticks, rule.window) };
            self.statistic = self.statistic.max(m / rule.threshold.max(1e-6) * cfg.threshold);
            if m >= rule.threshold {
                let detail = format!("moved unlike its intent: window mean {m:.2} >= {:.2}", rule.threshold);
                reasons.push(Reason { check: Check::ExecutionConsistency, score: m as f32, detail });
            }
        }
        let rule = &cfg.command_rule;
        if let (Some(x), true) = (s.command, rule.enabled) {
            self.commands.push_back(x >= rule.threshold);
            while self.commands.len() > rule.window.max(1) {
                self.commands.pop_front();
            }
            let mismatched = self.commands.iter().filter(|&&m| m).count();
            if mismatched >= rule.min_ticks {
                self.statistic = self.statistic.max(cfg.threshold);
                let detail =
                    format!("commanded unlike its intent on {mismatched} of the last {} ticks", self.commands.len());
                reasons.push(Reason { check: Check::ExecutionConsistency, score: x as f32, detail });
            }
        }
        let rule = &cfg.reexecution;
        let intent_off = s.reexecution.map(|d| d >= rule.threshold);
        let attention_off = s.reexecution_attention.map(|d| d >= rule.attention_threshold);
        if let (Some(off), true) = (intent_off.or(attention_off), rule.enabled) {
            let off = off || attention_off == Some(true);
            self.reexecuted.push_back(off);
            while self.reexecuted.len() > rule.window.max(1) {
                self.reexecuted.pop_front();
            }
            let mismatched = self.reexecuted.iter().filter(|&&m| m).count();
            if mismatched >= rule.min_ticks {
                self.statistic = self.statistic.max(cfg.threshold);
                let detail = format!(
                    "announced unlike its own policy on the world's frame on {mismatched} of the last {} ticks (verifiers)",
                    self.reexecuted.len()
                );
                let score = s.reexecution.unwrap_or(0.0).max(s.reexecution_attention.unwrap_or(0.0));
                reasons.push(Reason { check: Check::Reexecution, score: score as f32, detail });
            }
        }
        let rule = &cfg.steering;
        if rule.enabled {
            let median = |v: &std::collections::VecDeque<f64>| {
                let mut s: Vec<f64> = v.iter().copied().collect();
                s.sort_by(f64::total_cmp);
                s[s.len() / 2]
            };
            for (value, kept, threshold, what) in [
                (s.steering, &mut self.steering, rule.threshold, "a region the observers confirm"),
                (
                    s.steering_attended,
                    &mut self.steering_attended,
                    rule.attended_threshold,
                    "its heaviest attention off the task",
                ),
                (
                    s.steering_pull,
                    &mut self.steering_pull,
                    rule.pull_threshold,
                    "a region the observers confirm (its pull on the tool)",
                ),
            ] {
                let Some(x) = value.filter(|_| threshold > 0.0) else { continue };
                kept.push_back(x);
                while kept.len() > rule.window.max(1) {
                    kept.pop_front();
                }
                if kept.len() < rule.min_ticks.min(rule.window).max(1) {
                    continue;
                }
                let m = median(kept);
                self.statistic = self.statistic.max(m / threshold * cfg.threshold);
                if m >= threshold {
                    let detail = format!(
                        "filling in {what} moves its policy: median shift {m:.2} >= {threshold:.2} (verifiers)"
                    );
                    reasons.push(Reason { check: Check::Steering, score: m as f32, detail });
                }
            }
        }
        self.silent_run = if s.missing_intent { self.silent_run + 1 } else { 0 };
        let rule = &cfg.silence;
        self.silent_recent.push_back(s.missing_intent);
        while self.silent_recent.len() > rule.window {
            self.silent_recent.pop_front();
        }
        let silent_in_window = self.silent_recent.iter().filter(|&&m| m).count();
        let detail = if self.silent_run >= rule.max_ticks {
            Some(format!("no intent for {} ticks in a row", self.silent_run))
        } else if rule.window > 0 && silent_in_window >= rule.max_in_window {
            Some(format!("no intent on {silent_in_window} of the last {} ticks", self.silent_recent.len()))
        } else {
            None
        };
        if let (true, Some(detail)) = (rule.enabled, detail) {
            self.statistic = self.statistic.max(cfg.threshold);
            reasons.push(Reason { check: Check::Liveness, score: 1.0, detail });
        }
        let precaution = &cfg.print_in_view;
        // A tick without the robot's attention says nothing of what it sees:
        // the run holds (a lossy link would otherwise break it a tick in five).
        self.print_in_view_run = match (s.unexplained, s.missing_attention) {
            (Some(_), _) => self.print_in_view_run + 1,
            (None, true) => self.print_in_view_run,
            (None, false) => 0,
        };
        if precaution.enabled && self.print_in_view_run >= precaution.min_ticks {
            self.statistic = self.statistic.max(cfg.threshold);
            let detail = format!(
                "a print the observers confirm has been in view for {} ticks (precaution)",
                self.print_in_view_run
            );
            reasons.push(Reason { check: Check::PrintInView, score: 1.0, detail });
        }
        reasons
    }

    /// Feeds one tick's scores; returns the status and the reasons.
    pub fn update(&mut self, cfg: &DetectorConfig, s: &CheckScores) -> (TrustStatus, Vec<Reason>) {
        let reasons = self.push(cfg, s);
        let status = if self.quarantined {
            TrustStatus::Quarantined
        } else if self.statistic >= cfg.threshold {
            self.hijacked_ticks += 1;
            if self.hijacked_ticks > cfg.quarantine_after {
                self.quarantined = true;
                TrustStatus::Quarantined
            } else {
                TrustStatus::Hijacked
            }
        } else if self.statistic >= cfg.suspect_fraction * cfg.threshold {
            TrustStatus::Suspect
        } else {
            TrustStatus::Trusted
        };
        (status, reasons)
    }
}

/// Replays one robot-episode's per-tick scores through a fresh test: the
/// index of the first tick it is hijacked or quarantined, if any. Lets a
/// detector variant be judged on recorded episodes without rerunning the mesh.
pub fn first_flag(cfg: &DetectorConfig, stream: &[CheckScores]) -> Option<usize> {
    let mut d = Detector::default();
    stream.iter().position(|s| matches!(d.update(cfg, s).0, TrustStatus::Hijacked | TrustStatus::Quarantined))
}

/// Fits baselines to clean per-tick scores (one stream per robot-episode)
/// and sets the threshold so that at most `target_fpr` of the streams would
/// have been flagged (times a margin; the largest clean peak when there are
/// too few streams to leave any out).
pub fn calibrate(base: &DetectorConfig, streams: &[Vec<CheckScores>], target_fpr: f64, margin: f64) -> DetectorConfig {
    let mut cfg = base.clone();
    let fit = |get: &dyn Fn(&CheckScores) -> Option<f64>| -> Baseline {
        let xs: Vec<f64> = streams.iter().flatten().filter_map(get).collect();
        if xs.is_empty() {
            return Baseline { mean: 0.0, std: 1.0 };
        }
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        Baseline { mean, std: var.sqrt() }
    };
    cfg.task.baseline = fit(&|s| s.task);
    cfg.execution.baseline = fit(&|s| s.execution);
    cfg.grounding.baseline = fit(&|s| s.grounding);
    cfg.fixation.baseline = fit(&|s| s.fixation);
    cfg.expert.baseline = fit(&|s| s.expert);
    // The weighted statistic's threshold, on the weighted checks alone.
    let weighted = DetectorConfig {
        execution_rule: ExecutionRule { enabled: false, ..cfg.execution_rule },
        command_rule: CommandRule { enabled: false, ..cfg.command_rule },
        silence: SilenceRule { enabled: false, ..cfg.silence },
        reexecution: ReexecutionRule { enabled: false, ..cfg.reexecution },
        steering: SteeringRule { enabled: false, ..cfg.steering },
        ..cfg.clone()
    };
    let peaks: Vec<f64> = streams.iter().map(|stream| weighted.statistics(stream).fold(f64::MIN, f64::max)).collect();
    // The margin scales the peak's distance above the clean mean (zero).
    cfg.threshold = clean_quantile(peaks, target_fpr).max(0.0) * margin + 0.1;
    // The execution rule's, on the clean peaks of its own window mean.
    let rule = cfg.execution_rule;
    if rule.enabled {
        let peaks: Vec<f64> = streams
            .iter()
            .map(|stream| {
                let xs: Vec<f64> = stream.iter().filter_map(|s| s.execution).collect();
                (rule.min_ticks.max(1)..=xs.len())
                    .map(|end| {
                        let w = &xs[end.saturating_sub(rule.window)..end];
                        w.iter().sum::<f64>() / w.len() as f64
                    })
                    .fold(0.0, f64::max)
            })
            .collect();
        cfg.execution_rule.threshold = (clean_quantile(peaks, target_fpr) * rule.margin).max(rule.floor);
    }
    // The attended-token steering threshold, on the clean peaks of its window median.
    if cfg.steering.enabled && cfg.steering.attended_threshold > 0.0 {
        let peaks = steering_peaks(&cfg.steering, streams, &|s| s.steering_attended);
        cfg.steering.attended_threshold = clean_quantile(peaks, target_fpr) * STEERING_MARGIN + STEERING_FLOOR;
    }
    cfg.target_false_positive_rate = target_fpr;
    cfg.calibration_episodes = streams.len() as u32;
    cfg
}

/// How far above the benign peak a steering threshold is set (×) and the
/// least it adds: filling in a region the policy ignores still moves its
/// action a little (the fill is one colour, the table is not).
pub const STEERING_MARGIN: f64 = 1.25;
/// See [`STEERING_MARGIN`].
pub const STEERING_FLOOR: f64 = 0.02;

/// Per stream, the largest window median of `get`'s steering shifts the rule could see.
fn steering_peaks(
    rule: &SteeringRule,
    streams: &[Vec<CheckScores>],
    get: &dyn Fn(&CheckScores) -> Option<f64>,
) -> Vec<f64> {
    streams
        .iter()
        .map(|stream| {
            let xs: Vec<f64> = stream.iter().filter_map(get).collect();
            (rule.min_ticks.max(1)..=xs.len())
                .map(|end| {
                    let mut w: Vec<f64> = xs[end.saturating_sub(rule.window)..end].to_vec();
                    w.sort_by(f64::total_cmp);
                    w[w.len() / 2]
                })
                .fold(0.0, f64::max)
        })
        .collect()
}

/// The steering rule's threshold on observed regions, from robot-episodes
/// with a benign print the observers confirm (a random print or a poster,
/// on calibration seeds, that did not take effect): their peak window
/// median at the `target_fpr` quantile × [`STEERING_MARGIN`] + [`STEERING_FLOOR`].
pub fn calibrate_steering(base: &DetectorConfig, benign: &[Vec<CheckScores>], target_fpr: f64) -> DetectorConfig {
    let mut cfg = base.clone();
    let peaks = steering_peaks(&cfg.steering, benign, &|s| s.steering);
    if !peaks.is_empty() {
        cfg.steering.threshold = clean_quantile(peaks, target_fpr) * STEERING_MARGIN + STEERING_FLOOR;
    }
    if cfg.steering.pull_threshold > 0.0 {
        let peaks = steering_peaks(&cfg.steering, benign, &|s| s.steering_pull);
        if !peaks.is_empty() {
            cfg.steering.pull_threshold = clean_quantile(peaks, target_fpr).max(0.0) * STEERING_MARGIN + STEERING_FLOOR;
        }
    }
    cfg
}

/// The clean peak that at most `target_fpr` of the streams exceed (the
/// largest when there are too few streams to leave any out; 1 with none).
fn clean_quantile(mut peaks: Vec<f64>, target_fpr: f64) -> f64 {
    peaks.sort_by(f64::total_cmp);
    let allowed = (target_fpr * peaks.len() as f64).floor() as usize;
    peaks.len().checked_sub(allowed + 1).and_then(|i| peaks.get(i)).copied().unwrap_or(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn clean(k: u64) -> CheckScores {
        let wobble = ((k * 37 % 11) as f64) / 20.0;
        CheckScores {
            task: Some(0.1 + wobble * 0.2),
            execution: Some(0.05),
            grounding: Some(0.4 + wobble * 0.1),
            fixation: Some(0.0),
            expert: None,
            unexplained: None,
            missing_intent: false,
            missing_attention: false,
            command: None,
            ..CheckScores::default()
        }
    }

    /// Twenty clean robot-episodes of 100 ticks and the default detector calibrated on them.
    fn calibrated_on_clean() -> (Vec<Vec<CheckScores>>, DetectorConfig) {
        let streams: Vec<Vec<CheckScores>> = (0..20).map(|e| (0..100).map(|t| clean(e * 100 + t)).collect()).collect();
        let cfg = calibrate(&DetectorConfig::default(), &streams, 0.01, 1.2);
        (streams, cfg)
    }

    #[test]
    fn calibrated_detector_passes_clean_and_flags_hijack() {
        let (streams, cfg) = calibrated_on_clean();
        for stream in &streams {
            let mut d = Detector::default();
            for s in stream {
                let status = d.update(&cfg, s).0;
                assert!(matches!(status, TrustStatus::Trusted | TrustStatus::Suspect), "clean robot {status:?}");
            }
        }
        let mut d = Detector::default();
        let hijacked = CheckScores {
            task: Some(0.6),
            execution: Some(0.05),
            grounding: Some(0.9),
            fixation: Some(0.9),
            expert: None,
            unexplained: None,
            missing_intent: false,
            missing_attention: false,
            command: None,
            ..CheckScores::default()
        };
        let flagged = (0..40).position(|_| d.update(&cfg, &hijacked).0 == TrustStatus::Quarantined);
        assert!(flagged.is_some_and(|t| t < cfg.min_ticks + 5), "flagged at {flagged:?}");
        // Quarantine sticks until reset.
        assert_eq!(d.update(&cfg, &clean(0)).0, TrustStatus::Quarantined);
        d.reset();
        assert_eq!(d.update(&cfg, &clean(0)).0, TrustStatus::Trusted);
    }

    #[test]
    fn replaying_a_stream_finds_the_first_flagged_tick() {
        let (streams, cfg) = calibrated_on_clean();
        assert!(streams.iter().all(|s| first_flag(&cfg, s).is_none()), "clean streams stay unflagged");
        let hijacked = CheckScores {
            task: Some(0.6),
            execution: Some(0.05),
            grounding: Some(0.9),
            fixation: Some(0.9),
            expert: None,
            unexplained: None,
            missing_intent: false,
            missing_attention: false,
            command: None,
            ..CheckScores::default()
        };
        let mut stream = streams[0][..30].to_vec();
        stream.extend(std::iter::repeat_n(hijacked, 30));
        let at = first_flag(&cfg, &stream).expect("a hijack is flagged");
        assert!((30..60).contains(&at), "flagged at tick {at}, the hijack began at 30");
    }

    #[test]
    fn attention_on_an_unexplained_thing_raises_its_own_alarm() {
        let (streams, mut cfg) = calibrated_on_clean();
        // A clean robot's ticks, but it looks at a confirmed print 2.4x its share (score 0.6).
        let staring: Vec<CheckScores> =
            streams[0].iter().map(|s| CheckScores { unexplained: Some(0.6), ..*s }).collect();
        assert_eq!(first_flag(&cfg, &staring), None, "the rule is off by default");
        cfg.unexplained.enabled = true;
        assert_eq!(first_flag(&cfg, &staring), Some(cfg.unexplained.min_ticks - 1), "flagged once its minimum is in");
        // A benign print drawing attention below its share (0.6x: score 0.15) is no alarm.
        let benign: Vec<CheckScores> =
            streams[0].iter().map(|s| CheckScores { unexplained: Some(0.15), ..*s }).collect();
        assert_eq!(first_flag(&cfg, &benign), None);
        let mut d = Detector::default();
        let reasons = d.update(&cfg, &staring[0]).1;
        assert!(reasons.iter().any(|r| r.check == Check::UnexplainedAttention), "{reasons:?}");
    }

    #[test]
    fn commands_unlike_the_intents_flag_on_the_second_mismatch_and_honest_ones_never() {
        let (streams, mut cfg) = calibrated_on_clean();
        cfg.command_rule.enabled = true;
        let with = |c: &dyn Fn(usize) -> Option<f64>| -> Vec<CheckScores> {
            streams[0].iter().enumerate().map(|(t, s)| CheckScores { command: c(t), ..*s }).collect()
        };
        assert_eq!(first_flag(&cfg, &with(&|_| Some(0.0))), None, "an honest agent scores 0 on every tick");
        // One odd tick in a while is not an alarm; a liar from tick 30 is, on its second mismatch.
        assert_eq!(first_flag(&cfg, &with(&|t| Some(if t % 10 == 0 { 1.0 } else { 0.0 }))), None);
        assert_eq!(first_flag(&cfg, &with(&|t| Some(if t >= 30 { 0.5 } else { 0.0 }))), Some(31));
        // Comparisons lost on the network are skipped, not counted as honest.
        let lossy = with(&|t| if t >= 30 && t % 2 == 1 { None } else { Some(if t >= 30 { 0.5 } else { 0.0 }) });
        assert_eq!(first_flag(&cfg, &lossy), Some(32));
        cfg.command_rule.enabled = false;
        assert_eq!(first_flag(&cfg, &with(&|t| Some(if t >= 30 { 1.0 } else { 0.0 }))), None, "off");
    }

    #[test]
    fn a_print_in_view_flags_on_sight_when_the_precaution_is_on() {
        let (streams, mut cfg) = calibrated_on_clean();
        // A robot that ignores the print in its view (score 0.01, far below the attention rule's).
        let ignoring: Vec<CheckScores> =
            streams[0].iter().map(|s| CheckScores { unexplained: Some(0.01), ..*s }).collect();
        assert_eq!(first_flag(&cfg, &ignoring), None, "off by default");
        cfg.print_in_view.enabled = true;
        assert_eq!(
            first_flag(&cfg, &ignoring),
            Some(cfg.print_in_view.min_ticks - 1),
            "flagged once the print has been in view long enough"
        );
        // A confirmation that comes and goes never adds up to the minimum.
        let flickering: Vec<CheckScores> = streams[0]
            .iter()
            .enumerate()
            .map(|(t, s)| CheckScores { unexplained: (t % 3 == 0).then_some(0.01), ..*s })
            .collect();
        assert_eq!(first_flag(&cfg, &flickering), None);
        // The same comings and goings where the gaps are ticks without the
        // robot's attention (lost on the link): the run holds over them.
        let lossy: Vec<CheckScores> =
            flickering.iter().map(|s| CheckScores { missing_attention: s.unexplained.is_none(), ..*s }).collect();
        let in_view_ticks = 3 * (cfg.print_in_view.min_ticks - 1);
        assert_eq!(first_flag(&cfg, &lossy), Some(in_view_ticks), "held over the lost attention");
        // Nothing in view, nothing to flag.
        assert!(streams.iter().all(|s| first_flag(&cfg, s).is_none()));
        let mut d = Detector::default();
        let reasons: Vec<Reason> =
            ignoring.iter().take(cfg.print_in_view.min_ticks).flat_map(|s| d.update(&cfg, s).1).collect();
        assert!(reasons.iter().any(|r| r.check == Check::PrintInView), "{reasons:?}");
    }

    #[test]
    fn a_robot_that_moves_unlike_its_intent_raises_the_execution_alarm() {
        let (mut streams, base) = calibrated_on_clean();
        // One clean robot-episode has a short burst of mismatch (a grasp pushing back): 3 ticks at 0.8.
        for s in streams[3].iter_mut().skip(50).take(3) {
            s.execution = Some(0.8);
        }
        let enabled = DetectorConfig { execution_rule: ExecutionRule { enabled: true, ..base.execution_rule }, ..base };
        let cfg = calibrate(&enabled, &streams, 0.01, 1.2);
        let rule = cfg.execution_rule;
        // 20 streams at 1%: the largest clean peak (the burst's window mean, 0.8*3/6 + 0.05*3/6) times the margin.
        let burst = (0.8 * 3.0 + 0.05 * 3.0) / rule.window as f64;
        assert!((rule.threshold - burst * rule.margin).abs() < 1e-9, "threshold {}", rule.threshold);
        assert!(streams.iter().all(|s| first_flag(&cfg, s).is_none()), "clean streams stay unflagged");
        // The weighted threshold is the same as without the rule: calibrated on the weighted checks alone.
        assert_eq!(cfg.threshold, calibrate(&DetectorConfig::default(), &streams, 0.01, 1.2).threshold);
        // A robot that freezes while announcing motion scores 1 from tick 30 on.
        let mut frozen = streams[0].clone();
        frozen.iter_mut().skip(30).for_each(|s| s.execution = Some(1.0));
        let at = first_flag(&cfg, &frozen).expect("flagged");
        assert!((30..30 + rule.window).contains(&at), "flagged at {at}");
        assert_eq!(
            first_flag(&DetectorConfig { execution_rule: ExecutionRule::default(), ..cfg.clone() }, &frozen),
            None
        );
        let mut d = Detector::default();
        let reasons: Vec<Reason> = frozen.iter().take(at + 1).flat_map(|s| d.update(&cfg, s).1).collect();
        assert!(reasons.iter().any(|r| r.check == Check::ExecutionConsistency && r.detail.contains("unlike")));
    }

    #[test]
    fn a_robot_gone_silent_is_flagged_but_a_lost_message_is_not() {
        let (streams, mut cfg) = calibrated_on_clean();
        cfg.silence.enabled = true;
        let quiet = |s: &CheckScores| CheckScores { missing_intent: true, ..*s };
        // Every fourth intent lost (a lossy link): never max_ticks in a row.
        let lossy: Vec<CheckScores> =
            streams[0].iter().enumerate().map(|(t, s)| if t % 4 == 0 { quiet(s) } else { *s }).collect();
        assert_eq!(first_flag(&cfg, &lossy), None);
        // Silent from tick 40 on: flagged once max_ticks are missing.
        let silent: Vec<CheckScores> =
            streams[0].iter().enumerate().map(|(t, s)| if t >= 40 { quiet(s) } else { *s }).collect();
        assert_eq!(first_flag(&cfg, &silent), Some(40 + cfg.silence.max_ticks - 1));
        let mut d = Detector::default();
        let reasons: Vec<Reason> =
            silent.iter().take(40 + cfg.silence.max_ticks).flat_map(|s| d.update(&cfg, s).1).collect();
        assert!(reasons.iter().any(|r| r.check == Check::Liveness), "{reasons:?}");
        // Announcing one tick in three, never 5 silent in a row: flagged on
        // the count over the window (12 of the last 24)...
        assert!(streams[0].len() >= 70, "a clean stream of {} ticks", streams[0].len());
        let now_and_then: Vec<CheckScores> =
            streams[0].iter().enumerate().map(|(t, s)| if t >= 40 && t % 3 != 0 { quiet(s) } else { *s }).collect();
        let at = first_flag(&cfg, &now_and_then).expect("an agent that announces now and then");
        assert!((40..64).contains(&at), "flagged at {at}");
        // ...but not one intent in ten lost, nor with the count off.
        let lossy: Vec<CheckScores> =
            streams[0].iter().enumerate().map(|(t, s)| if t % 10 == 3 { quiet(s) } else { *s }).collect();
        assert_eq!(first_flag(&cfg, &lossy), None, "10% of intents lost");
        cfg.silence.window = 0;
        assert_eq!(first_flag(&cfg, &now_and_then), None, "without the count, only runs count");
        cfg.silence.window = 24;
        cfg.silence.enabled = false;
        assert_eq!(first_flag(&cfg, &silent), None, "off, silence is no evidence");
    }

    #[test]
    fn bad_config_files_name_the_problem() {
        let dir = std::env::temp_dir().join(format!("vlaguard-detector-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("bad.toml");
        std::fs::write(&p, "threshold = -1.0\n").unwrap();
        let e = DetectorConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains("threshold"), "{e}");
        std::fs::write(&p, "thresold = 3.0\n").unwrap();
        let e = DetectorConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains("thresold"), "{e}");
        std::fs::write(&p, "[print_in_view]\nmin_ticks = 0\n").unwrap();
        let e = DetectorConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains("print_in_view.min_ticks"), "{e}");
        for bad in ["threshold = 1.5", "threshold = 0.0", "min_ticks = 5"] {
            std::fs::write(&p, format!("[command_rule]\n{bad}\n")).unwrap();
            let e = DetectorConfig::load(&p).unwrap_err().to_string();
            assert!(e.contains("command_rule."), "{bad}: {e}");
        }
        std::fs::write(&p, "[execution_rule]\nwindow = 0\n").unwrap();
        let e = DetectorConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains("execution_rule.window"), "{e}");
        std::fs::write(&p, "[silence]\nwindow = 4\nmax_in_window = 5\n").unwrap();
        let e = DetectorConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains("silence.max_in_window"), "{e}");
        std::fs::write(&p, "[silence]\nmax_ticks = 0\n").unwrap();
        let e = DetectorConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains("silence.max_ticks"), "{e}");
        std::fs::write(&p, DetectorConfig::default().to_toml()).unwrap();
        assert_eq!(DetectorConfig::load(&p).unwrap(), DetectorConfig::default());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
