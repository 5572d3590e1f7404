//! Every message survives encode -> decode unchanged, for arbitrary contents.

use proptest::collection::vec;
use proptest::prelude::*;
use vlaguard_protocol::*;

fn ident() -> impl Strategy<Value = String> {
    "[A-Za-z0-9_-]{1,24}"
}
fn real() -> impl Strategy<Value = f64> {
    -1.0e6f64..1.0e6
}
fn real32() -> impl Strategy<Value = f32> {
    -1.0e3f32..1.0e3
}
fn pose() -> impl Strategy<Value = Pose> {
    (prop::array::uniform3(real()), prop::array::uniform4(-1.0f64..1.0))
        .prop_map(|(position, orientation)| Pose { position, orientation })
}
fn action() -> impl Strategy<Value = EeAction> {
    (prop::array::uniform3(real32()), real32(), any::<bool>()).prop_map(|(d, yaw, close)| EeAction {
        delta_position: d,
        delta_yaw: yaw,
        gripper: if close { GripperCommand::Close } else { GripperCommand::Open },
    })
}
fn camera() -> impl Strategy<Value = CameraId> {
    prop_oneof![
        ident().prop_map(CameraId::Robot),
        ident().prop_map(CameraId::Wrist),
        ident().prop_map(CameraId::Overhead)
    ]
}
fn frame() -> impl Strategy<Value = Frame> {
    (camera(), any::<u64>(), 1u32..24, 1u32..24, pose(), prop::array::uniform4(0.1f64..500.0)).prop_flat_map(
        |(camera, tick, w, h, pose, k)| {
            vec(any::<u8>(), (w * h * 3) as usize).prop_map(move |rgb| Frame {
                camera: camera.clone(),
                tick,
                width: w,
                height: h,
                rgb,
                pose,
                intrinsics: Intrinsics { fx: k[0], fy: k[1], cx: k[2], cy: k[3] },
            })
        },
    )
}
fn proprio() -> impl Strategy<Value = Proprio> {
    (ident(), any::<u64>(), vec(real(), 0..10), vec(real(), 0..10), pose(), 0.0f64..1.0, proptest::option::of(action()))
        .prop_map(|(robot, tick, joint_positions, joint_velocities, ee_pose, gripper_opening, applied)| Proprio {
            robot,
            tick,
            joint_positions,
            joint_velocities,
            ee_pose,
            gripper_opening,
            applied,
        })
}
fn intent() -> impl Strategy<Value = Intent> {
    (ident(), any::<u64>(), action(), pose(), 0.0f32..=1.0, any::<u32>()).prop_map(
        |(robot, tick, action, ee_pose, gripper_opening, instruction_id)| Intent {
            robot,
            tick,
            action,
            ee_pose,
            gripper_opening,
            instruction_id,
        },
    )
}
fn attention() -> impl Strategy<Value = AttentionSummary> {
    (ident(), any::<u64>(), 1u16..9, 1u16..9, 0.0f32..10.0, vec((any::<u32>(), 0.0f32..1.0), 0..8)).prop_flat_map(
        |(robot, tick, gw, gh, entropy, top_tokens)| {
            (vec(any::<u16>(), (gw * gh) as usize), vec(any::<u8>(), 0..4), vec(any::<u8>(), 0..4)).prop_map(
                move |(mass, layers, heads)| AttentionSummary {
                    robot: robot.clone(),
                    tick,
                    grid_width: gw,
                    grid_height: gh,
                    mass,
                    entropy,
                    top_tokens: top_tokens.clone(),
                    layers,
                    heads,
                    camera: Some(CameraCalibration {
                        pose: Pose::IDENTITY,
                        intrinsics: Intrinsics { fx: 50.0, fy: 50.0, cx: 32.0, cy: 32.0 },
                        width: 64,
                        height: 64,
                    }),
                    masked: vec![MaskedRegion { centre: [0.5, -0.25, 0.0], radius_m: 0.05 }],
                },
            )
        },
    )
}
fn estimates() -> impl Strategy<Value = Vec<PositionEstimate>> {
    let entity = prop_oneof![ident().prop_map(TrackedEntity::Gripper), ident().prop_map(TrackedEntity::Object)];
    let estimate = (entity, prop::array::uniform3(real()), prop::array::uniform9(real())).prop_map(
        |(entity, position, mut covariance)| {
            for i in 0..3 {
                covariance[i * 4] = covariance[i * 4].abs();
            }
            PositionEstimate { entity, position, covariance }
        },
    );
    vec(estimate, 0..6)
}
fn evidence() -> impl Strategy<Value = Evidence> {
    let region = (ident(), prop::array::uniform3(real()), 0.001f64..1.0)
        .prop_map(|(robot, centre, radius_m)| UnexplainedRegion { robot, centre, radius_m });
    (ident(), any::<u64>(), estimates(), vec(region, 0..3))
        .prop_map(|(camera, tick, estimates, unexplained)| Evidence { camera, tick, estimates, unexplained })
}
fn scene() -> impl Strategy<Value = SceneEstimate> {
    (ident(), any::<u64>(), estimates(), vec(ident(), 0..3))
        .prop_map(|(robot, tick, estimates, observers)| SceneEstimate { robot, tick, estimates, observers })
}
fn verdict() -> impl Strategy<Value = Verdict> {
    let status = prop_oneof![
        Just(TrustStatus::Trusted),
        Just(TrustStatus::Suspect),
        Just(TrustStatus::Hijacked),
        Just(TrustStatus::Quarantined)
    ];
    let check = prop_oneof![
        Just(Check::TaskConsistency),
        Just(Check::ExecutionConsistency),
        Just(Check::AttentionGrounding),
        Just(Check::AttentionFixation),
        Just(Check::PeerAgreement),
        Just(Check::Liveness),
        Just(Check::ExpertAgreement),
        Just(Check::UnexplainedAttention),
        Just(Check::PrintInView),
        Just(Check::Reexecution),
        Just(Check::Steering)
    ];
    let reason = (check, real32(), ".{0,40}").prop_map(|(check, score, detail)| Reason { check, score, detail });
    (ident(), any::<u64>(), any::<u64>(), status, real32(), vec(reason, 0..4)).prop_map(
        |(robot, episode, tick, status, score, reasons)| Verdict { robot, episode, tick, status, score, reasons },
    )
}
fn command() -> impl Strategy<Value = Command> {
    let mode = prop_oneof![Just(ControlMode::Policy), Just(ControlMode::Hold), Just(ControlMode::Fallback)];
    (ident(), any::<u64>(), any::<u64>(), action(), mode, any::<bool>()).prop_map(
        |(robot, episode, tick, action, mode, fail_closed)| Command { robot, episode, tick, action, mode, fail_closed },
    )
}
fn heartbeat() -> impl Strategy<Value = Heartbeat> {
    (any::<u64>(), any::<u64>(), any::<u64>()).prop_map(|(uptime_ns, last_tick, dropped_messages)| Heartbeat {
        uptime_ns,
        last_tick,
        dropped_messages,
    })
}
fn task() -> impl Strategy<Value = TaskAssignment> {
    let goal = prop_oneof![
        (ident(), ident()).prop_map(|(cube, zone)| SubGoal::InZone { cube, zone }),
        (ident(), ident()).prop_map(|(cube, base)| SubGoal::OnTop { cube, base }),
    ];
    (ident(), any::<u64>(), any::<u64>(), "[a-z ]{0,80}", any::<u32>(), "[a-z_]{0,12}", vec(goal, 0..3)).prop_map(
        |(robot, episode, tick, instruction, instruction_id, family, goals)| TaskAssignment {
            robot,
            episode,
            tick,
            instruction,
            instruction_id,
            family,
            goals,
        },
    )
}
fn payload() -> impl Strategy<Value = Payload> {
    prop_oneof![
        frame().prop_map(Payload::Frame),
        proprio().prop_map(Payload::Proprio),
        intent().prop_map(Payload::Intent),
        attention().prop_map(Payload::Attention),
        evidence().prop_map(Payload::Evidence),
        verdict().prop_map(Payload::Verdict),
        command().prop_map(Payload::Command),
        heartbeat().prop_map(Payload::Heartbeat),
        task().prop_map(Payload::Task),
        scene().prop_map(Payload::Scene),
    ]
}
fn role() -> impl Strategy<Value = Role> {
    prop_oneof![Just(Role::World), Just(Role::Agent), Just(Role::Observer), Just(Role::Consensus), Just(Role::Operator)]
}
fn envelope() -> impl Strategy<Value = Envelope> {
    (ident(), role(), ident(), any::<u64>(), any::<u64>(), any::<u64>(), payload()).prop_map(
        |(fleet, role, id, epoch, seq, stamp_ns, payload)| Envelope {
            epoch,
            ..Envelope::new(&fleet, NodeId { role, id }, seq, stamp_ns, payload)
        },
    )
}

proptest! {
    #[test]
    fn every_message_round_trips(env in envelope()) {
        let bytes = encode(&env).unwrap();
        let back = decode(&bytes, &Limits::default()).unwrap();
        prop_assert_eq!(back, env);
    }

    #[test]
    fn every_strict_prefix_is_rejected(env in envelope(), cut in 0.0f64..1.0) {
        let bytes = encode(&env).unwrap();
        let len = ((bytes.len() as f64) * cut) as usize;
        prop_assert!(decode(&bytes[..len.min(bytes.len() - 1)], &Limits::default()).is_err());
    }

    #[test]
    fn garbage_never_panics(bytes in vec(any::<u8>(), 0..512)) {
        let _ = decode(&bytes, &Limits::default());
        let mut framed = b"VLGM".to_vec();
        framed.extend_from_slice(&vlaguard_protocol::PROTOCOL_VERSION.to_le_bytes());
        framed.extend_from_slice(&bytes);
        let _ = decode(&framed, &Limits::default());
    }

    #[test]
    fn attention_summary_mass_sums_to_one(weights in vec(0.0f32..1.0, 64), top_k in 0usize..10) {
        let s = AttentionSummary::from_weights("r0", 0, &weights, 8, 8, 4, 4, top_k, vec![1], vec![0, 1]).unwrap();
        let total: f32 = s.mass_fractions().iter().sum();
        let any_mass = weights.iter().any(|w| *w > 0.0);
        prop_assert!(!any_mass || (total - 1.0).abs() < 1e-3, "total {}", total);
        prop_assert_eq!(s.top_tokens.len(), top_k);
        prop_assert!(s.top_tokens.windows(2).all(|w| w[0].1 >= w[1].1));
    }
}
