//! handful-recorder: the MCAP trial-log format (docs/format.md), as a
//! library: [`writer::TrialLogWriter`] writes it, [`reader::scan`] reads it
//! (tolerating truncation and damage), [`inspect`] summarises it,
//! [`recover`] repairs it, and [`collect`] runs the paper's data collection
//! with the simulator in-process into it.

pub mod bench;
pub mod collect;
pub mod dataset;
pub mod format;
pub mod inspect;
pub mod live;
pub mod reader;
pub mod recover;
pub mod writer;

pub use format::{Compression, SessionInfo, TrialRecord};
pub use reader::{scan, scan_file, LogScan, ReadError, Record};
pub use writer::{TrialLogWriter, WriteError};
