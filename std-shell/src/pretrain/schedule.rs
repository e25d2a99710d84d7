//! The learning rate over a run (`--lr-schedule`).
//!
//! `one-cycle` is RAFT's `OneCycleLR` with linear annealing: from
//! `lr / 25` up to `lr` over the first [`WARMUP_FRACTION`] of the steps,
//! then linearly down to `lr / 25 / 1e4` at the last step. A fresh Adam's
//! first updates are its largest (the moments start at zero), and a run
//! that starts from trained weights at full rate first throws them off
//! (stage 3 of the shipped FlowNet: forward EPE 1.3 -> 12 px before it
//! recovered); the slow start avoids that, the slow end settles.

/// Share of the steps spent warming up.
pub const WARMUP_FRACTION: f64 = 0.05;

/// How the rate moves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LrSchedule {
    /// `--lr` at every step.
    Constant,
    /// Warm up, then anneal (module docs).
    OneCycle,
}

impl LrSchedule {
    pub fn name(self) -> &'static str {
        match self {
            LrSchedule::Constant => "constant",
            LrSchedule::OneCycle => "one-cycle",
        }
    }

    /// The rate of step `step` (0-based) of a run of `total` steps with
    /// peak rate `lr`.
    pub fn lr(self, lr: f32, step: u64, total: u64) -> f32 {
        match self {
            LrSchedule::Constant => lr,
            LrSchedule::OneCycle => {
                let lr = lr as f64;
                let (start, end) = (lr / 25.0, lr / 25.0 / 1e4);
                let up = ((total as f64 * WARMUP_FRACTION).round() as u64).max(1);
                let r = if step < up {
                    start + (lr - start) * step as f64 / up as f64
                } else {
                    let down = total.saturating_sub(1).saturating_sub(up).max(1);
                    lr + (end - lr) * (step - up).min(down) as f64 / down as f64
                };
                r as f32
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_cycle_rises_to_the_peak_then_falls_to_its_floor() {
        let s = LrSchedule::OneCycle;
        let lr = 1e-4f32;
        assert!((s.lr(lr, 0, 1000) - 4e-6).abs() < 1e-12);
        assert_eq!(s.lr(lr, 50, 1000), lr);
        assert!(s.lr(lr, 25, 1000) > s.lr(lr, 10, 1000));
        assert!(s.lr(lr, 500, 1000) < lr && s.lr(lr, 500, 1000) > s.lr(lr, 900, 1000));
        assert!((s.lr(lr, 999, 1000) - 4e-10).abs() < 1e-13);
        assert_eq!(LrSchedule::Constant.lr(lr, 999, 1000), lr);
    }
}
