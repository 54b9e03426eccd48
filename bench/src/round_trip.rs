//! The reference for `handful bench live`: a round trip through raw
//! iceoryx2 between two processes, the far one asleep on an event
//! listener as the estimator's receiving thread is, answering each ping at
//! once. What it measures is this machine's floor for "publish, wake a
//! sleeping process, answer, receive": the live path's latency beside it
//! is what estimating adds. With a busy-poll window the echo polls
//! instead, the reference for `handful estimator --busy-poll`.
//!
//! Services `<name>/ping` and `<name>/pong` carry a HandState-sized
//! payload (864 bytes) with the same queue, overflow and back-pressure
//! settings as handful's own; `<name>/wake` is the event service the
//! pinging side notifies after each send.

use std::time::{Duration, Instant};

use iceoryx2::port::backpressure_strategy::BackpressureStrategy;
use iceoryx2::prelude::*;

/// A HandState's size in 8-byte words; word 0 carries the sequence
/// number, word 1 [`STOP`] to end the echo.
pub(crate) type Payload = [u64; 108];
const STOP: u64 = u64::MAX;

/// A node of raw iceoryx2 (no handful around it) for the references:
/// iceoryx2's defaults but for its directory, which is this user's (the
/// default one belongs to whoever made it first on this machine, and
/// another user's is closed to us).
pub(crate) fn raw_node() -> anyhow::Result<Node<ipc::Service>> {
    let mut config = iceoryx2::config::Config::global_config().clone();
    let (root, _) = handful_bus::ipc::domain("raw");
    config.global.set_root_path(
        &Path::new(root.as_bytes()).map_err(|e| anyhow::anyhow!("directory {root:?}: {e:?}"))?,
    );
    Ok(NodeBuilder::new()
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()?)
}

/// A raw service with handful's settings (no overflow, a deep queue), so
/// that a reference does the same work without handful.
pub(crate) fn raw_service(
    node: &Node<ipc::Service>,
    name: &str,
) -> anyhow::Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, Payload, ()>,
> {
    Ok(node
        .service_builder(&ServiceName::new(name)?)
        .publish_subscribe::<Payload>()
        .enable_safe_overflow(false)
        .subscriber_max_buffer_size(1024)
        .open_or_create()?)
}

/// A publisher that waits for a full subscriber, as handful's reliable
/// delivery does.
pub(crate) fn raw_publisher(
    service: &iceoryx2::service::port_factory::publish_subscribe::PortFactory<
        ipc::Service,
        Payload,
        (),
    >,
) -> anyhow::Result<iceoryx2::port::publisher::Publisher<ipc::Service, Payload, ()>> {
    Ok(service
        .publisher_builder()
        .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
        .create()?)
}

struct Ports {
    sub: iceoryx2::port::subscriber::Subscriber<ipc::Service, Payload, ()>,
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, Payload, ()>,
    _node: Node<ipc::Service>,
}

/// Opens `<name>/<from>` to receive and `<name>/<to>` to send.
fn ports(name: &str, from: &str, to: &str) -> anyhow::Result<Ports> {
    let node = raw_node()?;
    let incoming = raw_service(&node, &format!("{name}/{from}"))?;
    let outgoing = raw_service(&node, &format!("{name}/{to}"))?;
    Ok(Ports {
        sub: incoming.subscriber_builder().buffer_size(1024).create()?,
        publisher: raw_publisher(&outgoing)?,
        _node: node,
    })
}

fn wake_service(
    node: &Node<ipc::Service>,
    name: &str,
) -> anyhow::Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>> {
    Ok(node
        .service_builder(&ServiceName::new(&format!("{name}/wake"))?)
        .event()
        .open_or_create()?)
}

/// The far side: sleeps on `<name>/wake` (after polling for `busy_poll`
/// since the last ping, as `handful estimator --busy-poll` does), answers
/// every ping on `<name>/pong` with its payload, until a ping says stop or
/// nothing has come for `idle`. `on_ready` is called once its ports
/// exist. Returns the pings answered.
pub fn echo(
    name: &str,
    idle: Duration,
    busy_poll: Duration,
    on_ready: &mut dyn FnMut(),
) -> anyhow::Result<u64> {
    let ports = ports(name, "ping", "pong")?;
    let wake = wake_service(&ports._node, name)?;
    let listener = wake.listener_builder().create()?;
    on_ready();
    let (mut answered, mut last) = (0u64, Instant::now());
    loop {
        let mut stop = false;
        while let Some(ping) = ports.sub.receive()? {
            let payload: Payload = *ping.payload();
            stop |= payload[1] == STOP;
            ports
                .publisher
                .loan_uninit()?
                .write_payload(payload)
                .send()?;
            answered += 1;
            last = Instant::now();
        }
        if stop || last.elapsed() > idle {
            return Ok(answered);
        }
        if last.elapsed() < busy_poll {
            // The wake-ups still come; taken so they do not pile up.
            let _ = listener.try_wait(|_| {});
            std::thread::yield_now();
            continue;
        }
        // A wake-up sent before the wait began is kept for it.
        let _ = listener.timed_wait(|_| {}, Duration::from_millis(5));
    }
}

/// The near side: after a warm-up of 50 answered, `frames` pings on a
/// fixed `rate_hz` schedule (the live path's); returns each round trip in
/// us, sorted. The answers are polled, yielding between looks, as the live
/// path's estimates are; a last ping tells the echo to stop.
pub fn ping(name: &str, frames: usize, rate_hz: f64) -> anyhow::Result<Vec<f64>> {
    anyhow::ensure!(rate_hz > 0.0 && rate_hz.is_finite(), "give a positive rate");
    let ports = ports(name, "pong", "ping")?;
    let wake = wake_service(&ports._node, name)?;
    let notifier = wake.notifier_builder().create()?;
    let send = |seq: u64, stop: bool| -> anyhow::Result<()> {
        let mut payload: Payload = [0; 108];
        payload[0] = seq;
        payload[1] = if stop { STOP } else { 0 };
        ports
            .publisher
            .loan_uninit()?
            .write_payload(payload)
            .send()?;
        notifier.notify()?;
        Ok(())
    };
    // Warm-up: until 50 answers came back.
    let deadline = Instant::now() + Duration::from_secs(30);
    let (mut seq, mut warm) = (0u64, 0);
    while warm < 50 {
        anyhow::ensure!(Instant::now() < deadline, "no answers came back in 30 s");
        send(seq, false)?;
        seq += 1;
        std::thread::sleep(Duration::from_millis(4));
        while ports.sub.receive()?.is_some() {
            warm += 1;
        }
    }
    std::thread::sleep(Duration::from_millis(200));
    while ports.sub.receive()?.is_some() {}
    let first = seq;
    let mut sent_at: Vec<Option<Instant>> = vec![None; frames];
    let mut us = Vec::with_capacity(frames);
    // The round trip of a timed ping's answer (warm-up answers have none).
    let take = |sent_at: &mut [Option<Instant>], pong: &Payload, us: &mut Vec<f64>| {
        let k = pong[0].wrapping_sub(first) as usize;
        if let Some(at) = sent_at.get_mut(k).and_then(Option::take) {
            us.push(at.elapsed().as_secs_f64() * 1e6);
        }
    };
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let t0 = Instant::now();
    for i in 0..frames {
        let due = t0 + period * i as u32;
        while Instant::now() < due {
            while let Some(pong) = ports.sub.receive()? {
                take(&mut sent_at, pong.payload(), &mut us);
            }
            std::thread::yield_now();
        }
        sent_at[i] = Some(Instant::now());
        send(first + i as u64, false)?;
    }
    let drain = Instant::now() + Duration::from_secs(5);
    while us.len() < frames && Instant::now() < drain {
        match ports.sub.receive()? {
            Some(pong) => take(&mut sent_at, pong.payload(), &mut us),
            None => std::thread::yield_now(),
        }
    }
    send(seq + frames as u64, true)?;
    us.sort_by(f64::total_cmp);
    Ok(us)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every timed ping comes back (the warm-up's are not counted), the
    /// echo answers them all and stops when told, asleep or polling.
    #[test]
    fn every_ping_comes_back_and_the_echo_stops_when_told() {
        let mut name = String::new();
        for busy_poll in [Duration::ZERO, Duration::from_millis(3)] {
            name = format!(
                "round-trip-test/{}/{}",
                std::process::id(),
                busy_poll.as_micros()
            );
            let (ready_tx, ready) = std::sync::mpsc::channel();
            let n = name.clone();
            let far = std::thread::spawn(move || {
                echo(&n, Duration::from_secs(20), busy_poll, &mut || {
                    ready_tx.send(()).unwrap()
                })
            });
            ready.recv().unwrap();
            let us = ping(&name, 30, 500.0).unwrap();
            assert_eq!(us.len(), 30, "{busy_poll:?}");
            assert!(us.windows(2).all(|w| w[0] <= w[1]), "sorted");
            assert!(us[0] > 0.0);
            let answered = far.join().unwrap().unwrap();
            // 30 timed, at least 50 of the warm-up, and the stop.
            assert!(answered >= 81, "{busy_poll:?}: {answered}");
        }
        assert!(ping(&name, 1, 0.0)
            .unwrap_err()
            .to_string()
            .contains("positive rate"));
    }
}
