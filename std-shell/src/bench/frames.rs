//! `ovo bench frames`: `ovo run`'s time per frame on 1 thread and on
//! `--threads` threads, the two counts alternating frame by frame within
//! each run.
//!
//! Why not a 1-thread run after an N-thread one: on a shared machine the
//! speed drifts by a fifth and more between two runs ten seconds apart
//! (docs/bench.md, "Threads"), more than the difference being measured.
//! Here one pool of `--threads` threads runs frame t on all of them and
//! frame t + 1 on the calling thread alone (`ThreadPool::set_alone`), and
//! the next run swaps the two, so each round (two runs) times every frame
//! at both counts within the same minute. A frame alone does what
//! `--threads 1` does: kernels unsplit, and both flows on FlowNet's own
//! tape (`NetFrontEnd` leaves FlowNet's copy out on one worker and
//! refreshes it when next used).
//!
//! What runs is `ovo run --sequence S --frames 10` with every default and
//! the shipped weights (`S` is `fixtures/sequences/street-heldout-901`, or
//! the folder in `OVO_BENCH_SEQUENCE`); the first frame (the first
//! keyframe's DepthNet) is left out, as `ovo run` leaves it out of its
//! `ms_mean`. Every run must give the same trajectory, bit for bit, or the
//! bench fails.

use std::path::PathBuf;

use anyhow::{bail, Result};
use serde_json::json;

use super::{median, Options, Report};
use crate::cli::run::{net_options_of, run_net_logged, StageTimes};
use crate::datasets;
use crate::pool::ThreadSchedule;

/// Frames of each run, as in the issue's `ovo run --frames 10`.
const FRAMES: usize = 10;

fn sequence() -> Result<PathBuf> {
    super::sequence_dir("OVO_BENCH_SEQUENCE", "fixtures/sequences/street-heldout-901")
}

/// One stage's seconds in a frame's [`StageTimes`] (or their total).
type Stage = fn(&StageTimes) -> f64;

fn total(s: &StageTimes) -> f64 {
    s.flow + s.depth + s.track + s.klt + s.refine + s.adapt
}

/// Seconds per frame, summed by stage, at one thread count.
#[derive(Default, Clone, Copy)]
struct Sums {
    frames: usize,
    stages: StageTimes,
}

impl Sums {
    fn add(&mut self, s: &StageTimes) {
        self.frames += 1;
        let t = &mut self.stages;
        (t.flow, t.depth, t.track, t.klt, t.refine, t.adapt) = (t.flow + s.flow, t.depth + s.depth, t.track + s.track, t.klt + s.klt, t.refine + s.refine, t.adapt + s.adapt);
    }
    /// Milliseconds per frame of `f`.
    fn ms(&self, f: impl Fn(&StageTimes) -> f64) -> f64 {
        1e3 * f(&self.stages) / self.frames.max(1) as f64
    }
}

/// The `frames` entry of [`super::BENCHES`].
pub fn run(opt: &Options) -> Result<Report> {
    if opt.threads < 2 {
        bail!("ovo bench frames compares 1 thread with --threads: give --threads 2 or more");
    }
    let seq_dir = sequence()?;
    let seq_arg = seq_dir.to_string_lossy().into_owned();
    let frames = FRAMES.to_string();
    let mut opts = net_options_of(&["--sequence", &seq_arg, "--frames", &frames])?;
    opts.threads = opt.threads;
    let seq = datasets::open(&seq_dir)?;
    let (mut one, mut many) = (Sums::default(), Sums::default());
    let mut round_ratios = Vec::with_capacity(opt.reps);
    let mut first_poses: Option<Vec<u64>> = None;
    for _ in 0..opt.reps {
        let (mut r1, mut rn) = (Sums::default(), Sums::default());
        for all_on_even in [true, false] {
            opts.thread_schedule = ThreadSchedule::Alternating { all_on_even };
            let out = run_net_logged(&seq_dir, &opts, None, None, None)?;
            let bits: Vec<u64> = out.run.poses.iter().flat_map(|p| p.r.iter().flatten().chain(&p.t).map(|x| x.to_bits()).collect::<Vec<_>>()).collect();
            match &first_poses {
                None => first_poses = Some(bits),
                Some(b) if *b != bits => bail!("{}: the trajectory changed with the thread schedule (a bug: the bits may not depend on threads)", seq.name()),
                Some(_) => {}
            }
            for (t, s) in out.times.iter().enumerate().skip(1) {
                if opts.thread_schedule.alone_at(t) {
                    r1.add(s);
                    one.add(s);
                } else {
                    rn.add(s);
                    many.add(s);
                }
            }
        }
        round_ratios.push(rn.ms(total) / r1.ms(total));
    }
    let ratio = many.ms(total) / one.ms(total);
    let n = opt.threads;
    let mut text = format!("`ovo run --sequence {seq_arg} --frames {FRAMES}`, 1 and {n} threads alternating frame by frame, {} rounds of 2 runs (frame 0 left out)\n", opt.reps);
    text.push_str(&format!("{:<10} {:>10} {:>10} {:>8}\n", "ms/frame", "1 thread", format!("{n} threads"), "ratio"));
    let rows: [(&str, Stage); 7] = [("total", total), ("flow", |s| s.flow), ("adapt", |s| s.adapt), ("klt", |s| s.klt), ("track", |s| s.track), ("depth", |s| s.depth), ("refine", |s| s.refine)];
    for (label, f) in rows {
        let (a, b) = (one.ms(f), many.ms(f));
        text.push_str(&format!("{label:<10} {a:>10.1} {b:>10.1} {:>8.3}\n", b / a));
    }
    let rounds: Vec<String> = round_ratios.iter().map(|r| format!("{r:.3}")).collect();
    text.push_str(&format!("per round: {} (median {:.3}); same trajectory in every run: yes\n", rounds.join(", "), median(round_ratios.clone())));
    let stage_json = |s: &Sums| json!({"flow": s.ms(|t| t.flow), "adapt": s.ms(|t| t.adapt), "klt": s.ms(|t| t.klt), "track": s.ms(|t| t.track), "depth": s.ms(|t| t.depth), "refine": s.ms(|t| t.refine)});
    let json = json!({
        "bench": "frames", "sequence": seq_arg, "frames": FRAMES, "threads": n, "reps": opt.reps,
        "ms_per_frame_1_thread": one.ms(total), "ms_per_frame_threads": many.ms(total), "ratio": ratio,
        "round_ratios": round_ratios, "median_round_ratio": median(round_ratios.clone()),
        "stages_1_thread": stage_json(&one), "stages_threads": stage_json(&many), "same_bits": true,
    });
    Ok(Report { json, text })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_round_times_every_frame_once_alone_and_once_on_all_threads() {
        let [even, odd] = [true, false].map(|all_on_even| ThreadSchedule::Alternating { all_on_even });
        for t in 0..2 * FRAMES {
            assert_ne!(even.alone_at(t), odd.alone_at(t), "frame {t}");
            assert!(!ThreadSchedule::All.alone_at(t));
        }
        assert!(!even.alone_at(0) && even.alone_at(1));
    }

    #[test]
    fn frames_bench_refuses_one_thread() {
        let err = run(&Options { reps: 1, threads: 1 }).err().expect("1 thread has nothing to compare").to_string();
        assert!(err.contains("--threads 2"), "{err}");
    }
}
