//! The cross-host transport with real Zenoh sessions (two peers joined
//! over TCP on loopback, no multicast): JSON payloads with the attachment,
//! and bad payloads counted and dropped.

use std::time::Duration;

use handful_bus::net::*;
use handful_bus::BusArgs;
use handful_core::msg::{ArmState, HandState};
use handful_core::topic::RobotName;
use zenoh::Wait;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn pair() -> (zenoh::Session, zenoh::Session) {
    let port = free_port();
    let a = BusArgs {
        listen: vec![format!("tcp/127.0.0.1:{port}").parse().unwrap()],
        no_multicast_scouting: true,
        ..BusArgs::default()
    };
    let b = BusArgs {
        connect: vec![format!("tcp/127.0.0.1:{port}").parse().unwrap()],
        no_multicast_scouting: true,
        ..BusArgs::default()
    };
    (open_session(&a).unwrap(), open_session(&b).unwrap())
}

fn robot() -> RobotName {
    format!("n{}", std::process::id()).parse().unwrap()
}

#[test]
fn messages_cross_as_json_with_their_attachment_and_bad_ones_are_counted() {
    let (a, b) = pair();
    let r = robot();
    let sub = NetSubscriber::<HandState>::new(&b, &r, false).unwrap();
    let publisher = NetPublisher::<HandState>::new(&a, &r, "robot-pc").unwrap();
    assert_eq!(publisher.key(), format!("handful/{r}/hand/state"));
    // Declarations take a moment to propagate between peers.
    let mut h = HandState {
        seq: 1,
        ..Default::default()
    };
    h.tactile.palm[3] = 0.125;
    let got = (0..50).find_map(|_| {
        publisher.send(&h).unwrap();
        sub.recv_timeout(Duration::from_millis(100))
    });
    let got = got.expect("a message crossed");
    assert_eq!(got.msg, h);
    assert_eq!(got.host.as_deref(), Some("robot-pc"));
    while sub.recv_timeout(Duration::from_millis(200)).is_some() {}

    // Garbage, a wrong schema, an oversized payload and an out-of-range
    // number from a plain Zenoh peer: each dropped and counted.
    let key = format!("handful/{r}/hand/state");
    a.put(&key, "not json").wait().unwrap();
    a.put(&key, serde_json::to_vec(&h).unwrap())
        .attachment(serde_json::to_vec(&Attachment::of::<ArmState>("x")).unwrap())
        .wait()
        .unwrap();
    a.put(&key, vec![b' '; MAX_PAYLOAD + 1]).wait().unwrap();
    let text = serde_json::to_string(&h)
        .unwrap()
        .replacen("0.125", "1e999", 1);
    a.put(&key, text).wait().unwrap();
    // And a good one without an attachment: accepted, origin unknown.
    a.put(&key, serde_json::to_vec(&h).unwrap()).wait().unwrap();
    // Bounded generously: on a loaded 2-core machine the rejected puts
    // ahead of it (one of them oversized) once took longer than 2 s.
    let ok = sub
        .recv_timeout(Duration::from_secs(15))
        .expect("the good one");
    assert_eq!(ok.host, None);
    let rj = &sub.rejects;
    use std::sync::atomic::Ordering::Relaxed;
    assert_eq!(rj.wrong_schema.load(Relaxed), 1);
    assert_eq!(rj.oversized.load(Relaxed), 1);
    assert_eq!(rj.bad_json.load(Relaxed) + rj.not_finite.load(Relaxed), 2);
    assert_eq!(rj.total(), 4);
}

#[test]
fn a_bad_config_file_or_setting_is_named() {
    let dir = std::env::temp_dir().join(format!("handful-net-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.json5");
    std::fs::write(&path, "{ mode: 'peer', listen: { endpoints: 7 } }").unwrap();
    let args = BusArgs {
        config: Some(path.clone()),
        ..BusArgs::default()
    };
    let e = zenoh_config(&args).unwrap_err().to_string();
    assert!(e.contains("bad.json5"), "{e}");
    let args = BusArgs {
        config: Some(dir.join("missing.json5")),
        ..BusArgs::default()
    };
    assert!(zenoh_config(&args)
        .unwrap_err()
        .to_string()
        .contains("missing.json5"));
}
