//! What every end-to-end test uses: the real binary, refusals, scratch dirs.
#![allow(dead_code)] // each test file uses its own part

use std::path::PathBuf;
use std::process::{Command, Output};

use serde_json::Value;

pub fn handful(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_handful"))
        .args(args)
        .output()
        .expect("run handful")
}

/// Runs `args`, which must succeed and print JSON.
pub fn ok_json(args: &[&str]) -> Value {
    let out = handful(args);
    assert!(
        out.status.success(),
        "handful {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}

/// A refused input: non-zero exit, no panic, and stderr says `needle`.
pub fn refused(args: &[&str], needle: &str) {
    let out = handful(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "handful {args:?} should fail");
    assert!(
        !err.contains("panicked"),
        "handful {args:?} panicked: {err}"
    );
    assert!(
        err.contains(needle),
        "handful {args:?}: {err:?} lacks {needle:?}"
    );
}

/// A fresh scratch directory for one test.
pub fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("handful-e2e-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
