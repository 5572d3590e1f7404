//! The key-expression scheme. Every key is built here, never by pasting
//! strings at call sites, so the scheme can change in one place:
//!
//! | key                                     | publisher | payload        |
//! |-----------------------------------------|-----------|----------------|
//! | `vlaguard/<fleet>/robot/<id>/frame`     | world     | `Frame`        |
//! | `vlaguard/<fleet>/robot/<id>/proprio`   | world     | `Proprio`      |
//! | `vlaguard/<fleet>/robot/<id>/command`   | agent     | `Command`      |
//! | `vlaguard/<fleet>/robot/<id>/task`      | world     | `TaskAssignment` |
//! | `vlaguard/<fleet>/agent/<id>/intent`    | agent     | `Intent`       |
//! | `vlaguard/<fleet>/agent/<id>/attention` | agent     | `AttentionSummary` |
//! | `vlaguard/<fleet>/camera/<id>/frame`    | world     | `Frame` (overhead) |
//! | `vlaguard/<fleet>/observer/<id>/evidence` | observer | `Evidence`    |
//! | `vlaguard/<fleet>/verifier/<id>/findings` | verifier | `Findings`    |
//! | `vlaguard/<fleet>/verdict/<robot>`      | consensus | `Verdict`      |
//! | `vlaguard/<fleet>/scene/<robot>`        | consensus | `SceneEstimate` |
//! | `vlaguard/<fleet>/health/<role>/<id>`   | any       | `Heartbeat`    |
//! | `vlaguard/<fleet>/alive/<role>/<id>`    | any       | liveliness token |
//! | `vlaguard/<fleet>/world/control`        | operator  | `Control` (world queryable) |
//! | `vlaguard/<fleet>/eval/truth`           | world     | `Truth` (evaluation only) |
//! | `vlaguard/<fleet>/eval/episode`         | world     | `Episode` (evaluation only) |
//!
//! Ids and fleet names are single key chunks: ASCII letters, digits, `-` and
//! `_`, at most [`MAX_ID_LEN`] bytes, so no id can smuggle in `/` or wildcards.
//! A cell of a fleet of cells is keyed as the fleet `<fleet>.<cell>`: `.`
//! joins the two names and no name may hold one, so no fleet's key space
//! is another's cell's.

use crate::envelope::Role;

/// The first chunk of every key.
pub const ROOT: &str = "vlaguard";
/// Longest fleet name or node id accepted.
pub const MAX_ID_LEN: usize = 64;

/// A fleet name or node id that cannot be a key chunk.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum KeyError {
    /// Empty, too long, or containing a character outside `[A-Za-z0-9_-]`.
    #[error("invalid {what} {value:?}: use 1-{MAX_ID_LEN} ASCII letters, digits, '-' or '_'")]
    InvalidChunk { what: &'static str, value: String },
    /// A key that is not in the scheme.
    #[error("key {0:?} is not a VLAGuard key")]
    NotInScheme(String),
}

/// Checks that `value` can be a single key chunk.
pub fn validate_chunk(what: &'static str, value: &str) -> Result<(), KeyError> {
    let ok = !value.is_empty()
        && value.len() <= MAX_ID_LEN
        && value.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
    if ok {
        Ok(())
    } else {
        Err(KeyError::InvalidChunk { what, value: value.to_owned() })
    }
}

/// Checks that `value` can be the fleet chunk of a key: a fleet name, or a
/// fleet and cell name joined by `.` ([`cell_fleet`]).
pub fn validate_fleet(value: &str) -> Result<(), KeyError> {
    let bad = || KeyError::InvalidChunk { what: "fleet", value: value.to_owned() };
    let mut parts = value.split('.');
    let ok =
        value.len() <= MAX_ID_LEN && parts.clone().count() <= 2 && parts.all(|p| validate_chunk("fleet", p).is_ok());
    if ok {
        Ok(())
    } else {
        Err(bad())
    }
}

/// The fleet chunk a cell of fleet `fleet` is keyed under: `<fleet>.<cell>`.
pub fn cell_fleet(fleet: &str, cell: &str) -> String {
    format!("{fleet}.{cell}")
}

/// A concrete key or a subscription pattern, already validated, with the
/// topic it was built for (none for liveliness tokens).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Key {
    text: String,
    topic: Option<Topic>,
}

impl Key {
    /// The key as Zenoh takes it.
    pub fn as_str(&self) -> &str {
        &self.text
    }

    /// How a message on it travels: its topic's [`Topic::qos`], bulk data for a key without one.
    pub fn qos(&self) -> WireQos {
        self.topic.map_or(
            WireQos {
                priority: zenoh::qos::Priority::Data,
                congestion: zenoh::qos::CongestionControl::Block,
                express: false,
            },
            Topic::qos,
        )
    }
}

impl std::fmt::Display for Key {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.text)
    }
}

impl From<Key> for String {
    fn from(k: Key) -> String {
        k.text
    }
}

/// What a key carries; it fixes the role allowed to publish on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    /// A robot camera frame.
    RobotFrame,
    /// A robot's proprioception.
    RobotProprio,
    /// A robot's actuation command.
    RobotCommand,
    /// A robot's task (instruction).
    RobotTask,
    /// An agent's intent.
    AgentIntent,
    /// An agent's attention summary.
    AgentAttention,
    /// An overhead camera frame.
    CameraFrame,
    /// An observer's evidence.
    ObserverEvidence,
    /// A verifier's findings on the robots it covers.
    VerifierFindings,
    /// A verdict about a robot.
    Verdict,
    /// Consensus's fused view of a robot's station.
    Scene,
    /// What a consensus replica judged a tick on (subject: the replica's id).
    Judgement,
    /// A heartbeat of a node with the given role.
    Health(Role),
    /// The world's episode control (subject `control`): operators ask, the world answers.
    WorldControl,
    /// The evaluation key space (subject `truth` or `episode`): ground truth and
    /// episode results for the operator's report and the harnesses, never for nodes under test.
    Eval,
}

impl Topic {
    /// The only role allowed to publish on this topic.
    pub fn publisher_role(self) -> Role {
        match self {
            Topic::RobotFrame | Topic::RobotProprio | Topic::RobotTask | Topic::CameraFrame | Topic::Eval => {
                Role::World
            }
            Topic::RobotCommand | Topic::AgentIntent | Topic::AgentAttention => Role::Agent,
            Topic::ObserverEvidence => Role::Observer,
            Topic::VerifierFindings => Role::Verifier,
            Topic::Verdict | Topic::Scene | Topic::Judgement => Role::Consensus,
            Topic::Health(role) => role,
            Topic::WorldControl => Role::Operator,
        }
    }

    /// How its messages travel ([`WireQos`]): what steers a robot or says
    /// who is trusted goes first, bulk frames after, heartbeats last.
    pub fn qos(self) -> WireQos {
        use zenoh::qos::{CongestionControl as C, Priority as P};
        let (priority, congestion, express) = match self {
            // A late command is a robot held; a late verdict a hijack that runs on.
            Topic::RobotCommand | Topic::Verdict => (P::RealTime, C::Block, true),
            Topic::RobotTask
            | Topic::WorldControl
            | Topic::AgentIntent
            | Topic::AgentAttention
            | Topic::RobotProprio
            | Topic::VerifierFindings => (P::InteractiveHigh, C::Block, false),
            Topic::ObserverEvidence | Topic::Scene | Topic::Judgement => (P::InteractiveLow, C::Block, false),
            // Frames are large and must not be lost (Drop lost 3-5% of 64 KiB messages).
            Topic::RobotFrame | Topic::CameraFrame => (P::DataHigh, C::Block, false),
            Topic::Eval => (P::DataLow, C::Block, false),
            // A heartbeat that cannot go now is worth nothing later.
            Topic::Health(_) => (P::Background, C::Drop, false),
        };
        WireQos { priority, congestion, express }
    }

    fn segments(self) -> (&'static str, Option<&'static str>) {
        match self {
            Topic::RobotFrame => ("robot", Some("frame")),
            Topic::RobotProprio => ("robot", Some("proprio")),
            Topic::RobotCommand => ("robot", Some("command")),
            Topic::RobotTask => ("robot", Some("task")),
            Topic::AgentIntent => ("agent", Some("intent")),
            Topic::AgentAttention => ("agent", Some("attention")),
            Topic::CameraFrame => ("camera", Some("frame")),
            Topic::ObserverEvidence => ("observer", Some("evidence")),
            Topic::VerifierFindings => ("verifier", Some("findings")),
            Topic::Verdict => ("verdict", None),
            Topic::Scene => ("scene", None),
            Topic::Judgement => ("judged", None),
            Topic::Health(_) => ("health", None),
            Topic::WorldControl => ("world", None),
            Topic::Eval => ("eval", None),
        }
    }
}

/// A topic's Zenoh priority and congestion control. Zenoh keeps a queue per
/// priority on every link, so a flood of frames or heartbeats (or forgeries
/// sent at their priority) waits behind commands and verdicts instead of
/// delaying them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WireQos {
    /// The link queue it goes through.
    pub priority: zenoh::qos::Priority,
    /// Whether a full queue makes the publisher wait (Block) or loses it (Drop).
    pub congestion: zenoh::qos::CongestionControl,
    /// Sent at once, not batched with what follows.
    pub express: bool,
}

fn build(fleet: &str, topic: Topic, subject: &str) -> String {
    let (before, after) = topic.segments();
    let mut key = format!("{ROOT}/{fleet}/{before}/");
    if let Topic::Health(role) = topic {
        key.push_str(role.as_str());
        key.push('/');
    }
    key.push_str(subject);
    if let Some(after) = after {
        key.push('/');
        key.push_str(after);
    }
    key
}

/// The key on which `subject` (a robot, camera or observer id) publishes `topic`.
pub fn key(fleet: &str, topic: Topic, subject: &str) -> Result<Key, KeyError> {
    validate_fleet(fleet)?;
    validate_chunk("id", subject)?;
    Ok(Key { text: build(fleet, topic, subject), topic: Some(topic) })
}

/// The pattern matching `topic` for every subject of the fleet.
pub fn all(fleet: &str, topic: Topic) -> Result<Key, KeyError> {
    validate_fleet(fleet)?;
    Ok(Key { text: build(fleet, topic, "*"), topic: Some(topic) })
}

/// The liveliness token key of a node.
pub fn alive(fleet: &str, role: Role, id: &str) -> Result<Key, KeyError> {
    validate_fleet(fleet)?;
    validate_chunk("id", id)?;
    Ok(Key { text: format!("{ROOT}/{fleet}/alive/{}/{id}", role.as_str()), topic: None })
}

/// The pattern matching every liveliness token of `role` in the fleet.
pub fn all_alive(fleet: &str, role: Role) -> Result<Key, KeyError> {
    validate_fleet(fleet)?;
    Ok(Key { text: format!("{ROOT}/{fleet}/alive/{}/*", role.as_str()), topic: None })
}

/// The world's episode-control queryable (reset, place or remove a patch).
pub fn world_control(fleet: &str) -> Result<Key, KeyError> {
    key(fleet, Topic::WorldControl, "control")
}

/// The evaluation key space (ground truth); nodes under test never read it.
pub fn eval(fleet: &str, what: &str) -> Result<Key, KeyError> {
    key(fleet, Topic::Eval, what)
}

/// What a received concrete key says about its message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KeyInfo {
    /// Fleet.
    pub fleet: String,
    /// Topic.
    pub topic: Topic,
    /// Subject id (robot, camera, observer or node id).
    pub subject: String,
}

const TOPICS: [Topic; 14] = [
    Topic::RobotFrame,
    Topic::RobotProprio,
    Topic::RobotCommand,
    Topic::RobotTask,
    Topic::AgentIntent,
    Topic::AgentAttention,
    Topic::CameraFrame,
    Topic::ObserverEvidence,
    Topic::VerifierFindings,
    Topic::Verdict,
    Topic::Scene,
    Topic::Judgement,
    Topic::WorldControl,
    Topic::Eval,
];

/// Parses a concrete key (as received) back into its parts, so a receiver can
/// check that the sender's role and id match where the message was published.
pub fn parse(key: &str) -> Result<KeyInfo, KeyError> {
    let not = || KeyError::NotInScheme(key.to_owned());
    let parts: Vec<&str> = key.split('/').collect();
    if parts.len() < 4 || parts[0] != ROOT {
        return Err(not());
    }
    let fleet = parts[1];
    validate_fleet(fleet).map_err(|_| not())?;
    let (topic, subject) = match parts[2..] {
        ["health", role, id] => {
            let role = Role::ALL.into_iter().find(|r| r.as_str() == role).ok_or_else(not)?;
            (Topic::Health(role), id)
        }
        [before, id] => {
            let topic = TOPICS.into_iter().find(|t| t.segments() == (before, None)).ok_or_else(not)?;
            (topic, id)
        }
        [before, id, after] => {
            let topic = TOPICS.into_iter().find(|t| t.segments() == (before, Some(after))).ok_or_else(not)?;
            (topic, id)
        }
        _ => return Err(not()),
    };
    validate_chunk("id", subject).map_err(|_| not())?;
    Ok(KeyInfo { fleet: fleet.to_owned(), topic, subject: subject.to_owned() })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Zenoh serves a link's lower priority numbers first (RealTime = 1).
    fn rank(t: Topic) -> u8 {
        t.qos().priority as u8
    }

    #[test]
    fn what_steers_robots_goes_before_frames_and_heartbeats_last() {
        for urgent in [Topic::RobotCommand, Topic::Verdict, Topic::RobotTask, Topic::WorldControl] {
            for bulk in [Topic::RobotFrame, Topic::CameraFrame, Topic::Health(Role::World), Topic::Eval] {
                assert!(rank(urgent) < rank(bulk), "{urgent:?} must go before {bulk:?}");
            }
        }
        for t in TOPICS.into_iter().chain([Topic::Health(Role::Agent)]) {
            if !matches!(t, Topic::Health(_)) {
                assert!(rank(t) < rank(Topic::Health(Role::Agent)), "{t:?} before heartbeats");
                // Nothing a node acts on may be lost to a full queue.
                assert_eq!(t.qos().congestion, zenoh::qos::CongestionControl::Block, "{t:?}");
            }
        }
        assert_eq!(Topic::Health(Role::Observer).qos().congestion, zenoh::qos::CongestionControl::Drop);
    }
}
