//! handful-recorder: the MCAP trial-log format (docs/format.md), as a
//! library: [`writer::TrialLogWriter`] writes it, [`reader::scan`] reads it
//! (tolerating truncation and damage), [`dataset`] reads labelled trials
//! back as rows, [`inspect`] summarises it, [`recover`] repairs it, and
//! [`live`] records the bus into it (`handful record`), in [`parts`] after
//! a restart. It reads the bus and writes files; it runs no simulation.

pub mod dataset;
pub mod format;
pub mod foxglove;
pub mod inspect;
pub mod lerobot;
pub mod live;
pub mod parts;
pub mod reader;
pub mod recover;
pub mod ros2bag;
pub mod writer;

pub use format::{Compression, SessionInfo, TrialRecord};
pub use reader::{scan, scan_file, LogScan, ReadError, Record};
pub use writer::{TrialLogWriter, WriteError};
