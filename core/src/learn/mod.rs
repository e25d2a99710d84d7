//! Learning: optimisers (and, later, the losses of online adaptation).

pub mod adam;
