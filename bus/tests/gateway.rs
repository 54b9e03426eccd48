//! Two hosts on one machine (their own iceoryx2 domains, their own Zenoh
//! sessions over loopback TCP), a gateway on each: messages cross both
//! ways, in order, once, and nothing comes back.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use handful_bus::gateway::run_gateway;
use handful_bus::ipc::{Delivery, IpcNode};
use handful_bus::net::open_session;
use handful_bus::BusArgs;
use handful_core::msg::{HandState, TrialEvent};
use handful_core::topic::RobotName;

fn session(listen: Option<u16>, connect: Option<u16>) -> zenoh::Session {
    let mut a = BusArgs::default();
    if let Some(p) = listen {
        a.listen = vec![format!("tcp/127.0.0.1:{p}").parse().unwrap()];
    }
    if let Some(p) = connect {
        a.connect = vec![format!("tcp/127.0.0.1:{p}").parse().unwrap()];
    }
    a.no_multicast_scouting = true;
    open_session(&a).unwrap()
}

fn wait_for<T>(mut f: impl FnMut() -> Option<T>, what: &str) -> T {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "timed out: {what}"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn two_gateways_carry_both_ways_once_without_loops() {
    let pid = std::process::id();
    let robot: RobotName = format!("g{pid}").parse().unwrap();
    let (host_a, host_b) = (format!("a{pid}"), format!("b{pid}"));
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let stop = Arc::new(AtomicBool::new(false));
    let mut gateways = Vec::new();
    let (ready_tx, ready) = std::sync::mpsc::channel();
    for (host, listen, connect) in [
        (host_a.clone(), Some(port), None),
        (host_b.clone(), None, Some(port)),
    ] {
        let (robot, stop, tx) = (robot.clone(), stop.clone(), ready_tx.clone());
        gateways.push(std::thread::spawn(move || {
            let s = session(listen, connect);
            run_gateway(&s, &robot, &host, &stop, &mut |_| tx.send(()).unwrap())
                .unwrap()
                .report()
        }));
    }
    ready.recv().unwrap();
    ready.recv().unwrap();

    // Host A: the bridge; host B: the recorder.
    let bridge = IpcNode::in_domain(&robot, "bridge", &host_a).unwrap();
    let recorder = IpcNode::in_domain(&robot, "recorder", &host_b).unwrap();
    let hands_b = recorder.subscriber::<HandState>().unwrap();
    let hands_a = bridge.subscriber::<HandState>().unwrap();
    let events_a = bridge.subscriber::<TrialEvent>().unwrap();
    let publish = bridge.publisher::<HandState>(Delivery::Reliable).unwrap();
    // Routes take a moment to form: probe until one message crosses.
    let mut seq = 0u64;
    wait_for(
        || {
            seq += 1;
            publish
                .send(&HandState {
                    seq,
                    ..Default::default()
                })
                .unwrap();
            std::thread::sleep(Duration::from_millis(20));
            hands_b.receive().unwrap()
        },
        "a first message across",
    );
    while hands_b.receive().unwrap().is_some() {}
    while hands_a.receive().unwrap().is_some() {}

    // 2000 hand states from A arrive at B in order, once each.
    // (A's own subscriber is drained as we go: a reliable publisher waits
    // for every subscriber, that one included.)
    let first = 1_000_000;
    let (mut got, mut echo) = (Vec::new(), 0);
    for i in 0..2000 {
        publish
            .send(&HandState {
                seq: first + i,
                ..Default::default()
            })
            .unwrap();
        while hands_a.receive().unwrap().is_some() {
            echo += 1;
        }
        while let Some(h) = hands_b.receive().unwrap() {
            got.push(h.seq);
        }
    }
    while got.len() < 2000 {
        let h = wait_for(|| hands_b.receive().unwrap(), "hand states at B");
        got.push(h.seq);
    }
    assert_eq!(got, (first..first + 2000).collect::<Vec<_>>());
    // A marker behind them: what arrives before it (in order) would be a
    // second copy.
    let marker = first + 5000;
    publish
        .send(&HandState {
            seq: marker,
            ..Default::default()
        })
        .unwrap();
    let next = wait_for(|| hands_b.receive().unwrap(), "the marker at B");
    assert_eq!(next.seq, marker, "nothing twice");
    // A's own subscriber saw its 2000 and no echo from B.
    while hands_a.receive().unwrap().is_some() {
        echo += 1;
    }
    assert_eq!(
        echo, 2001,
        "A sees its own messages and the marker once, none come back"
    );

    // A label published at B reaches A.
    let labels = recorder
        .publisher::<TrialEvent>(Delivery::Reliable)
        .unwrap();
    labels
        .send(&TrialEvent {
            trial_id: 42,
            ..Default::default()
        })
        .unwrap();
    let e = wait_for(|| events_a.receive().unwrap(), "the label at A");
    assert_eq!(e.trial_id, 42);

    stop.store(true, Ordering::Relaxed);
    let reports: Vec<_> = gateways.into_iter().map(|g| g.join().unwrap()).collect();
    let hand_a = &reports[0][0];
    let hand_b = &reports[1][0];
    assert_eq!(hand_a.topic, "hand/state");
    assert_eq!(hand_b.from_net, hand_a.to_net, "{reports:?}");
    assert_eq!(hand_b.to_net, 0, "B sends nothing back: {reports:?}");
}
