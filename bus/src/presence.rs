//! Who is on the bus: every handful process declares a Zenoh liveliness
//! token `handful/<robot>/ps/<host>/<role>/<pid>`; `handful ps` asks for
//! them. A process that dies loses its token at once (its session's
//! transport closes), or after Zenoh's lease when its host vanishes.
//! Beside its token each process answers queries on
//! `handful/<robot>/stats/<host>/<role>/<pid>` with its per-topic counts
//! ([`crate::stats`]); [`status`] turns two answers into rates.

use std::collections::BTreeMap;
use std::time::Duration;

use serde::Serialize;
use zenoh::liveliness::LivelinessToken;
use zenoh::query::Queryable;
use zenoh::{Session, Wait};

use crate::net::NetError;
use crate::stats::{self, Rates, Snapshot};
use handful_core::topic::RobotName;

/// One live process.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize)]
pub struct Presence {
    pub robot: String,
    pub host: String,
    pub role: String,
    pub pid: u32,
}

impl Presence {
    pub fn key(&self) -> String {
        format!(
            "handful/{}/ps/{}/{}/{}",
            self.robot, self.host, self.role, self.pid
        )
    }

    /// Where this process answers with its counts.
    pub fn stats_key(&self) -> String {
        format!(
            "handful/{}/stats/{}/{}/{}",
            self.robot, self.host, self.role, self.pid
        )
    }

    /// The presence a liveliness key names (None for another kind of key).
    pub fn parse(key: &str) -> Option<Presence> {
        Self::parse_as(key, "ps")
    }

    fn parse_as(key: &str, kind: &str) -> Option<Presence> {
        let parts: Vec<&str> = key.split('/').collect();
        match parts.as_slice() {
            ["handful", robot, k, host, role, pid] if *k == kind => Some(Presence {
                robot: robot.to_string(),
                host: host.to_string(),
                role: role.to_string(),
                pid: pid.parse().ok()?,
            }),
            _ => None,
        }
    }
}

/// Declares this process on the bus; it stays declared while the token
/// lives.
pub fn declare(
    session: &Session,
    robot: &RobotName,
    host: &str,
    role: &str,
) -> Result<LivelinessToken, NetError> {
    let me = Presence {
        robot: robot.to_string(),
        host: host.to_string(),
        role: role.to_string(),
        pid: std::process::id(),
    };
    declare_token(session, &me)
}

fn declare_token(session: &Session, me: &Presence) -> Result<LivelinessToken, NetError> {
    session
        .liveliness()
        .declare_token(me.key())
        .wait()
        .map_err(|e| NetError::Declare {
            what: "liveliness token",
            key: me.key(),
            why: e.to_string(),
        })
}

/// Every live handful process the session can reach, sorted.
pub fn list(session: &Session, timeout: Duration) -> Result<Vec<Presence>, NetError> {
    let key = "handful/*/ps/**";
    let replies = session
        .liveliness()
        .get(key)
        .timeout(timeout)
        .wait()
        .map_err(|e| NetError::Declare {
            what: "liveliness query",
            key: key.into(),
            why: e.to_string(),
        })?;
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            if let Some(p) = Presence::parse(sample.key_expr().as_str()) {
                out.push(p);
            }
        }
    }
    out.sort();
    out.dedup();
    Ok(out)
}

/// Answers queries on `me`'s stats key with this process's counts.
pub fn serve_stats(session: &Session, me: &Presence) -> Result<Queryable<()>, NetError> {
    let key = me.stats_key();
    let reply_key = key.clone();
    session
        .declare_queryable(key.clone())
        .callback(move |query| {
            let body = serde_json::to_vec(&stats::snapshot()).expect("counts serialise");
            if let Err(e) = query.reply(reply_key.clone(), body).wait() {
                tracing::debug!(key = %reply_key, "stats reply failed: {e}");
            }
        })
        .wait()
        .map_err(|e| NetError::Declare {
            what: "stats queryable",
            key,
            why: e.to_string(),
        })
}

/// Every process's counts that answer within `timeout`.
pub fn snapshots(
    session: &Session,
    timeout: Duration,
) -> Result<BTreeMap<Presence, Snapshot>, NetError> {
    let key = "handful/*/stats/**";
    let replies = session
        .get(key)
        .timeout(timeout)
        .wait()
        .map_err(|e| NetError::Declare {
            what: "stats query",
            key: key.into(),
            why: e.to_string(),
        })?;
    let mut out = BTreeMap::new();
    while let Ok(reply) = replies.recv() {
        let Ok(sample) = reply.result() else { continue };
        let Some(p) = Presence::parse_as(sample.key_expr().as_str(), "stats") else {
            continue;
        };
        match serde_json::from_slice::<Snapshot>(&sample.payload().to_bytes()) {
            Ok(s) => {
                out.insert(p, s);
            }
            Err(e) => tracing::warn!(key = %sample.key_expr(), "unreadable stats: {e}"),
        }
    }
    Ok(out)
}

/// A live process with what it moved per topic over the window.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Status {
    #[serde(flatten)]
    pub presence: Presence,
    /// Per topic; empty when the process did not answer with its counts.
    pub topics: BTreeMap<String, Rates>,
}

/// The live processes ([`list`]) with their rates measured over `window`
/// (two stats queries that far apart).
pub fn status(
    session: &Session,
    timeout: Duration,
    window: Duration,
) -> Result<Vec<Status>, NetError> {
    let first = list(session, timeout)?;
    let live = &first;
    // A peer session reaches the other peers through the one it connected
    // to only once gossip has told it about them and it has connected:
    // ask again until every live process answered (or give up and show
    // no rates for the silent ones).
    let deadline = std::time::Instant::now() + timeout.max(Duration::from_secs(1)) * 3;
    let before = loop {
        let got = snapshots(session, timeout)?;
        if live.iter().all(|p| got.contains_key(p)) || std::time::Instant::now() > deadline {
            break got;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    std::thread::sleep(window);
    let after = snapshots(session, timeout)?;
    // Asked again: by now gossip has connected this session to the peers
    // it first reached only through another.
    let mut live = list(session, timeout)?;
    if live.is_empty() {
        live = first;
    }
    Ok(live
        .into_iter()
        .map(|p| {
            let topics = match (before.get(&p), after.get(&p)) {
                (Some(b), Some(a)) => stats::rates(b, a),
                _ => BTreeMap::new(),
            };
            Status {
                presence: p,
                topics,
            }
        })
        .collect())
}

/// A process's place on the bus: its Zenoh session (from the bus flags),
/// its liveliness token and its stats queryable.
pub struct OnBus {
    pub session: Session,
    pub host: String,
    _token: LivelinessToken,
    _stats: Queryable<()>,
}

/// How often an endpoint that cannot be reached is tried again.
const REACH_EVERY: Duration = Duration::from_secs(2);

/// Zenoh keeps trying the endpoints a session was told to connect to
/// without a word while they cannot be reached. This says so: at once for
/// each that cannot (naming why), and again when it can. A thread of its
/// own, which ends once every endpoint has been reached.
pub fn watch_endpoints(endpoints: Vec<crate::Endpoint>) {
    let mut waiting: Vec<(crate::Endpoint, Option<String>)> = endpoints
        .into_iter()
        .filter(|e| e.tcp_address().is_some())
        .map(|e| (e, None))
        .collect();
    if waiting.is_empty() {
        return;
    }
    let spawned = std::thread::Builder::new()
        .name("endpoints".into())
        .spawn(move || {
            while !waiting.is_empty() {
                waiting.retain_mut(|(endpoint, said)| {
                    match endpoint.reach(Duration::from_secs(1)) {
                        Some(Err(why)) => {
                            if said.as_deref() != Some(why.as_str()) {
                                tracing::warn!(
                                    "cannot reach {endpoint}: {why}; Zenoh keeps trying to connect"
                                );
                                *said = Some(why);
                            }
                            true
                        }
                        _ => {
                            if said.is_some() {
                                tracing::info!("{endpoint} can be reached now");
                            }
                            false
                        }
                    }
                });
                if !waiting.is_empty() {
                    std::thread::sleep(REACH_EVERY);
                }
            }
        });
    if let Err(e) = spawned {
        tracing::debug!("not watching the connect endpoints: {e}");
    }
}

/// Opens the session `args` describe and declares `role` on it.
pub fn join(args: &crate::BusArgs, role: &str) -> Result<OnBus, NetError> {
    let session = crate::net::open_session(args)?;
    watch_endpoints(crate::net::connect_endpoints(args)?);
    let host = crate::net::host_id();
    let me = Presence {
        robot: args.robot.to_string(),
        host: host.clone(),
        role: role.to_string(),
        pid: std::process::id(),
    };
    let token = declare_token(&session, &me)?;
    let stats = serve_stats(&session, &me)?;
    Ok(OnBus {
        session,
        host,
        _token: token,
        _stats: stats,
    })
}

/// `handful ps`'s table: one line per process, its busy topics after it
/// (`topic out N/s in N/s`, `rejected N` when any was).
pub fn table(live: &[Status]) -> String {
    let mut text = String::from("ROBOT HOST ROLE PID TOPICS\n");
    for s in live {
        let p = &s.presence;
        let topics: Vec<String> = s
            .topics
            .iter()
            .map(|(t, r)| {
                let mut cell = format!("{t} out {:.0}/s in {:.0}/s", r.sent_hz, r.received_hz);
                if r.totals.rejected > 0 {
                    cell += &format!(" rejected {}", r.totals.rejected);
                }
                if r.totals.dropped > 0 {
                    cell += &format!(" dropped {}", r.totals.dropped);
                }
                if r.totals.lost > 0 {
                    cell += &format!(" lost {}", r.totals.lost);
                }
                cell
            })
            .collect();
        let topics = if topics.is_empty() {
            "-".to_string()
        } else {
            topics.join(", ")
        };
        text += &format!("{} {} {} {} {topics}\n", p.robot, p.host, p.role, p.pid);
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_parse_back_and_the_table_shows_rates() {
        let p = Presence {
            robot: "r1".into(),
            host: "lab-pc".into(),
            role: "bridge".into(),
            pid: 42,
        };
        assert_eq!(Presence::parse(&p.key()), Some(p.clone()));
        assert_eq!(Presence::parse_as(&p.stats_key(), "stats"), Some(p.clone()));
        assert_eq!(Presence::parse(&p.stats_key()), None);
        let mut topics = BTreeMap::new();
        topics.insert(
            "hand/state".to_string(),
            Rates {
                sent_hz: 250.0,
                received_hz: 0.0,
                rejected_hz: 0.0,
                totals: stats::Totals {
                    sent: 1000,
                    received: 0,
                    rejected: 3,
                    dropped: 0,
                    lost: 7,
                },
            },
        );
        let t = table(&[Status {
            presence: p,
            topics,
        }]);
        assert!(
            t.ends_with("r1 lab-pc bridge 42 hand/state out 250/s in 0/s rejected 3 lost 7\n"),
            "{t}"
        );
    }
}
