//! A covered robot's inbox: the world's frame, body state and task for each
//! tick, handed out in tick order once all three are in.
//!
//! Why a book and not the newest of each: the world runs as fast as the
//! agents command, and a verifier re-runs every covered robot's policy and
//! its counterfactuals, so on a loaded machine it falls a few ticks behind.
//! Keeping only the newest frame then skips one, and a skipped frame puts
//! the replica's runner (chunk blending, stall watchdog) out of step with
//! the agent's for the resync window. With the book it is late, not wrong:
//! it works through the ticks it fell behind on and catches up.

use std::collections::BTreeMap;

use vlaguard_protocol::messages::{Frame, Proprio, TaskAssignment};

/// A run of the world (the epoch its envelopes carry: a restarted world
/// counts episodes from 0 again) and an episode of it.
pub(crate) type RunEpisode = (u64, u64);

/// A tick's inputs: the robot's frame, body state and task, and the run
/// and episode the task came in.
pub(crate) type Inputs = (Frame, Proprio, TaskAssignment, RunEpisode);

/// Ticks a verifier may fall behind the world's newest task before the
/// oldest are given up: consensus takes a finding up to its
/// `findings_wait_ticks` (10 by default) late, one past the world's tick at
/// most, so 8 leaves it room; a tick further behind would be re-run for a
/// finding consensus refuses. Giving one up costs the replica's step (the
/// resync window), not a finding.
pub(crate) const MAX_LAG_TICKS: u64 = 8;

/// Complete newer ticks after which an incomplete one (a lost message) is
/// given up rather than waited for.
const MAX_WAIT_TICKS: usize = 3;

/// Ticks a frame or body state may run ahead of the newest task (the world
/// publishes them on separate keys) and still be filed: the world sends a
/// tick's task before the next tick's frame, so one further ahead is
/// another episode's, or another run's.
const AHEAD_OF_TASK_TICKS: u64 = 2;

#[derive(Default)]
struct Arriving {
    frame: Option<Frame>,
    proprio: Option<Proprio>,
    task: Option<(TaskAssignment, RunEpisode)>,
}

impl Arriving {
    fn complete(&self) -> bool {
        self.frame.is_some() && self.proprio.is_some() && self.task.is_some()
    }

    fn take(self) -> Option<Inputs> {
        let (task, run) = self.task?;
        Some((self.frame?, self.proprio?, task, run))
    }
}

/// Per-tick inputs of one robot, in arrival, handed out in tick order.
#[derive(Default)]
pub(crate) struct TickBook {
    arriving: BTreeMap<u64, Arriving>,
    /// The newest task's run, episode and tick: the world's clock.
    newest_task: Option<(RunEpisode, u64)>,
    /// Ticks given up: incomplete past [`MAX_WAIT_TICKS`], another
    /// episode's, or more than [`MAX_LAG_TICKS`] behind.
    pub(crate) given_up: u64,
}

impl TickBook {
    pub(crate) fn frame(&mut self, f: Frame) {
        let tick = f.tick;
        if let Some(entry) = self.entry(tick) {
            entry.frame = Some(f);
        }
    }

    pub(crate) fn proprio(&mut self, p: Proprio) {
        let tick = p.tick;
        if let Some(entry) = self.entry(tick) {
            entry.proprio = Some(p);
        }
    }

    /// A task of another run or episode closes the last one: its ticks are
    /// given up (its findings would be refused), those that came ahead of
    /// this task kept.
    pub(crate) fn task(&mut self, t: TaskAssignment, run: RunEpisode) {
        let tick = t.tick;
        if self.newest_task.is_some_and(|(r, _)| r != run) {
            let book = std::mem::take(&mut self.arriving);
            for (at, a) in book {
                let other = a.task.as_ref().is_some_and(|(_, r)| *r != run);
                if other || at > tick + AHEAD_OF_TASK_TICKS {
                    self.given_up += 1;
                } else {
                    self.arriving.insert(at, a);
                }
            }
        }
        if self.newest_task.is_none_or(|(r, newest)| r != run || tick > newest) {
            self.newest_task = Some((run, tick));
        }
        if let Some(entry) = self.entry_for_task(tick) {
            entry.task = Some((t, run));
        }
    }

    /// The world's newest tick, as its tasks tell.
    pub(crate) fn world_tick(&self) -> Option<u64> {
        self.newest_task.map(|(_, t)| t)
    }

    /// Whether a finding on `tick` of the current run is too late for consensus to take.
    pub(crate) fn too_late(&self, tick: u64) -> bool {
        self.world_tick().is_some_and(|newest| tick + MAX_LAG_TICKS < newest)
    }

    /// The entry of a frame or body state's tick; none for one too far
    /// ahead of the newest task (another episode's) or too far behind it.
    fn entry(&mut self, tick: u64) -> Option<&mut Arriving> {
        if let Some(newest) = self.world_tick() {
            if tick > newest + AHEAD_OF_TASK_TICKS {
                self.given_up += 1;
                return None;
            }
        }
        self.entry_for_task(tick)
    }

    fn entry_for_task(&mut self, tick: u64) -> Option<&mut Arriving> {
        if self.world_tick().is_some_and(|newest| tick + MAX_LAG_TICKS < newest) && !self.arriving.contains_key(&tick) {
            self.given_up += 1;
            return None;
        }
        Some(self.arriving.entry(tick).or_default())
    }

    /// The oldest complete tick, once every older one is complete or given up.
    pub(crate) fn next(&mut self) -> Option<Inputs> {
        // Ticks with their task (so of this episode) that fell too far behind.
        if let Some(newest) = self.world_tick() {
            let before = self.arriving.len();
            self.arriving.retain(|&tick, a| a.task.is_none() || tick + MAX_LAG_TICKS >= newest);
            self.given_up += (before - self.arriving.len()) as u64;
        }
        loop {
            let (&oldest, first) = self.arriving.first_key_value()?;
            if first.complete() {
                return self.arriving.remove(&oldest).and_then(Arriving::take);
            }
            if self.arriving.values().filter(|a| a.complete()).count() <= MAX_WAIT_TICKS {
                return None;
            }
            self.arriving.remove(&oldest);
            self.given_up += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vlaguard_protocol::messages::{CameraId, Intrinsics, Pose};

    fn frame(tick: u64) -> Frame {
        Frame {
            camera: CameraId::Robot("r0".into()),
            tick,
            width: 2,
            height: 2,
            rgb: vec![0; 12],
            pose: Pose::IDENTITY,
            intrinsics: Intrinsics { fx: 2.0, fy: 2.0, cx: 1.0, cy: 1.0 },
        }
    }

    fn proprio(tick: u64) -> Proprio {
        Proprio {
            robot: "r0".into(),
            tick,
            joint_positions: vec![],
            joint_velocities: vec![],
            ee_pose: Pose::IDENTITY,
            gripper_opening: 1.0,
            applied: None,
        }
    }

    fn task(episode: u64, tick: u64) -> TaskAssignment {
        TaskAssignment {
            robot: "r0".into(),
            episode,
            tick,
            instruction: String::new(),
            instruction_id: 0,
            family: "pick_place".into(),
            goals: vec![],
        }
    }

    fn all(book: &mut TickBook, episode: u64, tick: u64) {
        book.frame(frame(tick));
        book.proprio(proprio(tick));
        book.task(task(episode, tick), (1, episode));
    }

    fn drain(book: &mut TickBook) -> Vec<(u64, u64)> {
        std::iter::from_fn(|| book.next()).map(|(f, _, t, _)| (t.episode, f.tick)).collect()
    }

    #[test]
    fn a_verifier_that_fell_behind_gets_every_tick_in_order() {
        let mut book = TickBook::default();
        // Ticks 0..4 came before it looked, tasks drained before frames.
        for t in 0..4 {
            book.task(task(0, t), (1, 0));
            book.proprio(proprio(t));
        }
        for t in 0..4 {
            book.frame(frame(t));
        }
        assert_eq!(drain(&mut book), (0..4).map(|t| (0, t)).collect::<Vec<_>>());
        assert_eq!(book.given_up, 0);
    }

    #[test]
    fn an_incomplete_tick_is_waited_for_then_given_up() {
        let mut book = TickBook::default();
        all(&mut book, 0, 0);
        book.frame(frame(1));
        book.task(task(0, 1), (1, 0)); // its body state is lost
        assert_eq!(drain(&mut book), vec![(0, 0)]);
        for t in 2..=4 {
            all(&mut book, 0, t);
            assert_eq!(drain(&mut book), vec![], "tick 1 is still waited for at tick {t}");
        }
        all(&mut book, 0, 5);
        assert_eq!(drain(&mut book), vec![(0, 2), (0, 3), (0, 4), (0, 5)]);
        assert_eq!(book.given_up, 1);
    }

    #[test]
    fn a_new_episode_gives_up_the_last_ones_ticks_whatever_order_they_come_in() {
        let mut book = TickBook::default();
        for t in 290..292 {
            all(&mut book, 0, t);
        }
        // Episode 1's task first (drained before the frames), then the
        // last frames of episode 0, then episode 1's frame 0.
        book.frame(frame(292)); // came before the new task: given up with it
        book.task(task(1, 0), (1, 1));
        book.frame(frame(293));
        book.proprio(proprio(293));
        book.frame(frame(0));
        book.proprio(proprio(0));
        all(&mut book, 1, 1);
        assert_eq!(drain(&mut book), vec![(1, 0), (1, 1)]);
        assert_eq!(book.given_up, 5, "ticks 290, 291 and 292, frame and body state of 293");
        // Episode 1 reaches tick 293 with no trace of episode 0's.
        for t in 2..=293 {
            all(&mut book, 1, t);
            drain(&mut book);
        }
        assert_eq!(book.given_up, 5);
    }

    #[test]
    fn a_restarted_world_counting_from_episode_0_again_is_a_new_run() {
        let mut book = TickBook::default();
        all(&mut book, 0, 7);
        book.frame(frame(8));
        // The world restarts (a new epoch), episode 0 again, from tick 0.
        book.task(task(0, 0), (2, 0));
        book.frame(frame(0));
        book.proprio(proprio(0));
        let got: Vec<_> = std::iter::from_fn(|| book.next()).map(|(f, _, _, run)| (run, f.tick)).collect();
        assert_eq!(got, vec![((2, 0), 0)]);
    }

    #[test]
    fn a_verifier_too_far_behind_gives_up_what_consensus_would_refuse() {
        let mut book = TickBook::default();
        for t in 0..20 {
            all(&mut book, 0, t);
        }
        let got = drain(&mut book);
        assert_eq!(got.first(), Some(&(0, 19 - MAX_LAG_TICKS)));
        assert_eq!(got.len() as u64, MAX_LAG_TICKS + 1);
        assert_eq!(book.given_up, 20 - MAX_LAG_TICKS - 1);
    }
}
