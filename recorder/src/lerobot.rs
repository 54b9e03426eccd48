//! Trial logs as a LeRobot dataset (format v3.0): Parquet frames, JSON and
//! Parquet metadata, the layout `lerobot`'s `LeRobotDataset` loads from a
//! local directory.
//!
//! One episode per labelled trial: every hand state from its `start` to
//! its `end` event is a frame, `observation.state` the paper's 106 inputs
//! and the wrist wrench (112 float32, [`observation_names`]), `action` the
//! trial's pre-grasp (10 float32, constant over the episode). The
//! episodes' metadata carries ours beside LeRobot's columns: the ground
//! truth `count`, the `pile`, the `split` (train, validation, test, by
//! pile, 60/20/20), the trial, its robot and its log. Episodes are written
//! train first, then validation, then test, so that `info.json`'s
//! `splits` are the ranges LeRobot expects.
//!
//! ```text
//! DIR/meta/info.json            codebase_version v3.0, fps, features, splits
//! DIR/meta/stats.json           min, max, mean, std, count of state and action
//! DIR/meta/tasks.parquet        one task per object kind and pile size
//! DIR/meta/episodes/chunk-000/file-000.parquet
//! DIR/data/chunk-000/file-NNN.parquet
//! ```

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::{ListBuilder, StringBuilder};
use arrow_array::{
    ArrayRef, FixedSizeListArray, Float32Array, Int64Array, LargeStringArray, RecordBatch,
    StringArray,
};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;
use serde::Serialize;

use crate::dataset::{
    observation_names, read_trials, DatasetOptions, Split, SplitFractions, TrialRow,
    OBSERVATION_LEN,
};
use crate::reader::ReadError;
use handful_core::msg::ObjectKind;

/// The LeRobot format version written.
pub const CODEBASE_VERSION: &str = "v3.0";
/// Values of `action`: the pre-grasp.
pub const ACTION_LEN: usize = 10;
/// Frames per data file (LeRobot's files are about 100 MB; a frame is
/// about 530 bytes before compression).
const FRAMES_PER_FILE: usize = 200_000;
/// Data files per chunk directory (LeRobot's default).
const CHUNK_SIZE: usize = 1000;

#[derive(Debug, thiserror::Error)]
pub enum LerobotError {
    #[error("{0} exists: a dataset is written into a new directory")]
    Exists(String),
    #[error("{path}: {why}")]
    Io { path: String, why: String },
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error("{file}: trial {trial} is of {}, not {} (--objects)", found.name(), wanted.name())]
    OtherObjects {
        file: String,
        trial: u64,
        found: ObjectKind,
        wanted: ObjectKind,
    },
    #[error("no labelled trial of {} in the data", .0.name())]
    Empty(ObjectKind),
    #[error("writing {path}: {why}")]
    Write { path: String, why: String },
}

/// What an export wrote.
#[derive(Clone, Debug, Serialize)]
pub struct LerobotReport {
    pub out: String,
    pub episodes: u64,
    pub frames: u64,
    pub fps: u32,
    /// Episodes per split.
    pub splits: BTreeMap<String, u64>,
    pub piles: u64,
    pub data_files: u64,
    /// Trials without a label or a closed frame, left out.
    pub skipped: u64,
    pub problems: Vec<String>,
}

/// The pre-grasp's names, in `action`'s order.
pub fn action_names() -> Vec<String> {
    let mut n: Vec<String> = ["spread", "f1_inner", "f2_inner", "f3_inner"]
        .map(String::from)
        .to_vec();
    n.extend(["x", "y", "z", "rx", "ry", "rz"].map(|w| format!("wrist_{w}")));
    n
}

fn split_name(s: Split) -> &'static str {
    match s {
        Split::Train => "train",
        Split::Validation => "validation",
        Split::Test => "test",
    }
}

/// Writes the labelled trials of `objects` in `files` as a LeRobot
/// dataset in `out` (a new directory; removed again if the export fails).
pub fn export_lerobot(
    files: &[PathBuf],
    objects: ObjectKind,
    out: &Path,
) -> Result<LerobotReport, LerobotError> {
    if out.exists() {
        return Err(LerobotError::Exists(out.display().to_string()));
    }
    let result = write_dataset(files, objects, out);
    if result.is_err() {
        let _ = std::fs::remove_dir_all(out);
    }
    result
}

/// Running sums for `stats.json`.
struct Moments {
    min: Vec<f64>,
    max: Vec<f64>,
    sum: Vec<f64>,
    sq: Vec<f64>,
    count: u64,
}

impl Moments {
    fn new(n: usize) -> Self {
        Moments {
            min: vec![f64::INFINITY; n],
            max: vec![f64::NEG_INFINITY; n],
            sum: vec![0.0; n],
            sq: vec![0.0; n],
            count: 0,
        }
    }

    fn add(&mut self, v: &[f32]) {
        for (i, x) in v.iter().enumerate() {
            let x = *x as f64;
            self.min[i] = self.min[i].min(x);
            self.max[i] = self.max[i].max(x);
            self.sum[i] += x;
            self.sq[i] += x * x;
        }
        self.count += 1;
    }

    fn json(&self) -> serde_json::Value {
        let n = self.count.max(1) as f64;
        let mean: Vec<f64> = self.sum.iter().map(|s| s / n).collect();
        let std: Vec<f64> = self
            .sq
            .iter()
            .zip(&mean)
            .map(|(q, m)| (q / n - m * m).max(0.0).sqrt())
            .collect();
        serde_json::json!({
            "min": self.min, "max": self.max, "mean": mean, "std": std, "count": [self.count],
        })
    }
}

/// One episode's row of `meta/episodes`.
struct EpisodeMeta {
    index: i64,
    task: String,
    length: i64,
    chunk: i64,
    file: i64,
    from: i64,
    to: i64,
    trial_id: u64,
    robot: String,
    log: String,
    count: u32,
    pile: Option<String>,
    split: Split,
    pile_count: u32,
}

/// The data files as they fill.
struct DataFiles {
    root: PathBuf,
    schema: Arc<Schema>,
    writer: Option<(PathBuf, ArrowWriter<std::fs::File>)>,
    in_file: usize,
    files: usize,
}

impl DataFiles {
    fn place(&self) -> (usize, usize) {
        let k = self.files.saturating_sub(1);
        (k / CHUNK_SIZE, k % CHUNK_SIZE)
    }

    /// The writer for an episode of `frames` frames: a new file when the
    /// current one is full (an episode never spans two).
    fn writer_for(
        &mut self,
        frames: usize,
    ) -> Result<&mut ArrowWriter<std::fs::File>, LerobotError> {
        if self.writer.is_none() || self.in_file > 0 && self.in_file + frames > FRAMES_PER_FILE {
            self.close()?;
            self.files += 1;
            let (chunk, file) = self.place();
            let path = self
                .root
                .join(format!("data/chunk-{chunk:03}/file-{file:03}.parquet"));
            let f = create(&path)?;
            let props = WriterProperties::builder()
                .set_compression(Compression::ZSTD(ZstdLevel::default()))
                .build();
            let w = ArrowWriter::try_new(f, self.schema.clone(), Some(props))
                .map_err(|e| write_err(&path, e))?;
            self.writer = Some((path, w));
            self.in_file = 0;
        }
        self.in_file += frames;
        Ok(&mut self.writer.as_mut().expect("just opened").1)
    }

    fn close(&mut self) -> Result<(), LerobotError> {
        if let Some((path, w)) = self.writer.take() {
            w.close().map_err(|e| write_err(&path, e))?;
        }
        Ok(())
    }
}

fn io_err(path: &Path, e: std::io::Error) -> LerobotError {
    LerobotError::Io {
        path: path.display().to_string(),
        why: e.to_string(),
    }
}

fn write_err(path: &Path, e: impl std::fmt::Display) -> LerobotError {
    LerobotError::Write {
        path: path.display().to_string(),
        why: e.to_string(),
    }
}

fn create(path: &Path) -> Result<std::fs::File, LerobotError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    }
    std::fs::File::create(path).map_err(|e| io_err(path, e))
}

fn fixed_list(values: Vec<f32>, size: usize) -> ArrayRef {
    let item = Arc::new(Field::new("element", DataType::Float32, true));
    Arc::new(FixedSizeListArray::new(
        item,
        size as i32,
        Arc::new(Float32Array::from(values)),
        None,
    ))
}

fn fixed_list_type(size: usize) -> DataType {
    DataType::FixedSizeList(
        Arc::new(Field::new("element", DataType::Float32, true)),
        size as i32,
    )
}

fn task_of(row: &TrialRow) -> String {
    format!(
        "grasp in a pile of {} {}s and lift",
        row.pile_count,
        row.object_kind.name()
    )
}

fn write_dataset(
    files: &[PathBuf],
    objects: ObjectKind,
    out: &Path,
) -> Result<LerobotReport, LerobotError> {
    std::fs::create_dir_all(out).map_err(|e| io_err(out, e))?;
    let data_schema = Arc::new(Schema::new(vec![
        Field::new("observation.state", fixed_list_type(OBSERVATION_LEN), false),
        Field::new("action", fixed_list_type(ACTION_LEN), false),
        Field::new("timestamp", DataType::Float32, false),
        Field::new("frame_index", DataType::Int64, false),
        Field::new("episode_index", DataType::Int64, false),
        Field::new("index", DataType::Int64, false),
        Field::new("task_index", DataType::Int64, false),
    ]));
    let mut data = DataFiles {
        root: out.to_path_buf(),
        schema: data_schema.clone(),
        writer: None,
        in_file: 0,
        files: 0,
    };
    let mut episodes: Vec<EpisodeMeta> = Vec::new();
    let mut tasks: Vec<String> = Vec::new();
    let mut state_stats = Moments::new(OBSERVATION_LEN);
    let mut action_stats = Moments::new(ACTION_LEN);
    let mut frames_total: i64 = 0;
    let mut fps: Option<u32> = None;
    let mut splits: BTreeMap<String, u64> = BTreeMap::new();
    let mut piles = BTreeSet::new();
    let mut skipped = 0;
    let mut problems = Vec::new();
    // One pass over the files per split, so that each split's episodes
    // are one range (LeRobot's `splits`), with one file's rows in memory.
    for split in [Split::Train, Split::Validation, Split::Test] {
        let mut failed: Option<LerobotError> = None;
        let stats = read_trials(
            files,
            DatasetOptions {
                closing: false,
                frames: true,
            },
            &mut |row| {
                if failed.is_some() {
                    return;
                }
                if row.object_kind != objects {
                    failed = Some(LerobotError::OtherObjects {
                        file: row.file.clone(),
                        trial: row.trial_id,
                        found: row.object_kind,
                        wanted: objects,
                    });
                    return;
                }
                if row.split(SplitFractions::SIM) != split || row.frames.is_empty() {
                    return;
                }
                let rate = *fps.get_or_insert_with(|| rate_of(&row));
                let task = task_of(&row);
                let task_index = match tasks.iter().position(|t| *t == task) {
                    Some(i) => i,
                    None => {
                        tasks.push(task.clone());
                        tasks.len() - 1
                    }
                };
                let episode = episodes.len() as i64;
                let n = row.frames.len();
                let p = &row.pre_grasp;
                let mut action = [0.0f32; ACTION_LEN];
                for (a, v) in action
                    .iter_mut()
                    .zip([p.spread].iter().chain(&p.fingers).chain(&p.wrist_pose))
                {
                    *a = *v as f32;
                }
                let mut state = Vec::with_capacity(n * OBSERVATION_LEN);
                let mut actions = Vec::with_capacity(n * ACTION_LEN);
                for f in &row.frames {
                    state.extend_from_slice(&f.state);
                    actions.extend_from_slice(&action);
                    state_stats.add(&f.state);
                    action_stats.add(&action);
                }
                let columns: Vec<ArrayRef> = vec![
                    fixed_list(state, OBSERVATION_LEN),
                    fixed_list(actions, ACTION_LEN),
                    Arc::new(Float32Array::from(
                        (0..n).map(|i| i as f32 / rate as f32).collect::<Vec<_>>(),
                    )),
                    Arc::new(Int64Array::from((0..n as i64).collect::<Vec<_>>())),
                    Arc::new(Int64Array::from(vec![episode; n])),
                    Arc::new(Int64Array::from(
                        (frames_total..frames_total + n as i64).collect::<Vec<_>>(),
                    )),
                    Arc::new(Int64Array::from(vec![task_index as i64; n])),
                ];
                let written = RecordBatch::try_new(data_schema.clone(), columns)
                    .map_err(|e| write_err(out, e))
                    .and_then(|batch| {
                        let w = data.writer_for(n)?;
                        w.write(&batch).map_err(|e| write_err(out, e))
                    });
                if let Err(e) = written {
                    failed = Some(e);
                    return;
                }
                let (chunk, file) = data.place();
                if let Some(pile) = &row.pile {
                    piles.insert(pile.clone());
                }
                *splits.entry(split_name(split).to_string()).or_default() += 1;
                episodes.push(EpisodeMeta {
                    index: episode,
                    task,
                    length: n as i64,
                    chunk: chunk as i64,
                    file: file as i64,
                    from: frames_total,
                    to: frames_total + n as i64,
                    trial_id: row.trial_id,
                    robot: row.robot.clone(),
                    log: row.file.clone(),
                    count: row.label,
                    pile: row.pile.clone(),
                    split,
                    pile_count: row.pile_count,
                });
                frames_total += n as i64;
            },
        )?;
        if let Some(e) = failed {
            return Err(e);
        }
        if split == Split::Train {
            skipped = stats.skipped;
            problems = stats.problems;
        }
    }
    data.close()?;
    if episodes.is_empty() {
        return Err(LerobotError::Empty(objects));
    }
    let fps = fps.unwrap_or(250);
    write_episodes(out, &episodes)?;
    write_tasks(out, &tasks)?;
    let mut ranges = serde_json::Map::new();
    let mut at = 0u64;
    for (name, n) in ["train", "validation", "test"]
        .iter()
        .filter_map(|s| splits.get(*s).map(|n| (*s, *n)))
    {
        ranges.insert(name.into(), format!("{at}:{}", at + n).into());
        at += n;
    }
    let scalar = |dtype: &str| serde_json::json!({"dtype": dtype, "shape": [1], "names": null});
    let info = serde_json::json!({
        "codebase_version": CODEBASE_VERSION,
        "robot_type": "barrett_bh8_282_ur5e",
        "total_episodes": episodes.len(),
        "total_frames": frames_total,
        "total_tasks": tasks.len(),
        "chunks_size": CHUNK_SIZE,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": ranges,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": null,
        "features": {
            "observation.state": {"dtype": "float32", "shape": [OBSERVATION_LEN], "names": observation_names()},
            "action": {"dtype": "float32", "shape": [ACTION_LEN], "names": action_names()},
            "timestamp": scalar("float32"),
            "frame_index": scalar("int64"),
            "episode_index": scalar("int64"),
            "index": scalar("int64"),
            "task_index": scalar("int64"),
        },
    });
    write_json(&out.join("meta/info.json"), &info)?;
    let stats = serde_json::json!({
        "observation.state": state_stats.json(),
        "action": action_stats.json(),
    });
    write_json(&out.join("meta/stats.json"), &stats)?;
    Ok(LerobotReport {
        out: out.display().to_string(),
        episodes: episodes.len() as u64,
        frames: frames_total as u64,
        fps,
        splits,
        piles: piles.len() as u64,
        data_files: data.files as u64,
        skipped,
        problems,
    })
}

/// The hand's rate in a trial: the median interval between its frames.
fn rate_of(row: &TrialRow) -> u32 {
    let mut dt: Vec<u64> = row
        .frames
        .windows(2)
        .map(|w| w[1].stamp_ns.saturating_sub(w[0].stamp_ns))
        .filter(|d| *d > 0)
        .collect();
    dt.sort_unstable();
    match dt.get(dt.len() / 2) {
        Some(d) => (1e9 / *d as f64).round().max(1.0) as u32,
        None => 250,
    }
}

fn write_json(path: &Path, v: &serde_json::Value) -> Result<(), LerobotError> {
    let f = create(path)?;
    serde_json::to_writer_pretty(f, v).map_err(|e| write_err(path, e))
}

fn write_parquet(path: &Path, batch: &RecordBatch) -> Result<(), LerobotError> {
    let f = create(path)?;
    let mut w = ArrowWriter::try_new(f, batch.schema(), None).map_err(|e| write_err(path, e))?;
    w.write(batch).map_err(|e| write_err(path, e))?;
    w.close().map_err(|e| write_err(path, e))?;
    Ok(())
}

fn write_episodes(out: &Path, episodes: &[EpisodeMeta]) -> Result<(), LerobotError> {
    let ints = |f: &dyn Fn(&EpisodeMeta) -> i64| -> ArrayRef {
        Arc::new(Int64Array::from(episodes.iter().map(f).collect::<Vec<_>>()))
    };
    let strings = |f: &dyn Fn(&EpisodeMeta) -> Option<String>| -> ArrayRef {
        Arc::new(StringArray::from(
            episodes.iter().map(f).collect::<Vec<_>>(),
        ))
    };
    let mut tasks = ListBuilder::new(StringBuilder::new()).with_field(Arc::new(Field::new(
        "element",
        DataType::Utf8,
        true,
    )));
    for e in episodes {
        tasks.values().append_value(&e.task);
        tasks.append(true);
    }
    let int = |name: &str| Field::new(name, DataType::Int64, false);
    let text = |name: &str, nullable: bool| Field::new(name, DataType::Utf8, nullable);
    let schema = Arc::new(Schema::new(vec![
        int("episode_index"),
        Field::new(
            "tasks",
            DataType::List(Arc::new(Field::new("element", DataType::Utf8, true))),
            false,
        ),
        int("length"),
        int("data/chunk_index"),
        int("data/file_index"),
        int("dataset_from_index"),
        int("dataset_to_index"),
        int("meta/episodes/chunk_index"),
        int("meta/episodes/file_index"),
        int("count"),
        text("pile", true),
        text("split", false),
        int("pile_count"),
        int("trial_id"),
        text("robot", false),
        text("log", false),
    ]));
    let columns: Vec<ArrayRef> = vec![
        ints(&|e| e.index),
        Arc::new(tasks.finish()),
        ints(&|e| e.length),
        ints(&|e| e.chunk),
        ints(&|e| e.file),
        ints(&|e| e.from),
        ints(&|e| e.to),
        ints(&|_| 0),
        ints(&|_| 0),
        ints(&|e| e.count as i64),
        strings(&|e| e.pile.clone()),
        strings(&|e| Some(split_name(e.split).to_string())),
        ints(&|e| e.pile_count as i64),
        ints(&|e| e.trial_id as i64),
        strings(&|e| Some(e.robot.clone())),
        strings(&|e| Some(e.log.clone())),
    ];
    let path = out.join("meta/episodes/chunk-000/file-000.parquet");
    let batch = RecordBatch::try_new(schema, columns).map_err(|e| write_err(&path, e))?;
    write_parquet(&path, &batch)
}

/// `meta/tasks.parquet` as pandas writes a frame indexed by the task's
/// text (LeRobot reads it with pandas and looks tasks up by that index).
fn write_tasks(out: &Path, tasks: &[String]) -> Result<(), LerobotError> {
    let pandas = serde_json::json!({
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode",
                            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": null},
            {"name": null, "field_name": "__index_level_0__", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": null},
        ],
        "attributes": {},
        "creator": {"library": "handful", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.0.0",
    });
    let schema = Arc::new(Schema::new_with_metadata(
        vec![
            Field::new("task_index", DataType::Int64, false),
            Field::new("__index_level_0__", DataType::LargeUtf8, false),
        ],
        HashMap::from([("pandas".to_string(), pandas.to_string())]),
    ));
    let columns: Vec<ArrayRef> = vec![
        Arc::new(Int64Array::from(
            (0..tasks.len() as i64).collect::<Vec<_>>(),
        )),
        Arc::new(LargeStringArray::from(
            tasks.iter().map(String::as_str).collect::<Vec<_>>(),
        )),
    ];
    let path = out.join("meta/tasks.parquet");
    let batch = RecordBatch::try_new(schema, columns).map_err(|e| write_err(&path, e))?;
    write_parquet(&path, &batch)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::Observation;

    #[test]
    fn every_value_has_one_name() {
        let state = observation_names();
        assert_eq!(state.len(), OBSERVATION_LEN);
        assert_eq!(state.iter().collect::<BTreeSet<_>>().len(), OBSERVATION_LEN);
        assert_eq!(action_names().len(), ACTION_LEN);
        assert_eq!(state[7], "palm_0");
        assert_eq!(state[OBSERVATION_LEN - 1], "wrist_tz");
    }

    #[test]
    fn the_rate_is_the_median_interval_and_stats_are_per_value() {
        let frame = |ns: u64| Observation {
            stamp_ns: ns,
            state: [0.0; OBSERVATION_LEN],
        };
        // 4 ms steps with one late frame: 250 Hz.
        let stamps = [0, 4_000_000, 8_000_000, 20_000_000, 24_000_000];
        let row = TrialRow {
            file: String::new(),
            robot: "sim".into(),
            trial_id: 0,
            pre_grasp: Default::default(),
            object_kind: ObjectKind::Ball,
            pile_count: 1,
            pile: None,
            label: 0,
            before_lift: Default::default(),
            after_lift: None,
            closing: Vec::new(),
            frames: stamps.iter().map(|s| frame(*s)).collect(),
        };
        assert_eq!(rate_of(&row), 250);
        let mut m = Moments::new(2);
        m.add(&[1.0, -2.0]);
        m.add(&[3.0, -2.0]);
        let j = m.json();
        assert_eq!(j["mean"], serde_json::json!([2.0, -2.0]));
        assert_eq!(j["std"], serde_json::json!([1.0, 0.0]));
        assert_eq!(j["min"], serde_json::json!([1.0, -2.0]));
        assert_eq!(j["count"], serde_json::json!([2]));
    }
}
