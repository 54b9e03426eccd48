//! Who is on the bus: every handful process declares a Zenoh liveliness
//! token `handful/<robot>/ps/<host>/<role>/<pid>`; `handful ps` asks for
//! them. A process that dies loses its token at once (its session's
//! transport closes), or after Zenoh's lease when its host vanishes.

use std::time::Duration;

use serde::Serialize;
use zenoh::liveliness::LivelinessToken;
use zenoh::{Session, Wait};

use crate::bus::net::NetError;
use crate::topic::RobotName;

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

    /// The presence a liveliness key names (None for another kind of key).
    pub fn parse(key: &str) -> Option<Presence> {
        let parts: Vec<&str> = key.split('/').collect();
        match parts.as_slice() {
            ["handful", robot, "ps", host, role, pid] => Some(Presence {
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

/// A process's place on the bus: its Zenoh session (from the bus flags)
/// and its liveliness token.
pub struct OnBus {
    pub session: Session,
    pub host: String,
    _token: LivelinessToken,
}

/// Opens the session `args` describe and declares `role` on it.
pub fn join(args: &crate::bus::BusArgs, role: &str) -> Result<OnBus, NetError> {
    let session = crate::bus::net::open_session(args)?;
    let host = crate::bus::net::host_id();
    let token = declare(&session, &args.robot, &host, role)?;
    Ok(OnBus {
        session,
        host,
        _token: token,
    })
}
