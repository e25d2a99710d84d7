//! One module per `ovo` subcommand. Each `run(args)` gets the arguments
//! starting with the subcommand's own name (as clap's `try_parse_from` wants).

pub mod bench;
pub mod eval;
pub mod export;
pub mod keyframe_dump;
pub mod pose;
pub mod pretrain;
pub mod run;
pub mod progress;
pub mod run_log;
pub mod study;
