//! The world's wait, on the mesh, for the nodes it keeps pace with
//! ([`crate::pace`] says whom it waits for; this takes their filings in).

use std::time::Instant;

use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::{Admitted, Inbox, NodeRuntime, Payload};

use crate::pace::Pace;
use crate::SimError;

/// Which filings a [`Paced`] counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Filing {
    /// A verifier's findings for a tick it re-ran.
    Findings,
    /// A consensus replica's record of a tick it judged.
    Judgement,
}

/// One kind of paced node: the rule, and where its filings come in (no
/// subscription when none is paced on: the world reads nothing it does not
/// wait for).
pub(crate) struct Paced {
    filing: Filing,
    pace: Pace,
    inbox: Option<Inbox>,
    /// Filings the pace counted.
    pub counted: u64,
    /// Waits that ran out, summed over the nodes still waited for then.
    pub ran_out: u64,
}

impl Paced {
    /// Paces on `pace`'s nodes, subscribed to their filings if there are any.
    pub fn new(runtime: &NodeRuntime, fleet: &str, filing: Filing, pace: Pace) -> Result<Self, SimError> {
        let topic = match filing {
            Filing::Findings => Topic::VerifierFindings,
            Filing::Judgement => Topic::Judgement,
        };
        let inbox = if pace.is_active() {
            let pattern = keys::all(fleet, topic).map_err(|e| SimError::Net(e.to_string()))?;
            Some(runtime.subscribe(&pattern).map_err(|e| SimError::Net(format!("subscribing to {topic:?}: {e}")))?)
        } else {
            None
        };
        Ok(Self { filing, pace, inbox, counted: 0, ran_out: 0 })
    }

    /// Whether any node is paced on.
    pub fn is_active(&self) -> bool {
        self.inbox.is_some()
    }

    /// A new episode: ticks start again.
    pub fn new_episode(&mut self) {
        self.pace.new_episode();
    }

    /// Whether the world still waits for some node before publishing `tick`.
    pub fn waiting(&self, tick: u64) -> bool {
        !self.pace.waiting_for(tick).is_empty()
    }

    /// Takes in the filings already come, the world being at `tick`: a
    /// batch at most ([`NodeRuntime::receive_some`]), so a flood on the
    /// filings' key cannot hold the world from its agents' commands.
    pub fn drain(&mut self, runtime: &mut NodeRuntime, tick: u64) {
        let Some(inbox) = &self.inbox else { return };
        for msg in runtime.receive_some(inbox) {
            Self::take(self.filing, &mut self.pace, &mut self.counted, msg, tick, runtime);
        }
    }

    /// Waits until `until` for one filing and takes it in, then the rest come.
    pub fn receive_until(&mut self, runtime: &mut NodeRuntime, tick: u64, until: Instant) {
        let Some(inbox) = &self.inbox else { return };
        if let Some(msg) = runtime.receive_until(inbox, until) {
            Self::take(self.filing, &mut self.pace, &mut self.counted, msg, tick, runtime);
        }
        self.drain(runtime, tick);
    }

    /// The wait for `tick` ran out: those still waited for are late.
    /// Returns how many.
    pub fn give_up(&mut self, tick: u64) -> usize {
        let late = self.pace.ran_out(tick);
        self.ran_out += late as u64;
        late
    }

    /// Counts a filing toward the pace when it is one: signed by the node
    /// its key names (the guard checked the role owns the key).
    fn take(filing: Filing, pace: &mut Pace, counted: &mut u64, msg: Admitted, tick: u64, runtime: &mut NodeRuntime) {
        let filed = match (&msg.envelope.payload, filing) {
            _ if msg.envelope.sender.id != msg.info.subject => None,
            (Payload::Findings(f), Filing::Findings) => Some(f.tick),
            (Payload::Judgement(j), Filing::Judgement) => Some(j.tick),
            _ => None,
        };
        match filed {
            Some(t) => *counted += u64::from(pace.filed(&msg.info.subject, t, tick)),
            None => runtime.reject(match filing {
                Filing::Findings => "not findings from the verifier its key names",
                Filing::Judgement => "not a judgement from the replica its key names",
            }),
        }
    }
}
