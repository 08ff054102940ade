//! The application layer: the demo, the benchmarks, the accuracy study and the charts they
//! draw. It uses every stage; no stage uses it.

pub mod accuracy;
pub mod bench;
pub mod demo;
pub mod plot;
pub mod progress_bar;
