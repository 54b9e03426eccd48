//! The ROS 2 mirror: a robot's topics on this host, published on Zenoh the
//! way rmw_zenoh (ROS 2's Zenoh middleware) publishes a node's topics, so
//! that ROS 2 nodes on rmw_zenoh see them as topics of a ROS 2 node.
//!
//! What rmw_zenoh looks for, and what the mirror gives it:
//! - **Data** on `<domain>/<topic without its leading />/<DDS type
//!   name>/<type hash>`, e.g.
//!   `0/handful/sim/hand/joint_states/sensor_msgs::msg::dds_::JointState_/RIHS01_…`,
//!   the payload the message's CDR bytes (`handful_core::ros2`).
//! - **An attachment** on every sample, Zenoh-serialised: the publisher's
//!   sequence number (i64, from 1), the source timestamp (i64, ns since
//!   the Unix epoch) and the publisher's 16-byte GID.
//! - **Liveliness tokens** that make the graph (`ros2 node list`, `ros2
//!   topic list`): one for the node (`@ros2_lv/<domain>/<session id>/0/0/NN/%/<namespace>/handful_ros2`)
//!   and one per publisher (`…/<entity id>/MP/%/<namespace>/handful_ros2/<topic>/<type>/<hash>/<qos>`),
//!   names with `/` written `%`. They go when the mirror stops.
//!
//! The QoS offered is reliable, volatile, keep last 10 (what rosbag2
//! records, written `::,10:,:,:,,` in a token); like rmw_zenoh with keep
//! last, a congested link drops rather than holds the mirror up.

use std::fmt;
use std::str::FromStr;
use std::sync::atomic::AtomicBool;
use std::time::{SystemTime, UNIX_EPOCH};

use serde::Serialize;
use zenoh::liveliness::LivelinessToken;
use zenoh::{Session, Wait};

use crate::ipc::IpcError;
use crate::net::NetError;
use crate::reader::{read_until, BusReader};
use handful_core::msg::AnyMessage;
use handful_core::ros2::{messages, namespace, RosType, TOPICS};
use handful_core::topic::RobotName;

/// The node the mirror's publishers belong to, in the robot's namespace.
pub const NODE_NAME: &str = "handful_ros2";

/// The QoS field of a publisher's token: reliable, volatile, keep last 10.
const QOS_TOKEN: &str = "::,10:,:,:,,";

/// A ROS 2 domain ID: 0 to 232, the range ROS 2 takes (DDS derives its
/// ports from it; rmw_zenoh puts it first in every key).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct RosDomain(u8);

impl RosDomain {
    pub const MAX: u8 = 232;

    pub fn get(self) -> u8 {
        self.0
    }
}

impl fmt::Display for RosDomain {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

impl FromStr for RosDomain {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let n: u64 = s
            .trim()
            .parse()
            .map_err(|_| format!("ROS domain ID {s:?} is not a number (ROS 2 takes 0 to 232)"))?;
        if n > u64::from(RosDomain::MAX) {
            return Err(format!(
                "ROS domain ID {n} is out of range (ROS 2 takes 0 to {})",
                RosDomain::MAX
            ));
        }
        Ok(RosDomain(n as u8))
    }
}

#[derive(Debug, thiserror::Error)]
pub enum Ros2Error {
    #[error(transparent)]
    Net(#[from] NetError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
}

/// `/` written `%`, as rmw_zenoh writes names inside a token.
fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// The GID rmw_zenoh gives an entity: the XXH3 128-bit hash of its
/// liveliness key expression, low half first, each half little-endian.
pub fn gid_of(token: &str) -> [u8; 16] {
    let h = xxhash_rust::xxh3::xxh3_128(token.as_bytes());
    let mut gid = [0u8; 16];
    gid[..8].copy_from_slice(&(h as u64).to_le_bytes());
    gid[8..].copy_from_slice(&((h >> 64) as u64).to_le_bytes());
    gid
}

/// rmw_zenoh's attachment: sequence number, source timestamp, GID, each
/// as Zenoh's serialiser writes it (i64 little-endian; the 16 bytes after
/// their length, 16, as a one-byte LEB128).
pub fn attachment(seq: i64, source_ns: i64, gid: &[u8; 16]) -> Vec<u8> {
    let mut a = Vec::with_capacity(33);
    a.extend_from_slice(&seq.to_le_bytes());
    a.extend_from_slice(&source_ns.to_le_bytes());
    a.push(16);
    a.extend_from_slice(gid);
    a
}

/// Where a topic's samples and tokens go.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct TopicKeys {
    /// The ROS 2 topic name, `/handful/<robot>/hand/joint_states`.
    pub topic: String,
    /// `package/msg/Name`.
    pub ros_type: String,
    /// The key expression its samples are put on.
    pub key: String,
    /// Its publisher's liveliness token.
    pub token: String,
}

/// The node's token, and each topic's keys, for a session `zid` in
/// `domain`.
pub fn keys(robot: &RobotName, domain: RosDomain, zid: &str) -> (String, Vec<TopicKeys>) {
    let ns = namespace(robot);
    let node = format!(
        "@ros2_lv/{domain}/{zid}/0/0/NN/%/{}/{NODE_NAME}",
        mangle(&ns)
    );
    let topics = TOPICS
        .iter()
        .enumerate()
        .map(|(i, (rel, ty))| {
            let topic = format!("{ns}/{rel}");
            let (dds, hash) = (ty.dds_name(), ty.rihs01());
            TopicKeys {
                key: format!("{domain}/{}/{dds}/{hash}", topic.trim_matches('/')),
                token: format!(
                    "@ros2_lv/{domain}/{zid}/0/{}/MP/%/{}/{NODE_NAME}/{}/{dds}/{hash}/{QOS_TOKEN}",
                    i + 1,
                    mangle(&ns),
                    mangle(&topic),
                ),
                ros_type: ty.name.to_string(),
                topic,
            }
        })
        .collect();
    (node, topics)
}

struct RosPublisher {
    keys: TopicKeys,
    ty: &'static RosType,
    publisher: zenoh::pubsub::Publisher<'static>,
    gid: [u8; 16],
    seq: i64,
    _token: LivelinessToken,
}

/// What the mirror published, per topic.
#[derive(Clone, Debug, Serialize)]
pub struct MirrorReport {
    pub robot: String,
    pub domain: RosDomain,
    pub node: String,
    pub topics: Vec<TopicCount>,
}

#[derive(Clone, Debug, Serialize)]
pub struct TopicCount {
    pub topic: String,
    #[serde(rename = "type")]
    pub ros_type: String,
    pub key: String,
    pub published: u64,
}

impl fmt::Display for MirrorReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for t in &self.topics {
            writeln!(f, "{} ({}): {}", t.topic, t.ros_type, t.published)?;
        }
        Ok(())
    }
}

/// One robot's ROS 2 node on a Zenoh session.
pub struct Ros2Mirror {
    robot: RobotName,
    domain: RosDomain,
    node: String,
    publishers: Vec<RosPublisher>,
    _node_token: LivelinessToken,
}

impl Ros2Mirror {
    /// Declares the node, its publishers and their tokens on `session`.
    pub fn declare(
        session: &Session,
        robot: &RobotName,
        domain: RosDomain,
    ) -> Result<Self, NetError> {
        let zid = session.zid().to_string();
        let (node, topics) = keys(robot, domain, &zid);
        let token = |key: &str| {
            session
                .liveliness()
                .declare_token(key.to_string())
                .wait()
                .map_err(|e| NetError::Declare {
                    what: "liveliness token",
                    key: key.to_string(),
                    why: e.to_string(),
                })
        };
        let node_token = token(&node)?;
        let mut publishers = Vec::with_capacity(topics.len());
        for (keys, (_, ty)) in topics.into_iter().zip(TOPICS.iter()) {
            let publisher = session
                .declare_publisher(keys.key.clone())
                .wait()
                .map_err(|e| NetError::Declare {
                    what: "publisher",
                    key: keys.key.clone(),
                    why: e.to_string(),
                })?;
            publishers.push(RosPublisher {
                gid: gid_of(&keys.token),
                _token: token(&keys.token)?,
                keys,
                ty,
                publisher,
                seq: 0,
            });
        }
        Ok(Ros2Mirror {
            robot: robot.clone(),
            domain,
            node,
            publishers,
            _node_token: node_token,
        })
    }

    /// Publishes the ROS 2 messages of one of ours; how many.
    pub fn publish(&mut self, m: &AnyMessage) -> Result<usize, NetError> {
        let out = messages(&self.robot, m);
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as i64);
        for msg in &out {
            let p = self
                .publishers
                .iter_mut()
                .find(|p| p.keys.topic == msg.topic)
                .expect("every message's topic is in TOPICS");
            debug_assert_eq!(p.ty, msg.ty);
            p.seq += 1;
            p.publisher
                .put(msg.data.clone())
                .attachment(attachment(p.seq, now, &p.gid))
                .wait()
                .map_err(|e| NetError::Put {
                    key: p.keys.key.clone(),
                    why: e.to_string(),
                })?;
        }
        Ok(out.len())
    }

    pub fn report(&self) -> MirrorReport {
        MirrorReport {
            robot: self.robot.to_string(),
            domain: self.domain,
            node: self.node.clone(),
            topics: self
                .publishers
                .iter()
                .map(|p| TopicCount {
                    topic: p.keys.topic.clone(),
                    ros_type: p.keys.ros_type.clone(),
                    key: p.keys.key.clone(),
                    published: p.seq as u64,
                })
                .collect(),
        }
    }
}

/// Mirrors `robot`'s topics on this host onto `session` until `stop` is
/// set; `on_ready` is called once the node is declared and the bus read.
pub fn mirror_until(
    session: &Session,
    robot: &RobotName,
    domain: RosDomain,
    stop: &AtomicBool,
    on_ready: &mut dyn FnMut(&MirrorReport),
) -> Result<MirrorReport, Ros2Error> {
    let mut mirror = Ros2Mirror::declare(session, robot, domain)?;
    let reader = BusReader::open(robot, "ros2", &[])?;
    on_ready(&mirror.report());
    read_until(&mut [reader], stop, |_, m| -> Result<(), Ros2Error> {
        mirror.publish(&m)?;
        Ok(())
    })?;
    Ok(mirror.report())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn domains_outside_what_ros_2_takes_are_refused_by_value() {
        assert_eq!("0".parse::<RosDomain>().unwrap().get(), 0);
        assert_eq!("232".parse::<RosDomain>().unwrap().get(), 232);
        let e = "233".parse::<RosDomain>().unwrap_err();
        assert!(e.contains("233") && e.contains("0 to 232"), "{e}");
        let e = "-1".parse::<RosDomain>().unwrap_err();
        assert!(e.contains("\"-1\""), "{e}");
        assert!("seven".parse::<RosDomain>().is_err());
    }

    #[test]
    fn keys_and_tokens_are_spelt_as_rmw_zenoh_spells_them() {
        let r: RobotName = "lab-2".parse().unwrap();
        let d: RosDomain = "7".parse().unwrap();
        let (node, topics) = keys(&r, d, "a1b2");
        assert_eq!(node, "@ros2_lv/7/a1b2/0/0/NN/%/%handful%lab_2/handful_ros2");
        let j = &topics[0];
        assert_eq!(j.topic, "/handful/lab_2/hand/joint_states");
        let hash = handful_core::ros2::JOINT_STATE.rihs01();
        assert_eq!(
            j.key,
            format!("7/handful/lab_2/hand/joint_states/sensor_msgs::msg::dds_::JointState_/{hash}")
        );
        assert_eq!(
            j.token,
            format!(
                "@ros2_lv/7/a1b2/0/1/MP/%/%handful%lab_2/handful_ros2/%handful%lab_2%hand%joint_states/sensor_msgs::msg::dds_::JointState_/{hash}/::,10:,:,:,,"
            )
        );
        // 13 parts, as rmw_zenoh splits a publisher's token, none empty.
        let parts: Vec<&str> = j.token.split('/').collect();
        assert_eq!(parts.len(), 13);
        assert!(parts.iter().all(|p| !p.is_empty()));
        // Entity ids 1.. in order, one per topic.
        let ids: Vec<&str> = topics
            .iter()
            .map(|t| t.token.split('/').nth(4).unwrap())
            .collect();
        assert_eq!(ids, ["1", "2", "3", "4", "5", "6", "7", "8", "9"]);
    }

    #[test]
    fn the_attachment_is_zenoh_serialised_and_the_gid_the_tokens_xxh3() {
        // XXH3-128 of the empty input, the reference implementation's
        // test vector 99aa06d3014798d86001c324468d497f.
        let gid = gid_of("");
        assert_eq!(
            u128::from_le_bytes(gid),
            0x99aa06d3014798d86001c324468d497f_u128
        );
        let a = attachment(5, 7, &[0xab; 16]);
        assert_eq!(a.len(), 33);
        assert_eq!(&a[..8], &5i64.to_le_bytes());
        assert_eq!(&a[8..16], &7i64.to_le_bytes());
        assert_eq!(a[16], 16);
        assert!(a[17..].iter().all(|b| *b == 0xab));
    }
}
