//! `handful train` and `handful evaluate` end to end: a real collection,
//! a real (tiny) training, the model directory, the JSON tables, transfer,
//! and every refusal.

mod common;
use common::{handful, ok_json, refused, tmp};

use serde_json::Value;

/// A small collection: the quick grid, 3 repeats, each trial on a pile of
/// its own (27 piles, so that splits by pile have some in each; seed 1:
/// the training splits, 60 % and the transfer's 40 %, both hold grasps
/// the pads feel before and after the lift, so both force lines fit).
fn collection(dir: &std::path::Path, objects: &str) -> String {
    let out = dir.join(format!("data-{objects}"));
    ok_json(&[
        "collect",
        "--objects",
        objects,
        "--count",
        "60",
        "--grid",
        "quick",
        "--repeats",
        "3",
        "--trials-per-pile",
        "1",
        "--seed",
        "1",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    out.display().to_string()
}

/// A trial log of the collection in `dir`.
fn first_log(dir: &std::path::Path) -> std::path::PathBuf {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .unwrap()
}

fn train(data: &str, out: &str, extra: &[&str]) -> Value {
    let mut args = vec![
        "train",
        "--objects",
        "ball",
        "--data",
        data,
        "--out",
        out,
        "--epochs",
        "4",
        "--json",
    ];
    args.extend_from_slice(extra);
    ok_json(&args)
}

#[test]
fn train_writes_a_model_evaluate_prints_the_tables_and_transfer_fine_tunes() {
    let dir = tmp("train");
    let data = collection(&dir, "ball");
    let model = dir.join("ball").display().to_string();
    let metrics = train(&data, &model, &[]);
    // The model directory: card, ensemble, weights, pictures, report.
    let m = std::path::Path::new(&model);
    for f in [
        "card.json",
        "ensemble.json",
        "palm.safetensors",
        "f3.safetensors",
        "f12.safetensors",
        "naive.safetensors",
        "encoder.safetensors",
        "regression.safetensors",
        "closing.json",
        "losses.png",
        "report.md",
    ] {
        assert!(m.join(f).exists(), "{f} missing");
    }
    let png = std::fs::read(m.join("losses.png")).unwrap();
    assert_eq!(&png[..4], b"\x89PNG");
    let card: Value =
        serde_json::from_str(&std::fs::read_to_string(m.join("card.json")).unwrap()).unwrap();
    assert_eq!(card["object_kind"], "ball");
    assert_eq!(card["training"]["epochs"], 4);
    assert_eq!(card["training"]["split"], serde_json::json!([0.6, 0.2]));
    let files = card["data"].as_array().unwrap();
    assert!(!files.is_empty());
    assert_eq!(files[0]["sha256"].as_str().unwrap().len(), 64);
    let t = &card["training"]["trials"];
    let total = t["train"].as_u64().unwrap()
        + t["validation"].as_u64().unwrap()
        + t["test"].as_u64().unwrap();
    assert_eq!(total, 27);
    // Every network of the ensemble was scored on the validation split;
    // the weights are the last epoch's unless --keep-best.
    assert_eq!(card["training"]["keep_best"], false);
    let kept = card["training"]["best_epochs"].as_array().unwrap();
    assert!(t["validation"].as_u64().unwrap() > 0);
    assert_eq!(kept.len(), 6, "{kept:?}");
    assert_eq!(kept[3][0], "naive");
    assert!(kept.iter().all(|k| k[1].as_u64().unwrap() < 4), "{kept:?}");
    assert_eq!(
        card["metrics"], metrics,
        "the card holds the printed metrics"
    );
    assert_eq!(metrics["n"], t["test"]);

    // Training is deterministic: the same data and seed, the same model.
    let again = dir.join("again").display().to_string();
    assert_eq!(train(&data, &again, &[]), metrics);

    // The model's own training piles are refused: not a held-out score.
    let overlap = handful(&["evaluate", "--model", &model, "--data", &data]);
    let err = String::from_utf8_lossy(&overlap.stderr);
    assert!(
        !overlap.status.success() && err.contains("piles the model trained or validated on"),
        "{err}"
    );
    assert!(
        err.contains("--allow-overlap") && err.contains("s1-p"),
        "{err}"
    );
    // Its test split shares no pile with training: scored as it is.
    let test_split = ok_json(&[
        "evaluate", "--model", &model, "--data", &data, "--split", "test", "--json",
    ]);
    assert_eq!(test_split["n"], t["test"]);
    for (name, m) in metrics["methods"].as_object().unwrap() {
        for k in ["rmse", "accuracy", "confusion"] {
            assert_eq!(test_split["methods"][name][k], m[k], "{name} {k}");
        }
    }

    // evaluate --json: exactly one JSON object of the shape.
    let report = dir.join("report");
    let out = handful(&[
        "evaluate",
        "--model",
        &model,
        "--data",
        &data,
        "--allow-overlap",
        "--report",
        report.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ev: Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_eq!(ev["n"], 27);
    for method in [
        "force_before",
        "force_after",
        "volume",
        "ensemble",
        "closing",
    ] {
        let r = &ev["methods"][method]["rmse"];
        for k in ["0", "1", "2", "3", "4+", "overall"] {
            assert!(r.get(k).is_some(), "{method} lacks rmse {k}");
        }
        assert!(r["overall"].as_f64().is_some(), "{method}");
        // Each score with its 95 % interval over piles, around it.
        let ci = &ev["methods"][method]["rmse_ci95"];
        for k in ["0", "1", "2", "3", "4+", "overall"] {
            assert!(ci.get(k).is_some(), "{method} lacks rmse_ci95 {k}");
        }
        let (lo, hi) = (
            ci["overall"][0].as_f64().unwrap(),
            ci["overall"][1].as_f64().unwrap(),
        );
        let overall = r["overall"].as_f64().unwrap();
        assert!(
            lo <= overall && overall <= hi,
            "{method}: {overall} not in [{lo}, {hi}]"
        );
        assert_eq!(
            ev["methods"][method]["accuracy_ci95"]
                .as_array()
                .unwrap()
                .len(),
            2
        );
    }
    for method in ["naive", "encoder", "ensemble", "closing"] {
        let b = ev["methods"][method]["brier"].as_f64().unwrap();
        assert!((0.0..=2.0).contains(&b), "{method} brier {b}");
        assert!(ev["methods"][method]["ece"].as_f64().is_some(), "{method}");
    }
    // What was scored: the files, their hashes and seeds.
    assert_eq!(ev["piles"], 27);
    let files = ev["data"].as_array().unwrap();
    assert!(!files.is_empty());
    assert_eq!(files[0]["seeds"], serde_json::json!([1]));
    assert_eq!(files[0]["sha256"].as_str().unwrap().len(), 64);
    assert!(ev["methods"]["ensemble"]["accuracy"].as_f64().is_some());
    let v = ev["methods"]["volume"]["upper_bound_violations"]
        .as_f64()
        .unwrap();
    assert!((0.0..=1.0).contains(&v));
    let md = std::fs::read_to_string(report.join("report.md")).unwrap();
    assert!(md.contains("| ensemble |") && md.contains("confusion-ensemble.png"));
    assert!(report.join("confusion-ensemble.png").exists());
    // The text form is the same table.
    let text = String::from_utf8(
        handful(&[
            "evaluate",
            "--model",
            &model,
            "--data",
            &data,
            "--allow-overlap",
        ])
        .stdout,
    )
    .unwrap();
    assert!(text.contains("| closing |"), "{text}");

    // The estimator benchmark runs on the model (PyTorch is optional).
    let b = ok_json(&[
        "bench",
        "estimator",
        "--model",
        &model,
        "--data",
        &data,
        "--epochs",
        "1",
        "--frames",
        "20",
        "--json",
    ]);
    assert_eq!(b["rows"], 27);
    assert!(b["ensemble"]["p50_us"].as_f64().unwrap() > 0.0);
    assert!(b["candle"]["autoencoder_s_per_epoch"].as_f64().unwrap() > 0.0);
    assert!(b["torch"].is_null());
    refused(
        &[
            "bench",
            "estimator",
            "--model",
            &model,
            "--data",
            &data,
            "--epochs",
            "1",
            "--python",
            "/nonexistent/python",
        ],
        "/nonexistent/python",
    );

    // Transfer: fine-tune from the model, on the 40/10/50 split (here
    // keeping each network's best epoch on the validation split).
    let tuned = dir.join("tuned").display().to_string();
    train(&data, &tuned, &["--from", &model, "--keep-best"]);
    let card: Value = serde_json::from_str(
        &std::fs::read_to_string(std::path::Path::new(&tuned).join("card.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(card["training"]["split"], serde_json::json!([0.4, 0.1]));
    assert_eq!(card["training"]["from"], model.as_str());
    assert_eq!(card["training"]["keep_best"], true);
    assert_eq!(card["training"]["best_epochs"].as_array().unwrap().len(), 6);

    // Refusals, each naming what is wrong.
    refused(
        &[
            "train",
            "--objects",
            "ball",
            "--data",
            &data,
            "--out",
            &model,
            "--epochs",
            "1",
        ],
        "already holds a model",
    );
    refused(
        &[
            "train",
            "--objects",
            "ball",
            "--data",
            "/nonexistent/x.mcap",
            "--out",
            "/tmp/never",
            "--epochs",
            "1",
        ],
        "/nonexistent/x.mcap",
    );
    refused(
        &[
            "train",
            "--objects",
            "cube",
            "--data",
            &data,
            "--out",
            dir.join("c").to_str().unwrap(),
            "--epochs",
            "1",
        ],
        "holds ball trials, the model is for cube",
    );
    refused(
        &[
            "train",
            "--objects",
            "ball",
            "--data",
            &data,
            "--out",
            dir.join("c").to_str().unwrap(),
            "--from",
            "/nonexistent/m",
        ],
        "/nonexistent/m/card.json",
    );
    // Settings that would write a model that is none, each named; nothing
    // written.
    let never = dir.join("never");
    for (flag, value, needle) in [
        (
            "--epochs",
            "0",
            "--epochs 0 / --autoencoder-epochs 0: give at least 1",
        ),
        (
            "--autoencoder-epochs",
            "0",
            "--autoencoder-epochs 0: give at least 1",
        ),
        ("--batch", "0", "--batch 0: give at least 1"),
        (
            "--object-size",
            "0",
            "--object-size 0: give the ball's diameter",
        ),
        ("--object-size", "NaN", "--object-size NaN"),
    ] {
        refused(
            &[
                "train",
                "--objects",
                "ball",
                "--data",
                &data,
                "--out",
                never.to_str().unwrap(),
                flag,
                value,
            ],
            needle,
        );
    }
    assert!(!never.exists());
    // A damaged model: the file is named.
    let broken = dir.join("broken");
    std::fs::create_dir_all(&broken).unwrap();
    for f in std::fs::read_dir(m).unwrap() {
        let f = f.unwrap().path();
        std::fs::copy(&f, broken.join(f.file_name().unwrap())).unwrap();
    }
    std::fs::write(broken.join("closing.json"), b"not weights").unwrap();
    refused(
        &[
            "evaluate",
            "--model",
            broken.to_str().unwrap(),
            "--data",
            &data,
        ],
        "closing.json",
    );
    std::fs::remove_file(broken.join("encoder.safetensors")).unwrap();
    refused(
        &[
            "evaluate",
            "--model",
            broken.to_str().unwrap(),
            "--data",
            &data,
        ],
        "encoder.safetensors: missing",
    );
    let card_text = std::fs::read_to_string(m.join("card.json")).unwrap();
    std::fs::write(
        broken.join("card.json"),
        card_text.replace("\"version\": 1", "\"version\": 7"),
    )
    .unwrap();
    refused(
        &[
            "evaluate",
            "--model",
            broken.to_str().unwrap(),
            "--data",
            &data,
        ],
        "v7 is not handful-model v1",
    );
    refused(
        &["evaluate", "--model", "/nonexistent/model", "--data", &data],
        "/nonexistent/model/card.json",
    );
    // No trials to evaluate on: a directory without trial logs, and a log
    // whose trials have no labels.
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    refused(
        &[
            "evaluate",
            "--model",
            &model,
            "--data",
            empty.to_str().unwrap(),
        ],
        "no trial logs",
    );
    let head = std::fs::read(first_log(std::path::Path::new(&data))).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &head[..2000]).unwrap();
    refused(
        &[
            "evaluate",
            "--model",
            &model,
            "--data",
            cut.to_str().unwrap(),
        ],
        "no labelled trials",
    );
}

#[test]
fn reestimate_scores_by_pile_names_its_data_and_checks_every_input_first() {
    // Quick grid twice on 60 balls: 18 trials on 2 piles (seed 5: piles
    // the shipped ball model never saw).
    let dir = tmp("reestimate-piles");
    let data = dir.join("data");
    ok_json(&[
        "collect",
        "--objects",
        "ball",
        "--count",
        "60",
        "--grid",
        "quick",
        "--repeats",
        "2",
        "--seed",
        "5",
        "--out",
        data.to_str().unwrap(),
        "--json",
    ]);
    let file = first_log(&data);
    let f = file.to_str().unwrap();
    let model = format!("{}/models/ball", env!("CARGO_MANIFEST_DIR"));
    let ev = ok_json(&["evaluate", "--model", &model, "--data", f, "--json"]);
    assert_eq!(
        (ev["n"].as_u64(), ev["piles"].as_u64()),
        (Some(18), Some(2))
    );
    let out = dir.join("re");
    let re = ok_json(&[
        "reestimate",
        "--model",
        &model,
        f,
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    // The same trials, grouped as evaluate groups them, and the file
    // scored named with its hash.
    let new = &re["new"];
    assert_eq!(
        (new["n"].as_u64(), new["piles"].as_u64()),
        (Some(18), Some(2)),
        "{new}"
    );
    assert_eq!(new["data"][0]["path"], f);
    assert_eq!(new["data"][0]["sha256"], ev["data"][0]["sha256"]);
    assert_eq!(new["data"][0]["seeds"], serde_json::json!([5]));
    // The live code path scores every method as evaluate does, bit for
    // bit (the file holds its trials pile by pile, not in time order).
    for (name, m) in new["methods"].as_object().unwrap() {
        assert_eq!(m["rmse"], ev["methods"][name]["rmse"], "{name}");
        assert_eq!(m["accuracy"], ev["methods"][name]["accuracy"], "{name}");
    }

    // Two piles, neither in the validation split: --keep-best has no
    // epochs to choose on, and says so.
    refused(
        &[
            "train",
            "--objects",
            "ball",
            "--data",
            f,
            "--out",
            dir.join("m").to_str().unwrap(),
            "--epochs",
            "2",
            "--keep-best",
        ],
        "--keep-best picks epochs on the validation split, and these 18 trials put none in it",
    );
    // A second input that is not a trial log: refused before anything is
    // copied, naming it.
    let not_log = dir.join("pile.json");
    std::fs::write(&not_log, "{}").unwrap();
    let out2 = dir.join("re2");
    let bad = handful(&[
        "reestimate",
        "--model",
        &model,
        f,
        not_log.to_str().unwrap(),
        "--out",
        out2.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success() && err.contains("pile.json"), "{err}");
    assert!(
        !out2.join(file.file_name().unwrap()).exists(),
        "a copy was written"
    );

    // A CSV export, then another into the same file: refused, the first
    // kept as it was.
    let csv = dir.join("t.csv");
    let c = csv.to_str().unwrap();
    let export = [
        "export",
        "--format",
        "csv",
        "--objects",
        "ball",
        "--data",
        f,
        "--out",
        c,
    ];
    let done = handful(&export);
    assert!(
        done.status.success(),
        "{}",
        String::from_utf8_lossy(&done.stderr)
    );
    let first = std::fs::read(&csv).unwrap();
    assert_eq!(
        first.iter().filter(|b| **b == b'\n').count(),
        19,
        "a header and 18 rows"
    );
    refused(&export, "t.csv exists already");
    assert_eq!(std::fs::read(&csv).unwrap(), first);
    let cubes = dir.join("cubes.csv");
    let mut other = export;
    other[4] = "cube";
    other[8] = cubes.to_str().unwrap();
    refused(&other, "is of ball, not cube (--objects)");
    assert!(!cubes.exists());
    // A cut trial log: scored on its readable trials, and said so, on
    // stderr and in the report.
    let bytes = std::fs::read(&file).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let c = cut.to_str().unwrap();
    let run = handful(&["evaluate", "--model", &model, "--data", c, "--json"]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        err.contains("cut.mcap") && err.contains("only its readable trials are used"),
        "{err}"
    );
    let ev: Value = serde_json::from_slice(&run.stdout).unwrap();
    assert!(ev["n"].as_u64().unwrap() < 18, "{ev}");
    assert!(!ev["problems"].as_array().unwrap().is_empty(), "{ev}");
    std::fs::remove_dir_all(&dir).unwrap();
}
