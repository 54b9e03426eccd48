//! handful-bench: every `handful bench` measurement, each beside the
//! reference it is judged against in the same run (docs/benchmarks.md):
//! the bus against raw iceoryx2 and raw Zenoh ([`bus`], [`round_trip`],
//! [`throughput`]), trial logs against the raw mcap crate
//! ([`trial_log`]), training and inference against PyTorch
//! ([`estimator`]), the live estimator and re-estimation ([`live`]), many
//! robots into one recorder and one estimator ([`load`]), the viewer
//! ([`viewer`]), the pick protocols against the `lift` baseline
//! ([`pick`]). [`process`] starts handful processes and waits until they
//! are ready, on this host or in one of two network namespaces that stand
//! for two hosts: the benchmarks' harness and the end-to-end tests'.
//! Nothing here is part of a product process.

pub mod bus;
pub mod estimator;
pub mod live;
pub mod load;
pub mod pick;
pub mod process;
pub mod round_trip;
pub mod throughput;
pub mod trial_log;
pub mod viewer;
