//! The shipped models (models/): each loads, and reproduces, on a small
//! fixed dataset collected here by the deterministic simulator, the
//! evaluation stored beside it when it was shipped (`check.json`, written
//! by the command in docs/estimators.md). Numbers are compared to 1e-6:
//! another CPU may round the networks' last bits differently.

mod common;
use common::{ok_json, tmp};

use serde_json::Value;

fn close(a: &Value, b: &Value, path: &str) {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!(
                (x - y).abs() <= 1e-6 * (1.0 + y.abs()),
                "{path}: {x} vs {y}"
            );
        }
        (Value::Object(x), Value::Object(y)) => {
            assert_eq!(
                x.keys().collect::<Vec<_>>(),
                y.keys().collect::<Vec<_>>(),
                "{path}"
            );
            for (k, v) in x {
                close(v, &y[k], &format!("{path}.{k}"));
            }
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{path}");
            for (i, (u, v)) in x.iter().zip(y).enumerate() {
                close(u, v, &format!("{path}[{i}]"));
            }
        }
        _ => assert_eq!(a, b, "{path}"),
    }
}

#[test]
fn every_shipped_model_reproduces_its_check() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let dir = tmp("shipped");
    let mut checked = 0;
    for (model, objects) in [
        ("ball", "ball"),
        ("cube", "cube"),
        ("ball-real", "ball"),
        ("foam-cube", "foam-cube"),
    ] {
        let m = root.join(model);
        let card: Value =
            serde_json::from_str(&std::fs::read_to_string(m.join("card.json")).unwrap()).unwrap();
        assert_eq!(card["object_kind"], objects.replace('-', "_"), "{model}");
        let want: Value =
            serde_json::from_str(&std::fs::read_to_string(m.join("check.json")).unwrap()).unwrap();
        let data = dir.join(model);
        let profile = if model.ends_with("real") || model == "foam-cube" {
            "bh8-real"
        } else {
            "ideal"
        };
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
            "--seed",
            "3",
            "--profile",
            profile,
            "--out",
            data.to_str().unwrap(),
            "--json",
        ]);
        let mut got = ok_json(&[
            "evaluate",
            "--model",
            m.to_str().unwrap(),
            "--data",
            data.to_str().unwrap(),
            "--json",
        ]);
        // The data scored: this run's paths, and hashes of files that name
        // this host; the trials in them are what the check pins.
        let data = got.as_object_mut().unwrap().remove("data").unwrap();
        assert_eq!(data.as_array().unwrap().len(), 1, "{data}");
        close(&got, &want, model);
        // Every method gave a valid estimate for every trial.
        for (name, s) in got["methods"].as_object().unwrap() {
            assert_eq!(s["invalid"], 0, "{model} {name}");
        }
        checked += 1;
    }
    assert_eq!(checked, 4);
}
