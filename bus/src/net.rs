//! Across hosts: the core messages over Zenoh, as JSON (encoding
//! `application/json`), key expressions `handful/<robot>/<topic>`, so any
//! Zenoh client (Python eclipse-zenoh, the zenoh tools) reads and writes
//! them. Each message carries an attachment, itself JSON:
//! `{"schema": "handful.HandState/v1", "host": "<origin host id>"}`: what
//! it is, and where it entered the bus (the gateways' loop prevention).
//!
//! A received payload is checked before it is believed: the attachment's
//! schema (when there is one: plain Zenoh clients may send none), the size,
//! the JSON, and finite numbers. What fails is counted by reason
//! ([`Rejects`]) and dropped: a bad peer never crashes a handful process.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use zenoh::handlers::FifoChannelHandler;
use zenoh::sample::{Locality, Sample};
use zenoh::{Session, Wait};

use crate::stats::TopicStats;
use crate::BusArgs;
use handful_core::msg::Message;
use handful_core::topic::RobotName;

/// Largest payload accepted (a SceneState of 256 objects is about 60 KB
/// of JSON).
pub const MAX_PAYLOAD: usize = 1 << 20;

#[derive(Debug, thiserror::Error)]
pub enum NetError {
    #[error("Zenoh config {path}: {why}")]
    Config { path: String, why: String },
    #[error("Zenoh setting {key} = {value}: {why}")]
    Setting {
        key: String,
        value: String,
        why: String,
    },
    #[error("opening the Zenoh session: {0}")]
    Open(String),
    #[error("Zenoh {what} on {key}: {why}")]
    Declare {
        what: &'static str,
        key: String,
        why: String,
    },
    #[error("publishing on {key}: {why}")]
    Put { key: String, why: String },
}

/// The Zenoh configuration of `args`: the file, then the flags on top.
pub fn zenoh_config(args: &BusArgs) -> Result<zenoh::Config, NetError> {
    let mut config = match &args.config {
        Some(path) => zenoh::Config::from_file(path).map_err(|e| NetError::Config {
            path: path.display().to_string(),
            why: without_source_places(&e.to_string()),
        })?,
        None => zenoh::Config::default(),
    };
    for (key, value) in args.zenoh_overrides() {
        let text = value.to_string();
        config
            .insert_json5(key, &text)
            .map_err(|e| NetError::Setting {
                key: key.to_string(),
                value: text.clone(),
                why: without_source_places(&e.to_string()),
            })?;
    }
    Ok(config)
}

/// The endpoints a session of `args` connects to: the flags' and the
/// config file's (`connect/endpoints`, a list or one per mode).
pub fn connect_endpoints(args: &BusArgs) -> Result<Vec<crate::Endpoint>, NetError> {
    fn strings(v: &serde_json::Value, out: &mut Vec<String>) {
        match v {
            serde_json::Value::String(s) => out.push(s.clone()),
            serde_json::Value::Array(a) => a.iter().for_each(|v| strings(v, out)),
            serde_json::Value::Object(m) => m.values().for_each(|v| strings(v, out)),
            _ => {}
        }
    }
    let config = zenoh_config(args)?;
    let json = config.get_json("connect/endpoints").unwrap_or_default();
    let mut found = Vec::new();
    if let Ok(v) = serde_json::from_str::<serde_json::Value>(&json) {
        strings(&v, &mut found);
    }
    let mut endpoints: Vec<crate::Endpoint> = found.iter().filter_map(|s| s.parse().ok()).collect();
    endpoints.dedup();
    Ok(endpoints)
}

/// Zenoh's config errors end with the place in Zenoh's own source that
/// raised them (" at /.../lib.rs:1484."): noise to a user; cut it.
fn without_source_places(msg: &str) -> String {
    let mut out = String::with_capacity(msg.len());
    let mut rest = msg;
    while let Some(i) = rest.find(" at /") {
        out.push_str(&rest[..i]);
        let after = &rest[i + 4..];
        // The place runs to ".rs:<digits>", then an optional '.'.
        match after.find(".rs:") {
            Some(j) => {
                let tail = &after[j + 4..];
                let digits = tail.chars().take_while(char::is_ascii_digit).count();
                rest = &tail[digits..];
                rest = rest.strip_prefix('.').unwrap_or(rest);
            }
            None => {
                out.push_str(" at ");
                rest = after;
            }
        }
    }
    out.push_str(rest);
    out.trim_end().to_string()
}

/// Opens the session `args` describe.
pub fn open_session(args: &BusArgs) -> Result<Session, NetError> {
    let config = zenoh_config(args)?;
    zenoh::open(config)
        .wait()
        .map_err(|e| NetError::Open(e.to_string()))
}

/// The attachment every handful message carries on Zenoh.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Attachment {
    /// `<schema name>/v<version>`, e.g. `handful.HandState/v1`.
    pub schema: String,
    /// The host the message entered the bus on.
    pub host: String,
}

impl Attachment {
    pub fn of<M: Message>(host: &str) -> Self {
        Attachment {
            schema: format!("{}/v{}", M::SCHEMA_NAME, M::SCHEMA_VERSION),
            host: host.to_string(),
        }
    }
}

/// This machine's identity on the bus: `HANDFUL_HOST` if set (tests give
/// each network namespace its own), else the hostname.
pub fn host_id() -> String {
    if let Ok(h) = std::env::var("HANDFUL_HOST") {
        if !h.is_empty() {
            return h;
        }
    }
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .ok()
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "localhost".into())
}

pub struct NetPublisher<M: Message> {
    publisher: zenoh::pubsub::Publisher<'static>,
    stats: Arc<TopicStats>,
    key: String,
    attachment: Vec<u8>,
    _m: std::marker::PhantomData<M>,
}

impl<M: Message> NetPublisher<M> {
    /// A publisher for `M` of `robot`, stamping `host` as the origin.
    pub fn new(session: &Session, robot: &RobotName, host: &str) -> Result<Self, NetError> {
        let key = M::TOPIC.key(robot);
        let publisher = session
            .declare_publisher(key.clone())
            .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
            // Wait rather than drop when the link is congested: the
            // recorder on the far side must get everything.
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .map_err(|e| NetError::Declare {
                what: "publisher",
                key: key.clone(),
                why: e.to_string(),
            })?;
        Ok(NetPublisher {
            publisher,
            stats: crate::stats::topic(M::TOPIC.path()),
            attachment: serde_json::to_vec(&Attachment::of::<M>(host)).expect("serialises"),
            key,
            _m: std::marker::PhantomData,
        })
    }

    pub fn send(&self, msg: &M) -> Result<(), NetError> {
        let payload = serde_json::to_vec(msg).expect("messages serialise");
        self.send_json(payload, &self.attachment)
    }

    /// Sends an already encoded message with the given attachment (the
    /// gateway forwards others' messages with their origin kept).
    pub fn send_json(&self, payload: Vec<u8>, attachment: &[u8]) -> Result<(), NetError> {
        self.publisher
            .put(payload)
            .attachment(attachment.to_vec())
            .wait()
            .map_err(|e| NetError::Put {
                key: self.key.clone(),
                why: e.to_string(),
            })?;
        self.stats.add_sent(1);
        Ok(())
    }

    pub fn key(&self) -> &str {
        &self.key
    }
}

/// Why received payloads were dropped, counted.
#[derive(Debug, Default)]
pub struct Rejects {
    pub wrong_schema: AtomicU64,
    pub oversized: AtomicU64,
    pub bad_json: AtomicU64,
    pub not_finite: AtomicU64,
}

impl Rejects {
    pub fn total(&self) -> u64 {
        [
            &self.wrong_schema,
            &self.oversized,
            &self.bad_json,
            &self.not_finite,
        ]
        .iter()
        .map(|c| c.load(Ordering::Relaxed))
        .sum()
    }
}

/// A received message with where it came from.
#[derive(Clone, Debug, PartialEq)]
pub struct Received<M> {
    pub msg: M,
    /// The origin host from the attachment (None: a plain Zenoh client).
    pub host: Option<String>,
}

/// Why a received payload was dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reject {
    /// The attachment names another schema or version.
    WrongSchema,
    /// Longer than [`MAX_PAYLOAD`].
    Oversized,
    /// JSON holding a number that is not finite.
    NotFinite,
    /// Not JSON, or not this message.
    BadJson,
}

/// Checks and decodes one payload and its attachment's bytes: the part of
/// a subscriber that sees whatever a peer sends (fuzzed in the tests).
pub fn check_payload<M: Message>(
    bytes: &[u8],
    attachment: Option<&[u8]>,
) -> Result<Received<M>, Reject> {
    let attachment: Option<Attachment> = attachment.and_then(|a| serde_json::from_slice(a).ok());
    if let Some(a) = &attachment {
        if a.schema != Attachment::of::<M>("").schema {
            return Err(Reject::WrongSchema);
        }
    }
    if bytes.len() > MAX_PAYLOAD {
        return Err(Reject::Oversized);
    }
    // Straight into the message (JSON text cannot hold NaN, and serde_json
    // refuses numbers that overflow a float); only a failure is looked at
    // again to say why.
    match serde_json::from_slice::<M>(bytes) {
        Ok(msg) => Ok(Received {
            msg,
            host: attachment.map(|a| a.host),
        }),
        Err(_) => match serde_json::from_slice::<serde_json::Value>(bytes) {
            Ok(v) if !all_finite(&v) => Err(Reject::NotFinite),
            _ => Err(Reject::BadJson),
        },
    }
}

/// Checks and decodes the samples of one topic, counting what it drops.
pub struct Decoder<M: Message> {
    key: String,
    stats: Arc<TopicStats>,
    pub rejects: Arc<Rejects>,
    _m: std::marker::PhantomData<M>,
}

/// Whether every number in a JSON value is finite.
fn all_finite(v: &serde_json::Value) -> bool {
    match v {
        serde_json::Value::Number(n) => n.as_f64().is_none_or(f64::is_finite),
        serde_json::Value::Array(a) => a.iter().all(all_finite),
        serde_json::Value::Object(o) => o.values().all(all_finite),
        _ => true,
    }
}

impl<M: Message> Decoder<M> {
    pub fn new(robot: &RobotName) -> Self {
        Self::with_rejects(robot, Arc::new(Rejects::default()))
    }

    /// A decoder counting its drops into `rejects`.
    pub fn with_rejects(robot: &RobotName, rejects: Arc<Rejects>) -> Self {
        Decoder {
            key: M::TOPIC.key(robot),
            stats: crate::stats::topic(M::TOPIC.path()),
            rejects,
            _m: std::marker::PhantomData,
        }
    }

    /// Checks and decodes one sample; None (counted) if it is not a valid
    /// `M`. Also returns the payload's bytes.
    pub fn decode(&self, sample: &Sample) -> Option<(Received<M>, Vec<u8>)> {
        let decoded = self.check(sample);
        if decoded.is_some() {
            self.stats.add_received(1);
        } else {
            self.stats.add_rejected(1);
        }
        decoded
    }

    fn check(&self, sample: &Sample) -> Option<(Received<M>, Vec<u8>)> {
        let attachment = sample.attachment().map(|a| a.to_bytes());
        let bytes = sample.payload().to_bytes();
        match check_payload::<M>(&bytes, attachment.as_deref()) {
            Ok(received) => Some((received, bytes.to_vec())),
            Err(why) => {
                let r = &self.rejects;
                match why {
                    Reject::WrongSchema => &r.wrong_schema,
                    Reject::Oversized => &r.oversized,
                    Reject::NotFinite => &r.not_finite,
                    Reject::BadJson => &r.bad_json,
                }
                .fetch_add(1, Ordering::Relaxed);
                tracing::debug!(key = %self.key, ?why, "dropped");
                None
            }
        }
    }

    pub fn key(&self) -> &str {
        &self.key
    }
}

pub struct NetSubscriber<M: Message> {
    subscriber: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    decoder: Decoder<M>,
    pub rejects: Arc<Rejects>,
}

/// Declares a subscriber to `M` of `robot` with `handler` (a Zenoh
/// handler or callback). `remote_only` skips this session's own
/// publications (the gateway).
pub fn declare_subscriber<M: Message, H>(
    session: &Session,
    robot: &RobotName,
    remote_only: bool,
    handler: H,
) -> Result<zenoh::pubsub::Subscriber<H::Handler>, NetError>
where
    H: zenoh::handlers::IntoHandler<Sample> + Send,
    H::Handler: Send,
{
    let key = M::TOPIC.key(robot);
    session
        .declare_subscriber(key.clone())
        .allowed_origin(if remote_only {
            Locality::Remote
        } else {
            Locality::Any
        })
        .with(handler)
        .wait()
        .map_err(|e| NetError::Declare {
            what: "subscriber",
            key,
            why: e.to_string(),
        })
}

impl<M: Message> NetSubscriber<M> {
    /// Subscribes to `M` of `robot`. `remote_only` skips this session's
    /// own publications (the gateway).
    pub fn new(session: &Session, robot: &RobotName, remote_only: bool) -> Result<Self, NetError> {
        let subscriber = declare_subscriber::<M, _>(
            session,
            robot,
            remote_only,
            zenoh::handlers::FifoChannel::default(),
        )?;
        let decoder = Decoder::new(robot);
        Ok(NetSubscriber {
            subscriber,
            rejects: decoder.rejects.clone(),
            decoder,
        })
    }

    /// Checks and decodes one sample; None (counted) if it is not a valid
    /// `M`.
    pub fn decode(&self, sample: &Sample) -> Option<(Received<M>, Vec<u8>)> {
        self.decoder.decode(sample)
    }

    /// The next valid message within `timeout` (None on timeout).
    pub fn recv_timeout(&self, timeout: Duration) -> Option<Received<M>> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            let sample = self.subscriber.recv_timeout(left).ok().flatten()?;
            if let Some((m, _)) = self.decode(&sample) {
                return Some(m);
            }
        }
    }

    /// The next sample waiting, valid or not (None when none waits).
    pub fn try_sample(&self) -> Option<Sample> {
        self.subscriber.try_recv().ok().flatten()
    }

    pub fn key(&self) -> &str {
        self.decoder.key()
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn zenoh_source_places_are_cut_from_errors() {
        let raw = "JSON error: Message { msg: \"Endpoints must be of the form x: nonsense at /root/.cargo/registry/src/zenoh-protocol-1.10.2/src/core/endpoint.rs:615.\", location: Some(1) } at /root/.cargo/registry/src/zenoh-config-1.10.2/src/lib.rs:1484.";
        let clean = super::without_source_places(raw);
        assert_eq!(
            clean,
            "JSON error: Message { msg: \"Endpoints must be of the form x: nonsense\", location: Some(1) }"
        );
        assert_eq!(super::without_source_places("at /x y"), "at /x y");
    }
}
