//! Learning: optimisers and the losses of online adaptation.

pub mod adam;
pub mod losses;
