//! An audit sink that keeps the op kind of every forward record, for tests
//! that check which ops a network records (and how often).

use ovo_core::audit::{AuditSink, Phase, Record};

#[derive(Default)]
pub struct ForwardKinds(pub Vec<&'static str>);

impl AuditSink for ForwardKinds {
    fn record(&mut self, r: &Record<'_>) {
        if r.phase == Phase::Forward {
            self.0.push(r.kind);
        }
    }
}

impl ForwardKinds {
    /// Forward records of `kind` (an op's audit name, e.g. `"conv2d"`).
    pub fn count(&self, kind: &str) -> usize {
        self.0.iter().filter(|k| **k == kind).count()
    }
}
