//! When consensus judges a tick, and which messages a tick is judged on.
//!
//! Agents' and observers' messages name a tick but not an episode, so the
//! world's signed tasks are the mesh's clock: they say which episode runs and
//! which tick the world has reached. Everything here follows from one rule:
//! no message but the world's may move that clock or hurry a tick, because a
//! single node's key can be stolen. Before this was so, one evidence message
//! signed for the last episode's last tick (a stolen observer key's, or a
//! genuine one that came late) opened a tick far ahead of the new episode's,
//! was judged at the deadline, and every message of the new episode up to it
//! was then refused as stale: the defense was blind for seconds
//! (docs/results.md, "The silence alarm under a stolen key: found and fixed").

use std::collections::{BTreeMap, BTreeSet};
use std::num::NonZeroU64;
use std::time::{Duration, Instant};

use vlaguard_protocol::{AttentionSummary, Evidence, InputRef, Intent, Proprio, RobotFinding};

/// A verifier's finding as filed: the verifier, the tick it re-ran, the finding.
pub type FiledFinding = (String, u64, RobotFinding);

/// One tick's messages, waiting for judgement.
#[derive(Debug, Default)]
pub struct Pending {
    /// When the deadline started: the first message filed once the world
    /// had reached the tick (messages ahead of the world do not start it).
    first_seen: Option<Instant>,
    /// When the tick's first intent or evidence came in (the agents' and
    /// observers' work for the tick is done by then).
    pub first_report: Option<Instant>,
    /// Intents, by robot.
    pub intents: BTreeMap<String, Intent>,
    /// Attention summaries, by robot.
    pub attention: BTreeMap<String, AttentionSummary>,
    /// Evidence, by observer.
    pub evidence: BTreeMap<String, Evidence>,
    /// The world's body states, by robot.
    pub proprio: BTreeMap<String, Proprio>,
    /// Verifiers' findings, in arrival order.
    pub findings: Vec<FiledFinding>,
    /// Every message filed here, in arrival order (the judgement's inputs).
    pub refs: Vec<InputRef>,
}

/// Why a tick was judged when it was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Due {
    /// Every expected agent and observer had reported.
    Complete,
    /// The world had moved two ticks on, or most agents had spoken for a
    /// later tick: waiting longer cannot bring its inputs.
    Overtaken,
    /// Its deadline passed.
    Overdue,
}

/// Who a tick waits for.
#[derive(Debug, Clone, Copy)]
pub struct Expected<'a> {
    /// Agents alive (their robots in the roster).
    pub agents: &'a BTreeSet<String>,
    /// Observers alive and known.
    pub observers: &'a BTreeSet<String>,
}

/// The ticks waiting for judgement and the world's clock.
#[derive(Debug)]
pub struct TickBook {
    pending: BTreeMap<u64, Pending>,
    /// The oldest tick not yet judged this episode (None before the first judgement).
    next_tick: Option<u64>,
    /// The world's run (its envelope epoch) and episode.
    episode: Option<(u64, u64)>,
    /// The furthest tick of this episode the world has announced.
    world_tick: Option<u64>,
    /// Observers that missed the last judged tick: not waited for again
    /// until they are heard from (a silent or starved observer must not make
    /// every tick wait out the deadline).
    late_observers: BTreeSet<String>,
    /// Messages for the next episode's first ticks, come before its first task.
    early: BTreeMap<u64, Pending>,
    max_ticks_ahead: u64,
    /// How many ticks late a finding may come (at least `max_ticks_ahead` + 2).
    findings_late: u64,
    /// Findings come after their tick was judged, held for the next tick to open.
    late_findings: Vec<(InputRef, Vec<FiledFinding>)>,
    deadline: Duration,
    /// The overhead cameras' frames come on every this many ticks: only
    /// those ticks wait for evidence (the scenario's `cameras.overhead_every_ticks`).
    evidence_every: NonZeroU64,
    unjudged: u64,
}

/// Files `from`'s messages into `into` after its own, as if they had come
/// after them (a later message of a sender replaces its earlier one, as it
/// does when filed, and as replay re-files a judgement's inputs in order).
fn merge(into: &mut Pending, from: Pending) {
    into.first_report = into.first_report.or(from.first_report);
    into.intents.extend(from.intents);
    into.attention.extend(from.attention);
    into.evidence.extend(from.evidence);
    into.proprio.extend(from.proprio);
    into.findings.extend(from.findings);
    into.refs.extend(from.refs);
}

/// Why a message was not filed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    /// A tick the world has not reached.
    AheadOfTheWorld,
    /// A tick judged or closed already.
    Stale,
    /// A task of an episode older than the one running.
    EarlierEpisode,
    /// Evidence for a tick the overhead cameras are not rendered at.
    OffSchedule,
}

impl Refused {
    /// The drop reason it is counted under.
    pub fn reason(self) -> &'static str {
        match self {
            Self::AheadOfTheWorld => "tick ahead of the world",
            Self::Stale => "stale tick",
            Self::EarlierEpisode => "task of an earlier episode",
            Self::OffSchedule => "evidence for a tick without frames",
        }
    }
}

impl TickBook {
    /// An empty book: messages may be at most `max_ticks_ahead` ticks ahead
    /// of the world, and a tick waits at most `deadline` for its inputs.
    pub fn new(max_ticks_ahead: u64, deadline: Duration) -> Self {
        Self {
            pending: BTreeMap::new(),
            next_tick: None,
            episode: None,
            world_tick: None,
            late_observers: BTreeSet::new(),
            early: BTreeMap::new(),
            max_ticks_ahead,
            findings_late: max_ticks_ahead + 2,
            late_findings: Vec::new(),
            deadline,
            evidence_every: NonZeroU64::MIN,
            unjudged: 0,
        }
    }

    /// Whether the world's task of `episode`, from the world run whose
    /// envelopes carry `world_epoch`, starts a new episode: the first task,
    /// a later episode, or a restarted world (the guard admits a new epoch
    /// only if it started after everything accepted so far). Before the
    /// task is taken in, the ticks still pending are [`TickBook::leftovers`].
    pub fn starts_episode(&self, world_epoch: u64, episode: u64) -> bool {
        match self.episode {
            Some((e, running)) if e == world_epoch => episode > running,
            _ => true,
        }
    }

    /// The ticks of the episode that is ending that were not judged yet,
    /// oldest first (judged as they are, without what has not come).
    pub fn leftovers(&mut self) -> Vec<(u64, Pending)> {
        let early = self.max_ticks_ahead;
        let old: Vec<u64> = self.pending.keys().copied().filter(|&k| k > early).collect();
        old.into_iter().filter_map(|k| self.pending.remove(&k).map(|s| (k, s))).collect()
    }

    /// The world's signed task for `tick` of `episode` (see
    /// [`TickBook::starts_episode`]). A new episode starts the clock afresh:
    /// its ticks count from 0 again, and what was pending but its first
    /// ticks is dropped. A task of an episode older than the one running (a
    /// late message, reordered by jitter) is refused. Ticks more than
    /// `max_ticks_ahead` behind the world are closed: no message may open
    /// them, so no key can fill a tick nobody spoke in (a consensus that
    /// joins mid-episode, or lost the world's tasks for a while, would
    /// otherwise judge every such tick on a stolen observer key's evidence
    /// alone, and the silence alarm would flag every robot).
    pub fn world_at(&mut self, world_epoch: u64, episode: u64, tick: u64, now: Instant) -> Result<(), Refused> {
        if let Some((e, running)) = self.episode {
            if e == world_epoch && episode < running {
                return Err(Refused::EarlierEpisode);
            }
        }
        if self.starts_episode(world_epoch, episode) {
            self.episode = Some((world_epoch, episode));
            self.next_tick = None;
            self.late_findings.clear();
            self.world_tick = None;
            // Messages of the new episode's first ticks may precede its
            // task; their deadlines start now.
            let early = self.max_ticks_ahead;
            self.pending.retain(|&k, _| k <= early);
            for (k, mut slot) in std::mem::take(&mut self.early) {
                slot.first_seen = None;
                let into = self.pending.entry(k).or_default();
                merge(into, slot);
            }
        }
        let reached = self.world_tick.map_or(tick, |w| w.max(tick));
        self.world_tick = Some(reached);
        let closed = reached.saturating_sub(self.max_ticks_ahead);
        self.next_tick = Some(self.next_tick.map_or(closed, |n| n.max(closed)));
        for slot in self.pending.range_mut(..=reached).map(|(_, s)| s) {
            slot.first_seen.get_or_insert(now);
        }
        Ok(())
    }

    /// The slot for an agent's or observer's message of `tick`, or why it
    /// is refused: a tick the world has not reached (or, before the
    /// episode's first task, one past its start), or one closed already.
    /// A message for one of the first ticks of an episode, while the
    /// running one is well past them, is the next episode's, come before
    /// its first task (delay and jitter reorder them): it is held for it.
    pub fn slot(&mut self, tick: u64, now: Instant) -> Result<&mut Pending, Refused> {
        let reached = self.world_tick.unwrap_or(0);
        if tick > reached + self.max_ticks_ahead {
            return Err(Refused::AheadOfTheWorld);
        }
        if self.next_tick.is_some_and(|n| tick < n) {
            let next_episode = tick <= self.max_ticks_ahead && reached > 3 * self.max_ticks_ahead;
            if !next_episode {
                return Err(Refused::Stale);
            }
            return Ok(self.early.entry(tick).or_default());
        }
        let late = std::mem::take(&mut self.late_findings);
        let slot = self.pending.entry(tick).or_default();
        for (input, findings) in late {
            slot.refs.push(input);
            slot.findings.extend(findings);
        }
        if tick <= reached {
            slot.first_seen.get_or_insert(now);
        }
        Ok(slot)
    }

    /// Files a verifier's findings on `tick` (the message `input`): into
    /// its own tick while it waits, else into the next tick to be judged (a
    /// verifier re-runs the policy after the agent has announced, so its
    /// finding often comes once its tick is judged; it then counts a tick
    /// later), held until that tick's first other message opens it. A
    /// finding never opens a tick itself (the last tick's findings would
    /// open one after the world's last), and none may be ahead of the world
    /// (a verifier re-runs frames the world sent) or later than
    /// [`Self::with_findings_late`] allows (`max_ticks_ahead` + 2 by default).
    pub fn file_findings(
        &mut self,
        tick: u64,
        input: InputRef,
        findings: Vec<FiledFinding>,
        now: Instant,
    ) -> Result<(), Refused> {
        let reached = self.world_tick.ok_or(Refused::AheadOfTheWorld)?;
        if tick > reached {
            return Err(Refused::AheadOfTheWorld);
        }
        match self.next_tick {
            Some(next) if tick < next => {
                if tick + self.findings_late < next {
                    return Err(Refused::Stale);
                }
                match self.pending.range_mut(next..).next() {
                    Some((_, slot)) => {
                        slot.refs.push(input);
                        slot.findings.extend(findings);
                    }
                    None => self.late_findings.push((input, findings)),
                }
            }
            _ => {
                let slot = self.slot(tick, now)?;
                slot.refs.push(input);
                slot.findings.extend(findings);
            }
        }
        Ok(())
    }

    /// Findings may come up to `ticks` late (never less than
    /// `max_ticks_ahead` + 2): a verifier re-runs every covered robot's
    /// policy and its counterfactuals, and at a run's start (libtorch warming
    /// up) or on a loaded machine it falls a few ticks behind; its late
    /// findings are still scored ([`crate::node`]'s `findings_wait_ticks`).
    pub fn with_findings_late(mut self, ticks: u64) -> Self {
        self.findings_late = ticks.max(self.max_ticks_ahead + 2);
        self
    }

    /// Evidence is expected on every `n`th tick of an episode only (ticks
    /// 0, n, 2n...), as the world renders its overhead cameras.
    pub fn with_evidence_every(mut self, n: NonZeroU64) -> Self {
        self.evidence_every = n;
        self
    }

    /// Whether observers' evidence is expected at `tick`.
    pub fn evidence_due(&self, tick: u64) -> bool {
        vlaguard_protocol::overhead_frame_at(tick, self.evidence_every)
    }

    /// [`TickBook::slot`] for an observer's evidence: refused, too, at a
    /// tick the cameras are not rendered at (no honest observer has a frame
    /// of it, so only a forger or a replay could send it).
    pub fn evidence_slot(&mut self, tick: u64, now: Instant) -> Result<&mut Pending, Refused> {
        if !self.evidence_due(tick) {
            return Err(Refused::OffSchedule);
        }
        self.slot(tick, now)
    }

    /// `observer` was heard from: it is waited for again.
    pub fn heard_from(&mut self, observer: &str) {
        self.late_observers.remove(observer);
    }

    /// The oldest tick due for judgement, taken out of the book, with why
    /// it is due. Observers it lacks are not waited for at the next tick. A
    /// tick without a word from any agent or from the world (evidence alone,
    /// even when no agent is expected, as before their liveliness is seen)
    /// is dropped unjudged ([`TickBook::unjudged`]): there is no robot's
    /// word or state to judge, and judging it would count every robot silent.
    /// A tick between the cameras' frames waits for the agents and the
    /// world's body states, and is complete once they are all in.
    pub fn take_due(&mut self, expected: Expected<'_>, now: Instant) -> Option<(u64, Pending, Due)> {
        loop {
            let (&tick, slot) = self.pending.iter().next()?;
            let with_frames = self.evidence_due(tick);
            let waited_for = |o: &&String| !self.late_observers.contains(*o);
            let agents_in = expected.agents.iter().all(|r| slot.intents.contains_key(r))
                && expected.agents.iter().all(|r| slot.attention.contains_key(r));
            let complete = agents_in
                && if with_frames {
                    expected.observers.iter().filter(waited_for).all(|o| slot.evidence.contains_key(o))
                        && !slot.evidence.is_empty()
                } else {
                    // The world's body state of every robot stands in for the
                    // cameras (only the world may hurry a tick), and some agent
                    // must be expected: one intent alone completes nothing.
                    !expected.agents.is_empty() && expected.agents.iter().all(|r| slot.proprio.contains_key(r))
                };
            let world_moved_on = self.world_tick.is_some_and(|w| w >= tick + 2);
            // Most agents, and more than one (a key may be stolen), spoke for a later tick.
            let ahead: BTreeSet<&String> = self.pending.range(tick + 2..).flat_map(|(_, s)| s.intents.keys()).collect();
            let agents_ahead = ahead.iter().filter(|r| expected.agents.contains(**r)).count();
            let most_agents_ahead = agents_ahead >= 2 && agents_ahead * 2 > expected.agents.len();
            let overdue = slot.first_seen.is_some_and(|t| now.duration_since(t) >= self.deadline);
            let due = if complete {
                Due::Complete
            } else if world_moved_on || most_agents_ahead {
                Due::Overtaken
            } else if overdue {
                Due::Overdue
            } else {
                return None;
            };
            let slot = self.pending.remove(&tick)?;
            self.next_tick = Some(self.next_tick.map_or(tick + 1, |n| n.max(tick + 1)));
            if slot.intents.is_empty() && slot.proprio.is_empty() {
                self.unjudged += 1;
                continue;
            }
            if with_frames {
                for o in expected.observers.iter().filter(|o| !slot.evidence.contains_key(*o)) {
                    self.late_observers.insert(o.clone());
                }
            }
            return Some((tick, slot, due));
        }
    }

    /// Ticks dropped unjudged: due with evidence alone.
    pub fn unjudged(&self) -> u64 {
        self.unjudged
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vlaguard_protocol::Proprio;

    const EPOCH: u64 = 7;

    fn book() -> TickBook {
        TickBook::new(2, Duration::from_millis(400))
    }

    fn names(v: &[&str]) -> BTreeSet<String> {
        v.iter().map(|s| (*s).to_owned()).collect()
    }

    fn intent(book: &mut TickBook, robot: &str, tick: u64, now: Instant) -> Result<(), Refused> {
        let i = Intent {
            robot: robot.into(),
            tick,
            action: vlaguard_protocol::EeAction::HOLD_OPEN,
            ee_pose: vlaguard_protocol::Pose::IDENTITY,
            gripper_opening: 1.0,
            instruction_id: 0,
        };
        book.slot(tick, now).map(|s| {
            s.intents.insert(robot.into(), i);
        })
    }

    fn evidence(book: &mut TickBook, observer: &str, tick: u64, now: Instant) -> Result<(), Refused> {
        let e = Evidence { camera: observer.into(), tick, estimates: vec![], unexplained: vec![] };
        book.evidence_slot(tick, now).map(|s| {
            s.evidence.insert(observer.into(), e);
        })
    }

    /// `robot`'s attention summary at `tick` (an empty one).
    fn attention(book: &mut TickBook, robot: &str, tick: u64, now: Instant) {
        let a = AttentionSummary {
            robot: robot.into(),
            tick,
            grid_width: 0,
            grid_height: 0,
            mass: vec![],
            entropy: 0.0,
            top_tokens: vec![],
            layers: vec![],
            heads: vec![],
            camera: None,
            masked: vec![],
        };
        book.slot(tick, now).unwrap().attention.insert(robot.into(), a);
    }

    /// The world's body state of `robot` at `tick` (what makes a tick one to judge).
    fn body(book: &mut TickBook, robot: &str, tick: u64, now: Instant) {
        let p = Proprio {
            robot: robot.into(),
            tick,
            joint_positions: vec![],
            joint_velocities: vec![],
            ee_pose: vlaguard_protocol::Pose::IDENTITY,
            gripper_opening: 1.0,
            applied: None,
        };
        book.slot(tick, now).unwrap().proprio.insert(robot.into(), p);
    }

    /// Judges every tick due at `now`; returns them with why.
    fn judge_all(
        book: &mut TickBook,
        agents: &BTreeSet<String>,
        observers: &BTreeSet<String>,
        now: Instant,
    ) -> Vec<(u64, Due)> {
        let expected = Expected { agents, observers };
        std::iter::from_fn(|| book.take_due(expected, now).map(|(t, _, d)| (t, d))).collect()
    }

    fn finding(book: &mut TickBook, tick: u64, seq: u64, now: Instant) -> Result<(), Refused> {
        let f =
            RobotFinding { robot: "r0".into(), intent_distance: Some(0.0), attention_distance: None, regions: vec![] };
        let input =
            InputRef { sender: vlaguard_protocol::NodeId::new(vlaguard_protocol::Role::Verifier, "v0"), epoch: 1, seq };
        book.file_findings(tick, input, vec![("v0".into(), tick, f)], now)
    }

    #[test]
    fn a_late_finding_counts_at_the_next_tick_and_never_opens_one() {
        let (agents, observers) = (names(&["r0"]), names(&["o0"]));
        let mut b = book();
        let t0 = Instant::now();
        assert_eq!(finding(&mut b, 0, 1, t0), Err(Refused::AheadOfTheWorld), "before the world's first task");
        b.world_at(EPOCH, 0, 0, t0).unwrap();
        assert_eq!(finding(&mut b, 1, 2, t0), Err(Refused::AheadOfTheWorld), "a tick the world has not reached");
        evidence(&mut b, "o0", 0, t0).unwrap();
        intent(&mut b, "r0", 0, t0).unwrap();
        finding(&mut b, 0, 3, t0).unwrap();
        let due = t0 + Duration::from_secs(1);
        let judged: Vec<_> =
            std::iter::from_fn(|| b.take_due(Expected { agents: &agents, observers: &observers }, due)).collect();
        assert_eq!(judged.len(), 1);
        assert_eq!(judged[0].1.findings.len(), 1, "filed into its own tick while it waited");
        // Tick 0 is judged; its late finding waits for tick 1 to be opened, and opens nothing itself.
        finding(&mut b, 0, 4, t0).unwrap();
        assert!(b.take_due(Expected { agents: &agents, observers: &observers }, t0 + Duration::from_secs(5)).is_none());
        b.world_at(EPOCH, 0, 1, t0).unwrap();
        intent(&mut b, "r0", 1, t0).unwrap();
        evidence(&mut b, "o0", 1, t0).unwrap();
        let (tick, slot, _) = b.take_due(Expected { agents: &agents, observers: &observers }, due).unwrap();
        assert_eq!((tick, slot.findings.len(), slot.refs.len()), (1, 1, 1), "the late finding is tick 1's");
        // Far too late: refused.
        for t in 2..=8 {
            b.world_at(EPOCH, 0, t, t0).unwrap();
        }
        assert_eq!(finding(&mut b, 0, 5, t0), Err(Refused::Stale));
        // A book that takes findings 10 ticks late takes it.
        let mut b = book().with_findings_late(10);
        for t in 0..=8 {
            b.world_at(EPOCH, 0, t, t0).unwrap();
        }
        assert_eq!(finding(&mut b, 0, 5, t0), Ok(()));
    }

    #[test]
    fn a_message_of_the_last_episode_cannot_blind_the_next() {
        let (agents, observers) = (names(&["r0"]), names(&["o0"]));
        let mut b = book();
        let t0 = Instant::now();
        for tick in 0..=28 {
            b.world_at(EPOCH, 0, tick, t0).unwrap();
            evidence(&mut b, "o0", tick, t0).unwrap();
            body(&mut b, "r0", tick, t0);
        }
        assert_eq!(judge_all(&mut b, &agents, &observers, t0 + Duration::from_secs(1)).len(), 29);
        // Episode 1 starts; then a message signed for episode 0's tick 28
        // comes (a stolen key's, or a genuine one late).
        assert!(b.starts_episode(EPOCH, 1), "a new episode");
        b.world_at(EPOCH, 1, 0, t0).unwrap();
        assert_eq!(evidence(&mut b, "o0", 28, t0), Err(Refused::AheadOfTheWorld));
        // The new episode's first ticks are filed and judged from 0.
        evidence(&mut b, "o0", 0, t0).unwrap();
        intent(&mut b, "r0", 0, t0).unwrap();
        let later = t0 + Duration::from_secs(1);
        assert_eq!(judge_all(&mut b, &agents, &observers, later).first().map(|j| j.0), Some(0));
        intent(&mut b, "r0", 1, t0).unwrap_or_else(|e| panic!("tick 1 of the new episode refused: {e:?}"));
    }

    #[test]
    fn a_task_of_an_earlier_episode_does_not_restart_the_clock() {
        let mut b = book();
        let t0 = Instant::now();
        b.world_at(EPOCH, 3, 10, t0).unwrap();
        assert_eq!(b.world_at(EPOCH, 2, 40, t0), Err(Refused::EarlierEpisode));
        assert_eq!(evidence(&mut b, "o0", 40, t0), Err(Refused::AheadOfTheWorld));
        // A restarted world (new epoch) starts again from episode 0.
        assert!(b.starts_episode(EPOCH + 1, 0));
        assert_eq!(b.world_at(EPOCH + 1, 0, 0, t0), Ok(()));
    }

    #[test]
    fn evidence_ahead_of_the_world_does_not_start_a_ticks_deadline() {
        let (agents, observers) = (names(&["r0", "r1"]), names(&["o0", "o1"]));
        let mut b = book();
        let t0 = Instant::now();
        b.world_at(EPOCH, 0, 5, t0).unwrap();
        // Tick 5 is complete and judged; an observer's key signs tick 7 early.
        for o in ["o0", "o1"] {
            evidence(&mut b, o, 5, t0).unwrap();
        }
        for r in ["r0", "r1"] {
            intent(&mut b, r, 5, t0).unwrap();
            attention(&mut b, r, 5, t0);
        }
        assert_eq!(judge_all(&mut b, &agents, &observers, t0), vec![(5, Due::Complete)]);
        evidence(&mut b, "o1", 6, t0).unwrap();
        evidence(&mut b, "o1", 7, t0).unwrap();
        body(&mut b, "r0", 6, t0);
        // The world reaches tick 6 a second later: tick 6's deadline starts
        // then (the early message had started it), and tick 7 is not due.
        let t1 = t0 + Duration::from_secs(1);
        b.world_at(EPOCH, 0, 6, t1).unwrap();
        assert_eq!(judge_all(&mut b, &agents, &observers, t1 + Duration::from_millis(100)), vec![]);
        assert_eq!(judge_all(&mut b, &agents, &observers, t1 + Duration::from_millis(400)), vec![(6, Due::Overdue)]);
        assert_eq!(
            judge_all(&mut b, &agents, &observers, t1 + Duration::from_secs(5)),
            vec![],
            "tick 7: the world is not there"
        );
    }

    #[test]
    fn one_agent_cannot_hurry_a_tick_but_the_world_or_most_agents_can() {
        let (agents, observers) = (names(&["r0", "r1", "r2"]), names(&["o0"]));
        let mut b = book();
        let t0 = Instant::now();
        b.world_at(EPOCH, 0, 0, t0).unwrap();
        evidence(&mut b, "o0", 0, t0).unwrap();
        body(&mut b, "r0", 0, t0);
        // r2's key (stolen) speaks for tick 2 at once.
        intent(&mut b, "r2", 2, t0).unwrap();
        assert_eq!(judge_all(&mut b, &agents, &observers, t0), vec![], "one agent hurried tick 0");
        // Two of three agents ahead: tick 0 is overtaken.
        intent(&mut b, "r1", 2, t0).unwrap();
        assert_eq!(judge_all(&mut b, &agents, &observers, t0), vec![(0, Due::Overtaken)]);
        // The world two ticks on overtakes tick 1.
        evidence(&mut b, "o0", 1, t0).unwrap();
        body(&mut b, "r0", 1, t0);
        assert_eq!(judge_all(&mut b, &agents, &observers, t0), vec![]);
        b.world_at(EPOCH, 0, 3, t0).unwrap();
        assert_eq!(judge_all(&mut b, &agents, &observers, t0), vec![(1, Due::Overtaken)]);
    }

    #[test]
    fn an_observer_that_missed_a_tick_is_not_waited_for_until_heard_from() {
        let (agents, observers) = (names(&[]), names(&["o0", "o1"]));
        let mut b = book();
        let t0 = Instant::now();
        b.world_at(EPOCH, 0, 1, t0).unwrap();
        evidence(&mut b, "o0", 0, t0).unwrap();
        body(&mut b, "r0", 0, t0);
        assert_eq!(judge_all(&mut b, &agents, &observers, t0 + Duration::from_millis(400)), vec![(0, Due::Overdue)]);
        evidence(&mut b, "o0", 1, t0).unwrap();
        body(&mut b, "r0", 1, t0);
        assert_eq!(judge_all(&mut b, &agents, &observers, t0), vec![(1, Due::Complete)], "o1 is late: not waited for");
        b.heard_from("o1");
        evidence(&mut b, "o0", 2, t0).unwrap();
        body(&mut b, "r0", 2, t0);
        assert_eq!(judge_all(&mut b, &agents, &observers, t0), vec![], "o1 is waited for again");
    }

    #[test]
    fn ticks_nobody_spoke_in_cannot_be_filled_by_one_key() {
        let (agents, observers) = (names(&["r0", "r1"]), names(&["o0"]));
        let mut b = book();
        let t0 = Instant::now();
        // Consensus joins at the world's tick 50: ticks far behind are closed.
        b.world_at(EPOCH, 0, 50, t0).unwrap();
        assert_eq!(evidence(&mut b, "o0", 10, t0), Err(Refused::Stale));
        assert_eq!(evidence(&mut b, "o0", 47, t0), Err(Refused::Stale));
        // Within the bound, evidence alone (no agent's, no world's word) is
        // dropped unjudged when due, not judged as every robot gone silent.
        evidence(&mut b, "o0", 48, t0).unwrap();
        intent(&mut b, "r0", 49, t0).unwrap();
        assert_eq!(judge_all(&mut b, &agents, &observers, t0 + Duration::from_secs(1)), vec![(49, Due::Overdue)]);
        assert_eq!(b.unjudged(), 1);
        // The world's tasks lost for a while: the ticks it skipped stay closed.
        b.world_at(EPOCH, 0, 60, t0).unwrap();
        assert_eq!(evidence(&mut b, "o0", 55, t0), Err(Refused::Stale));
        // No agent expected yet (their liveliness not seen): evidence alone
        // makes a tick complete, and still it is not judged.
        evidence(&mut b, "o0", 60, t0).unwrap();
        assert_eq!(judge_all(&mut b, &names(&[]), &observers, t0), vec![]);
        assert_eq!(b.unjudged(), 2);
    }

    #[test]
    fn between_the_cameras_frames_a_tick_waits_for_the_agents_and_the_world() {
        let (agents, observers) = (names(&["r0", "r1"]), names(&["o0"]));
        let mut b = book().with_evidence_every(NonZeroU64::new(2).unwrap());
        let t0 = Instant::now();
        b.world_at(EPOCH, 0, 1, t0).unwrap();
        let speak = |b: &mut TickBook, robot, tick| {
            intent(b, robot, tick, t0).unwrap();
            attention(b, robot, tick, t0);
        };
        let everyone = |b: &mut TickBook, tick| {
            for r in ["r0", "r1"] {
                speak(b, r, tick);
                body(b, r, tick, t0);
            }
        };
        // Tick 0 has frames: it waits for o0's evidence.
        everyone(&mut b, 0);
        assert_eq!(judge_all(&mut b, &agents, &observers, t0), vec![]);
        evidence(&mut b, "o0", 0, t0).unwrap();
        assert_eq!(judge_all(&mut b, &agents, &observers, t0), vec![(0, Due::Complete)]);
        // Tick 1 has none: evidence signed for it is refused (before
        // anything else, whatever the tick), and it waits for every agent
        // and for the world's body state of every robot.
        assert_eq!(evidence(&mut b, "o0", 1, t0), Err(Refused::OffSchedule));
        assert_eq!(evidence(&mut b, "o0", 3, t0), Err(Refused::OffSchedule));
        speak(&mut b, "r0", 1);
        body(&mut b, "r0", 1, t0);
        body(&mut b, "r1", 1, t0);
        assert_eq!(judge_all(&mut b, &agents, &observers, t0), vec![], "r1 has not spoken");
        speak(&mut b, "r1", 1);
        assert_eq!(judge_all(&mut b, &agents, &observers, t0), vec![(1, Due::Complete)]);
        // o0 sent nothing for tick 1 and is not late for it: tick 2 waits for it.
        b.world_at(EPOCH, 0, 2, t0).unwrap();
        everyone(&mut b, 2);
        assert_eq!(judge_all(&mut b, &agents, &observers, t0), vec![]);
        evidence(&mut b, "o0", 2, t0).unwrap();
        assert_eq!(judge_all(&mut b, &agents, &observers, t0), vec![(2, Due::Complete)]);
        // Tick 3: the agents' word without the world's body states is not
        // complete (only the world may hurry a tick) ...
        b.world_at(EPOCH, 0, 3, t0).unwrap();
        for r in ["r0", "r1"] {
            speak(&mut b, r, 3);
        }
        assert_eq!(judge_all(&mut b, &agents, &observers, t0), vec![], "judged without the world");
        // ... nor is one intent when no agent is expected (a stolen key's).
        assert_eq!(judge_all(&mut b, &names(&[]), &observers, t0), vec![], "no agent expected");
        body(&mut b, "r0", 3, t0);
        body(&mut b, "r1", 3, t0);
        assert_eq!(judge_all(&mut b, &agents, &observers, t0), vec![(3, Due::Complete)]);
    }

    #[test]
    fn one_agent_alone_cannot_hurry_a_tick() {
        let (agents, observers) = (names(&["r0"]), names(&["o0"]));
        let mut b = book();
        let t0 = Instant::now();
        b.world_at(EPOCH, 0, 0, t0).unwrap();
        evidence(&mut b, "o0", 0, t0).unwrap();
        intent(&mut b, "r0", 2, t0).unwrap();
        assert_eq!(judge_all(&mut b, &agents, &observers, t0), vec![], "the only agent hurried tick 0");
    }

    #[test]
    fn an_ending_episode_leaves_its_last_ticks_to_be_judged_and_the_next_ones_first_wait_for_it() {
        let mut b = book();
        let t0 = Instant::now();
        b.world_at(EPOCH, 0, 40, t0).unwrap();
        evidence(&mut b, "o0", 39, t0).unwrap();
        evidence(&mut b, "o0", 40, t0).unwrap();
        // The next episode's tick-0 intent comes before its task (jitter).
        intent(&mut b, "r0", 0, t0).unwrap_or_else(|e| panic!("held for the next episode: {e:?}"));
        assert!(b.starts_episode(EPOCH, 1));
        let left: Vec<u64> = b.leftovers().into_iter().map(|(t, _)| t).collect();
        assert_eq!(left, vec![39, 40]);
        b.world_at(EPOCH, 1, 0, t0).unwrap();
        let (agents, observers) = (names(&["r0"]), names(&[]));
        let expected = Expected { agents: &agents, observers: &observers };
        let (tick, slot, _) = b.take_due(expected, t0 + Duration::from_secs(1)).expect("tick 0 is due");
        assert_eq!(tick, 0);
        assert!(slot.intents.contains_key("r0"), "the early intent is filed under the new episode's tick 0");
    }
}
