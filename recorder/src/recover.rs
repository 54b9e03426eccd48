//! `handful recover`: rewrites a truncated or unindexed trial log (a
//! recorder killed mid-write) into a complete, indexed one holding every
//! readable message and trial record.

use std::fmt;
use std::path::Path;

use serde::Serialize;

use crate::format::{Compression, SessionInfo};
use crate::reader::{scan_file, ReadError};
use crate::writer::{TrialLogWriter, WriteError};

#[derive(Debug, thiserror::Error)]
pub enum RecoverError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error(transparent)]
    Write(#[from] WriteError),
    #[error("refusing to overwrite the input {0} with its own recovery")]
    SameFile(String),
    #[error("{input}: nothing in it is readable ({}): no recovery written", problems.join("; "))]
    NothingReadable {
        input: String,
        problems: Vec<String>,
    },
}

#[derive(Clone, Debug, Serialize)]
pub struct RecoverReport {
    pub input: String,
    pub output: String,
    /// Messages of our own channels kept (the Foxglove scene beside them
    /// is drawn again from them, not counted).
    pub messages: u64,
    pub trials: u64,
    /// The input had its footer and nothing in it was damaged.
    pub input_was_complete: bool,
    pub problems: Vec<String>,
}

impl fmt::Display for RecoverReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{} -> {}: {} messages and {} trials kept (the Foxglove scene drawn again beside them){}",
            self.input,
            self.output,
            self.messages,
            self.trials,
            if self.input_was_complete {
                " (the input was already complete)"
            } else {
                ""
            }
        )?;
        for p in &self.problems {
            writeln!(f, "  input problem: {p}")?;
        }
        Ok(())
    }
}

pub fn recover(input: &Path, output: &Path) -> Result<RecoverReport, RecoverError> {
    if input
        .canonicalize()
        .ok()
        .is_some_and(|a| output.canonicalize().ok() == Some(a))
    {
        return Err(RecoverError::SameFile(input.display().to_string()));
    }
    let mut records = Vec::new();
    let scan = scan_file(input, &mut |r| records.push(r))?;
    if records.is_empty() && scan.trials.is_empty() && scan.session.is_none() {
        return Err(RecoverError::NothingReadable {
            input: input.display().to_string(),
            problems: scan.problems,
        });
    }
    let session = scan
        .session
        .clone()
        .unwrap_or_else(|| SessionInfo::new("recovered".parse().expect("valid"), "unknown", None));
    let mut w = TrialLogWriter::create(output, session, Compression::Zstd)?;
    for r in &records {
        w.write_any(&r.robot, &r.msg)?;
    }
    for t in scan.trials.values() {
        w.write_trial(t)?;
    }
    let stats = w.finish()?;
    Ok(RecoverReport {
        input: input.display().to_string(),
        output: output.display().to_string(),
        messages: stats.messages,
        trials: stats.trials,
        input_was_complete: scan.complete && scan.problems.is_empty(),
        problems: scan.problems,
    })
}
