//! `handful inspect`: what a trial log holds, for people and scripts.

use std::fmt;
use std::path::Path;

use serde::Serialize;

use crate::format::SessionInfo;
use crate::reader::{scan_file, ChannelInfo, ReadError};

#[derive(Clone, Debug, Serialize)]
pub struct TrialSummary {
    pub robot: String,
    pub trial_id: u64,
    pub object_kind: String,
    pub pile_count: u32,
    pub label: Option<u32>,
    pub start_ns: u64,
    pub end_ns: u64,
}

#[derive(Clone, Debug, Serialize)]
pub struct FileReport {
    pub path: String,
    pub bytes: u64,
    pub session: Option<SessionInfo>,
    pub channels: Vec<ChannelInfo>,
    pub messages: u64,
    pub duration_s: f64,
    pub trials: Vec<TrialSummary>,
    /// Runs of messages the recorder marked as lost on the way.
    pub gaps: Vec<crate::format::Gap>,
    /// The `handful.pick` records (one per round of a pick protocol), in
    /// file order.
    pub picks: Vec<std::collections::BTreeMap<String, String>>,
    /// Trials labelled 0, 1, 2, 3 and >= 4.
    pub label_histogram: [u64; 5],
    pub unlabelled: u64,
    pub complete: bool,
    pub problems: Vec<String>,
}

/// Inspects one file.
pub fn inspect_file(path: &Path) -> Result<FileReport, ReadError> {
    let scan = scan_file(path, &mut |_| {})?;
    let bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    let first = scan.channels.values().filter_map(|c| c.first_ns).min();
    let last = scan.channels.values().filter_map(|c| c.last_ns).max();
    let mut hist = [0u64; 5];
    let mut unlabelled = 0;
    let trials: Vec<TrialSummary> = scan
        .trials
        .values()
        .map(|t| {
            match t.label {
                Some(l) => hist[(l as usize).min(4)] += 1,
                None => unlabelled += 1,
            }
            TrialSummary {
                robot: t.robot.to_string(),
                trial_id: t.trial_id,
                object_kind: t.object_kind.name().into(),
                pile_count: t.pile_count,
                label: t.label,
                start_ns: t.start_ns,
                end_ns: t.end_ns,
            }
        })
        .collect();
    Ok(FileReport {
        path: path.display().to_string(),
        bytes,
        session: scan.session,
        channels: scan.channels.into_values().collect(),
        messages: scan.messages,
        duration_s: match (first, last) {
            (Some(a), Some(b)) => (b - a) as f64 * 1e-9,
            _ => 0.0,
        },
        trials,
        gaps: scan.gaps,
        picks: scan.picks,
        label_histogram: hist,
        unlabelled,
        complete: scan.complete,
        problems: scan.problems,
    })
}

impl fmt::Display for FileReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{}: {} bytes, {} messages over {:.2} s{}",
            self.path,
            self.bytes,
            self.messages,
            self.duration_s,
            if self.complete { "" } else { " (incomplete)" }
        )?;
        if let Some(s) = &self.session {
            writeln!(
                f,
                "  session: handful {} on {} (robot {}), profile {}, seed {}, format v{}",
                s.handful_version,
                s.host,
                s.robot,
                s.sensor_profile,
                s.seed.map(|v| v.to_string()).unwrap_or_else(|| "-".into()),
                s.format_version
            )?;
        }
        for c in &self.channels {
            writeln!(
                f,
                "  {:<36} {:<24} {:>8} messages",
                c.topic, c.schema, c.messages
            )?;
        }
        writeln!(
            f,
            "  trials: {} (labels 0/1/2/3/4+: {:?}, unlabelled {})",
            self.trials.len(),
            self.label_histogram,
            self.unlabelled
        )?;
        for t in self.trials.iter().take(20) {
            writeln!(
                f,
                "    {} trial {:>5}: pile of {} {}s, label {}",
                t.robot,
                t.trial_id,
                t.pile_count,
                t.object_kind,
                t.label.map(|l| l.to_string()).unwrap_or_else(|| "-".into())
            )?;
        }
        if self.trials.len() > 20 {
            writeln!(
                f,
                "    ... {} more (--json lists all)",
                self.trials.len() - 20
            )?;
        }
        if !self.picks.is_empty() {
            let is = |k: &str| {
                self.picks
                    .iter()
                    .filter(|m| m.get(k).is_some_and(|v| v == "true"))
                    .count()
            };
            writeln!(
                f,
                "  pick rounds: {} ({} aborted); trials ended {}, goal met in {}",
                self.picks.len(),
                is("aborted"),
                is("trial_done"),
                is("trial_success")
            )?;
        }
        for g in &self.gaps {
            writeln!(
                f,
                "  gap: {} {} messages missing (seq {} to {}, {:.3} s)",
                g.topic,
                g.missing(),
                g.last_seq,
                g.next_seq,
                (g.to_ns.saturating_sub(g.from_ns)) as f64 * 1e-9
            )?;
        }
        for p in &self.problems {
            writeln!(f, "  problem: {p}")?;
        }
        Ok(())
    }
}
