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

use std::collections::{BTreeMap, VecDeque};

use vlaguard_protocol::messages::{Frame, Proprio, TaskAssignment};

/// A tick's inputs: the robot's frame, body state and task.
pub(crate) type Inputs = (Frame, Proprio, TaskAssignment);

/// Ticks a verifier may fall behind its robot before the oldest are given
/// up (3.2 s at the control rate): bounds what a stalled verifier holds.
pub(crate) const MAX_LAG_TICKS: u64 = 32;

/// Complete newer ticks after which an incomplete one (a lost message) is
/// given up rather than waited for.
const MAX_WAIT_TICKS: usize = 3;

/// Ticks a frame may run ahead of its episode's first task (the world
/// publishes them on separate keys) and still count as that episode's.
const EPISODE_RACE_TICKS: u64 = 2;

#[derive(Default)]
struct Arriving {
    frame: Option<Frame>,
    proprio: Option<Proprio>,
    task: Option<TaskAssignment>,
}

impl Arriving {
    fn complete(&self) -> bool {
        self.frame.is_some() && self.proprio.is_some() && self.task.is_some()
    }

    fn take(self) -> Option<Inputs> {
        Some((self.frame?, self.proprio?, self.task?))
    }
}

/// Per-tick inputs of one robot, in arrival, handed out in tick order.
#[derive(Default)]
pub(crate) struct TickBook {
    arriving: BTreeMap<u64, Arriving>,
    /// Complete ticks of an episode that ended while they waited, in order.
    ended: VecDeque<Inputs>,
    /// The newest task's episode.
    episode: Option<u64>,
    /// Ticks given up: incomplete past [`MAX_WAIT_TICKS`], another
    /// episode's, or more than [`MAX_LAG_TICKS`] behind.
    pub(crate) given_up: u64,
}

impl TickBook {
    pub(crate) fn frame(&mut self, f: Frame) {
        let tick = f.tick;
        self.entry(tick).frame = Some(f);
    }

    pub(crate) fn proprio(&mut self, p: Proprio) {
        let tick = p.tick;
        self.entry(tick).proprio = Some(p);
    }

    /// A task of another episode closes the last one: its complete ticks
    /// are still handed out first, its incomplete ones given up.
    pub(crate) fn task(&mut self, t: TaskAssignment) {
        if self.episode.is_some_and(|e| e != t.episode) {
            let start = t.tick;
            let book = std::mem::take(&mut self.arriving);
            for (tick, a) in book {
                let old = a.task.as_ref().is_some_and(|x| x.episode != t.episode);
                if old && a.complete() {
                    self.ended.extend(a.take());
                } else if old || tick > start + EPISODE_RACE_TICKS {
                    self.given_up += 1;
                } else {
                    self.arriving.insert(tick, a);
                }
            }
        }
        self.episode = Some(t.episode);
        let tick = t.tick;
        self.entry(tick).task = Some(t);
    }

    fn entry(&mut self, tick: u64) -> &mut Arriving {
        while self.arriving.len() as u64 >= MAX_LAG_TICKS && !self.arriving.contains_key(&tick) {
            self.arriving.pop_first();
            self.given_up += 1;
        }
        self.arriving.entry(tick).or_default()
    }

    /// The oldest complete tick, once every older one is complete or given up.
    pub(crate) fn next(&mut self) -> Option<Inputs> {
        if let Some(done) = self.ended.pop_front() {
            return Some(done);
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
        book.task(task(episode, tick));
    }

    fn drain(book: &mut TickBook) -> Vec<(u64, u64)> {
        std::iter::from_fn(|| book.next()).map(|(f, _, t)| (t.episode, f.tick)).collect()
    }

    #[test]
    fn a_verifier_that_fell_behind_gets_every_tick_in_order() {
        let mut book = TickBook::default();
        // Inputs of ticks 0..5 came before it looked, task before frame for some.
        for t in 0..5 {
            book.task(task(0, t));
            book.proprio(proprio(t));
        }
        for t in 0..5 {
            book.frame(frame(t));
        }
        assert_eq!(drain(&mut book), (0..5).map(|t| (0, t)).collect::<Vec<_>>());
        assert_eq!(book.given_up, 0);
    }

    #[test]
    fn an_incomplete_tick_is_waited_for_then_given_up() {
        let mut book = TickBook::default();
        all(&mut book, 0, 0);
        book.frame(frame(1));
        book.task(task(0, 1)); // its body state is lost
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
    fn the_last_episodes_ticks_come_before_the_next_ones() {
        let mut book = TickBook::default();
        for t in 20..23 {
            all(&mut book, 0, t);
        }
        book.frame(frame(23)); // episode 0 ended on tick 23's frame
                               // Episode 1's first frame before its task.
        book.frame(frame(0));
        book.proprio(proprio(0));
        book.task(task(1, 0));
        all(&mut book, 1, 1);
        assert_eq!(drain(&mut book), vec![(0, 20), (0, 21), (0, 22), (1, 0), (1, 1)]);
        assert_eq!(book.given_up, 1);
    }

    #[test]
    fn a_stalled_verifier_holds_at_most_the_lag_bound() {
        let mut book = TickBook::default();
        for t in 0..100 {
            all(&mut book, 0, t);
        }
        let got = drain(&mut book);
        assert_eq!(got.len() as u64, MAX_LAG_TICKS);
        assert_eq!(got.first(), Some(&(0, 100 - MAX_LAG_TICKS)));
        assert_eq!(book.given_up, 100 - MAX_LAG_TICKS);
    }
}
