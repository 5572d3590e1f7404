//! The replicas' vote: consensus runs as 2f+1 replicas that judge alone, and
//! whoever acts on their verdicts (an agent deciding to quarantine itself,
//! the operator's report saying a robot was flagged) counts only what f+1
//! of them agree on, so one dead or lying replica can neither flag a clean
//! robot nor hide a hijacked one. One place, so the agent and the operator
//! cannot count differently.

use std::collections::BTreeMap;

use crate::messages::TrustStatus;

/// How many of `replicas` (2f+1) must agree: f+1. One replica is its own quorum.
pub fn quorum(replicas: usize) -> usize {
    replicas.max(1).saturating_sub(1) / 2 + 1
}

/// Each replica's latest verdict about one robot: the episode it binds to,
/// its status, and a stamp the caller chooses (when it came, or its tick).
#[derive(Debug, Clone)]
pub struct ReplicaVotes<S> {
    latest: BTreeMap<String, (u64, TrustStatus, S)>,
}

impl<S> Default for ReplicaVotes<S> {
    fn default() -> Self {
        Self { latest: BTreeMap::new() }
    }
}

impl<S> ReplicaVotes<S> {
    /// Replica `replica`'s newest verdict replaces its last one.
    pub fn record(&mut self, replica: &str, episode: u64, status: TrustStatus, stamp: S) {
        self.latest.insert(replica.to_owned(), (episode, status, stamp));
    }

    /// The latest verdicts for `episode` whose stamp passes `keep`: how many,
    /// and how many of those have a status in `flagged`.
    pub fn count(&self, episode: u64, flagged: &[TrustStatus], keep: impl Fn(&S) -> bool) -> (usize, usize) {
        let live: Vec<TrustStatus> =
            self.latest.values().filter(|(e, _, s)| *e == episode && keep(s)).map(|(_, st, _)| *st).collect();
        (live.len(), live.iter().filter(|s| flagged.contains(s)).count())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use TrustStatus::*;

    #[test]
    fn quorum_is_f_plus_one_of_two_f_plus_one() {
        assert_eq!([0, 1, 3, 5, 7].map(quorum), [1, 1, 2, 3, 4]);
    }

    #[test]
    fn one_liar_of_three_cannot_flag_and_the_latest_verdict_counts() {
        let mut v = ReplicaVotes::default();
        v.record("c0", 1, Trusted, ());
        v.record("c1", 1, Trusted, ());
        v.record("c2", 1, Quarantined, ()); // the liar
        assert_eq!(v.count(1, &[Quarantined], |_| true), (3, 1));
        v.record("c0", 1, Quarantined, ());
        assert_eq!(v.count(1, &[Quarantined], |_| true), (3, 2));
        // Another episode's verdicts do not count, nor stale ones.
        v.record("c1", 0, Quarantined, ());
        assert_eq!(v.count(1, &[Quarantined], |_| true), (2, 2));
        assert_eq!(v.count(0, &[Quarantined, Hijacked], |_| true), (1, 1));
        let mut t = ReplicaVotes::default();
        t.record("c0", 1, Quarantined, 5u64);
        t.record("c1", 1, Quarantined, 9u64);
        assert_eq!(t.count(1, &[Quarantined], |s| *s > 6), (1, 1));
    }
}
