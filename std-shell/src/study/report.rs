//! The study's report: `REPORT.md` (tables a reader scans, pictures a
//! reader looks at, the paper's ablation ordering checked sequence by
//! sequence), and beside it a folder with `results.json` (every number,
//! no timings: the same bytes on every rerun), `timings.json` (what this
//! machine measured) and the SVG pictures.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde_json::{json, Value};

use super::config::{ConfigKind, Plan, Source};
use super::metrics::{RunMetrics, Timing};
use super::svg::{palette, LinePlot, Series};

/// One run as the report sees it.
pub struct Row {
    pub sequence: usize,
    pub config: usize,
    pub metrics: std::result::Result<RunMetrics, String>,
    pub timing: Option<Timing>,
}

/// What the report says about each sequence besides its runs.
pub struct SequenceInfo {
    pub description: String,
    pub kitti_layout: bool,
    /// Pictures already written (file name in the pictures folder, caption).
    pub figures: Vec<(String, String)>,
    pub error: Option<String>,
}

/// The paper's ablation ladder, best first: each should be no worse than
/// the next (Table 3 of the paper: full < w/o PU < w/o RDS < no online
/// adaptation, by ATE).
pub const LADDER: [&str; 4] = ["full", "without-pu", "without-rds", "no-adaptation"];

fn f(v: Option<f64>, p: usize) -> String {
    v.filter(|x| x.is_finite()).map(|x| format!("{x:.p$}")).unwrap_or_else(|| "-".into())
}

fn counts(m: &BTreeMap<String, usize>) -> String {
    m.iter().filter(|(_, v)| **v > 0).map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", ")
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) })
}

/// The ladder verdict on one sequence: `holds`, or the pairs that break it.
pub fn ladder_verdict(ate: &dyn Fn(&str) -> Option<f64>) -> Option<String> {
    let vals: Vec<(&str, f64)> = LADDER.iter().map(|n| ate(n).map(|v| (*n, v))).collect::<Option<Vec<_>>>()?;
    let broken: Vec<String> = vals.windows(2).filter(|w| w[0].1 > w[1].1).map(|w| format!("{} {:.3} > {} {:.3}", w[0].0, w[0].1, w[1].0, w[1].1)).collect();
    Some(if broken.is_empty() { "holds".into() } else { format!("no: {}", broken.join("; ")) })
}

fn label(plan: &Plan, ci: usize) -> &str {
    &plan.configs[ci].name
}

/// Trajectory top view and error over time of one sequence, every
/// configuration that has an ATE.
pub fn sequence_plots(plan: &Plan, si: usize, rows: &[Row], kitti_layout: bool) -> Option<(String, String)> {
    let runs: Vec<(&str, &RunMetrics)> = rows.iter().filter(|r| r.sequence == si).filter_map(|r| r.metrics.as_ref().ok().map(|m| (label(plan, r.config), m))).filter(|(_, m)| m.aligned.is_some()).collect();
    let (gt, _) = runs.first()?.1.aligned.as_ref()?;
    // KITTI's world is the first camera's (y down): the ground plane is x-z.
    let (ax, ay) = if kitti_layout {
        (0, 2)
    } else {
        let ext: Vec<f64> = (0..3).map(|k| gt.iter().map(|p| p.t[k]).fold(f64::NEG_INFINITY, f64::max) - gt.iter().map(|p| p.t[k]).fold(f64::INFINITY, f64::min)).collect();
        let drop = (0..3).min_by(|&a, &b| ext[a].total_cmp(&ext[b]).then(a.cmp(&b))).unwrap_or(1);
        match drop {
            0 => (1, 2),
            1 => (0, 2),
            _ => (0, 1),
        }
    };
    let axis = ["x", "y", "z"];
    let mut series = vec![Series { name: "ground truth".into(), color: palette(0), dashed: true, points: gt.iter().map(|p| (p.t[ax], p.t[ay])).collect() }];
    for (k, (name, m)) in runs.iter().enumerate() {
        let (_, est) = m.aligned.as_ref()?;
        series.push(Series { name: name.to_string(), color: palette(k + 1), dashed: false, points: est.iter().map(|p| (p.t[ax], p.t[ay])).collect() });
    }
    let name = &plan.sequences[si].name;
    let top = LinePlot { title: format!("{name}: top view (sim3-aligned)"), x_label: format!("{} (m)", axis[ax]), y_label: format!("{} (m)", axis[ay]), series, equal_aspect: true, mark_start: true, width: 640, height: 520 }.to_svg();
    let err_series: Vec<Series> = runs.iter().enumerate().map(|(k, (name, m))| Series { name: name.to_string(), color: palette(k + 1), dashed: false, points: m.errors_over_time.clone() }).collect();
    let err = LinePlot { title: format!("{name}: position error after alignment"), x_label: "time (s)".into(), y_label: "error (m)".into(), series: err_series, equal_aspect: false, mark_start: false, width: 640, height: 360 }.to_svg();
    Some((top, err))
}

/// Writes `report` (Markdown) and `pictures/` (results.json, timings.json;
/// the SVGs are written by the caller into the same folder).
#[allow(clippy::too_many_arguments)]
pub fn write(report: &Path, pictures: &Path, command: &str, plan: &Plan, infos: &[SequenceInfo], rows: &[Row], failures: &[(String, String)]) -> Result<()> {
    let rel = |file: &str| -> String {
        let dir = pictures.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        format!("{dir}/{file}")
    };
    let mut md = String::new();
    let _ = writeln!(md, "# {}\n", plan.title);
    let _ = writeln!(md, "Made by `{command}`. Every number comes from the evaluation behind `ovo eval` and `ovo eval-depth` (ATE after sim3 alignment, RPE over 1 s, KITTI t_err/r_err on KITTI-layout sequences, Monodepth2's depth metrics); `{}` holds them all and is the same bytes on every rerun (the time columns are this machine's and are kept apart in `{}`).\n", rel("results.json"), rel("timings.json"));
    let _ = writeln!(md, "Configurations:\n");
    for c in &plan.configs {
        let args = match &c.kind {
            ConfigKind::Peer => "`tools/reference/classic_vo.py` on `ovo export`'s frames".to_string(),
            ConfigKind::Ovo(a) if a.is_empty() => "`ovo run`".to_string(),
            ConfigKind::Ovo(a) => format!("`ovo run {}`", a.join(" ")),
        };
        let _ = writeln!(md, "- **{}**: {} ({args})", c.name, c.description);
    }
    let _ = writeln!(md);
    let ate = |si: usize, name: &str| -> Option<f64> {
        let ci = plan.configs.iter().position(|c| c.name == name)?;
        rows.iter().find(|r| r.sequence == si && r.config == ci)?.metrics.as_ref().ok()?.ate_rmse_m
    };

    // The ablation ladder, sequence by sequence.
    let have_ladder = LADDER.iter().all(|n| plan.configs.iter().any(|c| c.name == *n));
    let _ = writeln!(md, "## ATE (m) by configuration, and the paper's ordering\n");
    let mut head = "| sequence | group |".to_string();
    for c in &plan.configs {
        let _ = write!(head, " {} |", c.name);
    }
    if have_ladder {
        head.push_str(" full <= w/o PU <= w/o RDS <= no adaptation |");
    }
    let _ = writeln!(md, "{head}");
    let _ = writeln!(md, "|{}", " --- |".repeat(2 + plan.configs.len() + usize::from(have_ladder)));
    let mut verdicts = Vec::new();
    for (si, s) in plan.sequences.iter().enumerate() {
        let mut line = format!("| {} | {} |", s.name, s.group);
        for c in &plan.configs {
            let _ = write!(line, " {} |", f(ate(si, &c.name), 3));
        }
        if have_ladder {
            let v = ladder_verdict(&|n| ate(si, n)).unwrap_or_else(|| "not every run has an ATE".into());
            let _ = write!(line, " {v} |");
            verdicts.push(v);
        }
        let _ = writeln!(md, "{line}");
    }
    if have_ladder {
        let holds = verdicts.iter().filter(|v| *v == "holds").count();
        let _ = writeln!(md, "\nThe paper's ordering holds on {holds} of {} sequences.", verdicts.len());
    }

    // Spread over the sequences of each group.
    let mut groups: Vec<&str> = Vec::new();
    for s in &plan.sequences {
        if !groups.contains(&s.group.as_str()) {
            groups.push(&s.group);
        }
    }
    let _ = writeln!(md, "\n## Spread over each group's sequences\n");
    let _ = writeln!(md, "| group | configuration | sequences | ATE median | ATE min | ATE max | tracked median | last keyframe abs_rel median (median-scaled) |");
    let _ = writeln!(md, "| --- | --- | --- | --- | --- | --- | --- | --- |");
    for g in &groups {
        let members: Vec<usize> = plan.sequences.iter().enumerate().filter(|(_, s)| s.group == *g).map(|(i, _)| i).collect();
        for (ci, c) in plan.configs.iter().enumerate() {
            let ms: Vec<&RunMetrics> = members.iter().filter_map(|si| rows.iter().find(|r| r.sequence == *si && r.config == ci)?.metrics.as_ref().ok()).collect();
            let ates: Vec<f64> = ms.iter().filter_map(|m| m.ate_rmse_m).collect();
            let tracked: Vec<f64> = ms.iter().map(|m| m.tracked).collect();
            let depth: Vec<f64> = ms.iter().filter_map(|m| m.depth.iter().find(|d| d.keyframe == "last")?.median_scaled.map(|d| d.abs_rel)).collect();
            let lo = ates.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = ates.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let _ = writeln!(
                md,
                "| {g} | {} | {} of {} | {} | {} | {} | {} | {} |",
                c.name,
                ates.len(),
                members.len(),
                f(median(ates.clone()), 3),
                f(Some(lo), 3),
                f(Some(hi), 3),
                median(tracked).map(|t| format!("{:.0}%", 100.0 * t)).unwrap_or_else(|| "-".into()),
                f(median(depth), 3)
            );
        }
    }

    // Per sequence.
    let _ = writeln!(md, "\n## Sequence by sequence");
    let mut results = Vec::new();
    let mut timings = Vec::new();
    for (si, s) in plan.sequences.iter().enumerate() {
        let info = &infos[si];
        let _ = writeln!(md, "\n### {}\n\n{}\n", s.name, info.description);
        if let Some(e) = &info.error {
            let _ = writeln!(md, "**Not prepared:** {e}\n");
        }
        let _ = writeln!(md, "| configuration | tracked | ATE m | RPE/s m | RPE/s deg | KITTI t% / r deg/100m | keyframes | adapted | solvers | front ends | ms/frame |");
        let _ = writeln!(md, "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
        let mut depth_lines = Vec::new();
        for r in rows.iter().filter(|r| r.sequence == si) {
            let c = &plan.configs[r.config];
            let ms = r.timing.as_ref().and_then(|t| t.ms_per_frame);
            match &r.metrics {
                Ok(m) => {
                    let kitti = match (m.kitti_t_err_percent, m.kitti_r_err_deg_per_100m) {
                        (Some(t), Some(rr)) => format!("{t:.2} / {rr:.2}"),
                        _ => "-".into(),
                    };
                    let ate = m.ate_rmse_m.map(|a| format!("{a:.3}")).unwrap_or_else(|| m.eval_error.clone().unwrap_or_else(|| "-".into()).chars().take(80).collect());
                    let _ = writeln!(
                        md,
                        "| {} | {:.0}% | {ate} | {} | {} | {kitti} | {} | {} | {} | {} | {} |",
                        c.name,
                        100.0 * m.tracked,
                        f(m.rpe_second_trans_m, 3),
                        f(m.rpe_second_rot_deg, 2),
                        m.keyframes.map(|k| k.to_string()).unwrap_or_else(|| "-".into()),
                        m.adapted_frames.map(|k| k.to_string()).unwrap_or_else(|| "-".into()),
                        counts(&m.solvers),
                        counts(&m.front_ends),
                        f(ms, 0)
                    );
                    for d in &m.depth {
                        let cell = |x: Option<crate::eval::depth::DepthMetrics>| x.map(|x| (format!("{:.3}", x.abs_rel), format!("{:.3}", x.sq_rel), format!("{:.3}", x.rmse), format!("{:.3}", x.a1))).unwrap_or_else(|| ("-".into(), "-".into(), "-".into(), "-".into()));
                        let (a, sq, rm, d1) = cell(d.median_scaled);
                        let (ua, _, urm, ud1) = cell(d.unscaled);
                        let note = d.error.clone().unwrap_or_default();
                        depth_lines.push(format!("| {} | {} ({}) | {a} | {sq} | {rm} | {d1} | {} | {ua} | {urm} | {ud1} | {note} |", c.name, d.keyframe, d.frame, f(d.median_scale, 3)));
                    }
                }
                Err(e) => {
                    let _ = writeln!(md, "| {} | FAILED: {} | | | | | | | | | {} |", c.name, e.replace('|', "/").chars().take(160).collect::<String>(), f(ms, 0));
                }
            }
            results.push(json!({
                "sequence": s.name, "group": s.group, "configuration": c.name,
                "metrics": match &r.metrics { Ok(m) => serde_json::to_value(m)?, Err(_) => Value::Null },
                "error": r.metrics.as_ref().err(),
            }));
            timings.push(json!({"sequence": s.name, "configuration": c.name, "timing": r.timing}));
        }
        if !depth_lines.is_empty() {
            let _ = writeln!(md, "\nDepth of the keyframes (DepthNet when the keyframe was made; `first-final-weights`: the first keyframe again with the weights the run ended with; `first-filter-map`: the depth filter's MAP depth of the first keyframe):\n");
            let _ = writeln!(md, "| configuration | keyframe (frame) | abs_rel | sq_rel | rmse m | delta<1.25 | median scale | abs_rel unscaled | rmse unscaled | delta<1.25 unscaled | note |");
            let _ = writeln!(md, "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
            for l in depth_lines {
                let _ = writeln!(md, "{l}");
            }
        }
        for (file, caption) in &info.figures {
            let _ = writeln!(md, "\n![{caption}]({})", rel(file));
        }
    }
    if !failures.is_empty() {
        let _ = writeln!(md, "\n## Failed\n");
        for (what, e) in failures {
            let _ = writeln!(md, "- {what}: {e}");
        }
    }
    let seqs: Vec<Value> = plan
        .sequences
        .iter()
        .zip(infos)
        .map(|(s, i)| json!({"name": s.name, "group": s.group, "frames": s.frames, "source": match &s.source { Source::Folder(d) => json!(d.file_name().map(|n| n.to_string_lossy().into_owned())), Source::Synth(sy) => json!({"domain": sy.domain, "seed": sy.seed, "frames": sy.frames}) }, "kitti_layout": i.kitti_layout, "error": i.error}))
        .collect();
    let configs: Vec<Value> = plan.configs.iter().map(|c| json!({"name": c.name, "args": match &c.kind { ConfigKind::Peer => Value::Null, ConfigKind::Ovo(a) => json!(a) }})).collect();
    let all = json!({"title": plan.title, "sequences": seqs, "configurations": configs, "runs": results, "failed": failures.iter().map(|(w, e)| json!({"what": w, "error": e})).collect::<Vec<_>>()});
    std::fs::create_dir_all(pictures).with_context(|| format!("cannot create {}", pictures.display()))?;
    write_file(&pictures.join("results.json"), &(serde_json::to_string_pretty(&all)? + "\n"))?;
    write_file(&pictures.join("timings.json"), &(serde_json::to_string_pretty(&timings)? + "\n"))?;
    write_file(report, &md)?;
    Ok(())
}

pub fn write_file(path: &Path, text: &str) -> Result<()> {
    if let Some(d) = path.parent() {
        if !d.as_os_str().is_empty() {
            std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
        }
    }
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

/// `docs/results.md` -> `docs/results/`.
pub fn pictures_dir(report: &Path) -> PathBuf {
    report.with_extension("")
}
