//! `handful bench bus`: HandState publish -> receive latency on one host
//! over handful's iceoryx2 ports beside raw iceoryx2 with the same
//! payload, and across two hosts (two iceoryx2 domains and two Zenoh
//! sessions on this machine) through the gateways beside a raw Zenoh
//! put/subscribe of the same JSON, all in the same run.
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
    pub through_gateways: Latency,
    pub raw_zenoh: Latency,
    pub zenoh_ratio_p50: f64,
}

fn now_ns(t0: Instant) -> u64 {
    t0.elapsed().as_nanos() as u64
}

/// Polls `next` (the send time of a message that arrived, if one did)
/// until `n` arrived or `wait` is over; the latencies in us.
fn receive_latencies(
    n: usize,
    wait: Duration,
    t0: Instant,
    mut next: impl FnMut() -> anyhow::Result<Option<u64>>,
) -> anyhow::Result<Vec<f64>> {
    let mut us = Vec::with_capacity(n);
    let deadline = Instant::now() + wait;
    while us.len() < n && Instant::now() < deadline {
        if let Some(sent) = next()? {
            us.push((now_ns(t0) - sent) as f64 / 1e3);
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

    // Two hosts: domain A publishes, its gateway and B's carry, B receives.
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let args = |listen: bool| -> anyhow::Result<BusArgs> {
        let mut a = BusArgs {
            no_multicast_scouting: true,
            ..BusArgs::default()
        };
        if listen {
            a.listen = vec![endpoint.parse()?];
        } else {
            a.connect = vec![endpoint.parse()?];
        }
        Ok(a)
    };
    let (host_a, host_b) = (format!("benchA{pid}"), format!("benchB{pid}"));
    let through_gateways = {
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready) = std::sync::mpsc::channel();
        let mut gateways = Vec::new();
        for (host, listen) in [(host_a.clone(), true), (host_b.clone(), false)] {
            let (robot, stop, tx, a) =
                (robot.clone(), stop.clone(), ready_tx.clone(), args(listen)?);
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
            Ok(sub.receive()?.filter(|h| h.stamp_ns == 1).map(|h| h.seq))
        })?;
        sender.join().expect("sender")?;
        stop.store(true, Ordering::Relaxed);
        for g in gateways {
            g.join().expect("gateway")?;
        }
        latency(us)
    };

    // Raw Zenoh: the same JSON put by one session, received by the other.
    let raw_zenoh = {
        let port = std::net::TcpListener::bind("127.0.0.1:0")?
            .local_addr()?
            .port();
        let e = format!("tcp/127.0.0.1:{port}");
        let a = BusArgs {
            listen: vec![e.parse()?],
            no_multicast_scouting: true,
            ..BusArgs::default()
        };
        let b = BusArgs {
            connect: vec![e.parse()?],
            no_multicast_scouting: true,
            ..BusArgs::default()
        };
        let (sa, sb) = (open_session(&a)?, open_session(&b)?);
        let key = format!("bench/raw/{pid}");
        let sub = sb
            .declare_subscriber(&key)
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let k = key.clone();
        let sender = std::thread::spawn(move || -> anyhow::Result<()> {
            let publisher = sa
                .declare_publisher(k)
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
            Ok(sub.try_recv().ok().flatten().and_then(|s| {
                serde_json::from_slice::<HandState>(&s.payload().to_bytes())
                    .ok()
                    .map(|h| h.seq)
            }))
        })?;
        sender.join().expect("sender")?;
        latency(us)
    };
    Ok(BusBench {
        rate_hz,
        ipc_ratio_p50: handful_ipc.p50_us / raw_iceoryx2.p50_us,
        zenoh_ratio_p50: through_gateways.p50_us / raw_zenoh.p50_us,
        handful_ipc,
        raw_iceoryx2,
        through_gateways,
        raw_zenoh,
    })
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
        writeln!(f, "HandState publish -> receive at {} Hz:", self.rate_hz)?;
        row(f, "handful over iceoryx2", &self.handful_ipc)?;
        row(f, "raw iceoryx2", &self.raw_iceoryx2)?;
        writeln!(f, "  ratio at p50: {:.2}", self.ipc_ratio_p50)?;
        row(f, "handful through 2 gateways", &self.through_gateways)?;
        row(f, "raw Zenoh put/subscribe", &self.raw_zenoh)?;
        writeln!(f, "  ratio at p50: {:.2}", self.zenoh_ratio_p50)
    }
}
