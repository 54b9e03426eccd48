//! handful-bus: how handful processes meet. iceoryx2 services on one host
//! ([`ipc`]), Zenoh across hosts ([`net`]), the gateway between them
//! ([`gateway`]), a robot's topics as a ROS 2 node on Zenoh ([`ros2`]), who is alive ([`presence`]), the trial history a late
//! reader asks for ([`trials`]), one way onto the bus for readers
//! ([`reader`]) in one message order ([`order`]), starting and supervising
//! a set of processes ([`launch`]), the signals a process stops on
//! ([`signals`]), logging ([`logging`]) and the bus tools (echo, hz, ps,
//! label: [`tools`]).
//!
//! The bus arguments every handful process takes ([`BusArgs`]) are
//! flattened into its command line with `#[command(flatten)]`: the same
//! flags everywhere, the way Zenoh's own examples share -m/-e/-l/-c.

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

use serde::Serialize;

use handful_core::topic::RobotName;

pub mod gateway;
pub mod ipc;
pub mod launch;
pub mod logging;
pub mod net;
pub mod order;
pub mod pace;
pub mod presence;
pub mod reader;
pub mod ros2;
pub mod signals;
pub mod stats;
pub mod tools;
pub mod trials;

/// Zenoh session mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ZenohMode {
    Peer,
    Client,
    Router,
}

impl ZenohMode {
    pub fn as_str(self) -> &'static str {
        match self {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
            ZenohMode::Router => "router",
        }
    }
}

/// Transports Zenoh 1.x understands in a locator.
const PROTOCOLS: [&str; 9] = [
    "tcp",
    "udp",
    "tls",
    "quic",
    "ws",
    "unixsock-stream",
    "unixpipe",
    "serial",
    "vsock",
];

/// A Zenoh endpoint `<protocol>/<address>[?<config>][#<metadata>]`,
/// checked before it reaches Zenoh so that a typo is named at start-up.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
#[serde(into = "String")]
pub struct Endpoint(String);

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EndpointError {
    #[error("endpoint {0:?} has no protocol: write it as <protocol>/<address>, e.g. tcp/192.168.1.10:7447")]
    NoProtocol(String),
    #[error("endpoint {endpoint:?} uses unknown protocol {protocol:?} (known: {known})", known = PROTOCOLS.join(", "))]
    UnknownProtocol { endpoint: String, protocol: String },
    #[error("endpoint {endpoint:?} needs <host>:<port> after {protocol}/")]
    NoPort { endpoint: String, protocol: String },
    #[error("endpoint {endpoint:?} has port {port:?}, which is not a number from 0 to 65535")]
    BadPort { endpoint: String, port: String },
    #[error("endpoint {0:?} has an empty address")]
    EmptyAddress(String),
}

impl FromStr for Endpoint {
    type Err = EndpointError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (protocol, rest) = s
            .split_once('/')
            .ok_or_else(|| EndpointError::NoProtocol(s.to_string()))?;
        if !PROTOCOLS.contains(&protocol) {
            return Err(EndpointError::UnknownProtocol {
                endpoint: s.to_string(),
                protocol: protocol.to_string(),
            });
        }
        let address = rest.split(['?', '#']).next().unwrap_or("");
        if address.is_empty() {
            return Err(EndpointError::EmptyAddress(s.to_string()));
        }
        if matches!(protocol, "tcp" | "udp" | "tls" | "quic" | "ws") {
            let (_, port) = address
                .rsplit_once(':')
                .ok_or_else(|| EndpointError::NoPort {
                    endpoint: s.to_string(),
                    protocol: protocol.to_string(),
                })?;
            if port.parse::<u16>().is_err() {
                return Err(EndpointError::BadPort {
                    endpoint: s.to_string(),
                    port: port.to_string(),
                });
            }
        }
        Ok(Endpoint(s.to_string()))
    }
}

impl Endpoint {
    /// The `host:port` a TCP connection opens for this endpoint: tcp and
    /// tls (TLS over TCP), None for the other transports.
    pub fn tcp_address(&self) -> Option<&str> {
        let (protocol, rest) = self.0.split_once('/')?;
        matches!(protocol, "tcp" | "tls").then(|| rest.split(['?', '#']).next().unwrap_or(""))
    }

    /// Whether a TCP connection to this endpoint opens now (within
    /// `timeout` per address): the address it reached, or why not (the
    /// name does not resolve, nothing listens, no answer). None for a
    /// transport not carried on TCP. The connection is closed at once; a
    /// Zenoh listener takes it for a failed handshake and logs nothing
    /// above debug.
    pub fn reach(
        &self,
        timeout: std::time::Duration,
    ) -> Option<Result<std::net::SocketAddr, String>> {
        use std::net::ToSocketAddrs;
        let address = self.tcp_address()?;
        let addrs: Vec<_> = match address.to_socket_addrs() {
            Ok(a) => a.collect(),
            Err(e) => return Some(Err(format!("{address} does not resolve ({e})"))),
        };
        let mut why = format!("{address} resolves to no address");
        for a in addrs {
            match std::net::TcpStream::connect_timeout(&a, timeout) {
                Ok(_) => return Some(Ok(a)),
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {
                    why = format!("nothing listens at {a} (connection refused)")
                }
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                    why = format!("no answer from {a} within {} s", timeout.as_secs_f64())
                }
                Err(e) => why = format!("{a}: {e}"),
            }
        }
        Some(Err(why))
    }
}

impl fmt::Display for Endpoint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl From<Endpoint> for String {
    fn from(e: Endpoint) -> String {
        e.0
    }
}

/// Where a process meets the others.
#[derive(Clone, Debug, Default, PartialEq, clap::Args, Serialize)]
pub struct BusArgs {
    /// Robot name: ROBOT in every topic handful/ROBOT/TOPIC.
    #[arg(
        long,
        default_value = RobotName::DEFAULT,
        env = "HANDFUL_ROBOT",
        value_name = "NAME"
    )]
    pub robot: RobotName,
    /// Zenoh session mode (default: the config file's, else peer).
    #[arg(short = 'm', long, value_enum)]
    pub mode: Option<ZenohMode>,
    /// Zenoh endpoint to connect to (repeatable), e.g. tcp/192.168.1.10:7447.
    #[arg(short = 'e', long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<Endpoint>,
    /// Zenoh endpoint to listen on (repeatable), e.g. tcp/0.0.0.0:7447.
    #[arg(short = 'l', long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<Endpoint>,
    /// Disable Zenoh multicast scouting (use on networks without multicast,
    /// and with --connect).
    #[arg(long)]
    pub no_multicast_scouting: bool,
    /// A Zenoh JSON5 configuration file, applied before the flags above.
    #[arg(short = 'c', long = "config", value_name = "FILE")]
    pub config: Option<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum BusArgsError {
    #[error("Zenoh config file {path}")]
    Config {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("Zenoh config file {0} is empty")]
    EmptyConfig(PathBuf),
    #[error("--mode client needs at least one --connect endpoint when multicast scouting is off")]
    ClientWithoutRouter,
    #[error(transparent)]
    Zenoh(#[from] net::NetError),
}

impl BusArgs {
    /// The Zenoh configuration file's text, if one was given.
    pub fn config_text(&self) -> Result<Option<String>, BusArgsError> {
        let Some(path) = &self.config else {
            return Ok(None);
        };
        let text = std::fs::read_to_string(path).map_err(|source| BusArgsError::Config {
            path: path.clone(),
            source,
        })?;
        if text.trim().is_empty() {
            return Err(BusArgsError::EmptyConfig(path.clone()));
        }
        Ok(Some(text))
    }

    /// Checks what can be checked before a session opens.
    pub fn validate(&self) -> Result<(), BusArgsError> {
        self.config_text()?;
        if self.mode == Some(ZenohMode::Client)
            && self.no_multicast_scouting
            && self.connect.is_empty()
        {
            return Err(BusArgsError::ClientWithoutRouter);
        }
        // The whole configuration as a session would take it, so that a
        // launcher refuses it before starting anything.
        net::zenoh_config(self)?;
        Ok(())
    }

    /// The flags as a command line again (for the processes a launcher
    /// starts); `--listen` only when `listen` (one listener per endpoint).
    pub fn to_args(&self, listen: bool) -> Vec<String> {
        let mut a = vec!["--robot".to_string(), self.robot.to_string()];
        if let Some(m) = self.mode {
            a.extend(["-m".to_string(), m.as_str().into()]);
        }
        for e in &self.connect {
            a.extend(["-e".to_string(), e.to_string()]);
        }
        if listen {
            for e in &self.listen {
                a.extend(["-l".to_string(), e.to_string()]);
            }
        }
        if self.no_multicast_scouting {
            a.push("--no-multicast-scouting".into());
        }
        if let Some(c) = &self.config {
            a.extend(["-c".to_string(), c.display().to_string()]);
        }
        a
    }

    /// The flags as Zenoh configuration keys and JSON values, applied on
    /// top of the config file (so flags win, as in Zenoh's tools).
    pub fn zenoh_overrides(&self) -> Vec<(&'static str, serde_json::Value)> {
        let mut out = Vec::new();
        if let Some(m) = self.mode {
            out.push(("mode", serde_json::json!(m.as_str())));
        }
        if !self.connect.is_empty() {
            out.push(("connect/endpoints", serde_json::json!(self.connect)));
        }
        if !self.listen.is_empty() {
            out.push(("listen/endpoints", serde_json::json!(self.listen)));
        }
        if self.no_multicast_scouting {
            out.push(("scouting/multicast/enabled", serde_json::json!(false)));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;
    use std::time::Duration;

    #[derive(Parser, Debug)]
    struct Cli {
        #[command(flatten)]
        bus: BusArgs,
    }

    fn parse(args: &[&str]) -> Result<BusArgs, String> {
        Cli::try_parse_from(std::iter::once("x").chain(args.iter().copied()))
            .map(|c| c.bus)
            .map_err(|e| e.to_string())
    }

    #[test]
    fn zenoh_style_short_flags_parse() {
        let b = parse(&[
            "--robot",
            "lab-ur5e",
            "-m",
            "client",
            "-e",
            "tcp/192.168.1.10:7447",
            "-e",
            "tcp/[::1]:7448",
            "-l",
            "udp/0.0.0.0:7447",
            "--no-multicast-scouting",
        ])
        .unwrap();
        assert_eq!(b.robot.as_str(), "lab-ur5e");
        assert_eq!(b.mode, Some(ZenohMode::Client));
        assert_eq!(b.connect.len(), 2);
        let o = b.zenoh_overrides();
        assert_eq!(o[0], ("mode", serde_json::json!("client")));
        assert_eq!(
            o[1],
            (
                "connect/endpoints",
                serde_json::json!(["tcp/192.168.1.10:7447", "tcp/[::1]:7448"])
            )
        );
        assert_eq!(
            o[2],
            ("listen/endpoints", serde_json::json!(["udp/0.0.0.0:7447"]))
        );
        assert_eq!(
            o[3],
            ("scouting/multicast/enabled", serde_json::json!(false))
        );
        assert!(b.validate().is_ok());
    }

    #[test]
    fn defaults_are_a_peer_on_robot_sim() {
        let b = parse(&[]).unwrap();
        assert_eq!(b, BusArgs::default());
        // Nothing overridden: Zenoh's default holds (unset, which a
        // session opens as a peer).
        assert!(b.zenoh_overrides().is_empty());
        let c = net::zenoh_config(&b).unwrap();
        assert_eq!(c.get_json("mode").unwrap(), "null");
    }

    #[test]
    fn a_config_files_mode_holds_unless_a_flag_says_otherwise() {
        let dir = std::env::temp_dir().join(format!("handful-mode-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("client.json5");
        std::fs::write(&file, "{ mode: 'client' }").unwrap();
        let path = file.to_str().unwrap();
        let mode = |args: &[&str]| {
            let b = parse(args).unwrap();
            net::zenoh_config(&b).unwrap().get_json("mode").unwrap()
        };
        assert_eq!(mode(&["-c", path]), "\"client\"");
        assert_eq!(mode(&["-c", path, "-m", "router"]), "\"router\"");
    }

    #[test]
    fn bad_endpoints_are_named() {
        for (bad, says) in [
            ("192.168.1.10:7447", "no protocol"),
            ("tpc/1.2.3.4:7447", "unknown protocol \"tpc\""),
            ("tcp/1.2.3.4", "needs <host>:<port>"),
            ("tcp/1.2.3.4:99999", "port \"99999\""),
            ("tcp/", "empty address"),
        ] {
            let e = parse(&["-e", bad]).unwrap_err();
            assert!(e.contains(bad) && e.contains(says), "{bad}: {e}");
        }
        assert!(parse(&["--robot", "a/b"]).unwrap_err().contains("a/b"));
        assert!(parse(&["-m", "server"]).unwrap_err().contains("server"));
    }

    #[test]
    fn an_endpoint_says_whether_it_can_be_reached_and_why_not() {
        let e = |s: &str| s.parse::<Endpoint>().unwrap();
        assert_eq!(e("tcp/10.0.0.1:7447").tcp_address(), Some("10.0.0.1:7447"));
        assert_eq!(
            e("tls/robot-pc:7447?iface=eth0").tcp_address(),
            Some("robot-pc:7447")
        );
        assert_eq!(e("udp/10.0.0.1:7447").tcp_address(), None);
        assert!(e("udp/10.0.0.1:7447")
            .reach(Duration::from_secs(1))
            .is_none());
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let open = listener.local_addr().unwrap();
        let reached = e(&format!("tcp/{open}")).reach(Duration::from_secs(1));
        assert_eq!(reached, Some(Ok(open)));
        drop(listener);
        let why = e(&format!("tcp/{open}"))
            .reach(Duration::from_secs(1))
            .unwrap()
            .unwrap_err();
        assert!(why.contains(&format!("nothing listens at {open}")), "{why}");
        let why = e("tcp/nohost.invalid:7447")
            .reach(Duration::from_secs(1))
            .unwrap()
            .unwrap_err();
        assert!(
            why.contains("nohost.invalid:7447 does not resolve"),
            "{why}"
        );
    }

    #[test]
    fn connect_endpoints_come_from_the_flags_and_the_config_file() {
        let dir = std::env::temp_dir().join(format!("handful-connect-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let list = dir.join("list.json5");
        std::fs::write(&list, "{ connect: { endpoints: ['tcp/10.0.0.2:7447'] } }").unwrap();
        let per_mode = dir.join("per-mode.json5");
        std::fs::write(
            &per_mode,
            "{ connect: { endpoints: { peer: ['tcp/10.0.0.3:7447'], client: ['tls/10.0.0.4:7447'] } } }",
        )
        .unwrap();
        let shown = |args: &[&str]| -> Vec<String> {
            net::connect_endpoints(&parse(args).unwrap())
                .unwrap()
                .iter()
                .map(|e| e.to_string())
                .collect()
        };
        assert!(shown(&[]).is_empty());
        assert_eq!(shown(&["-e", "tcp/10.0.0.1:7447"]), ["tcp/10.0.0.1:7447"]);
        assert_eq!(
            shown(&["-c", list.to_str().unwrap()]),
            ["tcp/10.0.0.2:7447"]
        );
        // The flags win over the file, as everywhere.
        assert_eq!(
            shown(&["-c", list.to_str().unwrap(), "-e", "tcp/10.0.0.1:7447"]),
            ["tcp/10.0.0.1:7447"]
        );
        let mut both = shown(&["-c", per_mode.to_str().unwrap()]);
        both.sort();
        assert_eq!(both, ["tcp/10.0.0.3:7447", "tls/10.0.0.4:7447"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn config_file_problems_are_named() {
        let dir = std::env::temp_dir().join(format!("handful-bus-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let missing = dir.join("missing.json5");
        let b = parse(&["-c", missing.to_str().unwrap()]).unwrap();
        let e = b.validate().unwrap_err().to_string();
        assert!(e.contains("missing.json5"), "{e}");
        let empty = dir.join("empty.json5");
        std::fs::write(&empty, "  \n").unwrap();
        let e = parse(&["-c", empty.to_str().unwrap()])
            .unwrap()
            .validate()
            .unwrap_err();
        assert!(matches!(e, BusArgsError::EmptyConfig(_)));
        let good = dir.join("good.json5");
        std::fs::write(&good, "{ mode: 'peer' }").unwrap();
        let b = parse(&["-c", good.to_str().unwrap()]).unwrap();
        assert_eq!(b.config_text().unwrap().unwrap(), "{ mode: 'peer' }");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_client_without_a_way_to_find_a_router_is_refused() {
        let b = parse(&["-m", "client", "--no-multicast-scouting"]).unwrap();
        assert!(matches!(
            b.validate(),
            Err(BusArgsError::ClientWithoutRouter)
        ));
    }
}
