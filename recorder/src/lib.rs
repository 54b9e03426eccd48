//! handful-recorder
