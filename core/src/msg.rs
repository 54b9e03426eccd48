//! The message schema: every message handful sends, defined once.
//!
//! Each message is declared with `message!`, which gives it, from that one
//! definition: serde JSON (the wire format on Zenoh and in MCAP), a JSON
//! Schema (schemars) whose `$id` carries the schema name and version, a
//! `#[repr(C)]` layout that iceoryx2 sends zero-copy (`ZeroCopySend`, with
//! the same name and version as its type name), and its topic. Tests in
//! this module pin the layouts and check that the three agree.

use iceoryx2::prelude::ZeroCopySend;
use schemars::JsonSchema;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::fixed::{BoundedVec, FixedStr, Maybe};
use crate::topic::Topic;

/// Number of tactile cells on each pad.
pub const CELLS_PER_PAD: usize = 24;
/// Number of joint readings of the hand.
pub const HAND_JOINTS: usize = 7;
/// Number of joints of the arm.
pub const ARM_JOINTS: usize = 6;
/// Count classes of an estimate: 0, 1, 2, 3 and ">= 4".
pub const COUNT_CLASSES: usize = 5;
/// Most objects a [`SceneState`] can describe.
pub const MAX_SCENE_OBJECTS: usize = 256;

/// What every message type offers, derived by `message!`.
pub trait Message:
    Serialize + DeserializeOwned + JsonSchema + ZeroCopySend + Copy + std::fmt::Debug + 'static
{
    /// The topic this message travels on.
    const TOPIC: Topic;
    /// The schema's name, e.g. `handful.HandState`: MCAP schema name,
    /// Zenoh attachment, iceoryx2 type name.
    const SCHEMA_NAME: &'static str;
    /// Bumped on any change of fields, units or meaning.
    const SCHEMA_VERSION: u32;

    /// The sensor time of the message, ns since the Unix epoch.
    fn stamp_ns(&self) -> u64;

    /// `urn:handful:<name>:v<version>`, the JSON Schema's `$id`, e.g.
    /// `urn:handful:HandState:v1`.
    fn message_schema_id() -> String {
        schema_id(Self::SCHEMA_NAME, Self::SCHEMA_VERSION)
    }

    /// The JSON Schema (draft 2020-12) of the JSON form.
    fn message_schema() -> serde_json::Value {
        let mut schema = schemars::schema_for!(Self).to_value();
        if let Some(obj) = schema.as_object_mut() {
            obj.insert("$id".into(), Self::message_schema_id().into());
            obj.insert("title".into(), Self::SCHEMA_NAME.into());
        }
        schema
    }

    /// The name iceoryx2 uses to match publishers and subscribers.
    fn zero_copy_type_name() -> &'static str {
        // SAFETY: only reads the name the derive attached.
        unsafe { <Self as ZeroCopySend>::type_name() }
    }
}

/// `urn:handful:<name without "handful.">:v<version>`.
pub fn schema_id(name: &str, version: u32) -> String {
    let short = name.strip_prefix("handful.").unwrap_or(name);
    format!("urn:handful:{short}:v{version}")
}

/// Declares a message: the struct with all derives and its [`Message`]
/// impl. The zero-copy type name must be `"<schema name>/v<version>"`; a
/// test checks it.
macro_rules! message {
    (
        $(#[$meta:meta])*
        topic: $topic:ident, name: $schema:literal, version: $ver:literal, type_name: $tn:literal;
        pub struct $name:ident { $($(#[$fmeta:meta])* pub $field:ident : $ty:ty),* $(,)? }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
        #[repr(C)]
        #[serde(deny_unknown_fields)]
        #[type_name($tn)]
        pub struct $name { $($(#[$fmeta])* pub $field : $ty),* }

        impl Message for $name {
            const TOPIC: Topic = Topic::$topic;
            const SCHEMA_NAME: &'static str = $schema;
            const SCHEMA_VERSION: u32 = $ver;
            fn stamp_ns(&self) -> u64 {
                self.stamp_ns
            }
        }
    };
}

/// Declares a payload type used inside messages (same derives, no topic).
macro_rules! payload {
    ($(#[$meta:meta])* pub struct $name:ident { $($(#[$fmeta:meta])* pub $field:ident : $ty:ty),* $(,)? }) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
        #[repr(C)]
        #[serde(deny_unknown_fields)]
        pub struct $name { $($(#[$fmeta])* pub $field : $ty),* }
    };
    ($(#[$meta:meta])* pub enum $name:ident { $($(#[$vmeta:meta])* $variant:ident),* $(,)? }) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default, Serialize, Deserialize, JsonSchema, ZeroCopySend)]
        #[repr(C)]
        #[serde(rename_all = "snake_case")]
        pub enum $name { $($(#[$vmeta])* $variant),* }
    };
}

payload! {
    /// The four tactile pads, 24 cells each, in N/cm^2, cells in the order
    /// of docs/hand.md (palm rows 5-7-7-5 from the F3 side; fingers 8 rows
    /// x 3 from the outer joint to the tip).
    pub struct TactilePads {
        pub palm: [f64; CELLS_PER_PAD],
        pub f1: [f64; CELLS_PER_PAD],
        pub f2: [f64; CELLS_PER_PAD],
        pub f3: [f64; CELLS_PER_PAD],
    }
}

message! {
    /// One reading of the Barrett hand.
    topic: HandState, name: "handful.HandState", version: 1, type_name: "handful.HandState/v1";
    pub struct HandState {
        /// Sensor time, ns since the Unix epoch.
        pub stamp_ns: u64,
        /// Counts up by one per reading of this source.
        pub seq: u64,
        /// rad: spread, F1 inner, F1 outer, F2 inner, F2 outer, F3 inner, F3 outer.
        pub joints: [f64; HAND_JOINTS],
        /// Torque about each finger's outer joint, N m: F1, F2, F3.
        pub strain: [f64; 3],
        /// Tactile pads, N/cm^2.
        pub tactile: TactilePads,
    }
}

message! {
    /// One reading of the UR5e arm, as RTDE reports it.
    topic: ArmState, name: "handful.ArmState", version: 1, type_name: "handful.ArmState/v1";
    pub struct ArmState {
        /// Sensor time, ns since the Unix epoch.
        pub stamp_ns: u64,
        pub seq: u64,
        /// Joint positions, rad: base, shoulder, elbow, wrist 1, wrist 2, wrist 3.
        pub q: [f64; ARM_JOINTS],
        /// Joint velocities, rad/s.
        pub qd: [f64; ARM_JOINTS],
        /// TCP pose in the base frame: x, y, z in m, rotation vector in rad.
        pub tcp_pose: [f64; 6],
        /// Force (N) and torque (N m) at the wrist.
        pub wrench: [f64; 6],
    }
}

payload! {
    /// Phases of one grasp trial, in the order they happen.
    pub enum TrialPhase {
        #[default]
        Start,
        Approach,
        /// Fingers closed in the pile: the moment of the decision estimate.
        Closed,
        Lift,
        Settled,
        End,
        /// A label given or corrected after the end (e.g. by an operator).
        Label,
    }
}

payload! {
    /// The kind of object in the pile.
    pub enum ObjectKind {
        #[default]
        Ball,
        Cube,
        /// A light, grippy foam cube: with the `bh8-real` sensor profile,
        /// the stand-in for the paper's real-system target domain.
        FoamCube,
    }
}

payload! {
    /// Who says how many objects stayed in the hand.
    pub enum LabelSource {
        #[default]
        Sim,
        Operator,
        /// A weighing: the wrist's vertical force before and after the
        /// lift over the object's weight (`handful trials run --label
        /// weigh`).
        Weighed,
    }
}

payload! {
    /// The hand pose set before closing, and where the wrist goes.
    pub struct PreGrasp {
        /// Spread angle, rad.
        pub spread: f64,
        /// Inner-link target of F1, F2, F3, rad.
        pub fingers: [f64; 3],
        /// Wrist (TCP) pose at the grasp: x, y, z in m, rotation vector in rad.
        pub wrist_pose: [f64; 6],
    }
}

message! {
    /// A trial's phase change, with its ground truth.
    topic: TrialEvent, name: "handful.TrialEvent", version: 1, type_name: "handful.TrialEvent/v1";
    pub struct TrialEvent {
        pub stamp_ns: u64,
        pub trial_id: u64,
        pub phase: TrialPhase,
        pub pre_grasp: PreGrasp,
        pub object_kind: ObjectKind,
        /// Objects in the pile at the start of the trial.
        pub pile_count: u32,
        /// Objects that stayed in the hand; set on `end` and `label`.
        pub label: Maybe<u32>,
        pub source: LabelSource,
    }
}

payload! {
    /// The estimation methods.
    pub enum Method {
        #[default]
        Force,
        Volume,
        Naive,
        Encoder,
        EncoderRegression,
        Ensemble,
        /// Ours (docs/estimators.md): the before-lift inputs, the wrist
        /// wrench and the closing phase's time series into one calibrated
        /// classifier.
        Closing,
    }
}

message! {
    /// How many objects a method expects to stay in the hand.
    topic: EstimateCount, name: "handful.CountEstimate", version: 1, type_name: "handful.CountEstimate/v1";
    pub struct CountEstimate {
        /// Stamp of the HandState this answers (sensor time).
        pub stamp_ns: u64,
        pub trial_id: u64,
        /// `seq` of the HandState this answers.
        pub hand_seq: u64,
        pub method: Method,
        /// Version of the model that produced it.
        pub model: FixedStr<32>,
        /// Probabilities of 0, 1, 2, 3 and >= 4 objects.
        pub probs: [f64; COUNT_CLASSES],
        /// The estimated count (4 means "4 or more").
        pub count: u32,
        /// Expected count under `probs` (or the regression output).
        pub expected: f64,
        /// Grasp-volume upper bound on the count, where known.
        pub volume_bound: Maybe<f64>,
        /// From the input's stamp to this estimate's publication, ns.
        pub latency_ns: u64,
        /// False when the inputs did not allow an estimate.
        pub valid: bool,
        /// The estimate at the trial's `closed` phase, the one a policy acts on.
        pub decision: bool,
    }
}

payload! {
    /// One object of the simulated pile.
    pub struct SceneObject {
        pub id: u32,
        pub kind: ObjectKind,
        /// In contact with the hand only (no support from the pile or bin).
        pub held: bool,
        /// Diameter of a ball or edge of a cube, m.
        pub size: f64,
        /// Centre in the world frame, m.
        pub position: [f64; 3],
        /// Orientation quaternion x, y, z, w.
        pub orientation: [f64; 4],
    }
}

message! {
    /// Simulation ground truth for the viewer: the bin and every object.
    topic: SimScene, name: "handful.SceneState", version: 1, type_name: "handful.SceneState/v1";
    pub struct SceneState {
        pub stamp_ns: u64,
        pub seq: u64,
        pub trial_id: u64,
        /// Inner size of the bin, m.
        pub bin_size: [f64; 3],
        /// Centre of the bin's floor in the world frame, m.
        pub bin_origin: [f64; 3],
        pub objects: BoundedVec<SceneObject, MAX_SCENE_OBJECTS>,
    }
}

payload! {
    /// A pick protocol of the multi-object grasping benchmark.
    pub enum PickProtocol {
        /// Only pick once: one lift must hold exactly the goal.
        #[default]
        Opo,
        /// Accurate pick-transferring: move exactly the goal to a second
        /// bin, over as many rounds as needed.
        Apt,
        /// Pick-transferring all: empty the bin into the second one.
        Pta,
    }
}

payload! {
    /// Why a pick protocol's trial ended short of its goal.
    pub enum PickStop {
        /// It did not (still going, or the goal was met or missed by
        /// count).
        #[default]
        None,
        /// The most rounds a trial may take were used.
        Rounds,
        /// Fewer objects were left in the bin than the round wanted.
        PileEmpty,
        /// A round's decision did not come in time, again: the round was
        /// aborted (the hand opened without lifting).
        NoDecision,
    }
}

message! {
    /// One round of a pick protocol (one grasp and lift, with its
    /// re-grasps and releases) and what it came to, sent by the bridge
    /// running the protocol once the round's trial has ended. The recorder
    /// writes each as a `handful.pick` record too (docs/format.md).
    topic: PickRound, name: "handful.PickRound", version: 1, type_name: "handful.PickRound/v1";
    pub struct PickRound {
        /// The round's end (its trial's `end` event).
        pub stamp_ns: u64,
        /// The round's trial id: its messages'.
        pub trial_id: u64,
        pub protocol: PickProtocol,
        /// OPO: objects to hold; APT: to move; PTA: objects in the bin.
        pub goal: u32,
        /// APT and PTA: objects wanted per round.
        pub per_round: u32,
        /// The policy's name (`handful pick --policy`).
        pub policy: FixedStr<16>,
        /// The protocol's trial this round belongs to, and the round in it
        /// (from 0).
        pub trial: u64,
        pub round: u32,
        /// Objects this round wanted.
        pub want: u32,
        /// Objects in the hand after the lift and hold.
        pub held: u32,
        /// Whether the hand carried to the second bin (false: it opened
        /// over the first, or the protocol does not carry).
        pub carried: bool,
        /// Objects that came to rest in the second bin, and outside both.
        pub transferred: u32,
        pub lost: u32,
        pub regrasps: u32,
        pub releases: u32,
        /// Decisions that did not come in time in this round.
        pub late_decisions: u32,
        /// The round ended without a lift: its decision never came.
        pub aborted: bool,
        /// The trial's count after this round (OPO: held; APT, PTA: moved).
        pub trial_count: u32,
        /// Set on the trial's last round, with whether it met the goal and,
        /// if it stopped short, why.
        pub trial_done: bool,
        pub trial_success: bool,
        pub trial_stopped: PickStop,
    }
}

/// What the rest of the system needs to know of a message type without
/// being generic over it.
#[derive(Clone, Copy, Debug)]
pub struct MessageInfo {
    pub topic: Topic,
    pub schema_name: &'static str,
    pub schema_version: u32,
    pub size: usize,
    pub align: usize,
    pub zero_copy_type_name: fn() -> &'static str,
    pub json_schema: fn() -> serde_json::Value,
}

impl MessageInfo {
    pub fn of<M: Message>() -> Self {
        MessageInfo {
            topic: M::TOPIC,
            schema_name: M::SCHEMA_NAME,
            schema_version: M::SCHEMA_VERSION,
            size: std::mem::size_of::<M>(),
            align: std::mem::align_of::<M>(),
            zero_copy_type_name: M::zero_copy_type_name,
            json_schema: M::message_schema,
        }
    }

    pub fn schema_id(&self) -> String {
        schema_id(self.schema_name, self.schema_version)
    }

    /// The message type carried on `topic`.
    pub fn for_topic(topic: Topic) -> MessageInfo {
        messages()
            .into_iter()
            .find(|m| m.topic == topic)
            .expect("every topic has a message type (tested)")
    }
}

/// The list of message types, written once: [`messages`] and
/// [`AnyMessage`] (with its topic, stamp, JSON decoding and conversions)
/// are generated from it, so a new message is one line here.
macro_rules! all_messages {
    ($( $(#[$vmeta:meta])* $variant:ident($payload:ty) = $msg:ident ),* $(,)?) => {
        /// How many message types there are (one per topic).
        pub const MESSAGE_TYPES: usize = [$(stringify!($msg)),*].len();

        /// Every message type, one per topic.
        pub fn messages() -> [MessageInfo; MESSAGE_TYPES] {
            [$(MessageInfo::of::<$msg>()),*]
        }

        /// One message of any topic, by value. What a reader of several
        /// topics hands on (the bus reader, a trial log's reader, a
        /// trial's buffer). The scene, 20 KiB against the others' 1 KiB,
        /// is boxed.
        #[allow(clippy::large_enum_variant)]
        #[derive(Clone, Debug, PartialEq)]
        pub enum AnyMessage {
            $( $(#[$vmeta])* $variant($payload) ),*
        }

        impl AnyMessage {
            /// The topic it travels on.
            pub fn topic(&self) -> Topic {
                match self {
                    $( AnyMessage::$variant(_) => <$msg as Message>::TOPIC ),*
                }
            }

            /// Its sensor time, ns since the Unix epoch.
            pub fn stamp_ns(&self) -> u64 {
                match self {
                    $( AnyMessage::$variant(m) => m.stamp_ns() ),*
                }
            }

            /// Decodes the JSON form of a message of `topic`.
            pub fn from_json(topic: Topic, bytes: &[u8]) -> serde_json::Result<AnyMessage> {
                $(
                    if topic == <$msg as Message>::TOPIC {
                        return serde_json::from_slice::<$msg>(bytes).map(AnyMessage::from);
                    }
                )*
                unreachable!("every topic has a message type (tested)")
            }

            /// The JSON form (what travels on Zenoh and is stored in MCAP).
            pub fn to_json(&self) -> Vec<u8> {
                match self {
                    $( AnyMessage::$variant(m) => serde_json::to_vec(&*m) ),*
                }
                .expect("messages serialise")
            }
        }

        $(
            impl From<$msg> for AnyMessage {
                fn from(m: $msg) -> Self {
                    AnyMessage::$variant(m.into())
                }
            }
        )*
    };
}

all_messages! {
    Hand(HandState) = HandState,
    Arm(ArmState) = ArmState,
    Event(TrialEvent) = TrialEvent,
    Estimate(CountEstimate) = CountEstimate,
    Scene(Box<SceneState>) = SceneState,
    Pick(PickRound) = PickRound,
}

impl AnyMessage {
    /// Where it goes in a stream of many topics: by stamp, and at one
    /// stamp in [`Topic::tie_rank`]'s order.
    pub fn order_key(&self) -> (u64, u8) {
        (self.stamp_ns(), self.topic().tie_rank())
    }
}

/// Writes every message's JSON Schema as `<schema name>.schema.json` into
/// `dir`, for tools that want files (Foxglove, jsonschema, editors).
pub fn write_json_schemas(dir: &std::path::Path) -> std::io::Result<Vec<std::path::PathBuf>> {
    std::fs::create_dir_all(dir)?;
    messages()
        .iter()
        .map(|m| {
            let path = dir.join(format!("{}.schema.json", m.schema_name));
            let text = serde_json::to_string_pretty(&(m.json_schema)())?;
            std::fs::write(&path, text + "\n")?;
            Ok(path)
        })
        .collect()
}

#[cfg(test)]
mod tests;

impl Method {
    pub const ALL: [Method; 7] = [
        Method::Force,
        Method::Volume,
        Method::Naive,
        Method::Encoder,
        Method::EncoderRegression,
        Method::Ensemble,
        Method::Closing,
    ];

    /// The name in JSON, on the command line (`--methods`) and in reports.
    pub const fn name(self) -> &'static str {
        match self {
            Method::Force => "force",
            Method::Volume => "volume",
            Method::Naive => "naive",
            Method::Encoder => "encoder",
            Method::EncoderRegression => "encoder_regression",
            Method::Ensemble => "ensemble",
            Method::Closing => "closing",
        }
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                let known: Vec<&str> = Method::ALL.iter().map(|m| m.name()).collect();
                format!("unknown method {s:?} (known: {})", known.join(", "))
            })
    }
}

impl PickProtocol {
    pub const ALL: [PickProtocol; 3] = [PickProtocol::Opo, PickProtocol::Apt, PickProtocol::Pta];

    /// The name on the command line and in records.
    pub fn name(self) -> &'static str {
        match self {
            PickProtocol::Opo => "opo",
            PickProtocol::Apt => "apt",
            PickProtocol::Pta => "pta",
        }
    }
}

impl std::str::FromStr for PickProtocol {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        PickProtocol::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| format!("unknown protocol {s:?} (known: opo, apt, pta)"))
    }
}

impl PickStop {
    /// The name in records and reports ("" for none).
    pub fn name(self) -> &'static str {
        match self {
            PickStop::None => "",
            PickStop::Rounds => "rounds",
            PickStop::PileEmpty => "pile empty",
            PickStop::NoDecision => "no decision",
        }
    }
}

impl ObjectKind {
    pub const ALL: [ObjectKind; 3] = [ObjectKind::Ball, ObjectKind::Cube, ObjectKind::FoamCube];

    pub fn name(self) -> &'static str {
        match self {
            ObjectKind::Ball => "ball",
            ObjectKind::Cube => "cube",
            ObjectKind::FoamCube => "foam-cube",
        }
    }

    /// The kind whose simulated first pass chooses this kind's
    /// pre-grasps: itself, except foam cubes, which take the simulated
    /// cubes' (as the paper's real system took the pre-grasps its
    /// simulated cube pass selected).
    pub fn first_pass_kind(self) -> ObjectKind {
        match self {
            ObjectKind::FoamCube => ObjectKind::Cube,
            k => k,
        }
    }

    /// Whether the object is a sphere (else a cube).
    pub fn is_sphere(self) -> bool {
        self == ObjectKind::Ball
    }

    /// The default ball diameter or cube edge, m (docs/simulator.md): the
    /// simulator's default and the volume bound's unless configured.
    pub fn nominal_size(self) -> f64 {
        match self {
            ObjectKind::Ball => 0.040,
            ObjectKind::Cube => 0.025,
            ObjectKind::FoamCube => 0.030,
        }
    }

    /// Volume of one object of `size` (diameter or edge), m^3.
    pub fn volume_of(self, size: f64) -> f64 {
        if self.is_sphere() {
            std::f64::consts::PI / 6.0 * size.powi(3)
        } else {
            size.powi(3)
        }
    }
}

impl std::str::FromStr for ObjectKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        ObjectKind::ALL
            .into_iter()
            .find(|k| k.name() == s || k.name().replace('-', "_") == s)
            .ok_or_else(|| format!("unknown object kind {s:?} (known: ball, cube, foam-cube)"))
    }
}
