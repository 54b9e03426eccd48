//! handful-viewer
