//! handful-estimator
