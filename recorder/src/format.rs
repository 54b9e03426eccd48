//! The trial-log format: what an MCAP file written by handful holds and how
//! it is named. docs/format.md is the prose version of this module.

use std::collections::BTreeMap;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use handful_core::msg::{LabelSource, ObjectKind, PickRound, PreGrasp, TrialEvent};
use handful_core::topic::RobotName;

/// Bumped on any change a reader must know about; readers accept every
/// version up to theirs.
pub const FORMAT_VERSION: u32 = 1;
/// The MCAP header's profile.
pub const PROFILE: &str = "handful";
/// Message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "json";
/// Schema encoding of every schema.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// File-level metadata record.
pub const SESSION_METADATA: &str = "handful.session";
/// One per trial (the last one for a trial id wins).
pub const TRIAL_METADATA: &str = "handful.trial";
/// One per run of messages the recorder knows it did not get.
pub const GAP_METADATA: &str = "handful.gap";
/// One per round of a pick protocol ([`pick_metadata`]).
pub const PICK_METADATA: &str = "handful.pick";

/// The `handful.pick` record of a pick round, with the pile its trial
/// grasped in where known: every field of the message by name (numbers
/// and `true`/`false` as text), the protocol and the trial's stop by name.
pub fn pick_metadata(
    r: &PickRound,
    robot: &RobotName,
    pile: Option<&str>,
) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    let mut put = |k: &str, v: String| {
        m.insert(k.to_string(), v);
    };
    put("robot", robot.to_string());
    put("protocol", r.protocol.name().to_string());
    put("goal", r.goal.to_string());
    put("per_round", r.per_round.to_string());
    put("policy", r.policy.to_string());
    put("trial", r.trial.to_string());
    put("round", r.round.to_string());
    put("trial_id", r.trial_id.to_string());
    put("pile", pile.unwrap_or("").to_string());
    put("want", r.want.to_string());
    put("held", r.held.to_string());
    put("carried", r.carried.to_string());
    put("transferred", r.transferred.to_string());
    put("lost", r.lost.to_string());
    put("regrasps", r.regrasps.to_string());
    put("releases", r.releases.to_string());
    put("late_decisions", r.late_decisions.to_string());
    put("aborted", r.aborted.to_string());
    put("trial_count", r.trial_count.to_string());
    put("trial_done", r.trial_done.to_string());
    put("trial_success", r.trial_success.to_string());
    put("trial_stopped", r.trial_stopped.name().to_string());
    m
}

#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    #[error("metadata {record}: missing key {key:?}")]
    MissingKey {
        record: &'static str,
        key: &'static str,
    },
    #[error("metadata {record}: key {key:?} = {value:?}: {why}")]
    BadValue {
        record: &'static str,
        key: &'static str,
        value: String,
        why: String,
    },
    #[error("file format version {found} is newer than this handful reads ({FORMAT_VERSION})")]
    TooNew { found: u32 },
}

fn get<'a>(
    m: &'a BTreeMap<String, String>,
    record: &'static str,
    key: &'static str,
) -> Result<&'a str, FormatError> {
    m.get(key)
        .map(String::as_str)
        .ok_or(FormatError::MissingKey { record, key })
}

fn parse<T: FromStr>(
    m: &BTreeMap<String, String>,
    record: &'static str,
    key: &'static str,
) -> Result<T, FormatError>
where
    T::Err: std::fmt::Display,
{
    let v = get(m, record, key)?;
    v.parse().map_err(|e: T::Err| FormatError::BadValue {
        record,
        key,
        value: v.to_string(),
        why: e.to_string(),
    })
}

fn json<T: for<'de> Deserialize<'de>>(
    m: &BTreeMap<String, String>,
    record: &'static str,
    key: &'static str,
) -> Result<T, FormatError> {
    let v = get(m, record, key)?;
    serde_json::from_str(v).map_err(|e| FormatError::BadValue {
        record,
        key,
        value: v.to_string(),
        why: e.to_string(),
    })
}

/// Who wrote the file, from where, with what.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SessionInfo {
    pub format_version: u32,
    pub handful_version: String,
    pub robot: RobotName,
    pub host: String,
    pub sensor_profile: String,
    pub seed: Option<u64>,
    /// Versions of the models whose estimates the file holds.
    pub models: Vec<String>,
}

impl SessionInfo {
    pub fn new(robot: RobotName, sensor_profile: &str, seed: Option<u64>) -> Self {
        SessionInfo {
            format_version: FORMAT_VERSION,
            handful_version: env!("CARGO_PKG_VERSION").to_string(),
            robot,
            host: host_name(),
            sensor_profile: sensor_profile.to_string(),
            seed,
            models: Vec::new(),
        }
    }

    pub fn to_metadata(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert("format_version".into(), self.format_version.to_string());
        m.insert("handful_version".into(), self.handful_version.clone());
        m.insert("robot".into(), self.robot.to_string());
        m.insert("host".into(), self.host.clone());
        m.insert("sensor_profile".into(), self.sensor_profile.clone());
        m.insert(
            "seed".into(),
            self.seed.map(|s| s.to_string()).unwrap_or_default(),
        );
        m.insert(
            "models".into(),
            serde_json::to_string(&self.models).expect("strings"),
        );
        m
    }

    pub fn from_metadata(m: &BTreeMap<String, String>) -> Result<Self, FormatError> {
        const R: &str = SESSION_METADATA;
        let format_version: u32 = parse(m, R, "format_version")?;
        if format_version > FORMAT_VERSION {
            return Err(FormatError::TooNew {
                found: format_version,
            });
        }
        let seed = match get(m, R, "seed")? {
            "" => None,
            _ => Some(parse(m, R, "seed")?),
        };
        Ok(SessionInfo {
            format_version,
            handful_version: get(m, R, "handful_version")?.to_string(),
            robot: parse(m, R, "robot")?,
            host: get(m, R, "host")?.to_string(),
            sensor_profile: get(m, R, "sensor_profile")?.to_string(),
            seed,
            models: json(m, R, "models")?,
        })
    }
}

/// The host's name, for the session record.
pub fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .ok()
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "unknown".into())
}

/// One trial's ground truth.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrialRecord {
    pub robot: RobotName,
    pub trial_id: u64,
    pub pre_grasp: PreGrasp,
    pub object_kind: ObjectKind,
    pub pile_count: u32,
    /// Objects that stayed in the hand; None until the trial is labelled.
    pub label: Option<u32>,
    pub label_source: LabelSource,
    pub start_ns: u64,
    pub end_ns: u64,
    /// The pile the trial grasped in, where the source names it (a
    /// simulated collection: unique within it and across seeds); None for
    /// a source that does not (a real bin) and in files written before the
    /// key existed.
    pub pile: Option<String>,
}

impl TrialRecord {
    /// A trial as its `start` event describes it.
    pub fn started(robot: RobotName, e: &TrialEvent) -> Self {
        TrialRecord {
            robot,
            trial_id: e.trial_id,
            pre_grasp: e.pre_grasp,
            object_kind: e.object_kind,
            pile_count: e.pile_count,
            label: e.label.get(),
            label_source: e.source,
            start_ns: e.stamp_ns,
            end_ns: e.stamp_ns,
            pile: None,
        }
    }

    pub fn to_metadata(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert("robot".into(), self.robot.to_string());
        m.insert("trial_id".into(), self.trial_id.to_string());
        m.insert(
            "pre_grasp".into(),
            serde_json::to_string(&self.pre_grasp).expect("numbers"),
        );
        m.insert("object_kind".into(), self.object_kind.name().into());
        m.insert("pile_count".into(), self.pile_count.to_string());
        m.insert(
            "label".into(),
            self.label.map(|l| l.to_string()).unwrap_or_default(),
        );
        m.insert(
            "label_source".into(),
            serde_json::to_value(self.label_source)
                .expect("enum")
                .as_str()
                .expect("a string")
                .to_string(),
        );
        m.insert("start_ns".into(), self.start_ns.to_string());
        m.insert("end_ns".into(), self.end_ns.to_string());
        if let Some(p) = &self.pile {
            m.insert("pile".into(), p.clone());
        }
        m
    }

    pub fn from_metadata(m: &BTreeMap<String, String>) -> Result<Self, FormatError> {
        const R: &str = TRIAL_METADATA;
        let label = match get(m, R, "label")? {
            "" => None,
            _ => Some(parse(m, R, "label")?),
        };
        let source = get(m, R, "label_source")?;
        Ok(TrialRecord {
            robot: parse(m, R, "robot")?,
            trial_id: parse(m, R, "trial_id")?,
            pre_grasp: json(m, R, "pre_grasp")?,
            object_kind: parse(m, R, "object_kind")?,
            pile_count: parse(m, R, "pile_count")?,
            label,
            label_source: serde_json::from_value(serde_json::Value::String(source.into()))
                .map_err(|e| FormatError::BadValue {
                    record: R,
                    key: "label_source",
                    value: source.into(),
                    why: e.to_string(),
                })?,
            start_ns: parse(m, R, "start_ns")?,
            end_ns: parse(m, R, "end_ns")?,
            pile: m.get("pile").filter(|p| !p.is_empty()).cloned(),
        })
    }
}

/// Chunk compression.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Compression {
    #[default]
    Zstd,
    Lz4,
    None,
}

impl FromStr for Compression {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "zstd" => Ok(Compression::Zstd),
            "lz4" => Ok(Compression::Lz4),
            "none" => Ok(Compression::None),
            _ => Err(format!(
                "unknown compression {s:?} (known: zstd, lz4, none)"
            )),
        }
    }
}

impl Compression {
    pub fn to_mcap(self) -> Option<mcap::Compression> {
        match self {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        }
    }
}

/// Messages a recorder knows it did not get: the source's seq on one
/// topic jumped (the link was down, a queue on the way dropped them). A
/// seq that starts again lower is a new source run, not a gap.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Gap {
    pub robot: RobotName,
    /// The topic path, e.g. hand/state.
    pub topic: String,
    /// The last seq received before the gap and the first after it.
    pub last_seq: u64,
    pub next_seq: u64,
    /// Their stamps: the gap's span in sensor time.
    pub from_ns: u64,
    pub to_ns: u64,
}

impl Gap {
    pub fn missing(&self) -> u64 {
        self.next_seq - self.last_seq - 1
    }

    pub fn to_metadata(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        m.insert("robot".into(), self.robot.to_string());
        m.insert("topic".into(), self.topic.clone());
        m.insert("last_seq".into(), self.last_seq.to_string());
        m.insert("next_seq".into(), self.next_seq.to_string());
        m.insert("missing".into(), self.missing().to_string());
        m.insert("from_ns".into(), self.from_ns.to_string());
        m.insert("to_ns".into(), self.to_ns.to_string());
        m
    }

    pub fn from_metadata(m: &BTreeMap<String, String>) -> Result<Self, FormatError> {
        const R: &str = GAP_METADATA;
        let g = Gap {
            robot: parse(m, R, "robot")?,
            topic: get(m, R, "topic")?.to_string(),
            last_seq: parse(m, R, "last_seq")?,
            next_seq: parse(m, R, "next_seq")?,
            from_ns: parse(m, R, "from_ns")?,
            to_ns: parse(m, R, "to_ns")?,
        };
        if g.next_seq <= g.last_seq {
            return Err(FormatError::BadValue {
                record: R,
                key: "next_seq",
                value: g.next_seq.to_string(),
                why: format!("not after last_seq {}", g.last_seq),
            });
        }
        Ok(g)
    }
}

#[cfg(test)]
mod gap_tests {
    use super::*;

    #[test]
    fn a_gap_survives_its_metadata_and_a_bad_one_is_named() {
        let g = Gap {
            robot: "r1".parse().unwrap(),
            topic: "hand/state".into(),
            last_seq: 41,
            next_seq: 45,
            from_ns: 1_000,
            to_ns: 17_000,
        };
        let m = g.to_metadata();
        assert_eq!(m["missing"], "3");
        assert_eq!(Gap::from_metadata(&m).unwrap(), g);
        let mut bad = m.clone();
        bad.insert("next_seq".into(), "41".into());
        let e = Gap::from_metadata(&bad).unwrap_err().to_string();
        assert!(e.contains("next_seq") && e.contains("41"), "{e}");
        let mut bad = m;
        bad.remove("topic");
        let e = Gap::from_metadata(&bad).unwrap_err().to_string();
        assert!(e.contains("topic"), "{e}");
    }
}
