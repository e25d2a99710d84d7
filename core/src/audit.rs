//! Audit hook: every op reports what it computed through an [`AuditSink`].
//!
//! A robot that misbehaves in the field can replay a step with a sink that
//! logs (or compares) one [`Record`] per op: its step, position on the tape,
//! kind, shape and a hash of the exact output bits. Two runs agree bit for
//! bit exactly when their record streams agree, and the first differing
//! record names the op where they parted. The backward pass reports the
//! final gradient of every node in the same way.

/// Which pass produced a record.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// The op's output.
    Forward,
    /// The op's output gradient, once all of its consumers have contributed.
    Backward,
}

impl Phase {
    pub fn name(self) -> &'static str {
        match self {
            Phase::Forward => "forward",
            Phase::Backward => "backward",
        }
    }
}

/// One op's report.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Record<'r> {
    /// Steps counted by the tape (`Tape::reset` starts a new one).
    pub step: u32,
    /// Position of the node on the tape (creation order).
    pub index: u32,
    pub phase: Phase,
    /// The op's name as in OPSPEC (e.g. `"conv2d"`, `"param"`).
    pub kind: &'static str,
    pub dims: &'r [usize],
    /// [`hash_f32`] of the output (or gradient) values.
    pub hash: u64,
}

/// Receives one record per op. Implementations must not fail: an audit
/// sink that cannot store a record should count what it dropped.
pub trait AuditSink {
    fn record(&mut self, record: &Record<'_>);
}

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

/// FNV-1a 64 over the little-endian bytes of the f32 bit patterns, so the
/// hash is the same on every target and distinguishes `0.0` from `-0.0`
/// and every NaN payload.
pub fn hash_f32(values: &[f32]) -> u64 {
    let mut h = FNV_OFFSET;
    for v in values {
        for byte in v.to_bits().to_le_bytes() {
            h ^= u64::from(byte);
            h = h.wrapping_mul(FNV_PRIME);
        }
    }
    h
}

/// A sink that folds every record into one running hash: enough on a robot
/// to tell whether a step computed exactly what the desk computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HashChain {
    pub hash: u64,
    pub records: u64,
}

impl Default for HashChain {
    fn default() -> Self {
        HashChain { hash: FNV_OFFSET, records: 0 }
    }
}

impl AuditSink for HashChain {
    fn record(&mut self, r: &Record<'_>) {
        let mut h = self.hash;
        let mut eat = |x: u64| {
            for byte in x.to_le_bytes() {
                h ^= u64::from(byte);
                h = h.wrapping_mul(FNV_PRIME);
            }
        };
        eat(u64::from(r.step));
        eat(u64::from(r.index));
        eat(r.phase as u64);
        for &d in r.dims {
            eat(d as u64);
        }
        eat(r.hash);
        self.hash = h;
        self.records += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hash_matches_fnv1a_of_the_le_bytes() {
        // FNV-1a 64 of the empty input is the offset basis; of the four
        // bytes 00 00 80 3f (1.0f32) it is the published algorithm applied
        // byte by byte, recomputed here independently of `hash_f32`.
        assert_eq!(hash_f32(&[]), FNV_OFFSET);
        let mut h = FNV_OFFSET;
        for b in [0x00u8, 0x00, 0x80, 0x3f] {
            h = (h ^ u64::from(b)).wrapping_mul(FNV_PRIME);
        }
        assert_eq!(hash_f32(&[1.0]), h);
        assert_ne!(hash_f32(&[0.0]), hash_f32(&[-0.0]));
    }
}
