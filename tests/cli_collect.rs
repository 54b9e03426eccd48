//! `handful collect` on a cluster: shards taken from a job array's
//! variables (Slurm, Kubernetes' Indexed Job), written into one directory
//! by separate processes, and merged into the whole run.

mod common;
use common::{handful, ok_json, refused, tmp};

use std::path::Path;
use std::process::Command;

use serde_json::Value;

/// What makes a run small: the quick grid once, a pile per trial (nine
/// piles).
const SMALL: [&str; 8] = [
    "--grid",
    "quick",
    "--count",
    "30",
    "--repeats",
    "1",
    "--trials-per-pile",
    "1",
];

/// A small run into `out`.
fn run(out: &Path) -> Vec<String> {
    let mut args = vec!["collect"];
    args.extend(SMALL);
    args.extend([
        "--seed",
        "4",
        "--jobs",
        "1",
        "--json",
        "--out",
        out.to_str().unwrap(),
    ]);
    args.into_iter().map(String::from).collect()
}

/// `handful args` with these environment variables only (none inherited
/// from a cluster the tests might run on).
fn with_env(args: &[String], vars: &[(&str, String)]) -> std::process::Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_handful"));
    c.args(args);
    for v in [
        "SLURM_ARRAY_TASK_ID",
        "SLURM_ARRAY_TASK_MIN",
        "SLURM_ARRAY_TASK_COUNT",
        "SLURM_ARRAY_TASK_STEP",
        "JOB_COMPLETION_INDEX",
    ] {
        c.env_remove(v);
    }
    c.envs(vars.iter().map(|(k, v)| (k, v)));
    c.output().expect("run handful")
}

fn ok(out: std::process::Output) -> Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn table(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

#[test]
fn a_job_arrays_shards_merge_into_the_whole_run() {
    let dir = tmp("cluster");
    let whole = ok(with_env(&run(&dir.join("whole")), &[]));
    assert_eq!(whole["trials"], 9);

    // A Slurm array of three tasks numbered from 1 (--array=1-3).
    let slurm = dir.join("slurm");
    for id in 1..=3 {
        let vars = [
            ("SLURM_ARRAY_TASK_ID", id.to_string()),
            ("SLURM_ARRAY_TASK_MIN", "1".into()),
            ("SLURM_ARRAY_TASK_COUNT", "3".into()),
            ("SLURM_ARRAY_TASK_STEP", "1".into()),
        ];
        let m = ok(with_env(&run(&slurm), &vars));
        assert_eq!(m["shard"]["index"], id);
        assert_eq!(m["shard"]["count"], 3);
        assert_eq!(m["trials"], 3);
    }
    // A Kubernetes Indexed Job of two pods (--shards 2).
    let k8s = dir.join("k8s");
    for index in 0..2 {
        let mut args = run(&k8s);
        args.extend(["--shards".into(), "2".into()]);
        let m = ok(with_env(
            &args,
            &[("JOB_COMPLETION_INDEX", index.to_string())],
        ));
        assert_eq!(m["shard"]["index"], index + 1);
    }
    for d in [&slurm, &k8s] {
        let merged = ok_json(&["collect", "--merge", d.to_str().unwrap(), "--json"]);
        assert_eq!(merged["trials"], whole["trials"], "{merged}");
        assert_eq!(merged["label_histogram"], whole["label_histogram"]);
        assert_eq!(merged["piles"], whole["piles"]);
        assert!(merged["merged_shards"].as_u64().unwrap() >= 2);
        assert_eq!(
            table(&d.join("pre-grasps.json")),
            table(&dir.join("whole/pre-grasps.json")),
            "the summed table is the whole run's"
        );
    }
    let text = handful(&["collect", "--merge", slurm.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&text.stdout);
    assert!(
        text.contains("3 shards merged") && text.contains("every trial log present"),
        "{text}"
    );

    // What disagrees is refused by value.
    let bad = |args: &[String], vars: &[(&str, String)], says: &str| {
        let out = with_env(args, vars);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(says),
            "{err:?} lacks {says:?}"
        );
    };
    let other = dir.join("other");
    bad(
        &run(&other),
        &[("JOB_COMPLETION_INDEX", "0".into())],
        "give --shards N",
    );
    let mut flagged = run(&other);
    flagged.extend(["--shard".into(), "1/3".into()]);
    bad(
        &flagged,
        &[
            ("SLURM_ARRAY_TASK_ID", "2".into()),
            ("SLURM_ARRAY_TASK_COUNT", "3".into()),
        ],
        "--shard 1/3 disagrees with SLURM_ARRAY_TASK_ID=2",
    );
    // A shard missing; a shard of another run (seed 5) refused where
    // seed 4's are.
    std::fs::remove_file(slurm.join("manifest-2of3.json")).unwrap();
    refused(
        &["collect", "--merge", slurm.to_str().unwrap()],
        "shard 2/3 is missing",
    );
    let mut seed5 = run(&slurm);
    let at = seed5.iter().position(|a| a == "4").unwrap();
    seed5[at] = "5".into();
    bad(
        &seed5,
        &[
            ("SLURM_ARRAY_TASK_ID", "2".into()),
            ("SLURM_ARRAY_TASK_MIN", "1".into()),
            ("SLURM_ARRAY_TASK_COUNT", "3".into()),
        ],
        "holds another run (manifest-1of3.json: seed 4, this run's 5)",
    );
    refused(
        &["collect", "--merge", dir.join("nowhere").to_str().unwrap()],
        "nowhere",
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn the_shipped_job_definitions_run_their_shards_and_merge() {
    let dir = tmp("deploy");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let bin = Path::new(env!("CARGO_BIN_EXE_handful")).parent().unwrap();
    let path = format!(
        "{}:{}",
        bin.display(),
        std::env::var("PATH").unwrap_or_default()
    );

    // Slurm: the script itself, under the variables Slurm sets for each
    // task of its array, with a small run's flags after it.
    let script = root.join("deploy/slurm/collect.sbatch");
    let text = std::fs::read_to_string(&script).unwrap();
    let array = text
        .lines()
        .find_map(|l| l.strip_prefix("#SBATCH --array="))
        .expect("an --array line");
    let (lo, hi) = array.split_once('-').unwrap();
    let (lo, hi): (u32, u32) = (lo.parse().unwrap(), hi.parse().unwrap());
    let slurm = dir.join("slurm");
    for id in lo..=hi {
        let out = Command::new("bash")
            .arg(&script)
            .args(SMALL)
            .args(["--objects", "ball", "--seed", "4", "--json"])
            .env("PATH", &path)
            .env("HANDFUL_OUT", &slurm)
            .env("SLURM_ARRAY_TASK_ID", id.to_string())
            .env("SLURM_ARRAY_TASK_MIN", lo.to_string())
            .env("SLURM_ARRAY_TASK_COUNT", (hi - lo + 1).to_string())
            .env("SLURM_CPUS_PER_TASK", "1")
            .output()
            .unwrap();
        let m = ok(out);
        assert_eq!(m["shard"]["index"], id - lo + 1);
    }

    // Kubernetes: the Job's container command, once per completion index,
    // its --out moved here.
    let job = std::fs::read_to_string(root.join("deploy/k8s/collect-job.yaml")).unwrap();
    let completions: u32 = job
        .lines()
        .find_map(|l| l.trim().strip_prefix("completions:"))
        .expect("completions")
        .trim()
        .parse()
        .unwrap();
    let mut command: Vec<String> = job
        .lines()
        .skip_while(|l| l.trim() != "command:")
        .skip(1)
        .map_while(|l| l.trim().strip_prefix("- "))
        .map(|a| a.trim_matches('"').to_string())
        .collect();
    assert_eq!(command[..2], ["handful", "collect"]);
    let at = command.iter().position(|a| a == "--shards").unwrap();
    assert_eq!(
        command[at + 1],
        completions.to_string(),
        "--shards is the Job's completions"
    );
    let k8s = dir.join("k8s");
    let at = command.iter().position(|a| a == "--out").unwrap();
    command[at + 1] = k8s.to_str().unwrap().into();
    command.extend(SMALL.map(String::from));
    command.push("--json".into());
    for index in 0..completions {
        ok(with_env(
            &command[1..],
            &[("JOB_COMPLETION_INDEX", index.to_string())],
        ));
    }

    for (d, shards) in [(&slurm, hi - lo + 1), (&k8s, completions)] {
        let merged = ok_json(&["collect", "--merge", d.to_str().unwrap(), "--json"]);
        assert_eq!(merged["trials"], 9, "{merged}");
        assert_eq!(merged["merged_shards"], shards);
    }
    std::fs::remove_dir_all(dir).unwrap();
}
