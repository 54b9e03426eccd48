//! `handful bench view`: the offline conversion rate beside a plain decode
//! of the same file (the reference: reading is the floor), the .rrd size
//! per trial beside the MCAP's; and a live viewer process on a realtime sim
//! bridge process (250 Hz hand, 500 Hz arm) for a while, with its backlog.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::process::{interrupt, spawn_ready};
use handful_core::topic::RobotName;
use handful_recorder::reader::scan_file;

use handful_viewer::paint::PaintOptions;
use handful_viewer::view::{view_files, Backlog, ViewReport, ViewRequest};

#[derive(Clone, Debug)]
pub struct BenchViewRequest {
    pub exe: PathBuf,
    pub dir: PathBuf,
    /// Trials recorded for the offline part (fast sim).
    pub trials: u64,
    /// Seconds of the live part.
    pub live_seconds: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Offline {
    pub mcap_bytes: u64,
    pub trials: u64,
    pub hand_states: u64,
    pub messages: u64,
    /// The reference: decoding every message of the file, nothing drawn.
    pub decode_hand_states_per_second: f64,
    pub convert_hand_states_per_second: f64,
    /// convert / decode.
    pub ratio: f64,
    pub rrd_bytes: u64,
    pub rrd_bytes_per_trial: f64,
    pub mcap_bytes_per_trial: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Live {
    pub seconds: f64,
    pub hand_states: u64,
    pub arm_states: u64,
    pub hand_hz: f64,
    pub arm_hz: f64,
    pub backlog: Option<Backlog>,
    pub rrd_bytes: u64,
}

#[derive(Clone, Debug, Serialize)]
pub struct BenchView {
    pub offline: Offline,
    pub live: Live,
}

fn args(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| s.to_string()).collect()
}

fn run_ok(exe: &Path, host: &str, a: &[String]) -> anyhow::Result<()> {
    let out = std::process::Command::new(exe)
        .args(a)
        .env("HANDFUL_HOST", host)
        .output()?;
    anyhow::ensure!(
        out.status.success(),
        "handful {}: {}",
        a.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    Ok(())
}

pub fn bench_view(req: &BenchViewRequest) -> anyhow::Result<BenchView> {
    std::fs::create_dir_all(&req.dir)?;
    let host = format!("bench-view-{}", std::process::id());
    let robot: RobotName = "sim".parse()?;

    // A recording to convert: a fast sim bridge into a recorder process.
    let mcap = req.dir.join("bench-view.mcap");
    let _ = std::fs::remove_file(&mcap);
    let mut rec = spawn_ready(
        &req.exe,
        &host,
        &args(&["record", "--out", mcap.to_str().unwrap_or_default()]),
        "recording",
    )?;
    run_ok(
        &req.exe,
        &host,
        &args(&[
            "bridge",
            "sim",
            "--trials",
            &req.trials.to_string(),
            "--rate",
            "max",
            "--seed",
            "11",
        ]),
    )?;
    std::thread::sleep(Duration::from_millis(300));
    interrupt(&mut rec)?;

    let t = Instant::now();
    let mut hands = 0u64;
    let scan = scan_file(&mcap, &mut |r| {
        if matches!(r.msg, handful_core::msg::AnyMessage::Hand(_)) {
            hands += 1;
        }
    })?;
    let decode_s = t.elapsed().as_secs_f64();
    let rrd = req.dir.join("bench-view.rrd");
    let _ = std::fs::remove_file(&rrd);
    let view = view_files(
        std::slice::from_ref(&mcap),
        &ViewRequest {
            out: rrd.clone(),
            robot: robot.clone(),
            paint: PaintOptions::default(),
        },
    )?;
    let mcap_bytes = std::fs::metadata(&mcap)?.len();
    let trials = view.counts.trials_ended.max(1);
    let decode_rate = hands as f64 / decode_s;
    let offline = Offline {
        mcap_bytes,
        trials: view.counts.trials_ended,
        hand_states: view.counts.hand_states,
        messages: scan.messages,
        decode_hand_states_per_second: decode_rate,
        convert_hand_states_per_second: view.hand_states_per_second,
        ratio: view.hand_states_per_second / decode_rate,
        rrd_bytes: view.rrd_bytes,
        rrd_bytes_per_trial: view.rrd_bytes as f64 / trials as f64,
        mcap_bytes_per_trial: mcap_bytes as f64 / trials as f64,
    };

    // Live: a viewer process on a realtime bridge process.
    let live_rrd = req.dir.join("bench-view-live.rrd");
    let _ = std::fs::remove_file(&live_rrd);
    let mut viewer = spawn_ready(
        &req.exe,
        &host,
        &args(&[
            "view",
            "--out",
            live_rrd.to_str().unwrap_or_default(),
            "--json",
        ]),
        "viewing",
    )?;
    let mut bridge = spawn_ready(
        &req.exe,
        &host,
        &args(&[
            "bridge",
            "sim",
            "--rate",
            "realtime",
            "--hand-hz",
            "250",
            "--arm-hz",
            "500",
            "--seed",
            "12",
        ]),
        "bridge sim publishing",
    )?;
    let started = Instant::now();
    std::thread::sleep(Duration::from_secs_f64(req.live_seconds));
    interrupt(&mut bridge)?;
    let seconds = started.elapsed().as_secs_f64();
    std::thread::sleep(Duration::from_millis(500));
    let out = interrupt(&mut viewer)?;
    anyhow::ensure!(
        out.status.success(),
        "the viewer failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: ViewReport = serde_json::from_slice(&out.stdout)
        .map_err(|e| anyhow::anyhow!("the viewer's report: {e}"))?;
    let live = Live {
        seconds,
        hand_states: report.counts.hand_states,
        arm_states: report.counts.arm_states,
        hand_hz: report.counts.hand_states as f64 / seconds,
        arm_hz: report.counts.arm_states as f64 / seconds,
        backlog: report.backlog,
        rrd_bytes: report.rrd_bytes,
    };
    Ok(BenchView { offline, live })
}

impl std::fmt::Display for BenchView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let o = &self.offline;
        writeln!(
            f,
            "offline: {} trials, {} hand states ({} messages)",
            o.trials, o.hand_states, o.messages
        )?;
        writeln!(
            f,
            "  decode only (reference) {:.0} hand states/s; convert to .rrd {:.0} hand states/s ({:.2}x)",
            o.decode_hand_states_per_second, o.convert_hand_states_per_second, o.ratio
        )?;
        writeln!(
            f,
            "  .rrd {:.2} MB per trial beside the MCAP's {:.2} MB",
            o.rrd_bytes_per_trial / 1e6,
            o.mcap_bytes_per_trial / 1e6
        )?;
        let l = &self.live;
        writeln!(
            f,
            "live: {:.0} s, hand {:.1} Hz, arm {:.1} Hz drawn",
            l.seconds, l.hand_hz, l.arm_hz
        )?;
        if let Some(b) = &l.backlog {
            let us = |v: Option<f64>| v.map_or("-".into(), |v| format!("{:.0} us", v));
            writeln!(
                f,
                "  wait arrival -> drawn p50 {} p99 {} max {}; queue depth max {}, mean {:.1} first half, {:.1} second half; dropped {}",
                us(b.wait_p50_us),
                us(b.wait_p99_us),
                us(b.wait_max_us),
                b.depth_max,
                b.depth_mean_first_half,
                b.depth_mean_second_half,
                b.dropped
            )?;
        }
        Ok(())
    }
}
