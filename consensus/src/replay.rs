//! Deterministic replay: a recording of the envelope stream re-drives a
//! consensus replica's judge offline, without the world, the policies or
//! the network, and must give the verdicts the replica published live.
//!
//! Live, which messages a tick is judged on depends on timing (a late
//! observer is left out at the deadline). The replica therefore publishes,
//! signed, a [`Judgement`] per tick naming every message it judged on and
//! every task it took in since its previous judgement. Replay checks each
//! recorded envelope as a node would (signature, signer, key, bounds, replay
//! window; freshness against the time it was recorded), then feeds each
//! judgement's messages, in the recorded order, to a fresh [`Consensus`]
//! and compares every verdict with the one recorded. A different
//! configuration (another detector) replays the same inputs: that is how a
//! detector sweep uses recordings.

use std::collections::{BTreeMap, HashMap};

use serde::Serialize;
use vlaguard_protocol::keys::Topic;
use vlaguard_protocol::{
    AdmittedRecording, AttentionSummary, DropCounts, Evidence, InputRef, Intent, Judgement, Payload, Proprio, Role,
    Verdict,
};

use crate::checks::ReferenceFactory;
use crate::node::{Consensus, ConsensusConfig, TickReport};

/// A verdict replay did not reproduce.
#[derive(Debug, Clone, Serialize)]
pub struct Mismatch {
    /// Robot, episode and tick.
    pub robot: String,
    /// Episode.
    pub episode: u64,
    /// Tick.
    pub tick: u64,
    /// What the replica published live.
    pub recorded: Verdict,
    /// What replay judged.
    pub replayed: Verdict,
}

/// What replaying one replica gave.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ReplicaReplay {
    /// The replica's id.
    pub replica: String,
    /// Judgements replayed.
    pub judgements: u64,
    /// Verdicts judged in replay.
    pub verdicts: u64,
    /// Of those, equal to the recorded verdict in every field.
    pub matched: u64,
    /// Of those, with no verdict in the recording to compare with (a
    /// recording torn at its end loses the last verdicts).
    pub unrecorded: u64,
    /// Judgements naming a message the recording lacks (lost before the
    /// recorder, or dropped by its checks): replay judged without it.
    pub missing_inputs: u64,
    /// The first verdicts that differ (at most 20).
    pub mismatches: Vec<Mismatch>,
    /// Every judgement's report, in order (what a sweep scores).
    #[serde(skip)]
    pub reports: Vec<TickReport>,
}

impl ReplicaReplay {
    /// Whether every verdict was reproduced and nothing was missing.
    pub fn exact(&self) -> bool {
        self.verdicts > 0 && self.matched == self.verdicts && self.missing_inputs == 0
    }

    /// Whether every verdict the recording holds was reproduced and none
    /// differs (what a torn recording can show).
    pub fn exact_as_far_as_recorded(&self) -> bool {
        self.matched > 0 && self.matched + self.unrecorded == self.verdicts && self.missing_inputs == 0
    }
}

/// Everything a replay gave.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ReplayReport {
    /// Envelopes in the recording.
    pub envelopes: u64,
    /// Those that passed the checks.
    pub accepted: u64,
    /// Those that did not, by reason.
    pub dropped: DropCounts,
    /// Per replica replayed.
    pub replicas: Vec<ReplicaReplay>,
}

/// Replays every consensus replica whose judgements are in `recording`
/// (its envelopes that passed the checks, [`vlaguard_protocol::admit_recording`];
/// or only replica `only`), each with `configs[replica]`; a replica without a
/// configuration there is refused, naming it.
pub fn replay(
    recording: &AdmittedRecording,
    configs: &BTreeMap<String, ConsensusConfig>,
    reference: Option<&ReferenceFactory>,
    only: Option<&str>,
) -> Result<ReplayReport, crate::ConsensusError> {
    let mut report = ReplayReport {
        envelopes: recording.total,
        accepted: recording.envelopes.len() as u64,
        dropped: recording.dropped.clone(),
        ..Default::default()
    };
    let mut messages: HashMap<InputRef, (String, Payload)> = HashMap::new();
    // Per replica, in the order it published them.
    let mut judgements: BTreeMap<String, Vec<Judgement>> = BTreeMap::new();
    let mut verdicts: BTreeMap<String, HashMap<(String, u64, u64), Verdict>> = BTreeMap::new();
    for admitted in &recording.envelopes {
        let (info, env) = (&admitted.info, &admitted.envelope);
        let sender = env.sender.clone();
        match (info.topic, &env.payload) {
            (Topic::Judgement, Payload::Judgement(j))
                if sender.role == Role::Consensus && info.subject == sender.id =>
            {
                judgements.entry(sender.id).or_default().push(j.clone());
            }
            (Topic::Verdict, Payload::Verdict(v)) if sender.role == Role::Consensus => {
                verdicts.entry(sender.id).or_default().insert((v.robot.clone(), v.episode, v.tick), v.clone());
            }
            // A judge never reads frames: not kept.
            (_, Payload::Frame(_)) => {}
            (_, payload) => {
                let input = InputRef { sender, epoch: env.epoch, seq: env.seq };
                messages.insert(input, (info.subject.clone(), payload.clone()));
            }
        }
    }
    for (replica, list) in &judgements {
        if only.is_some_and(|o| o != replica) {
            continue;
        }
        let cfg = configs.get(replica).ok_or_else(|| {
            crate::ConsensusError::Config(format!("no configuration for consensus replica {replica:?}"))
        })?;
        let recorded = verdicts.get(replica).cloned().unwrap_or_default();
        report.replicas.push(replay_replica(replica, list, &messages, &recorded, cfg, reference));
    }
    Ok(report)
}

fn replay_replica(
    replica: &str,
    judgements: &[Judgement],
    messages: &HashMap<InputRef, (String, Payload)>,
    recorded: &HashMap<(String, u64, u64), Verdict>,
    cfg: &ConsensusConfig,
    reference: Option<&ReferenceFactory>,
) -> ReplicaReplay {
    let mut consensus = Consensus::new(cfg.clone());
    if let Some(f) = reference {
        consensus = consensus.with_reference(f);
    }
    let mut out = ReplicaReplay { replica: replica.to_owned(), ..Default::default() };
    for j in judgements {
        out.judgements += 1;
        let mut missing = false;
        for t in &j.tasks {
            match messages.get(t) {
                Some((_, Payload::Task(task))) => consensus.take_task(t.epoch, task.clone()),
                _ => missing = true,
            }
        }
        let mut intents: BTreeMap<String, Intent> = BTreeMap::new();
        let mut attention: BTreeMap<String, AttentionSummary> = BTreeMap::new();
        let mut evidence: BTreeMap<String, Evidence> = BTreeMap::new();
        let mut proprio: BTreeMap<String, Proprio> = BTreeMap::new();
        let mut findings = Vec::new();
        // Filed by the key's subject, as the live node files them.
        for r in &j.inputs {
            match messages.get(r) {
                Some((subject, Payload::Intent(i))) => {
                    intents.insert(subject.clone(), i.clone());
                }
                Some((subject, Payload::Attention(a))) => {
                    attention.insert(subject.clone(), a.clone());
                }
                Some((subject, Payload::Evidence(e))) => {
                    evidence.insert(subject.clone(), e.clone());
                }
                Some((subject, Payload::Proprio(p))) => {
                    proprio.insert(subject.clone(), p.clone());
                }
                Some((subject, Payload::Findings(f))) => {
                    findings.extend(f.robots.iter().map(|r| (subject.clone(), f.tick, r.clone())));
                }
                _ => missing = true,
            }
        }
        out.missing_inputs += u64::from(missing);
        consensus.take_findings(findings);
        for (verdict, _, tick_report) in consensus.judge_with_joints(j.tick, &intents, &attention, &evidence, &proprio)
        {
            out.verdicts += 1;
            let live = recorded.get(&(verdict.robot.clone(), verdict.episode, verdict.tick));
            match live {
                Some(l) if *l == verdict => out.matched += 1,
                None => out.unrecorded += 1,
                Some(l) => {
                    if out.mismatches.len() < 20 {
                        out.mismatches.push(Mismatch {
                            robot: verdict.robot.clone(),
                            episode: verdict.episode,
                            tick: verdict.tick,
                            recorded: l.clone(),
                            replayed: verdict,
                        });
                    }
                }
            }
            out.reports.push(tick_report);
        }
    }
    out
}
