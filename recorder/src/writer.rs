//! Writing trial logs.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use handful_core::msg::{
    AnyMessage, ArmState, CountEstimate, HandState, LabelSource, Message, MessageInfo, SceneState,
    TrialEvent, TrialPhase,
};
use handful_core::sink::MessageSink;
use handful_core::topic::{RobotName, Topic};

use crate::format::{
    Compression, SessionInfo, TrialRecord, MESSAGE_ENCODING, PROFILE, SCHEMA_ENCODING,
    SESSION_METADATA, TRIAL_METADATA,
};
use crate::foxglove::{self, FoxgloveScene};

#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("trial log {path}: {error}")]
    Create { path: String, error: std::io::Error },
    #[error("trial log {0} exists already: choose another name or move it away (nothing is overwritten)")]
    Exists(String),
    #[error("trial log: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("trial log: encoding a {schema} message: {error}")]
    Encode {
        schema: &'static str,
        error: serde_json::Error,
    },
}

/// Uncompressed bytes per chunk. A chunk is the unit a crash can lose
/// (an unfinished chunk is unreadable): 128 KiB is about a tenth of a second
/// of one robot at full rate, and still compresses well.
pub const CHUNK_SIZE: u64 = 128 * 1024;

/// The zstd level of every trial log: level 1 rather than zstd's default
/// 3 made `handful reestimate` (whose copy's compression is its largest
/// serial stage) 67,000-69,000 frames/s instead of 62,000-64,000, and the
/// 504-trial copy 80 MB instead of 82 (128 KiB chunks of JSON: the higher
/// level finds little more).
pub const ZSTD_LEVEL: u32 = 1;

/// Counts of what has been written.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct WriteStats {
    /// Messages of our own channels (the Foxglove scene not counted).
    pub messages: u64,
    pub trials: u64,
    pub gaps: u64,
}

/// Writes one MCAP trial log: a channel per robot and topic, JSON
/// messages with their JSON Schemas, a `handful.session` record, and a
/// `handful.trial` record for every trial as soon as it ends or is
/// relabelled.
pub struct TrialLogWriter<W: Write + Seek> {
    mcap: mcap::Writer<W>,
    session: SessionInfo,
    schemas: HashMap<Topic, u16>,
    /// Channel ids by topic, then robot and suffix (a few per topic:
    /// looked up without allocating a key per message).
    channels: HashMap<Topic, Vec<(RobotName, Option<String>, u16)>>,
    sequence: HashMap<u16, u32>,
    open: HashMap<(RobotName, u64), TrialRecord>,
    /// Piles named for trials ([`TrialLogWriter::name_pile`]).
    piles: HashMap<(RobotName, u64), String>,
    stats: WriteStats,
    /// The first error met through the `MessageSink` interface, which
    /// cannot return one; `finish` reports it.
    deferred: Option<WriteError>,
    /// Foxglove's 3D scene beside our channels, per robot (None: left
    /// out); its schemas and channels once written.
    foxglove: Option<HashMap<RobotName, FoxgloveScene>>,
    fox_schemas: Option<(u16, u16)>,
    fox_channels: HashMap<(RobotName, bool), u16>,
}

impl TrialLogWriter<BufWriter<File>> {
    /// Creates `path`; refuses if a file is there already.
    pub fn create(
        path: &Path,
        session: SessionInfo,
        compression: Compression,
    ) -> Result<Self, WriteError> {
        Self::create_with(path, session, compression, None)
    }

    /// [`TrialLogWriter::create`] with `compression_threads` zstd worker
    /// threads (None: the mcap crate's default, one per core; 0: on the
    /// writing thread). A chunk's compression is waited for when the
    /// chunk closes either way, so a writer that has a thread of its own
    /// (`handful reestimate`'s) saves the hand-over by compressing there.
    pub fn create_with(
        path: &Path,
        session: SessionInfo,
        compression: Compression,
        compression_threads: Option<u32>,
    ) -> Result<Self, WriteError> {
        // Never over an existing recording: what is recorded stays.
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(|error| match error.kind() {
                std::io::ErrorKind::AlreadyExists => WriteError::Exists(path.display().to_string()),
                _ => WriteError::Create {
                    path: path.display().to_string(),
                    error,
                },
            })?;
        Self::new_with(
            BufWriter::new(file),
            session,
            compression,
            compression_threads,
        )
    }
}

impl<W: Write + Seek> TrialLogWriter<W> {
    pub fn new(w: W, session: SessionInfo, compression: Compression) -> Result<Self, WriteError> {
        Self::new_with(w, session, compression, None)
    }

    fn new_with(
        w: W,
        session: SessionInfo,
        compression: Compression,
        compression_threads: Option<u32>,
    ) -> Result<Self, WriteError> {
        let mut options = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(format!("handful {}", env!("CARGO_PKG_VERSION")))
            .compression(compression.to_mcap())
            .chunk_size(Some(CHUNK_SIZE));
        if let Some(n) = compression_threads {
            options = options.compression_threads(n);
        }
        if compression == Compression::Zstd {
            options = options.compression_level(ZSTD_LEVEL);
        }
        let mut mcap = options.create(w)?;
        mcap.write_metadata(&mcap::records::Metadata {
            name: SESSION_METADATA.into(),
            metadata: session.to_metadata(),
        })?;
        Ok(TrialLogWriter {
            mcap,
            session,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequence: HashMap::new(),
            open: HashMap::new(),
            piles: HashMap::new(),
            stats: WriteStats::default(),
            deferred: None,
            foxglove: Some(HashMap::new()),
            fox_schemas: None,
            fox_channels: HashMap::new(),
        })
    }

    /// Whether the log carries Foxglove's 3D scene (`crate::foxglove`)
    /// beside our channels: on unless turned off here, before the first
    /// message.
    pub fn set_foxglove(&mut self, on: bool) {
        self.foxglove = on.then(HashMap::new);
    }

    pub fn session(&self) -> &SessionInfo {
        &self.session
    }

    pub fn stats(&self) -> &WriteStats {
        &self.stats
    }

    fn channel(
        &mut self,
        robot: &RobotName,
        topic: Topic,
        suffix: Option<&str>,
    ) -> Result<u16, WriteError> {
        let known = self.channels.get(&topic).and_then(|v| {
            v.iter()
                .find(|(r, s, _)| r == robot && s.as_deref() == suffix)
        });
        if let Some((_, _, id)) = known {
            return Ok(*id);
        }
        let info = MessageInfo::for_topic(topic);
        let schema = match self.schemas.get(&topic) {
            Some(id) => *id,
            None => {
                let text = serde_json::to_vec(&(info.json_schema)()).expect("schemas serialise");
                let id = self
                    .mcap
                    .add_schema(info.schema_name, SCHEMA_ENCODING, &text)?;
                self.schemas.insert(topic, id);
                id
            }
        };
        let mut meta = BTreeMap::new();
        meta.insert("robot".to_string(), robot.to_string());
        meta.insert(
            "schema_version".to_string(),
            info.schema_version.to_string(),
        );
        let name = match suffix {
            Some(s) => {
                meta.insert("source".to_string(), s.to_string());
                format!("{}/{s}", topic.key(robot))
            }
            None => topic.key(robot),
        };
        let id = self
            .mcap
            .add_channel(schema, &name, MESSAGE_ENCODING, &meta)?;
        self.channels.entry(topic).or_default().push((
            robot.clone(),
            suffix.map(str::to_string),
            id,
        ));
        Ok(id)
    }

    /// Writes one message of `robot`, stamped with its sensor time.
    pub fn write<M: Message>(&mut self, robot: &RobotName, m: &M) -> Result<(), WriteError> {
        self.write_on(robot, None, m)
    }

    /// Writes one message on its topic's channel, or with `suffix` on a
    /// channel of its own, `handful/<robot>/<topic>/<suffix>` (re-estimates
    /// under their model's version; readers of the trial-log format skip
    /// such channels, the `source` channel metadata names them).
    pub fn write_on<M: Message>(
        &mut self,
        robot: &RobotName,
        suffix: Option<&str>,
        m: &M,
    ) -> Result<(), WriteError> {
        let data = serde_json::to_vec(m).map_err(|error| WriteError::Encode {
            schema: M::SCHEMA_NAME,
            error,
        })?;
        self.put(robot, M::TOPIC, suffix, m.stamp_ns(), &data)?;
        if self.foxglove.is_some() && suffix.is_none() {
            let any = m as &dyn std::any::Any;
            if let Some(h) = any.downcast_ref::<HandState>() {
                self.fox_hand(robot, h)?;
            } else if let Some(a) = any.downcast_ref::<ArmState>() {
                self.fox_arm(robot, a)?;
            } else if let Some(s) = any.downcast_ref::<SceneState>() {
                self.fox_scene(robot, s)?;
            }
        }
        Ok(())
    }

    /// Writes a message already in its stored form (the JSON bytes of a
    /// `topic` message, as a reader's `RawMessage` holds them), stamped
    /// `stamp_ns`: a copy keeps a recording's bytes as they were, without
    /// decoding and encoding them again (only the Foxglove scene, when on,
    /// decodes the hand, arm and scene states). The caller vouches that
    /// `data` is a `topic` message.
    pub fn write_encoded(
        &mut self,
        robot: &RobotName,
        topic: Topic,
        suffix: Option<&str>,
        stamp_ns: u64,
        data: &[u8],
    ) -> Result<(), WriteError> {
        self.put(robot, topic, suffix, stamp_ns, data)?;
        if self.foxglove.is_none() || suffix.is_some() {
            return Ok(());
        }
        // A message that does not decode is copied as it is, without its
        // scene.
        match topic {
            Topic::HandState => match serde_json::from_slice::<HandState>(data) {
                Ok(h) => self.fox_hand(robot, &h),
                Err(_) => Ok(()),
            },
            Topic::ArmState => match serde_json::from_slice::<ArmState>(data) {
                Ok(a) => self.fox_arm(robot, &a),
                Err(_) => Ok(()),
            },
            Topic::SimScene => match serde_json::from_slice::<SceneState>(data) {
                Ok(s) => self.fox_scene(robot, &s),
                Err(_) => Ok(()),
            },
            _ => Ok(()),
        }
    }

    fn fox_hand(&mut self, robot: &RobotName, h: &HandState) -> Result<(), WriteError> {
        let (transforms, scene) = self.fox_of(robot).hand(h);
        self.write_foxglove_encoded(robot, false, h.stamp_ns, &transforms)?;
        match scene {
            Some(s) => self.write_foxglove_encoded(robot, true, h.stamp_ns, &s),
            None => Ok(()),
        }
    }

    fn fox_arm(&mut self, robot: &RobotName, a: &ArmState) -> Result<(), WriteError> {
        let transforms = self.fox_of(robot).arm_transforms(a);
        self.write_foxglove_encoded(robot, false, a.stamp_ns, &transforms)
    }

    fn fox_scene(&mut self, robot: &RobotName, s: &SceneState) -> Result<(), WriteError> {
        let scene = self.fox_of(robot).scene(s);
        self.write_foxglove_encoded(robot, true, s.stamp_ns, &scene)
    }

    fn fox_of(&mut self, robot: &RobotName) -> &mut FoxgloveScene {
        self.foxglove
            .get_or_insert_with(HashMap::new)
            .entry(robot.clone())
            .or_default()
    }

    /// Writes an encoded message on the robot's Foxglove scene (`scene`)
    /// or transforms channel: one drawn here, or one stored elsewhere (a
    /// copy keeps a recording's scene rather than drawing it again).
    pub fn write_foxglove_encoded(
        &mut self,
        robot: &RobotName,
        scene: bool,
        stamp_ns: u64,
        data: &[u8],
    ) -> Result<(), WriteError> {
        let channel_id = match self.fox_channels.get(&(robot.clone(), scene)) {
            Some(id) => *id,
            None => {
                let (transforms_schema, scene_schema) = match self.fox_schemas {
                    Some(ids) => ids,
                    None => {
                        let ids = (
                            self.mcap.add_schema(
                                foxglove::TRANSFORMS_SCHEMA,
                                SCHEMA_ENCODING,
                                foxglove::TRANSFORMS_JSON_SCHEMA.as_bytes(),
                            )?,
                            self.mcap.add_schema(
                                foxglove::SCENE_SCHEMA,
                                SCHEMA_ENCODING,
                                foxglove::SCENE_JSON_SCHEMA.as_bytes(),
                            )?,
                        );
                        self.fox_schemas = Some(ids);
                        ids
                    }
                };
                let (schema, path) = if scene {
                    (scene_schema, foxglove::SCENE_PATH)
                } else {
                    (transforms_schema, foxglove::TRANSFORMS_PATH)
                };
                let mut meta = BTreeMap::new();
                meta.insert("robot".to_string(), robot.to_string());
                let name = format!("{}/{robot}/{path}", handful_core::topic::PREFIX);
                let id = self
                    .mcap
                    .add_channel(schema, &name, MESSAGE_ENCODING, &meta)?;
                self.fox_channels.insert((robot.clone(), scene), id);
                id
            }
        };
        self.put_on(channel_id, stamp_ns, data)
    }

    fn put(
        &mut self,
        robot: &RobotName,
        topic: Topic,
        suffix: Option<&str>,
        stamp_ns: u64,
        data: &[u8],
    ) -> Result<(), WriteError> {
        let channel_id = self.channel(robot, topic, suffix)?;
        self.put_on(channel_id, stamp_ns, data)?;
        self.stats.messages += 1;
        Ok(())
    }

    fn put_on(&mut self, channel_id: u16, stamp_ns: u64, data: &[u8]) -> Result<(), WriteError> {
        let seq = self.sequence.entry(channel_id).or_insert(0);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: *seq,
            log_time: stamp_ns,
            publish_time: stamp_ns,
        };
        *seq = seq.wrapping_add(1);
        self.mcap.write_to_known_channel(&header, data)?;
        Ok(())
    }

    /// Writes a message of any topic as it is (an event without touching
    /// its trial's record, as a copy of a log does: see
    /// [`Self::write_event`]).
    pub fn write_any(&mut self, robot: &RobotName, m: &AnyMessage) -> Result<(), WriteError> {
        match m {
            AnyMessage::Hand(m) => self.write(robot, m),
            AnyMessage::Arm(m) => self.write(robot, m),
            AnyMessage::Event(m) => self.write(robot, m),
            AnyMessage::Estimate(m) => self.write(robot, m),
            AnyMessage::Scene(m) => self.write(robot, m.as_ref()),
            AnyMessage::Pick(m) => self.write(robot, m),
        }
    }

    /// Writes a message as a recording does: an event through
    /// [`Self::write_event`] (its trial's record kept up to date), a pick
    /// round with its `handful.pick` record, any other as it is.
    pub fn record(&mut self, robot: &RobotName, m: &AnyMessage) -> Result<(), WriteError> {
        match m {
            AnyMessage::Event(e) => self.write_event(robot, e),
            AnyMessage::Pick(r) => {
                self.write(robot, r)?;
                let pile = self.piles.get(&(robot.clone(), r.trial_id)).cloned();
                let meta = crate::format::pick_metadata(r, robot, pile.as_deref());
                self.write_metadata(crate::format::PICK_METADATA, meta)
            }
            other => self.write_any(robot, other),
        }
    }

    /// Writes a trial event and keeps the trial's record up to date: the
    /// `handful.trial` record goes out at `end` and again at every `label`.
    pub fn write_event(&mut self, robot: &RobotName, e: &TrialEvent) -> Result<(), WriteError> {
        self.write(robot, e)?;
        let key = (robot.clone(), e.trial_id);
        let pile = self.piles.get(&key).cloned();
        let rec = self
            .open
            .entry(key)
            .or_insert_with(|| TrialRecord::started(robot.clone(), e));
        if rec.pile.is_none() {
            rec.pile = pile;
        }
        rec.end_ns = rec.end_ns.max(e.stamp_ns);
        // An operator's label wins over the simulator's, whichever comes
        // first (an operator may label while the trial still runs).
        let overrides_operator =
            rec.label_source == LabelSource::Operator && e.source != LabelSource::Operator;
        if e.label.get().is_some() && !(overrides_operator && rec.label.is_some()) {
            rec.label = e.label.get();
            rec.label_source = e.source;
        }
        if matches!(e.phase, TrialPhase::End | TrialPhase::Label) {
            let rec = rec.clone();
            self.write_trial(&rec)?;
        }
        Ok(())
    }

    /// Names the pile a trial grasps in: its `handful.trial` record
    /// carries it (key `pile`). Call before the trial's events.
    pub fn name_pile(&mut self, robot: &RobotName, trial_id: u64, pile: &str) {
        self.piles
            .insert((robot.clone(), trial_id), pile.to_string());
    }

    /// Writes a trial's ground-truth record now.
    pub fn write_trial(&mut self, rec: &TrialRecord) -> Result<(), WriteError> {
        self.mcap.write_metadata(&mcap::records::Metadata {
            name: TRIAL_METADATA.into(),
            metadata: rec.to_metadata(),
        })?;
        self.stats.trials += 1;
        Ok(())
    }

    /// Writes a metadata record of another kind (`name`, e.g.
    /// [`crate::format::PICK_METADATA`]) now.
    pub fn write_metadata(
        &mut self,
        name: &str,
        metadata: std::collections::BTreeMap<String, String>,
    ) -> Result<(), WriteError> {
        self.mcap.write_metadata(&mcap::records::Metadata {
            name: name.into(),
            metadata,
        })?;
        Ok(())
    }

    /// Marks messages known not to have arrived.
    pub fn write_gap(&mut self, gap: &crate::format::Gap) -> Result<(), WriteError> {
        self.mcap.write_metadata(&mcap::records::Metadata {
            name: crate::format::GAP_METADATA.into(),
            metadata: gap.to_metadata(),
        })?;
        self.stats.gaps += 1;
        Ok(())
    }

    /// Writes the summary and indexes and closes the file.
    pub fn finish(mut self) -> Result<WriteStats, WriteError> {
        if let Some(e) = self.deferred.take() {
            return Err(e);
        }
        self.mcap.finish()?;
        Ok(self.stats)
    }

    /// Writes a message of the session's robot, keeping the first error.
    fn write_own<M: Message>(&mut self, m: &M) {
        let robot = self.session.robot.clone();
        let r = self.write(&robot, m);
        self.defer(r);
    }

    fn defer(&mut self, r: Result<(), WriteError>) {
        if let Err(e) = r {
            tracing::error!("{e}");
            self.deferred.get_or_insert(e);
        }
    }
}

/// Every message of the session's robot goes to the file.
impl<W: Write + Seek> MessageSink for TrialLogWriter<W> {
    fn hand_state(&mut self, m: &HandState) {
        self.write_own(m);
    }
    fn arm_state(&mut self, m: &ArmState) {
        self.write_own(m);
    }
    fn trial_event(&mut self, m: &TrialEvent) {
        let robot = self.session.robot.clone();
        let r = self.write_event(&robot, m);
        self.defer(r);
    }
    fn count_estimate(&mut self, m: &CountEstimate) {
        self.write_own(m);
    }
    fn scene_state(&mut self, m: &SceneState) {
        self.write_own(m);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use handful_core::fixed::Maybe;

    #[test]
    fn an_operator_label_wins_over_the_simulators_in_either_order() {
        let robot: RobotName = "r1".parse().unwrap();
        let session = SessionInfo::new(robot.clone(), "ideal", None);
        let mut w =
            TrialLogWriter::new(std::io::Cursor::new(Vec::new()), session, Compression::None)
                .unwrap();
        let event = |trial_id, phase, label, source| TrialEvent {
            trial_id,
            phase,
            label: Maybe::some(label),
            source,
            ..TrialEvent::default()
        };
        // Early: the operator labels trial 0 while it runs.
        w.write_event(
            &robot,
            &event(0, TrialPhase::Label, 2, LabelSource::Operator),
        )
        .unwrap();
        w.write_event(&robot, &event(0, TrialPhase::End, 0, LabelSource::Sim))
            .unwrap();
        // Late: trial 1 ends, then the operator labels it.
        w.write_event(&robot, &event(1, TrialPhase::End, 1, LabelSource::Sim))
            .unwrap();
        w.write_event(
            &robot,
            &event(1, TrialPhase::Label, 3, LabelSource::Operator),
        )
        .unwrap();
        for (trial, want) in [(0, 2), (1, 3)] {
            let rec = &w.open[&(robot.clone(), trial)];
            assert_eq!(rec.label, Some(want), "trial {trial}");
            assert_eq!(rec.label_source, LabelSource::Operator);
        }
        // A sim label alone stands.
        w.write_event(&robot, &event(2, TrialPhase::End, 1, LabelSource::Sim))
            .unwrap();
        assert_eq!(w.open[&(robot.clone(), 2)].label, Some(1));
    }
}
