//! Which pre-grasps a run takes: given on the command line, or the
//! selection of a second pass (a collection's `manifest.json` from
//! `handful collect --select K`: its `selected` list), so that the real
//! hand runs the pre-grasps the simulated first pass chose, as in the
//! paper.

use std::path::Path;

use crate::plan::{PlanError, PreGraspDeg};

#[derive(Debug, thiserror::Error)]
pub enum ScheduleError {
    #[error("--select {path}: {why}")]
    Select { path: String, why: String },
    #[error(transparent)]
    Plan(#[from] PlanError),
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
}
