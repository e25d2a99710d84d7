//! Audit hook: every op reports what it computed through an `AuditSink`.
//! (Built by the autodiff-engine work; see issue 2.)
