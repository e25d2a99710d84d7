//! `ovo`: everything that touches the outside world around `ovo-core`:
//! images, datasets, weights, evaluation, benchmarks and the command line.

pub mod bench;
pub mod cli;
pub mod datasets;
pub mod eval;
pub mod geometry_io;
pub mod imageio;
pub mod plot;
pub mod pool;
pub mod pretrain;
pub mod study;
pub mod vo_inputs;
pub mod weights;
