//! How far the simulated world may run ahead of the nodes that judge it.
//!
//! A real cell's clock does not wait: its control loop runs at 10 Hz and a
//! node that keeps up with that rate does each tick's work within the tick.
//! The simulated world has no such clock: it steps as soon as the agents'
//! commands are in, and a frame that costs less to draw lets it outrun
//! nodes that would keep up in real time. Two kinds matter:
//! - a **verifier** whose findings come ticks late adds those ticks to every
//!   detection latency counted in ticks (consensus scores, at each tick it
//!   judges, the findings filed by then);
//! - **consensus** judges tick `t` as overtaken once the world announces
//!   `t + 2`, with or without the observers' evidence: a world that outruns
//!   the observers changes what is judged, so a loaded run and an idle one
//!   of the same seed flag at different ticks (docs/notebook/tests.md,
//!   "The view test under load, on the faster world").
//!
//! So, as the world already waits for the agents, it waits (boundedly) for
//! these: before publishing tick `t` it wants each paced node's newest
//! filing (a verifier's finding, a consensus replica's judgement) at
//! `t - lead` or later.
//!
//! The wait is short (a tick of the real clock, `pace_wait_ms`): a
//! verifier that missed a frame can never file that tick, so a lost frame
//! costs one wait. A node that lets a wait run out is late and is not
//! waited for again until it files ([`Rejoin`]): a dead or silent node
//! costs the world one wait, not one per tick (as a late observer does
//! consensus, `consensus::schedule`).

use std::collections::{BTreeMap, BTreeSet};

/// When a node whose wait ran out is waited for again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejoin {
    /// Once it files anything: a verifier that is slow, not silent, is
    /// waited for every tick, so the world runs at its pace (a world that
    /// stopped waiting would leave it further behind with every tick, and
    /// its findings would come later and later).
    OnAnyFiling,
    /// Once it files a tick the world would wait for: a consensus replica
    /// judges an incomplete tick (a silent agent's, every observer gone)
    /// only when the world announces the tick two on, so its judgements
    /// then always come one tick behind the wait, and waiting for it again
    /// on each would cost the world the whole wait every tick.
    WhenCaughtUp,
}

/// Each paced node's progress in the current episode (one kind of node:
/// verifiers, or consensus replicas).
#[derive(Debug, Clone)]
pub struct Pace {
    lead: u64,
    rejoin: Rejoin,
    /// Node id -> the newest tick it filed for, this episode.
    filed: BTreeMap<String, Option<u64>>,
    /// Nodes whose last wait ran out: not waited for until they file.
    late: BTreeSet<String>,
}

impl Pace {
    /// Paces on `nodes`, at most `lead` ticks ahead of each (no nodes:
    /// never waits); a late one is waited for again as `rejoin` says.
    pub fn new(nodes: impl IntoIterator<Item = String>, lead: u64, rejoin: Rejoin) -> Self {
        Self { lead, rejoin, filed: nodes.into_iter().map(|v| (v, None)).collect(), late: BTreeSet::new() }
    }

    /// Whether any node is paced on.
    pub fn is_active(&self) -> bool {
        !self.filed.is_empty()
    }

    /// A new episode: ticks start again at 0, so the ticks filed are forgotten.
    pub fn new_episode(&mut self) {
        self.filed.values_mut().for_each(|t| *t = None);
    }

    /// `node` filed for `tick` while the world is about to publish
    /// `world_tick`. A filing for a tick past it is not of this episode
    /// (ticks restart at 0; findings and judgements carry no episode): it
    /// is not counted. Returns whether it counted.
    pub fn filed(&mut self, node: &str, tick: u64, world_tick: u64) -> bool {
        let Some(newest) = self.filed.get_mut(node) else {
            return false;
        };
        if tick > world_tick {
            return false;
        }
        *newest = Some(newest.map_or(tick, |n| n.max(tick)));
        let caught_up = world_tick.checked_sub(self.lead).is_none_or(|wanted| tick >= wanted);
        if self.rejoin == Rejoin::OnAnyFiling || caught_up {
            self.late.remove(node);
        }
        true
    }

    /// The nodes the world waits for before it publishes `tick`.
    pub fn waiting_for(&self, tick: u64) -> Vec<&str> {
        let Some(wanted) = tick.checked_sub(self.lead) else {
            return Vec::new();
        };
        self.filed
            .iter()
            .filter(|(v, newest)| !self.late.contains(*v) && newest.is_none_or(|n| n < wanted))
            .map(|(v, _)| v.as_str())
            .collect()
    }

    /// The wait for `tick` ran out: those still waited for are late.
    /// Returns how many.
    pub fn ran_out(&mut self, tick: u64) -> usize {
        let late: Vec<String> = self.waiting_for(tick).into_iter().map(str::to_owned).collect();
        let n = late.len();
        self.late.extend(late);
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pace(lead: u64) -> Pace {
        Pace::new(["v0".to_owned(), "v1".to_owned()], lead, Rejoin::OnAnyFiling)
    }

    #[test]
    fn the_world_waits_only_once_it_is_lead_ticks_ahead() {
        let mut p = pace(2);
        assert!(p.waiting_for(0).is_empty() && p.waiting_for(1).is_empty());
        assert_eq!(p.waiting_for(2), ["v0", "v1"], "nothing filed for tick 0 yet");
        assert!(p.filed("v0", 0, 1));
        assert_eq!(p.waiting_for(2), ["v1"]);
        assert!(p.filed("v1", 1, 1));
        assert!(p.waiting_for(2).is_empty());
        assert_eq!(p.waiting_for(3), ["v0"], "v0 is at 0, tick 3 wants 1");
    }

    #[test]
    fn a_finding_from_beyond_the_worlds_tick_or_an_unknown_verifier_does_not_count() {
        let mut p = pace(1);
        assert!(!p.filed("v0", 58, 3), "the last episode's tick 58 while the world is at 3");
        assert!(!p.filed("intruder", 2, 3));
        assert_eq!(p.waiting_for(3), ["v0", "v1"]);
    }

    #[test]
    fn a_verifier_that_let_a_wait_run_out_is_not_waited_for_until_it_files() {
        let mut p = pace(1);
        p.filed("v0", 4, 5);
        assert_eq!(p.ran_out(5), 1, "v1 filed nothing");
        assert!(p.waiting_for(5).is_empty(), "v1 is late, v0 filed tick 4");
        assert_eq!(p.waiting_for(6), ["v0"], "v0 at 4 is waited for; v1 is late");
        p.filed("v1", 5, 6);
        p.filed("v0", 5, 6);
        assert!(p.waiting_for(6).is_empty());
        assert_eq!(p.waiting_for(7), ["v0", "v1"], "v1 filed again, so it is waited for again");
    }

    #[test]
    fn a_new_episode_forgets_the_ticks_filed_but_not_who_is_late() {
        let mut p = pace(1);
        p.filed("v0", 40, 41);
        p.ran_out(41);
        p.new_episode();
        assert!(p.waiting_for(0).is_empty());
        assert_eq!(p.waiting_for(1), ["v0"], "v0's tick 40 was the last episode's; v1 is still late");
    }

    #[test]
    fn a_replica_that_files_only_after_the_world_moves_on_is_waited_for_once_until_it_catches_up() {
        // Lead 2: before tick t the world wants the judgement of t - 2. A
        // replica whose ticks are incomplete judges t - 2 only once the world
        // announces t, after the wait for t ran out.
        let mut p = Pace::new(["c0".to_owned()], 2, Rejoin::WhenCaughtUp);
        assert!(p.filed("c0", 0, 2));
        assert!(p.waiting_for(2).is_empty());
        assert_eq!(p.ran_out(3), 1, "tick 1 is not judged before the world announces 3");
        assert!(p.filed("c0", 1, 4), "judged once the world announced 3");
        assert!(p.waiting_for(4).is_empty(), "one behind the wait for 4: still late");
        assert!(p.filed("c0", 2, 5));
        assert!(p.waiting_for(5).is_empty(), "still one behind");
        assert!(p.filed("c0", 4, 6), "caught up: tick 4 is what the wait for 6 wants");
        assert_eq!(p.waiting_for(7), ["c0"], "waited for again");
        // A verifier's rule: any filing ends the lateness.
        let mut v = Pace::new(["v0".to_owned()], 2, Rejoin::OnAnyFiling);
        v.filed("v0", 0, 2);
        v.ran_out(3);
        v.filed("v0", 1, 4);
        assert_eq!(v.waiting_for(4), ["v0"], "a slow verifier is waited for every tick");
    }
}
