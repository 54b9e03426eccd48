//! The on-host transport with real iceoryx2 services: messages arrive
//! whole and in order, robots do not hear each other, and the two delivery
//! modes do what they say when a subscriber falls behind.

use handful_bus::ipc::{Delivery, IpcNode};
use handful_core::msg::{ArmState, HandState};
use handful_core::topic::RobotName;

fn robot(test: &str) -> RobotName {
    format!("t{}-{test}", std::process::id()).parse().unwrap()
}

fn hand(seq: u64) -> HandState {
    let mut h = HandState {
        seq,
        stamp_ns: 1_000 * seq,
        ..Default::default()
    };
    h.tactile.f2[7] = seq as f64 * 0.5;
    h.joints[3] = -(seq as f64);
    h
}

/// A reader of `total` hand states on its own node and thread (iceoryx2
/// ports stay on the thread that made them), subscribed when this
/// returns: it checks nothing is lost or reordered, polls every 50 us
/// when empty and, with `pause_every`, stops for 100 ms after every that
/// many. Gives how many it read.
fn slow_reader(r: RobotName, total: u64, pause_every: Option<u64>) -> std::thread::JoinHandle<u64> {
    let (ready_tx, ready) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        let node = IpcNode::new(&r, "slow-reader").unwrap();
        let sub = node.subscriber::<HandState>().unwrap();
        ready_tx.send(()).unwrap();
        let mut next = 0;
        while next < total {
            match sub.receive().unwrap() {
                Some(h) => {
                    assert_eq!(h.seq, next, "nothing lost, nothing reordered");
                    next += 1;
                    if pause_every.is_some_and(|k| next % k == 0) {
                        std::thread::sleep(std::time::Duration::from_millis(100));
                    }
                }
                None => std::thread::sleep(std::time::Duration::from_micros(50)),
            }
        }
        next
    });
    ready.recv().unwrap();
    reader
}

#[test]
fn messages_arrive_whole_and_in_order_on_their_robots_service() {
    let r = robot("order");
    let a = IpcNode::new(&r, "bridge").unwrap();
    let b = IpcNode::new(&r, "recorder").unwrap();
    let other = IpcNode::new(&robot("other"), "recorder").unwrap();
    let sub = b.subscriber::<HandState>().unwrap();
    let arm_sub = b.subscriber::<ArmState>().unwrap();
    let deaf = other.subscriber::<HandState>().unwrap();
    let publisher = a.publisher::<HandState>(Delivery::Reliable).unwrap();
    assert_eq!(publisher.service(), format!("handful/{r}/hand/state"));
    for seq in 0..500 {
        assert_eq!(publisher.send(&hand(seq)).unwrap(), 1);
    }
    for seq in 0..500 {
        assert_eq!(sub.receive().unwrap(), Some(hand(seq)));
    }
    assert_eq!(sub.receive().unwrap(), None);
    assert_eq!(
        arm_sub.receive().unwrap(),
        None,
        "another topic hears nothing"
    );
    assert_eq!(deaf.receive().unwrap(), None, "another robot hears nothing");
}

#[test]
fn latest_drops_for_a_full_subscriber_and_reliable_waits_for_it() {
    let r = robot("full");
    let a = IpcNode::new(&r, "bridge").unwrap();
    let b = IpcNode::new(&r, "slow").unwrap();
    let r = r.clone();
    let sub = b.subscriber::<HandState>().unwrap();
    let latest = a.publisher::<HandState>(Delivery::Latest).unwrap();
    // Three buffers' worth into a subscriber that reads nothing: no wait.
    for seq in 0..3 * 1024 {
        latest.send(&hand(seq)).unwrap();
    }
    let mut got = 0;
    while sub.receive().unwrap().is_some() {
        got += 1;
    }
    assert_eq!(got, 1024, "a full queue keeps what it holds");

    drop(sub);
    // Reliable: the publisher waits while a slow reader (its own node, on
    // its own thread: iceoryx2 ports stay on the thread that made them)
    // drains.
    let reliable = a.publisher::<HandState>(Delivery::Reliable).unwrap();
    let total = 3 * 1024u64;
    let reader = slow_reader(r, total, None);
    for seq in 0..total {
        reliable.send(&hand(seq)).unwrap();
    }
    assert_eq!(reader.join().unwrap(), total);
}

#[test]
fn a_signal_during_a_reliable_wait_does_not_break_the_send() {
    // A stop or reload signal (handled, as every handful process handles
    // them) arriving again and again while a reliable send waits for a
    // slow reader: every send still delivers, in order.
    let hup = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGHUP, hup.clone()).unwrap();
    let r = robot("signal");
    let a = IpcNode::new(&r, "bridge").unwrap();
    let reliable = a.publisher::<HandState>(Delivery::Reliable).unwrap();
    let total = 2 * 1024u64;
    // Long pauses: iceoryx2 yields for the first milliseconds of a wait,
    // then sleeps.
    let reader = slow_reader(r, total, Some(256));
    // SAFETY: pthread_self has no preconditions.
    let sender = unsafe { libc::pthread_self() };
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let signaller = {
        let done = done.clone();
        std::thread::spawn(move || {
            let mut sent = 0;
            while !done.load(std::sync::atomic::Ordering::Relaxed) {
                // SAFETY: the sending thread outlives this loop (it sets
                // `done` before this thread is joined).
                unsafe { libc::pthread_kill(sender, libc::SIGHUP) };
                sent += 1;
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            sent
        })
    };
    let results: Vec<_> = (0..total).map(|seq| reliable.send(&hand(seq))).collect();
    done.store(true, std::sync::atomic::Ordering::Relaxed);
    let signals = signaller.join().unwrap();
    for (seq, r) in results.iter().enumerate() {
        assert!(r.is_ok(), "send {seq}: {r:?}");
    }
    assert_eq!(reader.join().unwrap(), total);
    assert!(signals > 10 && hup.load(std::sync::atomic::Ordering::Relaxed));
}
