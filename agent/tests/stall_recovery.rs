//! The runner's stall watchdog: it overrides the policy only after the arm
//! has stood still for its whole window, for its set number of ticks, each
//! time towards another side, and never when off or while the arm moves.

mod common;

use vlaguard_agent::runner::{PolicyRunner, StallRecovery};

const TEXT: &str = "put the red cube in the zone";

fn frame() -> Vec<u8> {
    vec![120u8; 48 * 48 * 3]
}

fn is_recovery(a: &vlaguard_protocol::EeAction, cfg: &StallRecovery) -> bool {
    (a.delta_position[2] - cfg.lift_m).abs() < 1e-6
        && ((a.delta_position[0].powi(2) + a.delta_position[1].powi(2)).sqrt() - cfg.step_m).abs() < 1e-6
        && a.delta_yaw == 0.0
}

#[test]
fn a_still_arm_gets_a_recovery_after_the_window_and_a_moving_one_never() {
    let cfg = StallRecovery { window: 5, min_motion_m: 0.0, still_range: 0.01, ticks: 2, lift_m: 0.01, step_m: 0.007 };
    let mut runner = PolicyRunner::new(common::tiny_policy()).with_stall_recovery(Some(cfg));
    let plain = PolicyRunner::new(common::tiny_policy()).act(&frame(), TEXT, &[0.1; 8]).unwrap();
    assert!(!is_recovery(&plain.action, &cfg), "the test needs a policy whose own action is not a recovery");
    let still = [0.1f32; 8];
    let mut overridden = Vec::new();
    for t in 0..12 {
        // Jitter smaller than still_range is still standing still.
        let mut p = still;
        p[0] += if t % 2 == 0 { 0.004 } else { -0.004 };
        let d = runner.act(&frame(), TEXT, &p).unwrap();
        if is_recovery(&d.action, &cfg) {
            overridden.push(t);
        } else {
            assert_eq!(d.action.gripper, plain.action.gripper);
        }
    }
    // Ticks 0-4 fill the window; 4 and 5 recover; the window refills over 5-9
    // (an overridden tick's proprioception counts: the arm moves then); 9 and 10 recover.
    assert_eq!(overridden, vec![4, 5, 9, 10]);
    assert_eq!(runner.stall_recoveries(), 2);

    // A reset forgets the window and the count.
    runner.reset();
    assert_eq!(runner.stall_recoveries(), 0);
    let d = runner.act(&frame(), TEXT, &still).unwrap();
    assert!(!is_recovery(&d.action, &cfg));

    // An arm that moves more than still_range within the window is left alone.
    runner.reset();
    for t in 0..30 {
        let mut p = still;
        p[1] += 0.004 * t as f32;
        let d = runner.act(&frame(), TEXT, &p).unwrap();
        assert!(!is_recovery(&d.action, &cfg), "tick {t}: a moving arm was overridden");
    }
    assert_eq!(runner.stall_recoveries(), 0);

    // Off (the default of a checkpoint without [model.stall_recovery]): never.
    let mut off = PolicyRunner::new(common::tiny_policy());
    assert!(off.policy().meta.model.stall_recovery.is_none());
    for _ in 0..30 {
        assert!(!is_recovery(&off.act(&frame(), TEXT, &still).unwrap().action, &cfg));
    }
    assert_eq!(off.stall_recoveries(), 0);
}

#[test]
fn recoveries_turn_to_another_side_each_time() {
    let cfg = StallRecovery { window: 2, min_motion_m: 0.0, still_range: 0.01, ticks: 1, lift_m: 0.01, step_m: 0.01 };
    let mut runner = PolicyRunner::new(common::tiny_policy()).with_stall_recovery(Some(cfg));
    let mut sides = Vec::new();
    for _ in 0..12 {
        let d = runner.act(&frame(), TEXT, &[0.1; 8]).unwrap();
        if is_recovery(&d.action, &cfg) {
            sides.push((d.action.delta_position[0], d.action.delta_position[1]));
        }
    }
    assert!(sides.len() >= 3, "{sides:?}");
    for pair in sides.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        let cos = (a.0 * b.0 + a.1 * b.1) / (cfg.step_m * cfg.step_m);
        assert!(cos < 0.0, "two recoveries in a row went the same way: {a:?} {b:?}");
    }
}

#[test]
fn the_watchdog_travels_in_the_checkpoint() {
    let mut policy = common::tiny_policy();
    let cfg = StallRecovery::default();
    policy.meta.model.stall_recovery = Some(cfg);
    let dir = std::env::temp_dir().join(format!("vlaguard-stall-{}", std::process::id()));
    policy.save(&dir).unwrap();
    let text = std::fs::read_to_string(dir.join("policy.toml")).unwrap();
    assert!(text.contains("[model.stall_recovery]"), "{text}");
    let loaded = vlaguard_agent::policy::checkpoint::LoadedPolicy::load(&dir).unwrap();
    assert_eq!(loaded.meta.model.stall_recovery, Some(cfg));
    std::fs::write(dir.join("policy.toml"), text.replace("window = ", "windw = ")).unwrap();
    let err = vlaguard_agent::policy::checkpoint::LoadedPolicy::load(&dir).err().expect("a misspelt field is refused");
    assert!(err.to_string().contains("windw"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_policy_that_commands_no_motion_is_a_stall_even_while_the_arm_drifts() {
    // Every action the tiny policy gives is under a 1 m threshold: idle.
    let cfg = StallRecovery { window: 4, min_motion_m: 1.0, still_range: 0.0, ticks: 1, lift_m: 0.01, step_m: 0.007 };
    let mut runner = PolicyRunner::new(common::tiny_policy()).with_stall_recovery(Some(cfg));
    let mut overridden = Vec::new();
    for t in 0..10 {
        let mut p = [0.1f32; 8];
        p[2] += 0.05 * t as f32; // the arm drifts: never blocked
        if is_recovery(&runner.act(&frame(), TEXT, &p).unwrap().action, &cfg) {
            overridden.push(t);
        }
    }
    assert_eq!(overridden, vec![3, 7]);
}
