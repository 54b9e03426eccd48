//! Loading the JSON files that override model defaults (hand geometry,
//! arm mount, ...), with errors that name the file and the place in it.

use std::path::Path;

use serde::de::DeserializeOwned;

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{what} file {path}")]
    Read {
        what: &'static str,
        path: String,
        source: std::io::Error,
    },
    #[error("{what} file {path}, line {line} column {column}: {message}")]
    Parse {
        what: &'static str,
        path: String,
        line: usize,
        column: usize,
        message: String,
    },
}

/// Reads `path` as JSON into `T`; `what` names the file's role in errors.
pub fn load_json<T: DeserializeOwned>(path: &Path, what: &'static str) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        what,
        path: path.display().to_string(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| ConfigError::Parse {
        what,
        path: path.display().to_string(),
        line: e.line(),
        column: e.column(),
        message: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hand::HandModel;

    #[test]
    fn errors_name_the_file_and_place() {
        let dir = std::env::temp_dir().join(format!("handful-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let e = load_json::<HandModel>(&dir.join("nope.json"), "hand model").unwrap_err();
        assert!(
            e.to_string().starts_with("hand model file ") && e.to_string().contains("nope.json")
        );
        let bad = dir.join("bad.json");
        std::fs::write(&bad, "{\n  \"geometry\": 3\n}").unwrap();
        let e = load_json::<HandModel>(&bad, "hand model")
            .unwrap_err()
            .to_string();
        assert!(e.contains("bad.json, line 2"), "{e}");
        let good = dir.join("good.json");
        std::fs::write(&good, serde_json::to_string(&HandModel::default()).unwrap()).unwrap();
        assert_eq!(
            load_json::<HandModel>(&good, "hand model").unwrap(),
            HandModel::default()
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
