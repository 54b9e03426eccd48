use std::mem::{align_of, offset_of, size_of};

use serde_json::{json, Value};

use super::*;

fn hand_state() -> HandState {
    let mut tactile = TactilePads::default();
    for i in 0..CELLS_PER_PAD {
        tactile.palm[i] = 0.1 * i as f64;
        tactile.f1[i] = 1.0 + i as f64;
        tactile.f2[i] = 2.0 + i as f64;
        tactile.f3[i] = 3.0 + i as f64;
    }
    HandState {
        stamp_ns: 1_765_000_000_123_456_789,
        seq: 42,
        joints: [0.1, 1.2, 0.4, 1.3, 0.45, 1.4, 0.5],
        strain: [0.01, -0.02, 0.03],
        tactile,
    }
}

fn arm_state() -> ArmState {
    ArmState {
        stamp_ns: 7,
        seq: 8,
        q: [0.0, -1.57, 1.57, -1.57, -1.57, 0.0],
        qd: [0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
        tcp_pose: [0.4, -0.1, 0.3, 3.0, 0.0, 0.0],
        wrench: [1.0, 2.0, -9.81, 0.1, 0.2, 0.3],
    }
}

fn trial_event() -> TrialEvent {
    TrialEvent {
        stamp_ns: 9,
        trial_id: 3,
        phase: TrialPhase::End,
        pre_grasp: PreGrasp {
            spread: 0.5,
            fingers: [0.6, 0.7, 0.8],
            wrist_pose: [0.4, 0.0, 0.2, 3.0, 0.0, 0.0],
        },
        object_kind: ObjectKind::Cube,
        pile_count: 60,
        label: Maybe::some(2),
        source: LabelSource::Operator,
    }
}

fn count_estimate() -> CountEstimate {
    CountEstimate {
        stamp_ns: 11,
        trial_id: 3,
        hand_seq: 42,
        method: Method::EncoderRegression,
        model: FixedStr::new("ball-sim-2026-12-12").unwrap(),
        probs: [0.1, 0.6, 0.2, 0.05, 0.05],
        count: 1,
        expected: 1.35,
        volume_bound: Maybe::some(4.2),
        latency_ns: 180_000,
        valid: true,
        decision: true,
    }
}

fn pick_round() -> PickRound {
    PickRound {
        stamp_ns: 1_700_000_009_000_000_000,
        trial_id: 12,
        protocol: PickProtocol::Apt,
        goal: 10,
        per_round: 2,
        policy: FixedStr::new("closed-loop").unwrap(),
        trial: 3,
        round: 2,
        want: 2,
        held: 3,
        carried: false,
        regrasps: 1,
        releases: 2,
        trial_count: 6,
        ..PickRound::default()
    }
}

fn scene_state() -> SceneState {
    let objects: Vec<SceneObject> = (0..3)
        .map(|i| SceneObject {
            id: i,
            kind: ObjectKind::Ball,
            held: i == 1,
            size: 0.04,
            position: [0.01 * i as f64, 0.0, 0.02],
            orientation: [0.0, 0.0, 0.0, 1.0],
        })
        .collect();
    SceneState {
        stamp_ns: 12,
        seq: 5,
        trial_id: 3,
        bin_size: [0.3, 0.3, 0.15],
        bin_origin: [0.5, 0.0, 0.0],
        objects: BoundedVec::from_slice(&objects).unwrap(),
    }
}

fn validator<M: Message>() -> jsonschema::Validator {
    jsonschema::validator_for(&M::message_schema()).expect("schema compiles")
}

fn round_trip<M: Message + PartialEq>(m: M) -> Value {
    let text = serde_json::to_string(&m).unwrap();
    let back: M = serde_json::from_str(&text).unwrap();
    assert_eq!(back, m, "JSON round trip of {}", M::SCHEMA_NAME);
    let value: Value = serde_json::from_str(&text).unwrap();
    let v = validator::<M>();
    let errors: Vec<String> = v.iter_errors(&value).map(|e| e.to_string()).collect();
    assert!(errors.is_empty(), "{}: {errors:?}", M::SCHEMA_NAME);
    value
}

/// Both the schema and the decoder must refuse `broken`.
fn assert_rejected<M: Message>(broken: Value, why: &str) {
    assert!(
        !validator::<M>().is_valid(&broken),
        "{} schema accepted {why}: {broken}",
        M::SCHEMA_NAME
    );
    assert!(
        serde_json::from_value::<M>(broken.clone()).is_err(),
        "{} decoder accepted {why}: {broken}",
        M::SCHEMA_NAME
    );
}

fn with(mut v: Value, pointer: &str, new: Value) -> Value {
    *v.pointer_mut(pointer)
        .unwrap_or_else(|| panic!("{pointer}")) = new;
    v
}

fn without(mut v: Value, key: &str) -> Value {
    v.as_object_mut().unwrap().remove(key).unwrap();
    v
}

fn with_extra(mut v: Value) -> Value {
    v.as_object_mut().unwrap().insert("extra".into(), json!(1));
    v
}

#[test]
fn hand_state_json_and_schema_agree() {
    let v = round_trip(hand_state());
    assert_eq!(v["joints"].as_array().unwrap().len(), 7);
    assert_eq!(v["tactile"]["f3"].as_array().unwrap().len(), 24);
    assert_rejected::<HandState>(without(v.clone(), "strain"), "a missing field");
    assert_rejected::<HandState>(with_extra(v.clone()), "an unknown field");
    assert_rejected::<HandState>(
        with(v.clone(), "/joints", json!([0, 0, 0, 0, 0, 0])),
        "six joints",
    );
    assert_rejected::<HandState>(
        with(v.clone(), "/tactile/palm/3", json!("high")),
        "a string cell",
    );
    assert_rejected::<HandState>(with(v.clone(), "/seq", json!(-1)), "a negative seq");
    assert_rejected::<HandState>(
        with(v, "/tactile/f1", json!(vec![0.0; 25])),
        "a 25-cell pad",
    );
}

#[test]
fn arm_state_json_and_schema_agree() {
    let v = round_trip(arm_state());
    assert_rejected::<ArmState>(without(v.clone(), "wrench"), "a missing wrench");
    assert_rejected::<ArmState>(with(v.clone(), "/q", json!([0, 0, 0, 0, 0, 0, 0])), "7 q");
    assert_rejected::<ArmState>(with(v, "/tcp_pose/0", json!(null)), "a null coordinate");
}

#[test]
fn trial_event_json_and_schema_agree() {
    let v = round_trip(trial_event());
    assert_eq!(v["phase"], "end");
    assert_eq!(v["object_kind"], "cube");
    assert_eq!(v["source"], "operator");
    assert_eq!(v["label"], 2);
    // Before the end there is no label: null is valid.
    let mut start = trial_event();
    start.phase = TrialPhase::Start;
    start.label = Maybe::none();
    let s = round_trip(start);
    assert_eq!(s["label"], Value::Null);
    assert_rejected::<TrialEvent>(
        with(v.clone(), "/phase", json!("grasping")),
        "an unknown phase",
    );
    assert_rejected::<TrialEvent>(
        with(v.clone(), "/object_kind", json!("Cube")),
        "a capitalised kind",
    );
    assert_rejected::<TrialEvent>(with(v.clone(), "/label", json!(-1)), "a negative label");
    assert_rejected::<TrialEvent>(
        with(v.clone(), "/pre_grasp/fingers", json!([1, 2])),
        "two fingers",
    );
    assert_rejected::<TrialEvent>(without(v, "pre_grasp"), "no pre-grasp");
}

#[test]
fn count_estimate_json_and_schema_agree() {
    let v = round_trip(count_estimate());
    assert_eq!(v["method"], "encoder_regression");
    assert_eq!(v["model"], "ball-sim-2026-12-12");
    let mut unknown = count_estimate();
    unknown.volume_bound = Maybe::none();
    assert_eq!(round_trip(unknown)["volume_bound"], Value::Null);
    assert_rejected::<CountEstimate>(
        with(v.clone(), "/model", json!("m".repeat(33))),
        "a 33-byte model name",
    );
    assert_rejected::<CountEstimate>(with(v.clone(), "/probs", json!([1.0])), "one probability");
    assert_rejected::<CountEstimate>(
        with(v.clone(), "/method", json!("magic")),
        "an unknown method",
    );
    assert_rejected::<CountEstimate>(with(v, "/valid", json!(1)), "a number for a flag");
}

#[test]
fn scene_state_json_and_schema_agree() {
    let v = round_trip(scene_state());
    assert_eq!(v["objects"].as_array().unwrap().len(), 3);
    assert_eq!(v["objects"][1]["held"], true);
    let object = v["objects"][0].clone();
    let too_many = json!(vec![object; MAX_SCENE_OBJECTS + 1]);
    assert_rejected::<SceneState>(with(v.clone(), "/objects", too_many), "257 objects");
    assert_rejected::<SceneState>(
        with(v, "/objects/0/orientation", json!([0, 0, 1])),
        "a 3-element quaternion",
    );
}

#[test]
fn every_topic_has_exactly_one_message_type() {
    for topic in Topic::ALL {
        let n = messages().iter().filter(|m| m.topic == topic).count();
        assert_eq!(n, 1, "{topic}");
    }
    let mut names: Vec<_> = messages().iter().map(|m| m.schema_name).collect();
    names.sort();
    names.dedup();
    assert_eq!(names.len(), MESSAGE_TYPES);
}

#[test]
fn any_message_knows_its_topic_and_stamp_and_round_trips_as_json() {
    let all: Vec<AnyMessage> = vec![
        hand_state().into(),
        arm_state().into(),
        trial_event().into(),
        count_estimate().into(),
        scene_state().into(),
        pick_round().into(),
    ];
    assert_eq!(all.len(), MESSAGE_TYPES);
    let topics: Vec<Topic> = all.iter().map(AnyMessage::topic).collect();
    assert_eq!(topics, Topic::ALL);
    assert_eq!(all[0].stamp_ns(), hand_state().stamp_ns);
    assert_eq!(all[4].stamp_ns(), scene_state().stamp_ns);
    for m in &all {
        let back = AnyMessage::from_json(m.topic(), &m.to_json()).expect("decodes");
        assert_eq!(&back, m);
        assert_eq!(m.order_key(), (m.stamp_ns(), m.topic().tie_rank()));
    }
    // JSON of one topic is not taken as another's.
    assert!(AnyMessage::from_json(Topic::ArmState, &all[0].to_json()).is_err());
}

#[test]
fn schema_name_version_and_type_name_agree() {
    for m in messages() {
        let schema = (m.json_schema)();
        assert_eq!(schema["$id"], m.schema_id(), "{}", m.schema_name);
        assert_eq!(schema["title"], m.schema_name);
        assert_eq!(
            (m.zero_copy_type_name)(),
            format!("{}/v{}", m.schema_name, m.schema_version),
            "iceoryx2 type name of {}",
            m.schema_name
        );
        assert!(m.schema_name.starts_with("handful."));
        // Every property is required: the JSON form has no optional keys.
        let mut props: Vec<&str> = schema["properties"]
            .as_object()
            .unwrap()
            .keys()
            .map(|s| s.as_str())
            .collect();
        let mut required: Vec<&str> = schema["required"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r.as_str().unwrap())
            .collect();
        props.sort();
        required.sort();
        assert_eq!(props, required, "{}", m.schema_name);
        assert_eq!(schema["additionalProperties"], false);
    }
}

#[test]
fn schema_keys_are_the_serialised_keys() {
    fn keys<M: Message + Default>() {
        let value = serde_json::to_value(M::default()).unwrap();
        let mut got: Vec<_> = value.as_object().unwrap().keys().cloned().collect();
        got.sort();
        let schema = M::message_schema();
        let mut want: Vec<_> = schema["properties"]
            .as_object()
            .unwrap()
            .keys()
            .cloned()
            .collect();
        want.sort();
        assert_eq!(got, want, "{}", M::SCHEMA_NAME);
        assert!(
            validator::<M>().is_valid(&value),
            "default {}",
            M::SCHEMA_NAME
        );
    }
    keys::<HandState>();
    keys::<ArmState>();
    keys::<TrialEvent>();
    keys::<CountEstimate>();
    keys::<SceneState>();
    keys::<PickRound>();
}

/// The zero-copy layouts are a contract between processes built at
/// different times: any change here must bump the schema version.
#[test]
fn zero_copy_layouts_are_pinned() {
    assert_eq!(
        (size_of::<TactilePads>(), align_of::<TactilePads>()),
        (768, 8)
    );
    assert_eq!(offset_of!(TactilePads, f3), 576);

    assert_eq!((size_of::<HandState>(), align_of::<HandState>()), (864, 8));
    assert_eq!(offset_of!(HandState, stamp_ns), 0);
    assert_eq!(offset_of!(HandState, seq), 8);
    assert_eq!(offset_of!(HandState, joints), 16);
    assert_eq!(offset_of!(HandState, strain), 72);
    assert_eq!(offset_of!(HandState, tactile), 96);

    assert_eq!((size_of::<ArmState>(), align_of::<ArmState>()), (208, 8));
    assert_eq!(offset_of!(ArmState, q), 16);
    assert_eq!(offset_of!(ArmState, qd), 64);
    assert_eq!(offset_of!(ArmState, tcp_pose), 112);
    assert_eq!(offset_of!(ArmState, wrench), 160);

    assert_eq!(size_of::<TrialPhase>(), 4);
    assert_eq!((size_of::<PreGrasp>(), align_of::<PreGrasp>()), (80, 8));
    assert_eq!(
        (size_of::<TrialEvent>(), align_of::<TrialEvent>()),
        (128, 8)
    );
    assert_eq!(offset_of!(TrialEvent, phase), 16);
    assert_eq!(offset_of!(TrialEvent, pre_grasp), 24);
    assert_eq!(offset_of!(TrialEvent, object_kind), 104);
    assert_eq!(offset_of!(TrialEvent, pile_count), 108);
    assert_eq!(offset_of!(TrialEvent, label), 112);
    assert_eq!(offset_of!(TrialEvent, source), 120);

    assert_eq!(
        (size_of::<CountEstimate>(), align_of::<CountEstimate>()),
        (152, 8)
    );
    assert_eq!(offset_of!(CountEstimate, method), 24);
    assert_eq!(offset_of!(CountEstimate, model), 28);
    assert_eq!(offset_of!(CountEstimate, probs), 64);
    assert_eq!(offset_of!(CountEstimate, count), 104);
    assert_eq!(offset_of!(CountEstimate, expected), 112);
    assert_eq!(offset_of!(CountEstimate, volume_bound), 120);
    assert_eq!(offset_of!(CountEstimate, latency_ns), 136);
    assert_eq!(offset_of!(CountEstimate, valid), 144);
    assert_eq!(offset_of!(CountEstimate, decision), 145);

    assert_eq!(
        (size_of::<SceneObject>(), align_of::<SceneObject>()),
        (80, 8)
    );
    assert_eq!(
        (size_of::<SceneState>(), align_of::<SceneState>()),
        (20560, 8)
    );
    assert_eq!(offset_of!(SceneState, objects), 72);

    assert_eq!((size_of::<PickRound>(), align_of::<PickRound>()), (112, 8));
    assert_eq!(offset_of!(PickRound, protocol), 16);
    assert_eq!(offset_of!(PickRound, policy), 28);
    assert_eq!(offset_of!(PickRound, trial), 48);
    assert_eq!(offset_of!(PickRound, carried), 68);
    assert_eq!(offset_of!(PickRound, aborted), 92);
    assert_eq!(offset_of!(PickRound, trial_count), 96);
    assert_eq!(offset_of!(PickRound, trial_stopped), 104);

    // MessageInfo reports the same figures the transport will use.
    let hand = MessageInfo::for_topic(Topic::HandState);
    assert_eq!((hand.size, hand.align), (864, 8));
}

#[test]
fn enum_discriminants_are_pinned() {
    // The zero-copy form carries the discriminant: reordering variants
    // would silently change meaning between processes.
    let phases = [
        TrialPhase::Start,
        TrialPhase::Approach,
        TrialPhase::Closed,
        TrialPhase::Lift,
        TrialPhase::Settled,
        TrialPhase::End,
        TrialPhase::Label,
    ];
    for (i, p) in phases.iter().enumerate() {
        assert_eq!(*p as u32, i as u32);
    }
    assert_eq!(Method::Ensemble as u32, 5);
    assert_eq!(ObjectKind::Cube as u32, 1);
    assert_eq!(ObjectKind::FoamCube as u32, 2);
    assert_eq!(Method::Closing as u32, 6);
    for kind in ObjectKind::ALL {
        assert_eq!(kind.name().parse::<ObjectKind>(), Ok(kind));
        // The JSON name is the snake_case spelling of the CLI name.
        assert_eq!(
            serde_json::to_value(kind).unwrap(),
            serde_json::json!(kind.name().replace('-', "_"))
        );
    }
    assert!("sphere"
        .parse::<ObjectKind>()
        .unwrap_err()
        .contains("sphere"));
    assert_eq!(LabelSource::Operator as u32, 1);
    assert_eq!(PickProtocol::Pta as u32, 2);
    assert_eq!(PickStop::NoDecision as u32, 3);
    for p in PickProtocol::ALL {
        assert_eq!(p.name().parse::<PickProtocol>(), Ok(p));
        assert_eq!(
            serde_json::to_value(p).unwrap(),
            serde_json::json!(p.name())
        );
    }
    assert!("opp".parse::<PickProtocol>().unwrap_err().contains("apt"));
}

#[test]
fn schemas_are_written_one_file_per_message() {
    let dir = std::env::temp_dir().join(format!("handful-schemas-{}", std::process::id()));
    let files = write_json_schemas(&dir).unwrap();
    assert_eq!(files.len(), MESSAGE_TYPES);
    let hand: Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("handful.HandState.schema.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(hand["$id"], "urn:handful:HandState:v1");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn method_names_are_their_json_names_and_parse_back() {
    for m in Method::ALL {
        assert_eq!(serde_json::to_value(m).unwrap(), m.name());
        assert_eq!(m.name().parse::<Method>().unwrap(), m);
    }
    let e = "forces".parse::<Method>().unwrap_err();
    assert!(
        e.contains("forces") && e.contains("encoder_regression"),
        "{e}"
    );
}
