//! Real trials: the paper's protocol driven through a UR arm's own
//! interfaces (URScript on its script port, its state over RTDE) and the
//! Barrett hand's pucks, trial by trial, labelled by an operator or a
//! weighing, published on the bus so the recorder writes them as it
//! writes simulated ones. The same runner drives the simulated cell
//! (`handful bridge sim --pucks-listen`), which answers on the same
//! interfaces.

pub mod plan;
pub mod run;
pub mod schedule;
