//! The bundled indoor sequence as input of the network front end
//! (`ovo_core::vo::adapt::NetFrontEnd`), for the tests that run its
//! per-frame path: the allocation counts, with and without threads.

use ovo::datasets::{self, ColorMode};
use ovo::vo_inputs::{planar_rgb, relative_pose_f32, to_core};
use ovo_core::nn::depthnet::DepthNetConfig;
use ovo_core::nn::flownet::FlowNetConfig;
use ovo_core::refine::photometric::Camera;
use ovo_core::vo::adapt::AdaptConfig;

/// A small front end for `fixtures/sequences/indoor-tum` (2 GRU iterations,
/// DepthNet's indoor range) and its first frames at that size.
pub struct IndoorFrames {
    pub cfg: AdaptConfig,
    /// Planar RGB of frames `0..n` at the network size.
    pub images: Vec<Vec<f32>>,
    /// Ground-truth `T_2_0` (a pose target for adaptation).
    pub pose_2_0: [f32; 12],
}

/// The first `n` (at least 3) frames of the bundled indoor sequence at `h x w`.
pub fn indoor(h: usize, w: usize, n: usize) -> IndoorFrames {
    let seq = datasets::open(&crate::fixtures().join("sequences/indoor-tum")).unwrap();
    let k = seq.intrinsics().resized(seq.native_size(), (w, h));
    let mut d = DepthNetConfig::new(h, w, 0.5);
    d.max_depth = 10.0;
    let cfg = AdaptConfig::new(FlowNetConfig::small(h, w, 2), d, Camera { fx: k.fx as f32, fy: k.fy as f32, cx: k.cx as f32, cy: k.cy as f32 });
    let images = (0..n.max(3))
        .map(|i| {
            let f = seq.frame(i, ColorMode::Rgb, Some((w, h))).unwrap();
            let mut v = vec![0.0; 3 * w * h];
            planar_rgb(&f.image, &mut v).unwrap();
            v
        })
        .collect();
    let (p0, p2) = (seq.gt_pose(0).unwrap().unwrap(), seq.gt_pose(2).unwrap().unwrap());
    IndoorFrames { cfg, images, pose_2_0: relative_pose_f32(&to_core(&p2), &to_core(&p0)) }
}

/// The per-frame path the allocation tests count: a keyframe on frame 0,
/// then for every later frame FlowNet both ways, the targets (a constant
/// inverse depth `inv` and `pose`) and 2 adaptation steps, then a new keyframe
/// on frame 2. Returns the adaptation steps that ran. Allocates nothing
/// itself (the caller counts allocations around it).
pub fn adapt_over_frames<const N: usize>(fe: &mut ovo_core::vo::adapt::NetFrontEnd<'_, N>, images: &[Vec<f32>], inv: &[f32], pose: &[f32; 12]) -> usize {
    let mut steps = 0;
    fe.set_keyframe(&images[0]).unwrap();
    for img in &images[1..] {
        fe.flow(img).unwrap();
        fe.set_targets(inv, pose).unwrap();
        steps += fe.adapt(2).unwrap().steps;
    }
    fe.set_keyframe(&images[2]).unwrap();
    steps
}
