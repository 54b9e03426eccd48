//! Which pre-grasps a run takes: given on the command line, or the
//! selection of a second pass (a collection's `manifest.json` from
//! `handful collect --select K`: its `selected` list), so that the real
//! hand runs the pre-grasps the simulated first pass chose, as in the
//! paper; or, picking exactly K (`--goal K --model DIR`), the pre-grasp
//! the `regrasp` policy starts from, out of the model's first pass.

use std::path::Path;

use handful_core::msg::ObjectKind;
use handful_pick::policy::{PolicyName, PreGraspChoice};
use handful_pick::{load_stats, FIRST_PASS_FILE};

use crate::plan::{PlanError, PreGraspDeg};

#[derive(Debug, thiserror::Error)]
pub enum ScheduleError {
    #[error("--select {path}: {why}")]
    Select { path: String, why: String },
    #[error("--model {path}: {why}")]
    Model { path: String, why: String },
    #[error(transparent)]
    Plan(#[from] PlanError),
}

/// The pre-grasp a run picking exactly `want` objects of `objects` starts
/// every trial from: of the first pass in `model_dir`'s first-pass.json,
/// the one the pick policies take for `want` (its trials pooled with its
/// grid neighbours', of those with `min_trials` trials of its own). A bin
/// of `count` objects other than the first pass's piles is warned of.
pub fn goal_pre_grasp(
    model_dir: &Path,
    objects: ObjectKind,
    want: u32,
    min_trials: u64,
    count: u32,
) -> Result<PreGraspDeg, ScheduleError> {
    let bad = |why: String| ScheduleError::Model {
        path: model_dir.display().to_string(),
        why,
    };
    let file = model_dir.join(FIRST_PASS_FILE);
    if !file.is_file() {
        return Err(bad(format!(
            "no {FIRST_PASS_FILE} (the first pass's table of pre-grasps a model directory carries)"
        )));
    }
    let table = load_stats(&[file], objects).map_err(|e| bad(e.to_string()))?;
    if let (_, Some(w)) = handful_pick::pile_for(&table, Some(count as usize)) {
        tracing::warn!("--count {count}: {w}");
    }
    let [s, a, b, c] = PreGraspChoice::new(&table.pre_grasps, min_trials)
        .choose(PolicyName::Regrasp, want)
        .ok_or_else(|| {
            bad(format!(
                "no pre-grasp of its first pass has {min_trials} trials or more"
            ))
        })?;
    PreGraspDeg::parse(&format!("{s},{a},{b},{c}")).map_err(|e| bad(e.to_string()))
}

/// The pre-grasps a collection's manifest selected, in its order.
pub fn selected_pre_grasps(path: &Path) -> Result<Vec<PreGraspDeg>, ScheduleError> {
    let bad = |why: String| ScheduleError::Select {
        path: path.display().to_string(),
        why,
    };
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| bad(format!("not JSON: {e}")))?;
    let list = v["selected"].as_array().ok_or_else(|| {
        bad("no `selected` list: give the manifest.json of a second pass (handful collect --select K)".into())
    })?;
    if list.is_empty() {
        return Err(bad("its selection is empty".into()));
    }
    list.iter()
        .enumerate()
        .map(|(i, p)| {
            let shape: Vec<f64> = p["shape"]
                .as_array()
                .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
                .unwrap_or_default();
            let [s, a, b, c] = shape[..] else {
                return Err(bad(format!(
                    "selected[{i}] has no shape of four angles (spread, F1, F2, F3, deg)"
                )));
            };
            PreGraspDeg::parse(&format!("{s},{a},{b},{c}"))
                .map_err(|e| bad(format!("selected[{i}]: {e}")))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_second_pass_selection_reads_and_bad_files_are_named() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let p = selected_pre_grasps(&root.join("datasets/ball-pass2/manifest.json")).unwrap();
        assert_eq!(p.len(), 115);
        assert_eq!(p[0].spread, 0.0);
        let dir = std::env::temp_dir().join(format!("select-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let first = root.join("datasets/ball-pass1/manifest.json");
        let e = selected_pre_grasps(&first).unwrap_err().to_string();
        assert!(e.contains("no `selected` list"), "{e}");
        let bad = dir.join("bad.json");
        std::fs::write(&bad, r#"{"selected": [{"shape": [0, 200, 10, 10]}]}"#).unwrap();
        let e = selected_pre_grasps(&bad).unwrap_err().to_string();
        assert!(e.contains("selected[0]") && e.contains("f1_inner"), "{e}");
        let e = selected_pre_grasps(&dir.join("missing.json"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing.json"), "{e}");
    }

    #[test]
    fn a_goal_starts_from_the_models_first_pass_and_bad_models_are_named() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let ball = root.join("models/ball");
        let p = goal_pre_grasp(&ball, ObjectKind::Ball, 2, 3, 150).unwrap();
        // The same pre-grasp the pick policies take for two.
        let table = load_stats(&[ball.join(FIRST_PASS_FILE)], ObjectKind::Ball).unwrap();
        let want = PreGraspChoice::new(&table.pre_grasps, 3)
            .choose(PolicyName::Regrasp, 2)
            .unwrap();
        assert_eq!([p.spread, p.fingers[0], p.fingers[1], p.fingers[2]], want);
        let e = goal_pre_grasp(&ball, ObjectKind::Cube, 2, 3, 150)
            .unwrap_err()
            .to_string();
        assert!(e.contains("--model") && e.contains("cube"), "{e}");
        let e = goal_pre_grasp(&root.join("datasets"), ObjectKind::Ball, 2, 3, 150)
            .unwrap_err()
            .to_string();
        assert!(e.contains("no first-pass.json"), "{e}");
    }
}
