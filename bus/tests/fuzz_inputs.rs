//! The inputs a peer or a user controls, fuzzed (proptest; more cases with
//! PROPTEST_CASES=N): Zenoh payloads and attachments on our keys, topic
//! keys, launch files, JSON config files, Zenoh config files. Each is
//! refused with a reason or accepted, never a panic.

use std::path::PathBuf;

use handful_bus::net::{check_payload, Reject, MAX_PAYLOAD};
use handful_core::msg::{ArmState, CountEstimate, HandState, Message, SceneState, TrialEvent};
use proptest::prelude::*;

fn config() -> ProptestConfig {
    ProptestConfig {
        // A failing case is shrunk, not stored: the corpus is the strategy.
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// A valid payload of each message, to mutate.
fn valid_payloads() -> Vec<Vec<u8>> {
    vec![
        serde_json::to_vec(&HandState::default()).unwrap(),
        serde_json::to_vec(&ArmState::default()).unwrap(),
        serde_json::to_vec(&TrialEvent::default()).unwrap(),
        serde_json::to_vec(&CountEstimate::default()).unwrap(),
        serde_json::to_vec(&SceneState::default()).unwrap(),
    ]
}

/// Decodes `bytes` as every message type; whatever decodes re-encodes to
/// JSON that decodes to the same message.
fn decode_all(bytes: &[u8], attachment: Option<&[u8]>) {
    fn one<M: Message + PartialEq + std::fmt::Debug>(bytes: &[u8], a: Option<&[u8]>) {
        if let Ok(r) = check_payload::<M>(bytes, a) {
            let again = serde_json::to_vec(&r.msg).unwrap();
            assert_eq!(check_payload::<M>(&again, None).unwrap().msg, r.msg);
        }
    }
    one::<HandState>(bytes, attachment);
    one::<ArmState>(bytes, attachment);
    one::<TrialEvent>(bytes, attachment);
    one::<CountEstimate>(bytes, attachment);
    one::<SceneState>(bytes, attachment);
}

#[derive(Clone, Debug)]
enum Edit {
    Flip(usize, u8),
    Insert(usize, u8),
    Delete(usize),
    Cut(usize),
    /// A number's text replaced by one JSON cannot hold as a float.
    Huge(usize),
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    prop::collection::vec(
        prop_oneof![
            (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Edit::Flip(i, b)),
            (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Edit::Insert(i, b)),
            any::<usize>().prop_map(Edit::Delete),
            any::<usize>().prop_map(Edit::Cut),
            any::<usize>().prop_map(Edit::Huge),
        ],
        1..6,
    )
}

fn apply(mut v: Vec<u8>, edits: &[Edit]) -> Vec<u8> {
    for e in edits {
        if v.is_empty() {
            break;
        }
        let n = v.len();
        match *e {
            Edit::Flip(i, b) => v[i % n] ^= b | 1,
            Edit::Insert(i, b) => v.insert(i % (n + 1), b),
            Edit::Delete(i) => {
                v.remove(i % n);
            }
            Edit::Cut(i) => v.truncate(i % n),
            Edit::Huge(i) => {
                if let Some(at) = (i % n..n).find(|&k| v[k].is_ascii_digit()) {
                    v.splice(at..at + 1, b"1e999".iter().copied());
                }
            }
        }
    }
    v
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn any_bytes_are_refused_or_decoded(bytes in prop::collection::vec(any::<u8>(), 0..512),
                                        att in prop::option::of(prop::collection::vec(any::<u8>(), 0..64))) {
        decode_all(&bytes, att.as_deref());
    }

    #[test]
    fn damaged_messages_are_refused_or_decoded(which in 0usize..5, e in edits()) {
        let v = apply(valid_payloads()[which].clone(), &e);
        decode_all(&v, None);
    }

    #[test]
    fn any_attachment_text_is_handled(schema in ".{0,40}", host in ".{0,20}") {
        let a = serde_json::json!({"schema": schema, "host": host}).to_string();
        let payload = &valid_payloads()[0];
        match check_payload::<HandState>(payload, Some(a.as_bytes())) {
            Ok(r) => {
                prop_assert_eq!(schema, "handful.HandState/v1");
                prop_assert_eq!(r.host.as_deref(), Some(host.as_str()));
            }
            Err(why) => prop_assert_eq!(why, Reject::WrongSchema),
        }
    }

    #[test]
    fn any_key_parses_or_is_ignored(key in prop_oneof![
        "[a-z/*_0-9-]{0,40}",
        "handful/[a-z0-9_*/-]{0,8}/(hand/state|arm/state|trial/event|estimate/count|sim/scene|hand|x/y)",
    ]) {
        if let Some((robot, topic)) = handful_core::topic::Topic::parse_key(&key) {
            prop_assert_eq!(topic.key(&robot), key);
        }
    }

    #[test]
    fn any_launch_file_loads_or_is_named(text in launch_like()) {
        let path = scratch("launch.toml");
        std::fs::write(&path, &text).unwrap();
        if let Err(e) = handful_bus::launch::LaunchFile::load(&path) {
            prop_assert!(e.to_string().contains("launch.toml"), "{}", e);
        }
    }

    #[test]
    fn any_json_config_loads_or_is_named(text in json_like()) {
        let path = scratch("hand.json");
        std::fs::write(&path, &text).unwrap();
        let r = handful_core::config::load_json::<handful_core::hand::HandGeometry>(&path, "hand model");
        if let Err(e) = r {
            prop_assert!(e.to_string().contains("hand.json"), "{}", e);
        }
    }
}

proptest! {
    // Each case opens the Zenoh config parser: fewer of them.
    #![proptest_config(ProptestConfig { cases: 48, ..config() })]

    #[test]
    fn any_zenoh_config_file_loads_or_is_named(text in json_like()) {
        let path = scratch("zenoh.json5");
        std::fs::write(&path, &text).unwrap();
        let args = handful_bus::BusArgs { config: Some(path), ..Default::default() };
        if let Err(e) = handful_bus::net::zenoh_config(&args) {
            prop_assert!(e.to_string().contains("zenoh.json5"), "{}", e);
        }
    }
}

#[test]
fn an_oversized_payload_is_refused_as_such() {
    let big = vec![b' '; MAX_PAYLOAD + 1];
    assert_eq!(
        check_payload::<HandState>(&big, None).unwrap_err(),
        Reject::Oversized
    );
    let huge = br#"{"stamp_ns": 1, "seq": 1e999}"#;
    assert!(check_payload::<HandState>(huge, None).is_err());
}

/// Text shaped like TOML launch files: real keys, wrong types, junk.
fn launch_like() -> impl Strategy<Value = String> {
    let line = prop_oneof![
        Just("[[process]]".to_string()),
        Just("gateway = false".to_string()),
        "name = \"[a-z]{0,6}\"".prop_map(|s| s),
        "args = \\[(\"[a-z -]{0,8}\", ){0,3}\\]".prop_map(|s| s),
        Just("wait = true".to_string()),
        Just("wait = \"yes\"".to_string()),
        "ready = \"[a-z ]{0,8}\"".prop_map(|s| s),
        "[a-z]{1,6} = [0-9]{1,3}".prop_map(|s| s),
        ".{0,20}",
    ];
    prop::collection::vec(line, 0..12).prop_map(|l| l.join("\n"))
}

/// Text shaped like JSON/JSON5 objects.
fn json_like() -> impl Strategy<Value = String> {
    let value = prop_oneof![
        Just("1".to_string()),
        Just("-0.5".to_string()),
        Just("1e999".to_string()),
        Just("\"x\"".to_string()),
        Just("[1, 2]".to_string()),
        Just("{}".to_string()),
        Just("null".to_string()),
        Just("{ mode: 'peer' }".to_string()),
        ".{0,6}",
    ];
    let key = prop_oneof![
        Just("aw".to_string()),
        Just("mode".to_string()),
        Just("connect".to_string()),
        Just("listen".to_string()),
        Just("scouting".to_string()),
        "[a-z_]{1,8}",
    ];
    prop::collection::vec((key, value), 0..6).prop_map(|kv| {
        let body: Vec<String> = kv.iter().map(|(k, v)| format!("\"{k}\": {v}")).collect();
        format!("{{{}}}", body.join(", "))
    })
}

/// A scratch file path for this test process.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("handful-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // One file per thread: the cases of different tests run at once.
    dir.join(format!("{:?}-{name}", std::thread::current().id()).replace(['(', ')'], ""))
}
