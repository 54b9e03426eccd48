//! A recording in parts: a process restarted after a crash never writes
//! over what its predecessor left (`trials.mcap` stays as it was) and goes
//! on in the next part beside it (`trials.2.mcap`, ...).

use std::path::{Path, PathBuf};

/// Part `n` (from 2) of a recording at `path`: `trials.mcap` ->
/// `trials.2.mcap`.
pub fn numbered(path: &Path, n: u32) -> PathBuf {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned());
    let name = match path.extension() {
        Some(e) => format!("{}.{n}.{}", stem.unwrap_or_default(), e.to_string_lossy()),
        None => format!("{}.{n}", stem.unwrap_or_default()),
    };
    path.with_file_name(name)
}

/// `path`, or when it exists its first free part (`trials.2.mcap`, ...).
pub fn next_part(path: &Path) -> PathBuf {
    if !path.exists() {
        return path.to_path_buf();
    }
    (2u32..)
        .map(|n| numbered(path, n))
        .find(|p| !p.exists())
        .expect("a free part number")
}

/// The parts of a recording that exist: `path` and its numbered parts.
pub fn parts(path: &Path) -> Vec<PathBuf> {
    std::iter::once(path.to_path_buf())
        .chain((2u32..).map(|n| numbered(path, n)))
        .take_while(|p| p.exists())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_are_numbered_beside_the_first() {
        let dir = std::env::temp_dir().join(format!("handful-parts-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let first = dir.join("trials.mcap");
        let _ = std::fs::remove_file(&first);
        assert_eq!(next_part(&first), first);
        assert!(parts(&first).is_empty());
        std::fs::write(&first, b"x").unwrap();
        assert_eq!(next_part(&first), dir.join("trials.2.mcap"));
        std::fs::write(dir.join("trials.2.mcap"), b"x").unwrap();
        assert_eq!(next_part(&first), dir.join("trials.3.mcap"));
        assert_eq!(parts(&first), [first.clone(), dir.join("trials.2.mcap")]);
        assert_eq!(numbered(Path::new("/a/log"), 4), Path::new("/a/log.4"));
        std::fs::remove_dir_all(dir).unwrap();
    }
}
