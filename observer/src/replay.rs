//! Observers re-run offline on a recording's frames: each observer's
//! camera frames, as the world sent them and in the order they were
//! recorded, go through a fresh [`Observing`] with the observer's own
//! configuration; the evidence it gives must equal, one for one, the
//! evidence the observer published live. What perception does is then
//! reproducible from a recording alone, without MuJoCo or the network.

use serde::Serialize;
use vlaguard_protocol::keys::Topic;
use vlaguard_protocol::{AdmittedRecording, CameraId, Evidence, Payload, Role};

use crate::node::{ObserverConfig, Observing};

/// An evidence message replay did not reproduce.
#[derive(Debug, Clone, Serialize)]
pub struct EvidenceMismatch {
    /// Position in the observer's evidence stream.
    pub index: u64,
    /// What it published live.
    pub recorded: Evidence,
    /// What replay computed from the same frame.
    pub replayed: Evidence,
}

/// What replaying one observer gave.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ObserverReplay {
    /// The observer's id.
    pub observer: String,
    /// Frames of its camera in the recording (each replayed).
    pub frames: u64,
    /// Evidence messages it published in the recording.
    pub recorded: u64,
    /// Replayed evidence equal to the recorded evidence at the same position.
    pub matched: u64,
    /// The first that differ (at most 20).
    pub mismatches: Vec<EvidenceMismatch>,
}

impl ObserverReplay {
    /// Whether every frame gave the evidence recorded for it. A recording
    /// torn at its end may hold a frame whose evidence it lost: `torn`
    /// allows that one.
    pub fn exact(&self, torn: bool) -> bool {
        let unanswered = self.frames.saturating_sub(self.recorded);
        self.matched > 0 && self.matched == self.recorded && (unanswered == 0 || torn && unanswered <= 1)
    }
}

/// Replays observer `cfg.id` on `recording`'s frames of its camera.
pub fn replay_observer(recording: &AdmittedRecording, cfg: &ObserverConfig) -> ObserverReplay {
    let mut observing = Observing::new(cfg.clone());
    let mut replayed = Vec::new();
    let mut recorded = Vec::new();
    for admitted in &recording.envelopes {
        let (info, env) = (&admitted.info, &admitted.envelope);
        match (info.topic, &env.payload) {
            (Topic::CameraFrame, Payload::Frame(f))
                if env.sender.role == Role::World && f.camera == CameraId::Overhead(cfg.camera.clone()) =>
            {
                replayed.push(observing.observe(f));
            }
            (Topic::ObserverEvidence, Payload::Evidence(e))
                if env.sender.role == Role::Observer && env.sender.id == cfg.id =>
            {
                recorded.push(e.clone());
            }
            _ => {}
        }
    }
    let mut out = ObserverReplay {
        observer: cfg.id.clone(),
        frames: replayed.len() as u64,
        recorded: recorded.len() as u64,
        ..Default::default()
    };
    for (index, (live, again)) in recorded.into_iter().zip(replayed).enumerate() {
        if live == again {
            out.matched += 1;
        } else if out.mismatches.len() < 20 {
            out.mismatches.push(EvidenceMismatch { index: index as u64, recorded: live, replayed: again });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use vlaguard_protocol::keys::KeyInfo;
    use vlaguard_protocol::{Admitted, Envelope, Frame, Intrinsics, NodeId, Pose};

    fn config() -> ObserverConfig {
        ObserverConfig {
            fleet: "f".into(),
            id: "o0".into(),
            camera: "overhead0".into(),
            stations: Vec::new(),
            perception: Default::default(),
            lie: None,
            guard: Default::default(),
        }
    }

    fn admitted(topic: Topic, sender: NodeId, subject: &str, payload: Payload) -> Admitted {
        Admitted {
            info: KeyInfo { fleet: "f".into(), topic, subject: subject.into() },
            envelope: Envelope::new("f", sender, 0, 0, payload),
        }
    }

    fn frame(tick: u64) -> Frame {
        Frame {
            camera: CameraId::Overhead("overhead0".into()),
            tick,
            width: 8,
            height: 8,
            rgb: vec![90; 8 * 8 * 3],
            pose: Pose::IDENTITY,
            intrinsics: Intrinsics { fx: 8.0, fy: 8.0, cx: 4.0, cy: 4.0 },
        }
    }

    /// A world frame and, after it, the evidence observer o0 published for it.
    fn recording(published: Evidence) -> AdmittedRecording {
        let world = NodeId::new(Role::World, "world");
        let observer = NodeId::new(Role::Observer, "o0");
        AdmittedRecording {
            total: 2,
            envelopes: vec![
                admitted(Topic::CameraFrame, world, "overhead0", Payload::Frame(frame(3))),
                admitted(Topic::ObserverEvidence, observer, "o0", Payload::Evidence(published)),
            ],
            dropped: Default::default(),
        }
    }

    #[test]
    fn the_evidence_a_frame_gave_is_reproduced_and_other_evidence_is_not() {
        let honest = Observing::new(config()).observe(&frame(3));
        let r = replay_observer(&recording(honest.clone()), &config());
        assert_eq!((r.frames, r.recorded, r.matched), (1, 1, 1));
        assert!(r.exact(false));

        // Evidence the frame does not give (another tick) is a mismatch.
        let forged = Evidence { tick: 4, ..honest };
        let r = replay_observer(&recording(forged), &config());
        assert_eq!((r.matched, r.mismatches.len()), (0, 1));
        assert!(!r.exact(false));

        // Another observer's camera is not replayed as this one's.
        let other = ObserverConfig { camera: "overhead1".into(), ..config() };
        let none = Evidence { camera: "overhead1".into(), tick: 3, estimates: Vec::new(), unexplained: Vec::new() };
        assert_eq!(replay_observer(&recording(none), &other).frames, 0);
    }
}
