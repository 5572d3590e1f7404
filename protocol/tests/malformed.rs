//! Bad bytes give typed errors: never a panic, never an unbounded allocation.

use vlaguard_protocol::*;

fn heartbeat(fleet: &str, role: Role) -> Envelope {
    Envelope::new(
        fleet,
        NodeId { role, id: "n1".into() },
        7,
        42,
        Payload::Heartbeat(Heartbeat { uptime_ns: 1, last_tick: 2, dropped_messages: 0 }),
    )
}

fn frame_envelope(width: u32, height: u32, bytes: usize) -> Envelope {
    Envelope::new(
        "fleet",
        NodeId { role: Role::World, id: "world".into() },
        1,
        1,
        Payload::Frame(Frame {
            camera: CameraId::Robot("r0".into()),
            tick: 0,
            width,
            height,
            rgb: vec![0; bytes],
            pose: Pose::IDENTITY,
            intrinsics: Intrinsics { fx: 1.0, fy: 1.0, cx: 0.0, cy: 0.0 },
        }),
    )
}

#[test]
fn oversized_is_rejected_before_decoding() {
    let bytes = encode(&frame_envelope(64, 64, 64 * 64 * 3)).unwrap();
    let limits = Limits { max_frame_bytes: 1024, ..Limits::default() };
    assert_eq!(decode(&bytes, &limits), Err(DecodeError::Oversized { len: bytes.len(), max: 1024 }));
}

/// Only frames carry pixels: an imageless message as large as a frame is
/// refused on its key before it is decoded, while a frame of that size passes.
#[test]
fn an_imageless_key_takes_no_frame_sized_message() {
    let frame = frame_envelope(64, 64, 64 * 64 * 3);
    let bytes = encode(&frame).unwrap();
    let limits = Limits { max_message_bytes: 4096, ..Limits::default() };
    let frame_key = keys::key("fleet", Topic::RobotFrame, "r0").unwrap();
    assert!(codec::decode_on_key(frame_key.as_str(), &bytes, &limits).is_ok());
    // The same bytes on an intent key: refused by size, not by what they hold.
    let intent_key = keys::key("fleet", Topic::AgentIntent, "r0").unwrap();
    assert_eq!(
        codec::decode_on_key(intent_key.as_str(), &bytes, &limits).unwrap_err(),
        DecodeError::Oversized { len: bytes.len(), max: 4096 }
    );
    assert_eq!(limits.for_topic(Topic::CameraFrame), limits.max_frame_bytes);
    assert_eq!(limits.for_topic(Topic::ObserverEvidence), 4096);
}

/// The fullest evidence the codec accepts (every estimate and region it
/// allows, with the longest names a 256-robot cell uses) is sealed under an
/// eighth of the default imageless limit: honest messages are far from it.
#[test]
fn the_fullest_evidence_fits_the_imageless_limit_eight_times() {
    let est = |k: usize| PositionEstimate {
        entity: TrackedEntity::Object(format!("s{}_cube_purple", k % 256)),
        position: [0.3, 0.2, 0.02],
        covariance: [1e-4; 9],
    };
    let region =
        |k: usize| UnexplainedRegion { robot: format!("r{}", 200 + k), centre: [0.1, 0.2, 0.0], radius_m: 0.05 };
    let evidence = Evidence {
        camera: "overhead12".into(),
        tick: u64::MAX,
        estimates: (0..codec::MAX_ESTIMATES).map(est).collect(),
        unexplained: (0..codec::MAX_UNEXPLAINED).map(region).collect(),
    };
    let env = Envelope::new(
        "fleet.cell",
        NodeId { role: Role::Observer, id: "o12".into() },
        1,
        1,
        Payload::Evidence(evidence),
    );
    let sealed = encode(&env).unwrap().len() + codec::SIGNATURE_LEN;
    let limit = Limits::default().for_topic(Topic::ObserverEvidence);
    println!("fullest evidence: {sealed} bytes sealed, limit {limit}");
    assert!(sealed * 8 <= limit, "{sealed} bytes against a limit of {limit}");
}

#[test]
fn truncated_is_rejected() {
    let bytes = encode(&heartbeat("fleet", Role::Agent)).unwrap();
    assert_eq!(decode(&bytes[..bytes.len() - 1], &Limits::default()), Err(DecodeError::Truncated));
    assert_eq!(decode(&bytes[..3], &Limits::default()), Err(DecodeError::Truncated));
    assert_eq!(decode(&[], &Limits::default()), Err(DecodeError::Truncated));
}

#[test]
fn wrong_version_is_rejected() {
    let mut bytes = encode(&heartbeat("fleet", Role::Agent)).unwrap();
    bytes[4] = 99;
    assert_eq!(decode(&bytes, &Limits::default()), Err(DecodeError::UnsupportedVersion { got: 99 }));
}

#[test]
fn garbage_is_rejected() {
    assert_eq!(decode(b"hello world, not a message", &Limits::default()), Err(DecodeError::BadMagic));
    let mut framed = b"VLGM".to_vec();
    framed.extend_from_slice(&vlaguard_protocol::PROTOCOL_VERSION.to_le_bytes());
    framed.extend_from_slice(&[0xff; 32]);
    assert!(matches!(
        decode(&framed, &Limits::default()),
        Err(DecodeError::Malformed(_) | DecodeError::Truncated | DecodeError::Invalid(_))
    ));
}

#[test]
fn trailing_bytes_are_rejected() {
    let mut bytes = encode(&heartbeat("fleet", Role::Agent)).unwrap();
    bytes.extend_from_slice(&[0, 0]);
    assert_eq!(decode(&bytes, &Limits::default()), Err(DecodeError::TrailingBytes(2)));
}

#[test]
fn a_huge_length_prefix_does_not_allocate() {
    // A 1x1 frame whose byte vector then claims 2^62 bytes: must fail fast, not allocate.
    let bytes = encode(&frame_envelope(1, 1, 3)).unwrap();
    let at = bytes.windows(6).position(|w| w == [1, 1, 3, 0, 0, 0]).expect("width, height, rgb length");
    let mut forged = bytes[..at + 2].to_vec();
    forged.push(0xfd); // bincode varint marker: a u64 follows
    forged.extend_from_slice(&(1u64 << 62).to_le_bytes());
    forged.extend_from_slice(&bytes[at + 3..]);
    let err = decode(&forged, &Limits::default()).unwrap_err();
    assert!(
        matches!(err, DecodeError::Truncated | DecodeError::Oversized { .. } | DecodeError::Malformed(_)),
        "{err:?}"
    );
}

#[test]
fn frame_size_mismatch_is_invalid() {
    assert!(matches!(encode(&frame_envelope(4, 4, 10)), Err(EncodeError::Invalid(_))));
}

#[test]
fn bad_ids_are_invalid() {
    assert!(matches!(encode(&heartbeat("fleet/../x", Role::Agent)), Err(EncodeError::Invalid(_))));
    assert!(matches!(encode(&heartbeat("", Role::Agent)), Err(EncodeError::Invalid(_))));
}

#[test]
fn non_finite_numbers_are_invalid() {
    let env = Envelope::new(
        "fleet",
        NodeId { role: Role::Agent, id: "r0".into() },
        1,
        1,
        Payload::Command(Command {
            robot: "r0".into(),
            episode: 0,
            tick: 0,
            action: EeAction { delta_position: [f32::NAN, 0.0, 0.0], ..EeAction::HOLD_OPEN },
            mode: ControlMode::Policy,
            fail_closed: false,
        }),
    );
    assert!(matches!(encode(&env), Err(EncodeError::Invalid(_))));
}

#[test]
fn role_must_match_key() {
    let bytes = encode(&heartbeat("fleet", Role::Observer)).unwrap();
    let intent_key = keys::key("fleet", Topic::AgentIntent, "r0").unwrap();
    let err = codec::decode_on_key(intent_key.as_str(), &bytes, &Limits::default()).unwrap_err();
    assert!(matches!(err, DecodeError::Invalid(m) if m.contains("only a agent")));
    let other_fleet = keys::key("other", Topic::Health(Role::Observer), "n1").unwrap();
    assert!(codec::decode_on_key(other_fleet.as_str(), &bytes, &Limits::default()).is_err());
    let own = keys::key("fleet", Topic::Health(Role::Observer), "n1").unwrap();
    let (info, env) = codec::decode_on_key(own.as_str(), &bytes, &Limits::default()).unwrap();
    assert_eq!(info.subject, "n1");
    assert_eq!(env.sender.role, Role::Observer);
}

#[test]
fn attention_summary_rejects_bad_shapes() {
    let w = vec![1.0; 64];
    assert!(matches!(
        AttentionSummary::from_weights("r", 0, &w[..63], 8, 8, 4, 4, 3, vec![], vec![]),
        Err(SummaryError::ShapeMismatch { .. })
    ));
    assert!(matches!(
        AttentionSummary::from_weights("r", 0, &w, 8, 8, 3, 4, 3, vec![], vec![]),
        Err(SummaryError::BadGrid { .. })
    ));
    let mut bad = w.clone();
    bad[5] = -1.0;
    assert!(matches!(
        AttentionSummary::from_weights("r", 0, &bad, 8, 8, 4, 4, 3, vec![], vec![]),
        Err(SummaryError::BadWeight { index: 5, .. })
    ));
}

#[test]
fn unexplained_regions_are_bounded_and_finite() {
    let evidence = |unexplained: Vec<UnexplainedRegion>| {
        Envelope::new(
            "fleet",
            NodeId { role: Role::Observer, id: "o0".into() },
            1,
            1,
            Payload::Evidence(Evidence { camera: "overhead0".into(), tick: 0, estimates: vec![], unexplained }),
        )
    };
    let region = |radius_m: f64| UnexplainedRegion { robot: "r0".into(), centre: [0.1, 0.2, 0.0], radius_m };
    assert!(encode(&evidence(vec![region(0.08)])).is_ok());
    for bad in [0.0, -0.1, 2.0, f64::NAN] {
        assert!(matches!(encode(&evidence(vec![region(bad)])), Err(EncodeError::Invalid(_))), "radius {bad}");
    }
    let nan_centre = UnexplainedRegion { centre: [f64::NAN, 0.0, 0.0], ..region(0.08) };
    assert!(matches!(encode(&evidence(vec![nan_centre])), Err(EncodeError::Invalid(_))));
    assert!(matches!(encode(&evidence(vec![region(0.08); 33])), Err(EncodeError::Invalid(_))));
}
