//! handful-bridge
