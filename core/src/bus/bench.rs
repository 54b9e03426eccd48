//! `handful bench bus`: HandState publish -> receive latency on one host
//! over handful's iceoryx2 ports beside raw iceoryx2 with the same
//! payload, and across two hosts (two iceoryx2 domains and two Zenoh
//! sessions on this machine) through the gateways beside a raw Zenoh
//! put/subscribe of the same JSON, all in the same run. Across hosts the
//! far reader polls, then (both paths again) sleeps until woken.
//!
//! A message carries its send time (ns since the run's start) in `seq`;
//! the receiver subtracts it from its own clock. Publisher and receiver
//! are threads of one process, so they share the clock.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::Serialize;
use zenoh::Wait;

use crate::bus::gateway::run_gateway;
use crate::bus::ipc::{Delivery, IpcNode};
use crate::bus::net::open_session;
use crate::bus::round_trip::{raw_node, raw_publisher, raw_service};
use crate::bus::BusArgs;
use crate::msg::HandState;
use crate::topic::RobotName;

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
    pub handful_ipc: Latency,
    pub raw_iceoryx2: Latency,
    /// handful's over raw's, at the median.
    pub ipc_ratio_p50: f64,
    /// Read by a polling reader on the far side.
    pub through_gateways: Latency,
    pub raw_zenoh: Latency,
    pub zenoh_ratio_p50: f64,
    /// Read by a sleeping reader on the far side.
    pub through_gateways_sleeping: Latency,
    pub raw_zenoh_sleeping: Latency,
    pub zenoh_ratio_p50_sleeping: f64,
}

fn now_ns(t0: Instant) -> u64 {
    t0.elapsed().as_nanos() as u64
}

/// Calls `next` (the send time of a message that arrived, if one did)
/// until `n` arrived or `wait` is over; the latencies in us. Between
/// empty looks the reader yields, as `handful estimator --busy-poll`
/// does: a thread woken on its core (Zenoh's) runs at once, not at the
/// next tick.
fn receive_latencies(
    n: usize,
    wait: Duration,
    t0: Instant,
    mut next: impl FnMut() -> anyhow::Result<Option<u64>>,
) -> anyhow::Result<Vec<f64>> {
    let mut us = Vec::with_capacity(n);
    let deadline = Instant::now() + wait;
    while us.len() < n && Instant::now() < deadline {
        match next()? {
            Some(sent) => us.push((now_ns(t0) - sent) as f64 / 1e3),
            None => std::thread::yield_now(),
        }
    }
    Ok(us)
}

/// The benchmark, `n` messages per path at `rate_hz`.
pub fn bench_bus(n: usize, rate_hz: f64) -> anyhow::Result<BusBench> {
    let t0 = Instant::now();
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
                    seq: now_ns(t0),
                    ..HandState::default()
                };
                publisher.send(&h)?;
                std::thread::sleep(period);
            }
            std::thread::sleep(crate::bus::ipc::LINGER);
            Ok(())
        });
        let us = receive_latencies(n, period * n as u32 + Duration::from_secs(5), t0, || {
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
                payload[0] = now_ns(t0);
                publisher.loan_uninit()?.write_payload(payload).send()?;
                std::thread::sleep(period);
            }
            std::thread::sleep(crate::bus::ipc::LINGER);
            Ok(())
        });
        let us = receive_latencies(n, period * n as u32 + Duration::from_secs(5), t0, || {
            Ok(sub.receive()?.map(|s| s[0]))
        })?;
        sender.join().expect("sender")?;
        latency(us)
    };

    // Two hosts, each path read by a polling reader, then by a sleeping one.
    let through_gateways = bench_through_gateways(n, period, t0, Reading::Polling)?;
    let raw_zenoh = bench_raw_zenoh(n, period, t0, Reading::Polling)?;
    let through_gateways_sleeping = bench_through_gateways(n, period, t0, Reading::Sleeping)?;
    let raw_zenoh_sleeping = bench_raw_zenoh(n, period, t0, Reading::Sleeping)?;
    Ok(BusBench {
        rate_hz,
        ipc_ratio_p50: handful_ipc.p50_us / raw_iceoryx2.p50_us,
        zenoh_ratio_p50: through_gateways.p50_us / raw_zenoh.p50_us,
        zenoh_ratio_p50_sleeping: through_gateways_sleeping.p50_us / raw_zenoh_sleeping.p50_us,
        handful_ipc,
        raw_iceoryx2,
        through_gateways,
        raw_zenoh,
        through_gateways_sleeping,
        raw_zenoh_sleeping,
    })
}

/// How the far side's reader waits for the next message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Reading {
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

/// Domain A publishes, its gateway and B's carry, B receives.
fn bench_through_gateways(
    n: usize,
    period: Duration,
    t0: Instant,
    reading: Reading,
) -> anyhow::Result<Latency> {
    let pid = std::process::id();
    let robot: RobotName = format!("bench{pid}").parse()?;
    let (listen, connect) = zenoh_endpoints()?;
    let (host_a, host_b) = (format!("benchA{pid}"), format!("benchB{pid}"));
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready) = std::sync::mpsc::channel();
    let mut gateways = Vec::new();
    for (host, a) in [(host_a.clone(), listen), (host_b.clone(), connect)] {
        let (robot, stop, tx) = (robot.clone(), stop.clone(), ready_tx.clone());
        gateways.push(std::thread::spawn(move || -> anyhow::Result<()> {
            let s = open_session(&a)?;
            run_gateway(&s, &robot, &host, &stop, &mut |_| {
                let _ = tx.send(());
            })?;
            Ok(())
        }));
    }
    ready.recv()?;
    ready.recv()?;
    let node = IpcNode::in_domain(&robot, "bench-recv", &host_b)?;
    let sub = node.subscriber::<HandState>()?;
    let wake = node.wake()?;
    let (r, ha) = (robot.clone(), host_a.clone());
    let sender = std::thread::spawn(move || -> anyhow::Result<()> {
        let node = IpcNode::in_domain(&r, "bench-send", &ha)?;
        let publisher = node.publisher::<HandState>(Delivery::Reliable)?;
        // Routes form in the first moments: warm up.
        for _ in 0..200 {
            publisher.send(&HandState::default())?;
            std::thread::sleep(Duration::from_millis(2));
        }
        std::thread::sleep(Duration::from_millis(300));
        for _ in 0..n {
            let h = HandState {
                seq: now_ns(t0),
                stamp_ns: 1,
                ..HandState::default()
            };
            publisher.send(&h)?;
            std::thread::sleep(period);
        }
        std::thread::sleep(crate::bus::ipc::LINGER);
        Ok(())
    });
    // Warm-up messages carry stamp 0: skipped.
    let us = receive_latencies(n, period * n as u32 + Duration::from_secs(10), t0, || {
        while let Some(h) = sub.receive()? {
            if reading == Reading::Polling {
                // Not waited on, but taken: a full listener would make
                // the publisher's wake-ups fail.
                wake.take_pending()?;
            }
            if h.stamp_ns == 1 {
                return Ok(Some(h.seq));
            }
        }
        if reading == Reading::Sleeping {
            wake.wait(READ_NAP)?;
        }
        Ok(None)
    })?;
    sender.join().expect("sender")?;
    stop.store(true, Ordering::Relaxed);
    for g in gateways {
        g.join().expect("gateway")?;
    }
    Ok(latency(us))
}

/// Raw Zenoh: the same JSON put by one session, received by the other.
fn bench_raw_zenoh(
    n: usize,
    period: Duration,
    t0: Instant,
    reading: Reading,
) -> anyhow::Result<Latency> {
    let (listen, connect) = zenoh_endpoints()?;
    let (sa, sb) = (open_session(&listen)?, open_session(&connect)?);
    let key = format!("bench/raw/{}", std::process::id());
    let sub = sb
        .declare_subscriber(&key)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let sender = std::thread::spawn(move || -> anyhow::Result<()> {
        let publisher = sa
            .declare_publisher(key)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        for _ in 0..200 {
            publisher
                .put(b"warm".to_vec())
                .wait()
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            std::thread::sleep(Duration::from_millis(2));
        }
        std::thread::sleep(Duration::from_millis(300));
        for _ in 0..n {
            let h = HandState {
                seq: now_ns(t0),
                ..HandState::default()
            };
            let json = serde_json::to_vec(&h)?;
            publisher
                .put(json)
                .wait()
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            std::thread::sleep(period);
        }
        Ok(())
    });
    let us = receive_latencies(n, period * n as u32 + Duration::from_secs(10), t0, || {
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
    })?;
    sender.join().expect("sender")?;
    Ok(latency(us))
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
        writeln!(f, "  ratio at p50: {:.2}", self.ipc_ratio_p50)?;
        writeln!(f, "Two hosts, the far reader polling:")?;
        row(f, "handful through 2 gateways", &self.through_gateways)?;
        row(f, "raw Zenoh put/subscribe", &self.raw_zenoh)?;
        writeln!(f, "  ratio at p50: {:.2}", self.zenoh_ratio_p50)?;
        writeln!(f, "Two hosts, the far reader sleeping until woken:")?;
        row(
            f,
            "handful through 2 gateways",
            &self.through_gateways_sleeping,
        )?;
        row(f, "raw Zenoh put/subscribe", &self.raw_zenoh_sleeping)?;
        writeln!(f, "  ratio at p50: {:.2}", self.zenoh_ratio_p50_sleeping)
    }
}
