//! `handful bench bus`: HandState publish -> receive latency on one host
//! over handful's iceoryx2 ports beside raw iceoryx2 with the same
//! payload, and across two hosts through the gateways beside a raw Zenoh
//! put/subscribe of the same JSON, all in the same run. Across hosts the
//! far reader polls, then (both paths again) sleeps until woken.
//!
//! The two hosts are, by default, two iceoryx2 domains and two Zenoh
//! sessions in this process on loopback ([`CrossHost::Loopback`]); or two
//! network namespaces joined by a veth pair ([`CrossHost::Namespaces`]):
//! real `handful gateway` processes, one in each, and raw Zenoh between a
//! sending process in one and a receiving process in the other
//! ([`bus_peer`]). The sender and the reader of the handful path stay in
//! this process, on iceoryx2 (which does not care about network
//! namespaces), as a bridge and a recorder would be on their hosts.
//!
//! A message carries its send time (CLOCK_MONOTONIC, ns) in `seq`; the
//! receiver subtracts it from its own reading of the same clock, which
//! every process on this machine shares.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::Serialize;
use zenoh::Wait;

use crate::process::{gateway_pair, spawn_ready_in, NamespacePair, Proc};
use crate::round_trip::{raw_node, raw_publisher, raw_service};
use handful_bus::gateway::run_gateway;
use handful_bus::ipc::{Delivery, IpcNode};
use handful_bus::net::open_session;
use handful_bus::BusArgs;
use handful_core::msg::HandState;
use handful_core::topic::RobotName;

#[derive(Clone, Debug, Serialize)]
pub struct Latency {
    pub messages: usize,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

fn latency(mut us: Vec<f64>) -> Latency {
    us.sort_by(f64::total_cmp);
    let q = |p: f64| {
        us.get(((us.len().max(1) - 1) as f64 * p).round() as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    Latency {
        messages: us.len(),
        p50_us: q(0.5),
        p99_us: q(0.99),
        max_us: us.last().copied().unwrap_or(f64::NAN),
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct BusBench {
    pub rate_hz: f64,
    /// How the two hosts were made: "loopback" or "namespaces".
    pub cross_host: &'static str,
    pub handful_ipc: Latency,
    pub raw_iceoryx2: Latency,
    /// handful's over raw's, at the median and the 99th percentile.
    pub ipc_ratio_p50: f64,
    pub ipc_ratio_p99: f64,
    /// Read by a polling reader on the far side.
    pub through_gateways: Latency,
    pub raw_zenoh: Latency,
    pub zenoh_ratio_p50: f64,
    pub zenoh_ratio_p99: f64,
    /// Read by a sleeping reader on the far side.
    pub through_gateways_sleeping: Latency,
    pub raw_zenoh_sleeping: Latency,
    pub zenoh_ratio_p50_sleeping: f64,
    pub zenoh_ratio_p99_sleeping: f64,
}

/// This machine's CLOCK_MONOTONIC in ns, the same in every process.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid place for the result; CLOCK_MONOTONIC
    // always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Where the two "hosts" of the cross-host paths are.
#[derive(Clone, Copy, Debug)]
pub enum CrossHost<'a> {
    /// Two iceoryx2 domains and two Zenoh sessions in this process, TCP on
    /// loopback: needs nothing.
    Loopback,
    /// Two network namespaces over a veth pair, the gateways and the raw
    /// Zenoh ends as processes of this handful executable in them: needs
    /// root and iproute2.
    Namespaces(&'a std::path::Path),
}

/// Calls `next` (the send time of a message that arrived, if one did)
/// until `n` arrived or `wait` is over; the latencies in us. Between
/// empty looks the reader yields, as `handful estimator --busy-poll`
/// does: a thread woken on its core (Zenoh's) runs at once, not at the
/// next tick.
fn receive_latencies(
    n: usize,
    wait: Duration,
    mut next: impl FnMut() -> anyhow::Result<Option<u64>>,
) -> anyhow::Result<Vec<f64>> {
    let mut us = Vec::with_capacity(n);
    let deadline = Instant::now() + wait;
    while us.len() < n && Instant::now() < deadline {
        match next()? {
            Some(sent) => us.push(monotonic_ns().saturating_sub(sent) as f64 / 1e3),
            None => std::thread::yield_now(),
        }
    }
    Ok(us)
}

/// The benchmark, `n` messages per path at `rate_hz`, the two hosts made
/// as `cross`.
pub fn bench_bus(n: usize, rate_hz: f64, cross: CrossHost) -> anyhow::Result<BusBench> {
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let pid = std::process::id();

    // On one host, handful's ports.
    let robot: RobotName = format!("bench{pid}").parse()?;
    let handful_ipc = {
        let node = IpcNode::new(&robot, "bench-recv")?;
        let sub = node.subscriber::<HandState>()?;
        let r = robot.clone();
        let sender = std::thread::spawn(move || -> anyhow::Result<()> {
            let node = IpcNode::new(&r, "bench-send")?;
            let publisher = node.publisher::<HandState>(Delivery::Reliable)?;
            std::thread::sleep(Duration::from_millis(100));
            for _ in 0..n {
                let h = HandState {
                    seq: monotonic_ns(),
                    ..HandState::default()
                };
                publisher.send(&h)?;
                std::thread::sleep(period);
            }
            std::thread::sleep(handful_bus::ipc::LINGER);
            Ok(())
        });
        let us = receive_latencies(n, period * n as u32 + Duration::from_secs(5), || {
            Ok(sub.receive()?.map(|h| h.seq))
        })?;
        sender.join().expect("sender")?;
        latency(us)
    };

    // Raw iceoryx2, the same payload size, busy polling as above.
    let raw_iceoryx2 = {
        let name = format!("bench-raw/{pid}");
        let node = raw_node()?;
        let service = raw_service(&node, &name)?;
        let sub = service.subscriber_builder().buffer_size(1024).create()?;
        let sender = std::thread::spawn(move || -> anyhow::Result<()> {
            let node = raw_node()?;
            let publisher = raw_publisher(&raw_service(&node, &name)?)?;
            std::thread::sleep(Duration::from_millis(100));
            for _ in 0..n {
                let mut payload = [0u64; 108];
                payload[0] = monotonic_ns();
                publisher.loan_uninit()?.write_payload(payload).send()?;
                std::thread::sleep(period);
            }
            std::thread::sleep(handful_bus::ipc::LINGER);
            Ok(())
        });
        let us = receive_latencies(n, period * n as u32 + Duration::from_secs(5), || {
            Ok(sub.receive()?.map(|s| s[0]))
        })?;
        sender.join().expect("sender")?;
        latency(us)
    };

    // Two hosts, each path read by a polling reader, then by a sleeping one.
    let pair = match cross {
        CrossHost::Loopback => None,
        CrossHost::Namespaces(_) => Some(NamespacePair::create(
            &format!("bb{pid}"),
            [77, (pid % 250) as u8],
        )?),
    };
    let hosts = match (cross, pair.as_ref()) {
        (CrossHost::Namespaces(exe), Some(pair)) => Hosts::Namespaces(exe, pair),
        _ => Hosts::Loopback,
    };
    let through_gateways = bench_through_gateways(n, period, Reading::Polling, &hosts)?;
    let raw_zenoh = bench_raw_zenoh(n, period, Reading::Polling, &hosts)?;
    let through_gateways_sleeping = bench_through_gateways(n, period, Reading::Sleeping, &hosts)?;
    let raw_zenoh_sleeping = bench_raw_zenoh(n, period, Reading::Sleeping, &hosts)?;
    Ok(BusBench {
        rate_hz,
        cross_host: match hosts {
            Hosts::Loopback => "loopback",
            Hosts::Namespaces(..) => "namespaces",
        },
        ipc_ratio_p50: handful_ipc.p50_us / raw_iceoryx2.p50_us,
        ipc_ratio_p99: handful_ipc.p99_us / raw_iceoryx2.p99_us,
        zenoh_ratio_p50: through_gateways.p50_us / raw_zenoh.p50_us,
        zenoh_ratio_p99: through_gateways.p99_us / raw_zenoh.p99_us,
        zenoh_ratio_p50_sleeping: through_gateways_sleeping.p50_us / raw_zenoh_sleeping.p50_us,
        zenoh_ratio_p99_sleeping: through_gateways_sleeping.p99_us / raw_zenoh_sleeping.p99_us,
        handful_ipc,
        raw_iceoryx2,
        through_gateways,
        raw_zenoh,
        through_gateways_sleeping,
        raw_zenoh_sleeping,
    })
}

/// The two hosts of one run, made.
enum Hosts<'a> {
    Loopback,
    Namespaces(&'a std::path::Path, &'a NamespacePair),
}

/// How the far side's reader waits for the next message.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Reading {
    /// Looks again at once (a core of its own).
    Polling,
    /// Sleeps until woken (iceoryx2's wake service; Zenoh's channel), as
    /// the recorder and the estimator do by default. Both "hosts" share
    /// this machine's two cores: a polling reader takes one of them from
    /// the Zenoh threads of the path it measures, which two real hosts
    /// would not.
    Sleeping,
}

/// The longest a sleeping reader sleeps before it looks again.
const READ_NAP: Duration = Duration::from_millis(50);

/// Two sessions' flags on a free loopback port: one listens, one connects.
fn zenoh_endpoints() -> anyhow::Result<(BusArgs, BusArgs)> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let listen = BusArgs {
        listen: vec![endpoint.parse()?],
        no_multicast_scouting: true,
        ..BusArgs::default()
    };
    let connect = BusArgs {
        connect: vec![endpoint.parse()?],
        no_multicast_scouting: true,
        ..BusArgs::default()
    };
    Ok((listen, connect))
}

/// The two gateways of the handful path, running.
enum Gateways {
    /// Threads of this process, stopped by the flag.
    Threads(
        Arc<AtomicBool>,
        Vec<std::thread::JoinHandle<anyhow::Result<()>>>,
    ),
    /// `handful gateway` processes, killed on drop.
    Processes(#[allow(dead_code)] Proc, #[allow(dead_code)] Proc),
}

impl Gateways {
    fn start(robot: &RobotName, host_a: &str, host_b: &str, hosts: &Hosts) -> anyhow::Result<Self> {
        if let Hosts::Namespaces(exe, pair) = hosts {
            let link = Some((*pair, pair.fresh_port()));
            let (a, b, _) = gateway_pair(exe, robot.as_str(), host_a, host_b, link)?;
            return Ok(Gateways::Processes(a, b));
        }
        let (listen, connect) = zenoh_endpoints()?;
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready) = std::sync::mpsc::channel();
        let mut threads = Vec::new();
        for (host, a) in [(host_a.to_string(), listen), (host_b.to_string(), connect)] {
            let (robot, stop, tx) = (robot.clone(), stop.clone(), ready_tx.clone());
            threads.push(std::thread::spawn(move || -> anyhow::Result<()> {
                let s = open_session(&a)?;
                run_gateway(&s, &robot, &host, &stop, &mut |_| {
                    let _ = tx.send(());
                })?;
                Ok(())
            }));
        }
        ready.recv()?;
        ready.recv()?;
        Ok(Gateways::Threads(stop, threads))
    }

    fn stop(self) -> anyhow::Result<()> {
        if let Gateways::Threads(stop, threads) = self {
            stop.store(true, Ordering::Relaxed);
            for g in threads {
                g.join().expect("gateway")?;
            }
        }
        Ok(())
    }
}

/// Domain A publishes, its gateway and B's carry, B receives.
fn bench_through_gateways(
    n: usize,
    period: Duration,
    reading: Reading,
    hosts: &Hosts,
) -> anyhow::Result<Latency> {
    let pid = std::process::id();
    let robot: RobotName = format!("bench{pid}").parse()?;
    let (host_a, host_b) = (format!("benchA{pid}"), format!("benchB{pid}"));
    let gateways = Gateways::start(&robot, &host_a, &host_b, hosts)?;
    let node = IpcNode::in_domain(&robot, "bench-recv", &host_b)?;
    let sub = node.subscriber::<HandState>()?;
    let wake = node.wake()?;
    let (r, ha) = (robot.clone(), host_a.clone());
    let warmed = Arc::new(AtomicBool::new(false));
    let through = warmed.clone();
    let sender = std::thread::spawn(move || -> anyhow::Result<()> {
        let node = IpcNode::in_domain(&r, "bench-send", &ha)?;
        let publisher = node.publisher::<HandState>(Delivery::Reliable)?;
        // Routes form in the first moments: warm up until one arrived, then
        // some more.
        let deadline = Instant::now() + Duration::from_secs(10);
        while !through.load(Ordering::Relaxed) {
            anyhow::ensure!(
                Instant::now() < deadline,
                "nothing came through the gateways in 10 s"
            );
            publisher.send(&HandState::default())?;
            std::thread::sleep(Duration::from_millis(2));
        }
        warm_up(|| {
            publisher.send(&HandState::default())?;
            Ok(())
        })?;
        for _ in 0..n {
            let h = HandState {
                seq: monotonic_ns(),
                stamp_ns: 1,
                ..HandState::default()
            };
            publisher.send(&h)?;
            std::thread::sleep(period);
        }
        std::thread::sleep(handful_bus::ipc::LINGER);
        Ok(())
    });
    // Warm-up messages carry stamp 0: skipped.
    let mut wakes_owed = false;
    let us = receive_latencies(n, period * n as u32 + Duration::from_secs(20), || {
        while let Some(h) = sub.receive()? {
            wakes_owed = true;
            if h.stamp_ns == 1 {
                return Ok(Some(h.seq));
            }
            warmed.store(true, Ordering::Relaxed);
        }
        match reading {
            Reading::Sleeping => {
                wake.wait(READ_NAP)?;
            }
            // Not waited on, but taken once nothing waits (as the polling
            // estimator does): a full listener would make the publisher's
            // wake-ups fail.
            Reading::Polling if wakes_owed => {
                wake.take_pending()?;
                wakes_owed = false;
            }
            Reading::Polling => {}
        }
        Ok(None)
    })?;
    let sent = sender.join().expect("sender");
    gateways.stop()?;
    sent?;
    Ok(latency(us))
}

/// 200 warm-up messages 2 ms apart, then a pause: first-call costs and
/// routes settle before the timed messages.
fn warm_up(mut send: impl FnMut() -> anyhow::Result<()>) -> anyhow::Result<()> {
    for _ in 0..200 {
        send()?;
        std::thread::sleep(Duration::from_millis(2));
    }
    std::thread::sleep(Duration::from_millis(300));
    Ok(())
}

/// Raw Zenoh: the same JSON put by one session, received by the other; in
/// this process, or between two [`bus_peer`] processes, one in each
/// namespace.
fn bench_raw_zenoh(
    n: usize,
    period: Duration,
    reading: Reading,
    hosts: &Hosts,
) -> anyhow::Result<Latency> {
    let key = format!("bench/raw/{}", std::process::id());
    let (exe, pair) = match hosts {
        Hosts::Namespaces(exe, pair) => (exe, pair),
        Hosts::Loopback => {
            let (listen, connect) = zenoh_endpoints()?;
            let (sa, sb) = (open_session(&listen)?, open_session(&connect)?);
            let sub = sb
                .declare_subscriber(&key)
                .wait()
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let sender = std::thread::spawn(move || raw_put(&sa, &key, n, period));
            let us = raw_take(&sub, n, period, reading)?;
            sender.join().expect("sender")?;
            return Ok(latency(us));
        }
    };
    let endpoint = format!("tcp/{}:{}", pair.ip_a, pair.fresh_port());
    let peer = |role: &str| -> Vec<String> {
        let (n, rate) = (n.to_string(), (1.0 / period.as_secs_f64()).to_string());
        let reading = match reading {
            Reading::Polling => "polling",
            Reading::Sleeping => "sleeping",
        };
        [
            "bench",
            "bus-peer",
            role,
            "--endpoint",
            &endpoint,
            "--key",
            &key,
            "--messages",
            &n,
            "--rate",
            &rate,
            "--reading",
            reading,
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let sender = spawn_ready_in(Some(&pair.a), exe, "benchRawA", &peer("send"), "listening")?;
    let receiver = spawn_ready_in(
        Some(&pair.b),
        exe,
        "benchRawB",
        &peer("receive"),
        "subscribed",
    )?;
    let got = receiver.wait_with_output()?;
    anyhow::ensure!(
        got.status.success(),
        "the raw Zenoh receiver in {} failed ({})",
        pair.b,
        got.status
    );
    let us: Vec<f64> = serde_json::from_slice(&got.stdout)
        .map_err(|e| anyhow::anyhow!("the raw Zenoh receiver's latencies: {e}"))?;
    let sent = sender.wait_with_output()?.status;
    anyhow::ensure!(
        sent.success(),
        "the raw Zenoh sender in {} failed ({sent})",
        pair.a
    );
    Ok(latency(us))
}

/// Waits for a subscriber on `key`, warms up, then puts `n` HandStates as
/// JSON (their send time in `seq`) every `period`.
fn raw_put(session: &zenoh::Session, key: &str, n: usize, period: Duration) -> anyhow::Result<()> {
    let publisher = session
        .declare_publisher(key.to_string())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let deadline = Instant::now() + Duration::from_secs(10);
    while !publisher
        .matching_status()
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?
        .matching()
    {
        anyhow::ensure!(Instant::now() < deadline, "no subscriber to {key} in 10 s");
        std::thread::sleep(Duration::from_millis(5));
    }
    let put = |payload: Vec<u8>| {
        publisher
            .put(payload)
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))
    };
    warm_up(|| put(b"warm".to_vec()))?;
    for _ in 0..n {
        let h = HandState {
            seq: monotonic_ns(),
            ..HandState::default()
        };
        put(serde_json::to_vec(&h)?)?;
        std::thread::sleep(period);
    }
    // The last puts leave before the session closes.
    std::thread::sleep(Duration::from_millis(200));
    Ok(())
}

/// The latencies of `n` of [`raw_put`]'s messages, read as `reading` says.
fn raw_take(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    n: usize,
    period: Duration,
    reading: Reading,
) -> anyhow::Result<Vec<f64>> {
    receive_latencies(n, period * n as u32 + Duration::from_secs(20), || {
        let sample = match reading {
            Reading::Polling => sub.try_recv(),
            Reading::Sleeping => sub.recv_timeout(READ_NAP),
        }
        .map_err(|e| anyhow::anyhow!("{e}"))?;
        // Warm-up payloads are not JSON: skipped.
        Ok(sample.and_then(|s| {
            serde_json::from_slice::<HandState>(&s.payload().to_bytes())
                .ok()
                .map(|h| h.seq)
        }))
    })
}

/// One end of the raw Zenoh reference across namespaces (`handful bench
/// bus-peer`, started by the benchmark): the sender listens on `endpoint`
/// and puts; the receiver connects, reads as `reading` says and returns
/// the latencies of `n` messages. `ready` is called once the session is
/// open (the sender) or subscribed (the receiver).
pub fn bus_peer(
    send: bool,
    endpoint: &str,
    key: &str,
    n: usize,
    rate_hz: f64,
    reading: Reading,
    ready: &mut dyn FnMut(),
) -> anyhow::Result<Option<Vec<f64>>> {
    anyhow::ensure!(
        rate_hz > 0.0 && rate_hz.is_finite() && n > 0,
        "give a positive rate and at least one message"
    );
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let endpoint: handful_bus::Endpoint = endpoint.parse()?;
    let args = BusArgs {
        listen: if send { vec![endpoint.clone()] } else { vec![] },
        connect: if send { vec![] } else { vec![endpoint] },
        no_multicast_scouting: true,
        ..BusArgs::default()
    };
    let session = open_session(&args)?;
    if send {
        ready();
        raw_put(&session, key, n, period)?;
        return Ok(None);
    }
    let sub = session
        .declare_subscriber(key.to_string())
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    ready();
    Ok(Some(raw_take(&sub, n, period, reading)?))
}

impl std::fmt::Display for BusBench {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        let row = |f: &mut std::fmt::Formatter, name: &str, l: &Latency| {
            writeln!(
                f,
                "  {name:<28} p50 {:>8.1} us  p99 {:>8.1} us  ({} messages)",
                l.p50_us, l.p99_us, l.messages
            )
        };
        writeln!(
            f,
            "HandState publish -> receive at {} Hz, one host:",
            self.rate_hz
        )?;
        row(f, "handful over iceoryx2", &self.handful_ipc)?;
        row(f, "raw iceoryx2", &self.raw_iceoryx2)?;
        writeln!(
            f,
            "  ratio at p50: {:.2}, at p99: {:.2}",
            self.ipc_ratio_p50, self.ipc_ratio_p99
        )?;
        let hosts = match self.cross_host {
            "namespaces" => "two network namespaces over veth",
            _ => "one process on loopback",
        };
        writeln!(f, "Two hosts ({hosts}), the far reader polling:")?;
        row(f, "handful through 2 gateways", &self.through_gateways)?;
        row(f, "raw Zenoh put/subscribe", &self.raw_zenoh)?;
        writeln!(
            f,
            "  ratio at p50: {:.2}, at p99: {:.2}",
            self.zenoh_ratio_p50, self.zenoh_ratio_p99
        )?;
        writeln!(
            f,
            "Two hosts ({hosts}), the far reader sleeping until woken:"
        )?;
        row(
            f,
            "handful through 2 gateways",
            &self.through_gateways_sleeping,
        )?;
        row(f, "raw Zenoh put/subscribe", &self.raw_zenoh_sleeping)?;
        writeln!(
            f,
            "  ratio at p50: {:.2}, at p99: {:.2}",
            self.zenoh_ratio_p50_sleeping, self.zenoh_ratio_p99_sleeping
        )
    }
}
