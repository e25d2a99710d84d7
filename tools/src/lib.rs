//! ovo-tools: shared code of the tool binaries.

pub mod synth;
