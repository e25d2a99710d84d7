//! `ovo bench memory`: what the per-frame loop of `ovo run --flow net
//! --depth net` sets up, at 128x416 and 192x256 (FlowNet-S 8 iterations,
//! DepthNet-0.5), from the components' own `plan`/`memory_len`, and the
//! tape's measured high-water mark beside its planned scratch.
//!
//! Front-end configurations: adaptation on (2 Adam steps, the paper's),
//! adaptation on with 3 Gauss-Newton iterations refining the targets, and
//! adaptation off (both networks by liveness on tapes without gradients);
//! the first and the last also as `ovo run --threads` above 1 sets them up,
//! with FlowNet's copy for F(t,k) (`AdaptConfig::parallel_flows`). The odometry (selection, essential/PnP, depth filter) is
//! `Odometry::memory_len` plus the struct itself (it keeps its per-frame
//! point buffers inline). The configurations that are built run three
//! frames on textured images (shapes, not values, decide the memory) and
//! report the high-water mark `NetFrontEnd::budget` measured.

use anyhow::{anyhow, Result};
use ovo_core::geometry::camera::Pinhole;
use ovo_core::nn::depthnet::DepthNetConfig;
use ovo_core::nn::flownet::FlowNetConfig;
use ovo_core::refine::photometric::Camera;
use ovo_core::tape::liveness::PlanBuf;
use ovo_core::vo::adapt::{AdaptConfig, MemoryPlan, NetFrontEnd};
use ovo_core::vo::{Odometry, OdometryConfig};
use serde_json::json;

use super::{Options, Report};
use crate::cli::run::NET_NODES;

const SIZES: [(usize, usize); 2] = [(128, 416), (192, 256)];

fn mb(bytes: usize) -> f64 {
    bytes as f64 / 1e6
}

fn config(h: usize, w: usize, steps: usize, gn: usize, parallel_flows: bool) -> AdaptConfig {
    // KITTI-like intrinsics at the network size (Monodepth2's normalised K).
    let cam = Camera { fx: 0.58 * w as f32, fy: 1.92 * h as f32, cx: 0.5 * w as f32, cy: 0.5 * h as f32 };
    let mut c = AdaptConfig::new(FlowNetConfig::small(h, w, 8), DepthNetConfig::new(h, w, 0.5), cam);
    c.steps = steps;
    c.gn_iterations = gn;
    c.parallel_flows = parallel_flows;
    c
}

/// A texture moved `dx` pixels to the right, planar `[3, H, W]` in [0, 1].
fn texture(h: usize, w: usize, dx: usize) -> Vec<f32> {
    let hw = h * w;
    (0..3 * hw)
        .map(|i| {
            let (c, p) = (i / hw, i % hw);
            let (x, y) = ((p % w + w - dx % w) % w, p / w);
            let v = ((x / 5 + y / 7 + c) % 3) as f32 / 2.0;
            0.2 + 0.6 * v
        })
        .collect()
}

struct Case {
    label: &'static str,
    plan: MemoryPlan,
    plan_bytes: usize,
    measured: Option<(usize, usize)>,
}

#[allow(clippy::too_many_arguments)]
fn case(label: &'static str, h: usize, w: usize, steps: usize, gn: usize, parallel_flows: bool, build: bool) -> Result<Case> {
    let cfg = config(h, w, steps, gn, parallel_flows);
    let fe_err = |e| anyhow!("{label} {h}x{w}: {e}");
    let mut plans = vec![PlanBuf::default(); NetFrontEnd::<NET_NODES>::plan_len(&cfg).map_err(fe_err)?];
    let plan = NetFrontEnd::<NET_NODES>::plan(&cfg, &mut plans).map_err(fe_err)?;
    let plan_bytes = plans.len() * std::mem::size_of::<PlanBuf>();
    let measured = if build {
        let mut mem = vec![0.0f32; plan.total()];
        let mut fe = Box::new(NetFrontEnd::<NET_NODES>::new(&cfg, &mut mem, &mut plans, 0).map_err(fe_err)?);
        let inv = vec![0.2f32; h * w];
        let pose = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, -0.05];
        fe.set_keyframe(&texture(h, w, 0)).map_err(fe_err)?;
        for t in 1..=3 {
            fe.flow(&texture(h, w, t)).map_err(fe_err)?;
            if steps > 0 {
                fe.set_targets(&inv, &pose).map_err(fe_err)?;
                fe.adapt(steps).map_err(fe_err)?;
            }
        }
        let (budget, _, high_water) = fe.budget();
        Some((budget, high_water))
    } else {
        None
    };
    Ok(Case { label, plan, plan_bytes, measured })
}

/// Runs on a thread with a large stack: the front end keeps its tape nodes
/// inline and is built on the stack before it is boxed (as `ovo run`).
pub fn run(_opt: &Options) -> Result<Report> {
    crate::pool::on_large_stack("ovo-bench-memory", 256 << 20, measure_all)
}

fn measure_all() -> Result<Report> {
    let mut text = String::new();
    let mut results = Vec::new();
    for (h, w) in SIZES {
        let ocfg = OdometryConfig::new(w, h, Pinhole::new(0.58 * w as f64, 1.92 * h as f64, 0.5 * w as f64, 0.5 * h as f64).map_err(|e| anyhow!("{e}"))?);
        let odo_f32 = Odometry::memory_len(&ocfg).map_err(|e| anyhow!("{e}"))?;
        let odo_struct = std::mem::size_of::<Odometry<'static>>();
        let fe_struct = std::mem::size_of::<NetFrontEnd<'static, NET_NODES>>();
        let image = 3 * h * w * 4;
        text.push_str(&format!(
            "{h}x{w}: odometry (selection, essential/PnP, filter) {:.2} MB caller memory + {:.2} MB struct; front-end struct {:.2} MB (its {NET_NODES} tape nodes inline); image buffer {:.2} MB\n",
            mb(4 * odo_f32),
            mb(odo_struct),
            mb(fe_struct),
            mb(image)
        ));
        text.push_str("  front end                tape weights(+grads)  scratch  Adam  loss+GN+buffers  plans   total run   scratch high-water\n");
        for c in [
            case("adapt on", h, w, 2, 0, false, true)?,
            case("adapt on, threads > 1", h, w, 2, 0, true, true)?,
            case("adapt on + GN 3", h, w, 2, 3, false, true)?,
            case("adapt off (liveness)", h, w, 0, 0, false, true)?,
            case("adapt off, threads > 1", h, w, 0, 0, true, true)?,
        ] {
            let p = &c.plan;
            let total = 4 * p.total() + c.plan_bytes + 4 * odo_f32 + odo_struct + fe_struct + image;
            let hw = c.measured.map(|(b, m)| format!("{:.1} of {:.1} MB planned{}", mb(4 * m), mb(4 * b), if b == m { " (equal)" } else { "" })).unwrap_or_else(|| "not built".into());
            text.push_str(&format!(
                "  {:22} {:8.1}          {:8.1}  {:5.1}  {:8.1}        {:5.2}   {:7.1} MB   {}\n",
                c.label,
                mb(4 * p.tapes().persistent_len),
                mb(4 * p.tapes().scratch_len),
                mb(4 * p.adam),
                mb(4 * (p.losses + p.gauss_newton + p.buffers)),
                mb(c.plan_bytes),
                mb(total),
                hw
            ));
            results.push(json!({
                "height": h, "width": w, "front_end": c.label,
                "front_end_bytes": 4 * p.total(), "tape_persistent_bytes": 4 * p.tapes().persistent_len, "tape_scratch_bytes": 4 * p.tapes().scratch_len,
                "adam_bytes": 4 * p.adam, "losses_bytes": 4 * p.losses, "gauss_newton_bytes": 4 * p.gauss_newton, "buffers_bytes": 4 * p.buffers,
                "liveness_plan_bytes": c.plan_bytes,
                "gradients_live_bytes": 4 * p.grad_peak, "gradients_sum_bytes": 4 * p.grad_sum,
                "flow_warm_peak_bytes": 4 * p.flow_warm_peak, "flow_cold_peak_bytes": 4 * p.flow_cold_peak, "depth_peak_bytes": 4 * p.depth_peak,
                "odometry_bytes": 4 * odo_f32, "odometry_struct_bytes": odo_struct, "front_end_struct_bytes": fe_struct, "image_bytes": image,
                "total_bytes": total,
                "scratch_high_water_bytes": c.measured.map(|(_, m)| 4 * m), "scratch_planned_bytes": 4 * p.tapes().scratch_len,
            }));
        }
    }
    Ok(Report { json: json!({"bench": "memory", "results": results}), text })
}
