//! `handful export --format ros2bag`: a trial log as a rosbag2 bag, the
//! directory ROS 2's `ros2 bag` reads: `metadata.yaml` and one MCAP file
//! of the `ros2` profile, each topic's schema its `.msg` definitions
//! (`ros2msg`) and each message CDR (`cdr`). What each of our messages
//! becomes is `handful_core::ros2`'s one mapping.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use serde::Serialize;

use handful_core::msg::AnyMessage;
use handful_core::ros2::{self, RosType};

use crate::reader::{scan_file_raw_suffixed, ReadError};

/// The QoS a bag says its topics were offered with: reliable, volatile,
/// keep the last 10, durations left at the middleware's default.
const QOS: &str = "- history: 1\n  depth: 10\n  reliability: 1\n  durability: 2\n  deadline:\n    sec: 0\n    nsec: 0\n  lifespan:\n    sec: 0\n    nsec: 0\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n  avoid_ros_namespace_conventions: false\n";

/// The rosbag2 metadata version written (the one with per-file entries
/// and no type hashes, which every rosbag2 since reads).
const METADATA_VERSION: u32 = 5;

#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error("{0} exists: a bag is written into a new directory")]
    Exists(String),
    #[error("{first} and {second} would both be the bag {bag}: logs of one export need distinct file names")]
    SameName {
        first: String,
        second: String,
        bag: String,
    },
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error("{path}: {why}")]
    Io { path: String, why: String },
    #[error("{path}: a message of {topic} does not decode: {why}")]
    Decode {
        path: String,
        topic: String,
        why: String,
    },
    #[error("writing {path}: {why}")]
    Write { path: String, why: String },
}

/// One topic of a bag.
#[derive(Clone, Debug, Serialize, PartialEq, Eq)]
pub struct BagTopic {
    #[serde(rename = "type")]
    pub ty: String,
    pub messages: u64,
}

/// What an export wrote.
#[derive(Clone, Debug, Serialize)]
pub struct BagReport {
    pub input: String,
    pub bag: String,
    /// Our messages read, and the ROS 2 messages written from them.
    pub read: u64,
    pub messages: u64,
    /// Messages with no ROS 2 counterpart (scene, pick rounds).
    pub left_out: u64,
    pub topics: BTreeMap<String, BagTopic>,
    /// What was wrong with the log (a file that ends early is exported up
    /// to its last whole chunk, and says so here).
    pub problems: Vec<String>,
}

struct Channels {
    schemas: BTreeMap<&'static str, u16>,
    channels: BTreeMap<String, u16>,
}

/// Writes the bag of `input` as the new directory `bag`.
pub fn export_ros2bag(input: &Path, bag: &Path) -> Result<BagReport, BagError> {
    if bag.exists() {
        return Err(BagError::Exists(bag.display().to_string()));
    }
    crate::reader::check_file(input)?;
    std::fs::create_dir_all(bag).map_err(|e| BagError::Io {
        path: bag.display().to_string(),
        why: e.to_string(),
    })?;
    let result = write_bag(input, bag);
    if result.is_err() {
        // No half bag is left to be taken for a whole one.
        let _ = std::fs::remove_dir_all(bag);
    }
    result
}

fn bag_name(bag: &Path) -> String {
    bag.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "bag".into())
}

fn write_bag(input: &Path, bag: &Path) -> Result<BagReport, BagError> {
    let file_name = format!("{}_0.mcap", bag_name(bag));
    let path = bag.join(&file_name);
    let shown = path.display().to_string();
    let werr = |e: mcap::McapError| BagError::Write {
        path: shown.clone(),
        why: e.to_string(),
    };
    let file = File::create(&path).map_err(|e| BagError::Io {
        path: shown.clone(),
        why: e.to_string(),
    })?;
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .library(format!("handful {}", env!("CARGO_PKG_VERSION")))
        .compression(Some(mcap::Compression::Zstd))
        .create(BufWriter::new(file))
        .map_err(werr)?;
    let mut ch = Channels {
        schemas: BTreeMap::new(),
        channels: BTreeMap::new(),
    };
    let mut report = BagReport {
        input: input.display().to_string(),
        bag: bag.display().to_string(),
        read: 0,
        messages: 0,
        left_out: 0,
        topics: BTreeMap::new(),
        problems: Vec::new(),
    };
    let (mut first, mut last) = (u64::MAX, 0u64);
    let mut sequence: BTreeMap<u16, u32> = BTreeMap::new();
    let mut failure: Option<BagError> = None;
    let input_name = input.display().to_string();
    // A re-estimated copy's estimates too (the model field tells them apart).
    let scan = scan_file_raw_suffixed(input, &mut |m| {
        let msg = match AnyMessage::from_json(m.topic, m.data) {
            Ok(msg) => msg,
            Err(e) => {
                failure = Some(BagError::Decode {
                    path: input_name.clone(),
                    topic: m.topic.to_string(),
                    why: e.to_string(),
                });
                return false;
            }
        };
        report.read += 1;
        let out = ros2::messages(m.robot, &msg);
        if out.is_empty() {
            report.left_out += 1;
        }
        for r in out {
            let id = match channel(&mut w, &mut ch, &r.topic, r.ty) {
                Ok(id) => id,
                Err(e) => {
                    failure = Some(werr(e));
                    return false;
                }
            };
            let seq = sequence.entry(id).or_insert(0);
            let header = mcap::records::MessageHeader {
                channel_id: id,
                sequence: *seq,
                log_time: m.log_time,
                publish_time: r.stamp_ns,
            };
            *seq = seq.wrapping_add(1);
            if let Err(e) = w.write_to_known_channel(&header, &r.data) {
                failure = Some(werr(e));
                return false;
            }
            first = first.min(m.log_time);
            last = last.max(m.log_time);
            report.messages += 1;
            report
                .topics
                .entry(r.topic)
                .or_insert(BagTopic {
                    ty: r.ty.name.to_string(),
                    messages: 0,
                })
                .messages += 1;
        }
        true
    })?;
    if let Some(e) = failure {
        return Err(e);
    }
    report.problems = scan.problems;
    if !scan.complete {
        report
            .problems
            .push("the log ends early (no footer): exported up to its last whole chunk".into());
    }
    w.finish().map_err(werr)?;
    drop(w);
    let (start, duration) = if report.messages == 0 {
        (0, 0)
    } else {
        (first, last - first)
    };
    let yaml = metadata_yaml(&report, &file_name, start, duration);
    let meta = bag.join("metadata.yaml");
    std::fs::write(&meta, yaml).map_err(|e| BagError::Io {
        path: meta.display().to_string(),
        why: e.to_string(),
    })?;
    Ok(report)
}

fn channel(
    w: &mut mcap::Writer<BufWriter<File>>,
    ch: &mut Channels,
    topic: &str,
    ty: &'static RosType,
) -> Result<u16, mcap::McapError> {
    if let Some(id) = ch.channels.get(topic) {
        return Ok(*id);
    }
    let schema = match ch.schemas.get(ty.name) {
        Some(id) => *id,
        None => {
            let id = w.add_schema(ty.name, "ros2msg", ty.full_definition().as_bytes())?;
            ch.schemas.insert(ty.name, id);
            id
        }
    };
    let metadata = BTreeMap::from([("offered_qos_profiles".to_string(), QOS.to_string())]);
    let id = w.add_channel(schema, topic, "cdr", &metadata)?;
    ch.channels.insert(topic.to_string(), id);
    Ok(id)
}

/// A YAML double-quoted scalar: JSON's string escapes are YAML's.
fn quoted(s: &str) -> String {
    serde_json::to_string(s).expect("a string serialises")
}

fn metadata_yaml(report: &BagReport, file: &str, start: u64, duration: u64) -> String {
    let mut y = String::new();
    y.push_str("rosbag2_bagfile_information:\n");
    y.push_str(&format!("  version: {METADATA_VERSION}\n"));
    y.push_str("  storage_identifier: mcap\n");
    y.push_str(&format!("  duration:\n    nanoseconds: {duration}\n"));
    y.push_str(&format!(
        "  starting_time:\n    nanoseconds_since_epoch: {start}\n"
    ));
    y.push_str(&format!("  message_count: {}\n", report.messages));
    y.push_str("  topics_with_message_count:\n");
    for (name, t) in &report.topics {
        y.push_str("    - topic_metadata:\n");
        y.push_str(&format!("        name: {}\n", quoted(name)));
        y.push_str(&format!("        type: {}\n", quoted(&t.ty)));
        y.push_str("        serialization_format: cdr\n");
        y.push_str(&format!("        offered_qos_profiles: {}\n", quoted(QOS)));
        y.push_str(&format!("      message_count: {}\n", t.messages));
    }
    y.push_str("  compression_format: \"\"\n");
    y.push_str("  compression_mode: \"\"\n");
    y.push_str(&format!("  relative_file_paths:\n    - {}\n", quoted(file)));
    y.push_str("  files:\n");
    y.push_str(&format!("    - path: {}\n", quoted(file)));
    y.push_str(&format!(
        "      starting_time:\n        nanoseconds_since_epoch: {start}\n"
    ));
    y.push_str(&format!(
        "      duration:\n        nanoseconds: {duration}\n"
    ));
    y.push_str(&format!("      message_count: {}\n", report.messages));
    y
}

/// The bags of several logs: one directory per log under `out`, named by
/// the log's file stem.
pub fn export_ros2bags(files: &[PathBuf], out: &Path) -> Result<Vec<BagReport>, BagError> {
    // Every name checked before anything is written.
    let mut bags = Vec::with_capacity(files.len());
    for f in files {
        let stem = f
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let bag = out.join(&stem);
        if let Some(k) = bags.iter().position(|b| *b == bag) {
            return Err(BagError::SameName {
                first: files[k].display().to_string(),
                second: f.display().to_string(),
                bag: bag.display().to_string(),
            });
        }
        if bag.exists() {
            return Err(BagError::Exists(bag.display().to_string()));
        }
        bags.push(bag);
    }
    files
        .iter()
        .zip(&bags)
        .map(|(f, b)| export_ros2bag(f, b))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_logs_of_one_name_are_refused_before_anything_is_written() {
        let dir = std::env::temp_dir().join(format!("ros2bag-names-{}", std::process::id()));
        let files = [PathBuf::from("a/run.mcap"), PathBuf::from("b/run.mcap")];
        let e = export_ros2bags(&files, &dir).unwrap_err().to_string();
        assert!(e.contains("a/run.mcap") && e.contains("b/run.mcap"), "{e}");
        assert!(!dir.exists(), "nothing written");
    }

    #[test]
    fn the_metadata_names_every_topic_and_file() {
        let report = BagReport {
            input: "in.mcap".into(),
            bag: "b".into(),
            read: 2,
            messages: 3,
            left_out: 0,
            problems: Vec::new(),
            topics: BTreeMap::from([(
                "/handful/sim/arm/wrench".to_string(),
                BagTopic {
                    ty: "geometry_msgs/msg/WrenchStamped".into(),
                    messages: 3,
                },
            )]),
        };
        let y = metadata_yaml(&report, "b_0.mcap", 10, 5);
        for want in [
            "  version: 5\n",
            "name: \"/handful/sim/arm/wrench\"",
            "type: \"geometry_msgs/msg/WrenchStamped\"",
            "  message_count: 3\n",
            "nanoseconds_since_epoch: 10\n",
            "    - \"b_0.mcap\"\n",
        ] {
            assert!(y.contains(want), "{want:?} in\n{y}");
        }
    }
}
