//! Trials as the estimators train and evaluate on them: read from trial
//! logs (files, or directories of them) with the recorder's dataset
//! reader, one [`Sample`] per labelled trial, and a manifest of the files
//! (size, SHA-256, trials) for the model card.

use std::path::{Path, PathBuf};

use serde::Serialize;
use sha2::{Digest, Sha256};

use handful_core::msg::{ArmState, HandState, ObjectKind};
use handful_recorder::dataset::{read_trials, DatasetOptions, Split, SplitFractions};

use crate::closing::{ClosingTrace, CLOSING_FEATURES};
use crate::TrialInput;

/// One labelled trial.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    pub robot: String,
    pub trial_id: u64,
    pub object_kind: ObjectKind,
    /// The pile it grasped in, where its trial log names one.
    pub pile: Option<String>,
    pub label: u32,
    pub before: (HandState, ArmState),
    pub after: Option<(HandState, ArmState)>,
    /// The closing phase's features ([`ClosingTrace::features`]).
    pub closing: [f32; CLOSING_FEATURES],
}

impl Sample {
    pub fn before_input(&self) -> TrialInput {
        TrialInput {
            trial_id: self.trial_id,
            object_kind: self.object_kind,
            hand: self.before.0,
            arm: self.before.1,
        }
    }

    pub fn after_input(&self) -> Option<TrialInput> {
        self.after.map(|(hand, arm)| TrialInput {
            hand,
            arm,
            ..self.before_input()
        })
    }

    /// What the bootstrap and the overlap checks group the trial by: its
    /// pile where named, else the trial itself.
    pub fn group(&self) -> String {
        match &self.pile {
            Some(p) => p.clone(),
            None => format!("{}/{}", self.robot, self.trial_id),
        }
    }

    pub fn split(&self, f: SplitFractions) -> Split {
        Split::of_trial(&self.robot, self.trial_id, self.pile.as_deref(), f)
    }
}

/// One input file as the model card lists it.
#[derive(Clone, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct DataFile {
    pub path: String,
    pub bytes: u64,
    pub sha256: String,
    pub trials: u64,
    /// The seeds of the sessions that wrote it (a simulated collection's
    /// seed; empty for a file that names none).
    #[serde(default)]
    pub seeds: Vec<u64>,
}

#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{path}: {why}")]
    Io { path: String, why: String },
    #[error("no trial logs (*.mcap) in {0}")]
    NoFiles(String),
    #[error("{path} holds {found} trials, the model is for {wanted} (trial {trial_id})")]
    WrongKind {
        path: String,
        trial_id: u64,
        found: &'static str,
        wanted: &'static str,
    },
    #[error("{0}")]
    Read(String),
}

/// The trial logs named by `paths`: files as given, directories by their
/// `*.mcap` files (sorted); a path that does not exist is an error.
pub fn trial_logs(paths: &[PathBuf]) -> Result<Vec<PathBuf>, DataError> {
    let mut out = Vec::new();
    for p in paths {
        let io = |e: std::io::Error| DataError::Io {
            path: p.display().to_string(),
            why: e.to_string(),
        };
        if p.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(p)
                .map_err(io)?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|x| x == "mcap"))
                .collect();
            if found.is_empty() {
                return Err(DataError::NoFiles(p.display().to_string()));
            }
            found.sort();
            out.extend(found);
        } else {
            std::fs::metadata(p).map_err(io)?;
            out.push(p.clone());
        }
    }
    Ok(out)
}

pub(crate) fn sha256_of(path: &Path) -> Result<(u64, String), DataError> {
    use std::io::Read;
    let io = |e: std::io::Error| DataError::Io {
        path: path.display().to_string(),
        why: e.to_string(),
    };
    let mut f = std::fs::File::open(path).map_err(io)?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut bytes = 0u64;
    loop {
        let n = f.read(&mut buf).map_err(io)?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
        bytes += n as u64;
    }
    let hex = h.finalize().iter().map(|b| format!("{b:02x}")).collect();
    Ok((bytes, hex))
}

/// What [`load_samples`] found.
pub struct Loaded {
    pub samples: Vec<Sample>,
    pub files: Vec<DataFile>,
    /// Trials skipped (no label or no before-lift frame) and damage the
    /// reader worked around.
    pub skipped: u64,
    pub problems: Vec<String>,
}

/// Reads every labelled trial of `paths`, refusing trials of another
/// object kind than `kind`. `on_file` is called before each file.
pub fn load_samples(
    paths: &[PathBuf],
    kind: ObjectKind,
    on_file: &mut dyn FnMut(usize, usize, &Path),
) -> Result<Loaded, DataError> {
    let logs = trial_logs(paths)?;
    let mut samples = Vec::new();
    let mut files = Vec::new();
    let (mut skipped, mut problems) = (0, Vec::new());
    for (i, log) in logs.iter().enumerate() {
        on_file(i, logs.len(), log);
        let (bytes, sha256) = sha256_of(log)?;
        let mut wrong = None;
        let before = samples.len();
        let stats = read_trials(
            std::slice::from_ref(log),
            DatasetOptions {
                closing: true,
                ..Default::default()
            },
            &mut |row| {
                if row.object_kind != kind {
                    wrong.get_or_insert((row.trial_id, row.object_kind));
                    return;
                }
                let mut trace = ClosingTrace::new();
                for h in &row.closing {
                    trace.push(h);
                }
                samples.push(Sample {
                    robot: row.robot,
                    trial_id: row.trial_id,
                    object_kind: row.object_kind,
                    pile: row.pile,
                    label: row.label,
                    before: (row.before_lift.hand, row.before_lift.arm),
                    after: row.after_lift.map(|f| (f.hand, f.arm)),
                    closing: trace.features(),
                });
            },
        )
        .map_err(|e| DataError::Read(e.to_string()))?;
        if let Some((trial_id, found)) = wrong {
            return Err(DataError::WrongKind {
                path: log.display().to_string(),
                trial_id,
                found: found.name(),
                wanted: kind.name(),
            });
        }
        skipped += stats.skipped;
        for p in &stats.problems {
            tracing::warn!("{p}: only its readable trials are used");
        }
        problems.extend(stats.problems);
        files.push(DataFile {
            path: log.display().to_string(),
            bytes,
            sha256,
            trials: (samples.len() - before) as u64,
            seeds: stats.seeds.clone(),
        });
    }
    Ok(Loaded {
        samples,
        files,
        skipped,
        problems,
    })
}

/// Writes samples as CSV for other tools: robot, trial id, split (by
/// `fractions`), label, then the closing model's inputs (the paper's 106
/// first: joints, palm, F1, F2, F3, strain; then the wrist wrench, the
/// wrist height, ln(1 + volume bound) and the closing-phase features).
pub fn write_csv(
    path: &Path,
    samples: &[Sample],
    fractions: SplitFractions,
    volume: &crate::volume::VolumeBound,
) -> Result<(), DataError> {
    use std::io::Write;
    let io = |e: std::io::Error| DataError::Io {
        path: path.display().to_string(),
        why: e.to_string(),
    };
    // Never over an earlier export.
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(path)
        .map_err(|e| DataError::Io {
            path: path.display().to_string(),
            why: if e.kind() == std::io::ErrorKind::AlreadyExists {
                "exists already: choose another --out or move it away (nothing is overwritten)"
                    .into()
            } else {
                e.to_string()
            },
        })?;
    let mut w = std::io::BufWriter::new(file);
    let mut header = vec![
        "robot".to_string(),
        "trial_id".into(),
        "split".into(),
        "label".into(),
    ];
    header.extend(crate::closing::input_names());
    writeln!(w, "{}", header.join(",")).map_err(io)?;
    for s in samples {
        let i = s.before_input();
        let row = crate::closing::closing_inputs(
            &i.hand,
            &i.arm,
            volume.bound(&i.hand.joints),
            &s.closing,
        );
        let split = match s.split(fractions) {
            Split::Train => "train",
            Split::Validation => "validation",
            Split::Test => "test",
        };
        let vals: Vec<String> = row.iter().map(|v| v.to_string()).collect();
        writeln!(
            w,
            "{},{},{split},{},{}",
            s.robot,
            s.trial_id,
            s.label,
            vals.join(",")
        )
        .map_err(io)?;
    }
    w.flush().map_err(io)
}
