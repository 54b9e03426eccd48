//! Our messages as ROS 2 messages: the one mapping that a rosbag2 export
//! writes and the live ROS 2 mirror publishes (and that ROS 2 tools
//! decode), defined once.
//!
//! Each bus message becomes one or more ROS 2 messages, CDR encoded (plain
//! little-endian CDR, the encoding rmw implementations put on the wire and
//! rosbag2 stores):
//!
//! | ours | ROS 2 topic (under `/handful/<robot>`) | type |
//! |---|---|---|
//! | HandState | `hand/joint_states` | `sensor_msgs/msg/JointState` (7 joints, rad) |
//! | HandState | `hand/f1/strain`, `f2`, `f3` | `geometry_msgs/msg/WrenchStamped` (torque about the outer joint, `torque.z`, N m, in the outer link's frame) |
//! | HandState | `hand/tactile` | `sensor_msgs/msg/Image` (`32FC1`, 4 rows palm, F1, F2, F3 by 24 cells, N/cm^2) |
//! | ArmState | `arm/joint_states` | `sensor_msgs/msg/JointState` (6 joints, rad, rad/s) |
//! | ArmState | `arm/wrench` | `geometry_msgs/msg/WrenchStamped` (the wrist, N and N m, frame `ur5e/flange`) |
//! | TrialEvent | `trial/event` | `handful_msgs/msg/TrialEvent` |
//! | CountEstimate | `estimate/count` | `handful_msgs/msg/CountEstimate` |
//!
//! The scene and pick rounds have no ROS 2 counterpart here.

use crate::hand::{joint, Finger};
use crate::msg::{AnyMessage, ArmState, CountEstimate, HandState, TrialEvent};
use crate::topic::RobotName;

/// A CDR (XCDR1, little-endian) encoder: the 4-byte encapsulation header,
/// then each primitive aligned to its size from the end of the header.
#[derive(Debug)]
pub struct Cdr {
    buf: Vec<u8>,
}

/// The encapsulation header of plain little-endian CDR.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

impl Default for Cdr {
    fn default() -> Self {
        Self::new()
    }
}

impl Cdr {
    pub fn new() -> Self {
        Cdr {
            buf: CDR_LE.to_vec(),
        }
    }

    fn align(&mut self, n: usize) {
        let at = self.buf.len() - CDR_LE.len();
        self.buf.resize(self.buf.len() + (n - at % n) % n, 0);
    }

    pub fn u8(&mut self, v: u8) -> &mut Self {
        self.buf.push(v);
        self
    }

    pub fn bool(&mut self, v: bool) -> &mut Self {
        self.u8(v as u8)
    }

    pub fn i32(&mut self, v: i32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    pub fn u64(&mut self, v: u64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// A string: its length with the terminating NUL, the bytes, the NUL.
    pub fn string(&mut self, s: &str) -> &mut Self {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        self
    }

    /// A sequence's length (its elements follow).
    pub fn len(&mut self, n: usize) -> &mut Self {
        self.u32(n as u32)
    }

    /// A fixed-size array (`float64[N]`): the elements alone.
    pub fn f64_array(&mut self, v: &[f64]) -> &mut Self {
        for x in v {
            self.f64(*x);
        }
        self
    }

    /// A sequence (`float64[]`): its length, then the elements.
    pub fn f64s(&mut self, v: &[f64]) -> &mut Self {
        self.len(v.len()).f64_array(v)
    }

    pub fn strings(&mut self, v: &[&str]) -> &mut Self {
        self.len(v.len());
        v.iter().for_each(|s| {
            self.string(s);
        });
        self
    }

    /// `builtin_interfaces/Time` of a stamp in ns since the epoch.
    pub fn time(&mut self, stamp_ns: u64) -> &mut Self {
        self.i32((stamp_ns / 1_000_000_000) as i32)
            .u32((stamp_ns % 1_000_000_000) as u32)
    }

    /// `std_msgs/Header`.
    pub fn header(&mut self, stamp_ns: u64, frame_id: &str) -> &mut Self {
        self.time(stamp_ns).string(frame_id)
    }

    pub fn finish(&mut self) -> Vec<u8> {
        std::mem::replace(&mut self.buf, CDR_LE.to_vec())
    }
}

/// A ROS 2 message type: its name and its `.msg` definition, with the
/// types it uses.
#[derive(Debug, PartialEq, Eq)]
pub struct RosType {
    /// `package/msg/Name`.
    pub name: &'static str,
    pub definition: &'static str,
    pub uses: &'static [&'static RosType],
}

pub const TIME: RosType = RosType {
    name: "builtin_interfaces/msg/Time",
    definition: "int32 sec\nuint32 nanosec\n",
    uses: &[],
};
pub const HEADER: RosType = RosType {
    name: "std_msgs/msg/Header",
    definition: "builtin_interfaces/Time stamp\nstring frame_id\n",
    uses: &[&TIME],
};
pub const JOINT_STATE: RosType = RosType {
    name: "sensor_msgs/msg/JointState",
    definition: "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
    uses: &[&HEADER],
};
pub const VECTOR3: RosType = RosType {
    name: "geometry_msgs/msg/Vector3",
    definition: "float64 x\nfloat64 y\nfloat64 z\n",
    uses: &[],
};
pub const WRENCH: RosType = RosType {
    name: "geometry_msgs/msg/Wrench",
    definition: "geometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque\n",
    uses: &[&VECTOR3],
};
pub const WRENCH_STAMPED: RosType = RosType {
    name: "geometry_msgs/msg/WrenchStamped",
    definition: "std_msgs/Header header\ngeometry_msgs/Wrench wrench\n",
    uses: &[&HEADER, &WRENCH],
};
pub const IMAGE: RosType = RosType {
    name: "sensor_msgs/msg/Image",
    definition: "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n",
    uses: &[&HEADER],
};
// Our own types: the message package a ROS 2 workspace builds
// (ros2/handful_msgs) holds their one definition.
pub const TRIAL_EVENT: RosType = RosType {
    name: "handful_msgs/msg/TrialEvent",
    definition: include_str!("../../ros2/handful_msgs/msg/TrialEvent.msg"),
    uses: &[&TIME],
};
pub const COUNT_ESTIMATE: RosType = RosType {
    name: "handful_msgs/msg/CountEstimate",
    definition: include_str!("../../ros2/handful_msgs/msg/CountEstimate.msg"),
    uses: &[&TIME],
};

/// Every topic of ours, relative to a robot's [`namespace`], with its
/// type: what [`messages`] makes, and what a live mirror declares.
pub const TOPICS: [(&str, &RosType); 9] = [
    ("hand/joint_states", &JOINT_STATE),
    ("hand/f1/strain", &WRENCH_STAMPED),
    ("hand/f2/strain", &WRENCH_STAMPED),
    ("hand/f3/strain", &WRENCH_STAMPED),
    ("hand/tactile", &IMAGE),
    ("arm/joint_states", &JOINT_STATE),
    ("arm/wrench", &WRENCH_STAMPED),
    ("trial/event", &TRIAL_EVENT),
    ("estimate/count", &COUNT_ESTIMATE),
];

/// Every type a ROS 2 message of ours has.
pub const TYPES: [&RosType; 5] = [
    &JOINT_STATE,
    &WRENCH_STAMPED,
    &IMAGE,
    &TRIAL_EVENT,
    &COUNT_ESTIMATE,
];

impl RosType {
    /// The name with `msg/` left out (`std_msgs/Header`), as field types
    /// and the concatenated definitions spell it.
    pub fn short_name(&self) -> String {
        self.name.replacen("/msg/", "/", 1)
    }

    /// The definition with every type it uses, as rosbag2 stores it in a
    /// bag's schemas (`ros2msg`): each one once, after a line of `=` and
    /// `MSG: package/Name`.
    pub fn full_definition(&self) -> String {
        let mut out = self.definition.to_string();
        for u in self.used() {
            out.push_str(&"=".repeat(80));
            out.push_str(&format!("\nMSG: {}\n", u.short_name()));
            out.push_str(u.definition);
        }
        out
    }

    /// Every type this one uses, directly or through another, each once,
    /// depth first.
    pub fn used(&self) -> Vec<&'static RosType> {
        fn collect(t: &'static RosType, seen: &mut Vec<&'static RosType>) {
            for u in t.uses {
                if !seen.contains(u) {
                    seen.push(u);
                    collect(u, seen);
                }
            }
        }
        let mut seen = Vec::new();
        for u in self.uses {
            if !seen.contains(u) {
                seen.push(*u);
                collect(u, &mut seen);
            }
        }
        seen
    }

    /// The name DDS and rmw_zenoh give the type on the wire
    /// (`sensor_msgs::msg::dds_::JointState_`).
    pub fn dds_name(&self) -> String {
        let mut parts = self.name.split('/');
        let (pkg, kind, name) = (
            parts.next().unwrap_or_default(),
            parts.next().unwrap_or_default(),
            parts.next().unwrap_or_default(),
        );
        format!("{pkg}::{kind}::dds_::{name}_")
    }

    /// The type's hash as ROS 2 (REP 2016, since Iron) names it:
    /// `RIHS01_` and the SHA-256 of its type description in JSON, the
    /// fields of it and of every type it uses, which rmw_zenoh puts in
    /// each topic's key expression.
    pub fn rihs01(&self) -> String {
        use sha2::Digest;
        let mut referenced: Vec<&RosType> = self.used();
        referenced.sort_by_key(|t| t.name);
        let described: Vec<String> = referenced.iter().map(|t| t.description_json()).collect();
        let json = format!(
            "{{\"type_description\": {}, \"referenced_type_descriptions\": [{}]}}",
            self.description_json(),
            described.join(", ")
        );
        let digest = sha2::Sha256::digest(json.as_bytes());
        let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
        format!("RIHS01_{hex}")
    }

    /// `{"type_name": ..., "fields": [...]}` as the hash takes it: the
    /// spacing of Python's `json.dumps`, which rosidl hashes.
    fn description_json(&self) -> String {
        let fields: Vec<String> = fields(self.definition)
            .iter()
            .map(|f| {
                format!(
                    "{{\"name\": \"{}\", \"type\": {{\"type_id\": {}, \"capacity\": {}, \"string_capacity\": {}, \"nested_type_name\": \"{}\"}}}}",
                    f.name, f.type_id, f.capacity, f.string_capacity, f.nested
                )
            })
            .collect();
        format!(
            "{{\"type_name\": \"{}\", \"fields\": [{}]}}",
            self.name,
            fields.join(", ")
        )
    }
}

/// One field of a `.msg` definition as a type description has it.
#[derive(Debug, PartialEq, Eq)]
struct Field {
    name: String,
    /// rosidl's field type id: the element's, plus 48 for a fixed
    /// array, 96 for a bounded and 144 for an unbounded sequence.
    type_id: u32,
    capacity: u64,
    string_capacity: u64,
    /// `package/msg/Name` of a nested type, else empty.
    nested: String,
}

/// The fields of a `.msg` definition (comments and constants left out, as
/// a type description leaves them out).
fn fields(definition: &str) -> Vec<Field> {
    let mut out = Vec::new();
    for line in definition.lines() {
        let line = line.split('#').next().unwrap_or_default().trim();
        let mut words = line.split_whitespace();
        let (Some(ty), Some(name)) = (words.next(), words.next()) else {
            continue;
        };
        if name.contains('=') || line.contains('=') && !ty.contains("<=") {
            continue;
        }
        let (element, increment, capacity) = match ty.split_once('[') {
            None => (ty, 0, 0),
            Some((e, rest)) => {
                let inside = rest.trim_end_matches(']');
                if inside.is_empty() {
                    (e, 144, 0)
                } else if let Some(n) = inside.strip_prefix("<=") {
                    (e, 96, n.parse().unwrap_or(0))
                } else {
                    (e, 48, inside.parse().unwrap_or(0))
                }
            }
        };
        let (element, string_capacity) = match element.split_once("<=") {
            Some((e, n)) => (e, n.parse().unwrap_or(0)),
            None => (element, 0),
        };
        let primitive = match element {
            "int8" => Some(2),
            "uint8" => Some(3),
            "int16" => Some(4),
            "uint16" => Some(5),
            "int32" => Some(6),
            "uint32" => Some(7),
            "int64" => Some(8),
            "uint64" => Some(9),
            "float32" => Some(10),
            "float64" => Some(11),
            "char" => Some(13),
            "bool" => Some(15),
            "byte" => Some(16),
            "string" if string_capacity > 0 => Some(21),
            "string" => Some(17),
            _ => None,
        };
        let (type_id, nested) = match primitive {
            Some(id) => (id, String::new()),
            None => (1, element.replacen('/', "/msg/", 1)),
        };
        out.push(Field {
            name: name.to_string(),
            type_id: type_id + increment,
            capacity,
            string_capacity,
            nested,
        });
    }
    out
}

/// One ROS 2 message: topic, type, stamp and CDR bytes.
#[derive(Debug)]
pub struct RosMessage {
    pub topic: String,
    pub ty: &'static RosType,
    pub stamp_ns: u64,
    pub data: Vec<u8>,
}

/// A ROS 2 name token for a robot: `-` is not allowed in ROS names, nor a
/// leading digit.
pub fn robot_token(robot: &RobotName) -> String {
    let s = robot.as_str().replace('-', "_");
    if s.starts_with(|c: char| c.is_ascii_digit()) {
        format!("r{s}")
    } else {
        s
    }
}

/// The namespace of a robot's topics.
pub fn namespace(robot: &RobotName) -> String {
    format!("/handful/{}", robot_token(robot))
}

/// UR's joint names, as the UR ROS 2 driver names them.
pub const ARM_JOINT_NAMES: [&str; 6] = [
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
];

fn wrench(c: &mut Cdr, stamp_ns: u64, frame: &str, w: [f64; 6]) -> Vec<u8> {
    c.header(stamp_ns, frame).f64_array(&w).finish()
}

fn name_of<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

/// The ROS 2 messages of one of ours (none for the scene and pick rounds).
pub fn messages(robot: &RobotName, m: &AnyMessage) -> Vec<RosMessage> {
    let ns = namespace(robot);
    let mut c = Cdr::new();
    let one = |topic: &str, ty: &'static RosType, stamp_ns: u64, data: Vec<u8>| RosMessage {
        topic: format!("{ns}/{topic}"),
        ty,
        stamp_ns,
        data,
    };
    match m {
        AnyMessage::Hand(h) => hand(h, &mut c)
            .into_iter()
            .map(|(t, ty, d)| one(&t, ty, h.stamp_ns, d))
            .collect(),
        AnyMessage::Arm(a) => arm(a, &mut c)
            .into_iter()
            .map(|(t, ty, d)| one(t, ty, a.stamp_ns, d))
            .collect(),
        AnyMessage::Event(e) => vec![one(
            "trial/event",
            &TRIAL_EVENT,
            e.stamp_ns,
            event(e, &mut c),
        )],
        AnyMessage::Estimate(e) => vec![one(
            "estimate/count",
            &COUNT_ESTIMATE,
            e.stamp_ns,
            estimate(e, &mut c),
        )],
        AnyMessage::Scene(_) | AnyMessage::Pick(_) => Vec::new(),
    }
}

fn hand(h: &HandState, c: &mut Cdr) -> Vec<(String, &'static RosType, Vec<u8>)> {
    let mut out = Vec::with_capacity(5);
    c.header(h.stamp_ns, "hand/palm")
        .strings(&joint::NAMES)
        .f64s(&h.joints)
        .f64s(&[])
        .f64s(&[]);
    out.push(("hand/joint_states".to_string(), &JOINT_STATE, c.finish()));
    for f in Finger::ALL {
        let k = f.index();
        let frame = format!("hand/f{}/outer", k + 1);
        let data = wrench(
            c,
            h.stamp_ns,
            &frame,
            [0.0, 0.0, 0.0, 0.0, 0.0, h.strain[k]],
        );
        out.push((format!("hand/f{}/strain", k + 1), &WRENCH_STAMPED, data));
    }
    let rows = [&h.tactile.palm, &h.tactile.f1, &h.tactile.f2, &h.tactile.f3];
    let width = rows[0].len();
    c.header(h.stamp_ns, "hand/palm")
        .u32(rows.len() as u32)
        .u32(width as u32)
        .string("32FC1")
        .u8(0)
        .u32(4 * width as u32)
        .len(4 * width * rows.len());
    for v in rows.iter().flat_map(|r| r.iter()) {
        c.buf.extend_from_slice(&(*v as f32).to_le_bytes());
    }
    out.push(("hand/tactile".to_string(), &IMAGE, c.finish()));
    out
}

fn arm(a: &ArmState, c: &mut Cdr) -> Vec<(&'static str, &'static RosType, Vec<u8>)> {
    c.header(a.stamp_ns, "ur5e/base")
        .strings(&ARM_JOINT_NAMES)
        .f64s(&a.q)
        .f64s(&a.qd)
        .f64s(&[]);
    let joints = c.finish();
    vec![
        ("arm/joint_states", &JOINT_STATE, joints),
        (
            "arm/wrench",
            &WRENCH_STAMPED,
            wrench(c, a.stamp_ns, "ur5e/flange", a.wrench),
        ),
    ]
}

fn event(e: &TrialEvent, c: &mut Cdr) -> Vec<u8> {
    c.time(e.stamp_ns)
        .u64(e.trial_id)
        .string(&name_of(&e.phase))
        .string(e.object_kind.name())
        .u32(e.pile_count)
        .bool(e.label.get().is_some())
        .u32(e.label.get().unwrap_or(0))
        .string(&name_of(&e.source))
        .f64(e.pre_grasp.spread)
        .f64_array(&e.pre_grasp.fingers)
        .f64_array(&e.pre_grasp.wrist_pose)
        .finish()
}

fn estimate(e: &CountEstimate, c: &mut Cdr) -> Vec<u8> {
    c.time(e.stamp_ns)
        .u64(e.trial_id)
        .u64(e.hand_seq)
        .string(e.method.name())
        .string(e.model.as_str())
        .f64_array(&e.probs)
        .u32(e.count)
        .f64(e.expected)
        .bool(e.volume_bound.get().is_some())
        .f64(e.volume_bound.get().unwrap_or(0.0))
        .u64(e.latency_ns)
        .bool(e.valid)
        .bool(e.decision)
        .finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cdr_aligns_from_the_end_of_its_header() {
        let mut c = Cdr::new();
        c.u8(1).f64(2.0).string("ab").u32(7);
        let b = c.finish();
        assert_eq!(&b[..4], &CDR_LE);
        // u8 at 0, f64 at 8, the string's length at 16, "ab\0" at 20..23,
        // the u32 aligned to 24.
        assert_eq!(b.len(), 4 + 28);
        assert_eq!(b[4], 1);
        assert_eq!(&b[12..20], &2.0f64.to_le_bytes());
        assert_eq!(&b[20..24], &3u32.to_le_bytes());
        assert_eq!(&b[24..27], b"ab\0");
        assert_eq!(&b[28..32], &7u32.to_le_bytes());
    }

    #[test]
    fn a_definition_carries_each_type_it_uses_once() {
        let d = WRENCH_STAMPED.full_definition();
        for t in [
            "std_msgs/Header",
            "builtin_interfaces/Time",
            "geometry_msgs/Wrench",
            "geometry_msgs/Vector3",
        ] {
            assert_eq!(d.matches(&format!("MSG: {t}\n")).count(), 1, "{t} in {d}");
        }
        assert!(d.starts_with(WRENCH_STAMPED.definition));
    }

    #[test]
    fn type_hashes_are_the_ones_ros_2_publishes() {
        // std_msgs/msg/String's hash as ROS 2 Jazzy's rosidl writes it
        // (and as every rmw_zenoh key expression of a String topic shows).
        const STRING: RosType = RosType {
            name: "std_msgs/msg/String",
            definition: "string data\n",
            uses: &[],
        };
        assert_eq!(
            STRING.rihs01(),
            "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        );
        assert_eq!(STRING.dds_name(), "std_msgs::msg::dds_::String_");
        // Comments and constants are not fields.
        let f = fields("# a\nuint8 A=1\nfloat64[5] p # probs\nstring<=8 s\nb/C[<=3] c\n");
        assert_eq!(f.len(), 3);
        assert_eq!((f[0].type_id, f[0].capacity), (59, 5));
        assert_eq!((f[1].type_id, f[1].string_capacity), (21, 8));
        assert_eq!(
            (f[2].type_id, f[2].capacity, f[2].nested.as_str()),
            (97, 3, "b/msg/C")
        );
    }

    #[test]
    fn every_message_goes_to_a_listed_topic_of_its_type() {
        let r: RobotName = "sim".parse().unwrap();
        let ns = namespace(&r);
        let all = [
            AnyMessage::Hand(HandState::default()),
            AnyMessage::Arm(ArmState::default()),
            AnyMessage::Event(TrialEvent::default()),
            AnyMessage::Estimate(CountEstimate::default()),
        ];
        let mut seen = Vec::new();
        for m in &all {
            for out in messages(&r, m) {
                let rel = out
                    .topic
                    .strip_prefix(&format!("{ns}/"))
                    .unwrap()
                    .to_string();
                let listed = TOPICS.iter().find(|(t, _)| *t == rel).expect(&rel);
                assert_eq!(listed.1, out.ty, "{rel}");
                seen.push(rel);
            }
        }
        assert_eq!(
            seen.len(),
            TOPICS.len(),
            "every listed topic made: {seen:?}"
        );
    }

    #[test]
    fn robot_names_become_ros_name_tokens() {
        let r: RobotName = "lab-2".parse().unwrap();
        assert_eq!(namespace(&r), "/handful/lab_2");
        let r: RobotName = "7arm".parse().unwrap();
        assert_eq!(robot_token(&r), "r7arm");
    }

    #[test]
    fn a_hand_state_gives_joints_three_strains_and_the_tactile_image() {
        let h = HandState {
            stamp_ns: 1_500_000_000,
            strain: [0.1, 0.2, 0.3],
            ..Default::default()
        };
        let r: RobotName = "sim".parse().unwrap();
        let m = messages(&r, &AnyMessage::Hand(h));
        let topics: Vec<&str> = m.iter().map(|m| m.topic.as_str()).collect();
        assert_eq!(
            topics,
            [
                "/handful/sim/hand/joint_states",
                "/handful/sim/hand/f1/strain",
                "/handful/sim/hand/f2/strain",
                "/handful/sim/hand/f3/strain",
                "/handful/sim/hand/tactile"
            ]
        );
        // The stamp: 1 s and 500,000,000 ns.
        assert_eq!(&m[0].data[4..8], &1i32.to_le_bytes());
        assert_eq!(&m[0].data[8..12], &500_000_000u32.to_le_bytes());
        // The image's data: 96 float32 after its length.
        let img = &m[4].data;
        assert_eq!(
            &img[img.len() - 4 * 96 - 4..img.len() - 4 * 96],
            &384u32.to_le_bytes()
        );
    }
}
