//! The pictures of a results report, written as SVG text: line plots (errors
//! over time, trajectory top views) and figures of image panels (frames,
//! depth and error maps with colour bars).
//!
//! SVG rather than PNG so that a report stays sharp at any zoom, can be
//! inlined into HTML or Markdown, and diffs as text. No plotting crate: the
//! few primitives needed are written here, and the output is byte-for-byte
//! deterministic (floats at fixed precision, no ids that depend on run
//! order), so that regenerated reports only change where results changed.
//!
//! Nothing here panics on odd input: non-finite points are skipped, empty
//! plots say "no data", and malformed panels are errors.

// `!(x > 0.0)` is deliberate throughout: NaN must fail these checks.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::fmt::Write as _;

use anyhow::{bail, Context, Result};

/// One curve of a [`LinePlot`]. Non-finite points break the line instead
/// of failing the plot, so that a run that lost tracking for a while still
/// plots the parts it has.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Legend text.
    pub name: String,
    pub color: [u8; 3],
    /// Dashed lines keep overlapping curves (e.g. ground truth under an
    /// estimate) distinguishable.
    pub dashed: bool,
    pub points: Vec<(f64, f64)>,
}

/// A 2-D line plot with a grid at round steps, tick labels, axis labels and
/// a legend.
#[derive(Clone, Debug, PartialEq)]
pub struct LinePlot {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Same metres per pixel on both axes (trajectory top views).
    pub equal_aspect: bool,
    /// Mark the first point of each series with a small square (trajectory start).
    pub mark_start: bool,
    /// Size of the whole picture in pixels, margins included (e.g. 640 x
    /// 480). Smaller than 160 x 120 is drawn as 160 x 120 so that the plot
    /// area never vanishes behind the margins.
    pub width: u32,
    pub height: u32,
}

const MARGIN_LEFT: f64 = 70.0;
const MARGIN_RIGHT: f64 = 20.0;
const MARGIN_TOP: f64 = 35.0;
const MARGIN_BOTTOM: f64 = 50.0;
const MIN_WIDTH: u32 = 160;
const MIN_HEIGHT: u32 = 120;
/// Share of the data range left free on each side, so that curves do not
/// run along the frame.
const RANGE_MARGIN: f64 = 0.03;
const GRID_COLOR: &str = "#e0e0e0";
const FRAME_COLOR: &str = "#444444";
const FONT: &str = r#"font-family="sans-serif""#;

/// Data range shown and the pixel rectangle it maps to. Kept apart from the
/// drawing so that tests can check the scale directly.
#[derive(Clone, Copy, Debug)]
struct Mapping {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    left: f64,
    top: f64,
    pw: f64,
    ph: f64,
}

impl Mapping {
    fn px(&self, x: f64) -> f64 {
        self.left + (x - self.x0) / (self.x1 - self.x0) * self.pw
    }

    /// SVG y grows downwards; data y grows upwards.
    fn py(&self, y: f64) -> f64 {
        self.top + (self.y1 - y) / (self.y1 - self.y0) * self.ph
    }
}

impl LinePlot {
    fn size(&self) -> (f64, f64) {
        (
            self.width.max(MIN_WIDTH) as f64,
            self.height.max(MIN_HEIGHT) as f64,
        )
    }

    fn plot_area(&self) -> (f64, f64, f64, f64) {
        let (w, h) = self.size();
        (
            MARGIN_LEFT,
            MARGIN_TOP,
            w - MARGIN_LEFT - MARGIN_RIGHT,
            h - MARGIN_TOP - MARGIN_BOTTOM,
        )
    }

    /// `None` when there is nothing finite to show (or the range overflows).
    fn mapping(&self) -> Option<Mapping> {
        let (left, top, pw, ph) = self.plot_area();
        let mut lo = (f64::INFINITY, f64::INFINITY);
        let mut hi = (f64::NEG_INFINITY, f64::NEG_INFINITY);
        let mut any = false;
        for &(x, y) in self.series.iter().flat_map(|s| s.points.iter()) {
            if x.is_finite() && y.is_finite() {
                any = true;
                lo = (lo.0.min(x), lo.1.min(y));
                hi = (hi.0.max(x), hi.1.max(y));
            }
        }
        if !any {
            return None;
        }
        let (mut x0, mut x1) = pad_range(lo.0, hi.0)?;
        let (mut y0, mut y1) = pad_range(lo.1, hi.1)?;
        if self.equal_aspect {
            // Pixels per unit of the tighter axis, then widen the other.
            let s = (pw / (x1 - x0)).min(ph / (y1 - y0));
            let (cx, cy) = (0.5 * x0 + 0.5 * x1, 0.5 * y0 + 0.5 * y1);
            let (hx, hy) = (0.5 * pw / s, 0.5 * ph / s);
            (x0, x1, y0, y1) = (cx - hx, cx + hx, cy - hy, cy + hy);
        }
        let ok = [x0, x1, y0, y1].iter().all(|v| v.is_finite())
            && x1 - x0 > 0.0
            && y1 - y0 > 0.0
            && (x1 - x0).is_finite()
            && (y1 - y0).is_finite();
        ok.then_some(Mapping {
            x0,
            x1,
            y0,
            y1,
            left,
            top,
            pw,
            ph,
        })
    }

    /// The whole picture as a standalone `<svg>` element.
    pub fn to_svg(&self) -> String {
        let (w, h) = self.size();
        let (left, top, pw, ph) = self.plot_area();
        let mut s = String::new();
        svg_open(&mut s, w, h);
        let _ = writeln!(
            s,
            r#"<rect x="0" y="0" width="{w}" height="{h}" fill="white"/>"#
        );
        text(&mut s, w / 2.0, 22.0, 14, "middle", "", &self.title);
        text(
            &mut s,
            left + pw / 2.0,
            h - 10.0,
            12,
            "middle",
            "",
            &self.x_label,
        );
        let (yx, yy) = (16.0, top + ph / 2.0);
        let rot = format!(r#" transform="rotate(-90 {} {})""#, f2(yx), f2(yy));
        text(&mut s, yx, yy, 12, "middle", &rot, &self.y_label);

        match self.mapping() {
            None => text(
                &mut s,
                left + pw / 2.0,
                top + ph / 2.0,
                14,
                "middle",
                r##" fill="#888888""##,
                "no data",
            ),
            Some(m) => {
                self.grid_and_ticks(&mut s, &m);
                self.data(&mut s, &m);
            }
        }
        let _ = writeln!(
            s,
            r#"<rect x="{}" y="{}" width="{}" height="{}" fill="none" stroke="{FRAME_COLOR}" stroke-width="1"/>"#,
            f2(left),
            f2(top),
            f2(pw),
            f2(ph)
        );
        self.legend(&mut s);
        s.push_str("</svg>\n");
        s
    }

    fn grid_and_ticks(&self, s: &mut String, m: &Mapping) {
        let bottom = m.top + m.ph;
        let right = m.left + m.pw;
        for (v, label) in nice_ticks(m.x0, m.x1) {
            let x = f2(m.px(v));
            let _ = writeln!(
                s,
                r#"<line x1="{x}" y1="{}" x2="{x}" y2="{}" stroke="{GRID_COLOR}" stroke-width="1"/>"#,
                f2(m.top),
                f2(bottom)
            );
            text(s, m.px(v), bottom + 16.0, 12, "middle", "", &label);
        }
        for (v, label) in nice_ticks(m.y0, m.y1) {
            let y = f2(m.py(v));
            let _ = writeln!(
                s,
                r#"<line x1="{}" y1="{y}" x2="{}" y2="{y}" stroke="{GRID_COLOR}" stroke-width="1"/>"#,
                f2(m.left),
                f2(right)
            );
            text(s, m.left - 6.0, m.py(v) + 4.0, 12, "end", "", &label);
        }
    }

    fn data(&self, s: &mut String, m: &Mapping) {
        for series in &self.series {
            let color = hex(series.color);
            let dash = if series.dashed {
                r#" stroke-dasharray="6,4""#
            } else {
                ""
            };
            let mut run: Vec<String> = Vec::new();
            let flush = |s: &mut String, run: &mut Vec<String>| {
                match run.len() {
                    0 => {}
                    // A lone point between gaps would vanish as a polyline.
                    1 => {
                        let (x, y) = run[0].split_once(',').unwrap_or(("0", "0"));
                        let _ =
                            writeln!(s, r#"<circle cx="{x}" cy="{y}" r="1.5" fill="{color}"/>"#);
                    }
                    _ => {
                        let _ = writeln!(
                            s,
                            r#"<polyline fill="none" stroke="{color}" stroke-width="1.5" stroke-linejoin="round"{dash} points="{}"/>"#,
                            run.join(" ")
                        );
                    }
                }
                run.clear();
            };
            for &(x, y) in &series.points {
                if x.is_finite() && y.is_finite() {
                    run.push(format!("{},{}", f2(m.px(x)), f2(m.py(y))));
                } else {
                    flush(s, &mut run);
                }
            }
            flush(s, &mut run);
        }
        if self.mark_start {
            for series in &self.series {
                let first = series
                    .points
                    .iter()
                    .find(|(x, y)| x.is_finite() && y.is_finite());
                if let Some(&(x, y)) = first {
                    let _ = writeln!(
                        s,
                        r#"<rect x="{}" y="{}" width="6" height="6" fill="{}"/>"#,
                        f2(m.px(x) - 3.0),
                        f2(m.py(y) - 3.0),
                        hex(series.color)
                    );
                }
            }
        }
    }

    fn legend(&self, s: &mut String) {
        if self.series.is_empty() {
            return;
        }
        let (left, top, pw, _) = self.plot_area();
        let chars = self
            .series
            .iter()
            .map(|x| x.name.chars().count())
            .max()
            .unwrap_or(0);
        // Rough width of 12 px sans-serif text; no font metrics available.
        let bw = 48.0 + 7.0 * chars as f64;
        let bh = 8.0 + 18.0 * self.series.len() as f64;
        let bx = (left + pw - bw - 8.0).max(left + 2.0);
        let by = top + 8.0;
        let _ = writeln!(
            s,
            r##"<rect x="{}" y="{}" width="{}" height="{}" fill="white" fill-opacity="0.85" stroke="#bbbbbb" stroke-width="1"/>"##,
            f2(bx),
            f2(by),
            f2(bw),
            f2(bh)
        );
        for (i, series) in self.series.iter().enumerate() {
            let y = by + 13.0 + 18.0 * i as f64;
            let dash = if series.dashed {
                r#" stroke-dasharray="6,4""#
            } else {
                ""
            };
            let _ = writeln!(
                s,
                r#"<line x1="{}" y1="{}" x2="{}" y2="{}" stroke="{}" stroke-width="1.5"{dash}/>"#,
                f2(bx + 8.0),
                f2(y),
                f2(bx + 36.0),
                f2(y),
                hex(series.color)
            );
            text(s, bx + 42.0, y + 4.0, 12, "start", "", &series.name);
        }
    }
}

/// Gives a zero-extent range some width (a constant curve must still get
/// an axis), then a small margin on both sides.
fn pad_range(lo: f64, hi: f64) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (lo, hi);
    if !(hi - lo > lo.abs().max(hi.abs()) * 1e-12) {
        let c = 0.5 * lo + 0.5 * hi;
        let p = if c == 0.0 { 1.0 } else { c.abs() * 0.05 };
        (lo, hi) = (c - p, c + p);
    }
    let m = (hi - lo) * RANGE_MARGIN;
    let (lo, hi) = (lo - m, hi + m);
    (lo.is_finite() && hi.is_finite() && (hi - lo).is_finite() && hi > lo).then_some((lo, hi))
}

/// Tick values at a round step (1, 2 or 5 times a power of ten) giving
/// about 5-8 ticks inside `[lo, hi]`, with labels carrying exactly the
/// decimals the step needs.
fn nice_ticks(lo: f64, hi: f64) -> Vec<(f64, String)> {
    let span = hi - lo;
    if !(span > 0.0) || !span.is_finite() {
        return Vec::new();
    }
    let k0 = (span / 6.5).log10().floor() as i32;
    let mut best: Option<(f64, f64, i32)> = None;
    for k in k0 - 1..=k0 + 1 {
        for mult in [1.0, 2.0, 5.0] {
            let step = mult * 10f64.powi(k);
            let n = (hi / step).floor() - (lo / step).ceil() + 1.0;
            if !(step > 0.0) || !n.is_finite() {
                continue;
            }
            let score = (n - 6.5).abs();
            if best.is_none_or(|(b, _, _)| score < b) {
                best = Some((score, step, k));
            }
        }
    }
    let Some((_, step, k)) = best else {
        return Vec::new();
    };
    let decimals = (-k).clamp(0, 10) as usize;
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    let mut out = Vec::new();
    let mut i = first;
    while i <= last && out.len() < 50 {
        let v = i as f64 * step;
        let mut label = format!("{v:.decimals$}");
        if label.starts_with('-') && label[1..].chars().all(|c| c == '0' || c == '.') {
            label.remove(0);
        }
        out.push((v, label));
        i += 1;
    }
    out
}

/// Colours for series index `i`, cycling after ten. Index 0 is black so
/// that ground truth, conventionally the first series, is always black;
/// the rest follow matplotlib's "tab10" (without its grey, which would
/// blend with the grid).
pub fn palette(i: usize) -> [u8; 3] {
    const P: [[u8; 3]; 10] = [
        [0, 0, 0],
        [31, 119, 180],
        [214, 39, 40],
        [44, 160, 44],
        [255, 127, 14],
        [148, 103, 189],
        [140, 86, 75],
        [227, 119, 194],
        [23, 190, 207],
        [188, 189, 34],
    ];
    P[i % P.len()]
}

/// How scalar panels become colours. Viridis and Magma are perceptually
/// uniform (equal steps in value look like equal steps in colour), which
/// the eye needs to read depth or error magnitudes from a picture.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ColorMap {
    Viridis,
    Magma,
    Gray,
}

/// matplotlib's viridis sampled at 9 evenly spaced points.
const VIRIDIS: [[u8; 3]; 9] = [
    [68, 1, 84],
    [72, 40, 120],
    [62, 73, 137],
    [49, 104, 142],
    [38, 130, 142],
    [31, 158, 137],
    [53, 183, 121],
    [110, 206, 88],
    [253, 231, 37],
];

/// matplotlib's magma sampled at 9 evenly spaced points.
const MAGMA: [[u8; 3]; 9] = [
    [0, 0, 4],
    [28, 16, 68],
    [79, 18, 123],
    [129, 37, 129],
    [181, 54, 122],
    [229, 89, 100],
    [251, 135, 97],
    [254, 194, 135],
    [252, 253, 191],
];

const GRAY: [[u8; 3]; 2] = [[0, 0, 0], [255, 255, 255]];

/// Non-finite values (no depth, no estimate): the same grey in every map,
/// so that holes read the same in every panel.
const INVALID_COLOR: [u8; 3] = [128, 128, 128];

impl ColorMap {
    fn stops(self) -> &'static [[u8; 3]] {
        match self {
            ColorMap::Viridis => &VIRIDIS,
            ColorMap::Magma => &MAGMA,
            ColorMap::Gray => &GRAY,
        }
    }

    /// Stable, so that figures inlined into one HTML page may share it.
    fn gradient_id(self) -> &'static str {
        match self {
            ColorMap::Viridis => "ovo-cmap-viridis",
            ColorMap::Magma => "ovo-cmap-magma",
            ColorMap::Gray => "ovo-cmap-gray",
        }
    }

    /// `t` in [0, 1], piecewise-linear between the stops (the same
    /// interpolation an SVG gradient does, so colour bars match pixels).
    fn sample(self, t: f64) -> [u8; 3] {
        let stops = self.stops();
        let n = stops.len() - 1;
        let x = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) } * n as f64;
        let i = (x.floor() as usize).min(n - 1);
        let f = x - i as f64;
        let (a, b) = (stops[i], stops[i + 1]);
        [0, 1, 2].map(|c| (a[c] as f64 + (b[c] as f64 - a[c] as f64) * f).round() as u8)
    }
}

/// One image panel: either RGB (already colours) or a scalar field mapped through a colour map.
#[derive(Clone, Debug, PartialEq)]
pub enum PanelData {
    /// Interleaved RGB8, row-major, `width * height * 3` bytes.
    Rgb {
        width: usize,
        height: usize,
        data: Vec<u8>,
    },
    /// Row-major, `width * height` values. Non-finite values are drawn in a
    /// fixed neutral grey; the rest are clamped to `[lo, hi]`, which the
    /// caller picks (e.g. with [`percentile_range`]) so that several panels
    /// can share one scale.
    Scalar {
        width: usize,
        height: usize,
        data: Vec<f32>,
        map: ColorMap,
        lo: f32,
        hi: f32,
        /// Shown after the colour bar's numbers, e.g. "m"; may be empty.
        unit: String,
    },
}

#[derive(Clone, Debug, PartialEq)]
pub struct Panel {
    pub title: String,
    pub data: PanelData,
}

const FIG_PAD: usize = 10;
const FIG_TITLE_H: usize = 30;
const PANEL_TITLE_H: usize = 18;
const CBAR_GAP: usize = 4;
const CBAR_H: usize = 10;
const CBAR_LABEL_H: usize = 16;

/// Panels laid out in a grid of `columns` columns, each panel with its title above it and, for Scalar panels,
/// a horizontal colour bar under it labelled with lo and hi (and unit). Figure title on top.
///
/// Panels are embedded as PNG data URIs at their native pixel size, so the
/// SVG is self-contained (one file, no image directory to keep with it) and
/// pixels stay pixels. Cells are sized by the largest panel; smaller panels
/// are centred in theirs. Errors on a panel whose data does not match its
/// size, on a zero size and on zero columns.
pub fn panel_figure(title: &str, panels: &[Panel], columns: usize) -> Result<String> {
    if columns == 0 {
        bail!("panel figure needs at least one column");
    }
    let mut images = Vec::with_capacity(panels.len());
    for (i, p) in panels.iter().enumerate() {
        let ctx = || format!("panel {i} ({:?})", p.title);
        let (w, h, png) = match &p.data {
            PanelData::Rgb {
                width,
                height,
                data,
            } => {
                check_len(*width, *height, 3, data.len()).with_context(ctx)?;
                (
                    *width,
                    *height,
                    png_bytes(*width, *height, data).with_context(ctx)?,
                )
            }
            PanelData::Scalar {
                width,
                height,
                data,
                map,
                lo,
                hi,
                ..
            } => {
                check_len(*width, *height, 1, data.len()).with_context(ctx)?;
                let rgb = colorize(data, *map, *lo, *hi);
                (
                    *width,
                    *height,
                    png_bytes(*width, *height, &rgb).with_context(ctx)?,
                )
            }
        };
        images.push((w, h, base64(&png)));
    }

    let cols = columns.min(panels.len()).max(1);
    let rows = panels.len().div_ceil(cols);
    let cell_w = images.iter().map(|i| i.0).max().unwrap_or(0);
    let max_h = images.iter().map(|i| i.1).max().unwrap_or(0);
    let has_bar = panels
        .iter()
        .any(|p| matches!(p.data, PanelData::Scalar { .. }));
    let bar_h = if has_bar {
        CBAR_GAP + CBAR_H + CBAR_LABEL_H
    } else {
        0
    };
    let cell_h = PANEL_TITLE_H + max_h + bar_h;
    // Rough width of 14 px title text; no font metrics available.
    let title_w = 8 * title.chars().count() + 2 * FIG_PAD;
    let fig_w = (FIG_PAD + cols * (cell_w + FIG_PAD)).max(title_w).max(200);
    let fig_h = if panels.is_empty() {
        FIG_TITLE_H + 30
    } else {
        FIG_TITLE_H + rows * (cell_h + FIG_PAD)
    };

    let mut s = String::new();
    svg_open(&mut s, fig_w as f64, fig_h as f64);
    let mut maps: Vec<ColorMap> = Vec::new();
    for p in panels {
        if let PanelData::Scalar { map, .. } = p.data {
            if !maps.contains(&map) {
                maps.push(map);
            }
        }
    }
    if !maps.is_empty() {
        s.push_str("<defs>\n");
        for map in maps {
            let _ = writeln!(
                s,
                r#"<linearGradient id="{}" x1="0" y1="0" x2="1" y2="0">"#,
                map.gradient_id()
            );
            let stops = map.stops();
            for (k, c) in stops.iter().enumerate() {
                let _ = writeln!(
                    s,
                    r#"<stop offset="{:.4}" stop-color="{}"/>"#,
                    k as f64 / (stops.len() - 1) as f64,
                    hex(*c)
                );
            }
            s.push_str("</linearGradient>\n");
        }
        s.push_str("</defs>\n");
    }
    let _ = writeln!(
        s,
        r#"<rect x="0" y="0" width="{fig_w}" height="{fig_h}" fill="white"/>"#
    );
    text(&mut s, fig_w as f64 / 2.0, 20.0, 14, "middle", "", title);
    if panels.is_empty() {
        text(
            &mut s,
            fig_w as f64 / 2.0,
            (FIG_TITLE_H + 18) as f64,
            12,
            "middle",
            r##" fill="#888888""##,
            "no panels",
        );
    }
    for (i, (p, (w, h, b64))) in panels.iter().zip(&images).enumerate() {
        let cx = FIG_PAD + (i % cols) * (cell_w + FIG_PAD);
        let cy = FIG_TITLE_H + (i / cols) * (cell_h + FIG_PAD);
        let ix = cx + (cell_w - w) / 2;
        let iy = cy + PANEL_TITLE_H;
        text(
            &mut s,
            (cx as f64) + cell_w as f64 / 2.0,
            (cy + 13) as f64,
            12,
            "middle",
            "",
            &p.title,
        );
        let _ = writeln!(
            s,
            r#"<image x="{ix}" y="{iy}" width="{w}" height="{h}" style="image-rendering:pixelated" href="data:image/png;base64,{b64}"/>"#
        );
        if let PanelData::Scalar {
            map, lo, hi, unit, ..
        } = &p.data
        {
            let by = iy + h + CBAR_GAP;
            let _ = writeln!(
                s,
                r#"<rect x="{ix}" y="{by}" width="{w}" height="{CBAR_H}" fill="url(#{})" stroke="{FRAME_COLOR}" stroke-width="0.5"/>"#,
                map.gradient_id()
            );
            let with_unit = |v: f32| {
                if unit.is_empty() {
                    sig3(v)
                } else {
                    format!("{} {unit}", sig3(v))
                }
            };
            let ly = (by + CBAR_H + 12) as f64;
            text(&mut s, ix as f64, ly, 12, "start", "", &with_unit(*lo));
            text(&mut s, (ix + w) as f64, ly, 12, "end", "", &with_unit(*hi));
        }
    }
    s.push_str("</svg>\n");
    Ok(s)
}

fn check_len(width: usize, height: usize, channels: usize, len: usize) -> Result<()> {
    if width == 0 || height == 0 {
        bail!("image size {width} x {height} is empty");
    }
    if u32::try_from(width).is_err() || u32::try_from(height).is_err() {
        bail!("image size {width} x {height} is too large");
    }
    let want = width
        .checked_mul(height)
        .and_then(|n| n.checked_mul(channels));
    if want != Some(len) {
        bail!("image of {width} x {height} x {channels} has {len} values");
    }
    Ok(())
}

/// A PNG (RGB8) encoded in memory, and the colour-mapped RGB of a scalar field (used by panel_figure, public for tests/reuse).
///
/// `rgb` is interleaved, row-major, `width * height * 3` bytes; anything
/// else is an error.
pub fn png_bytes(width: usize, height: usize, rgb: &[u8]) -> Result<Vec<u8>> {
    check_len(width, height, 3, rgb.len())?;
    let img = image::RgbImage::from_raw(width as u32, height as u32, rgb.to_vec())
        .context("RGB buffer does not match its size")?;
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)
        .context("encoding PNG")?;
    Ok(out.into_inner())
}

/// Interleaved RGB8 (3 bytes per value) of `data` through `map`: `lo` gives
/// the map's first colour, `hi` its last, values outside are clamped and
/// non-finite values are grey. With `hi <= lo` (or either non-finite) every
/// finite value gets the map's middle colour rather than a division by zero.
pub fn colorize(data: &[f32], map: ColorMap, lo: f32, hi: f32) -> Vec<u8> {
    let (lo, hi) = (lo as f64, hi as f64);
    let span = hi - lo;
    let usable = span > 0.0 && span.is_finite();
    let mut out = Vec::with_capacity(data.len() * 3);
    for &v in data {
        let c = if !v.is_finite() {
            INVALID_COLOR
        } else if usable {
            map.sample((v as f64 - lo) / span)
        } else {
            map.sample(0.5)
        };
        out.extend_from_slice(&c);
    }
    out
}

/// lo/hi of the finite values at the given percentiles (e.g. 0.02, 0.98), for robust colour ranges; None when nothing is finite.
///
/// Percentiles are fractions in [0, 1] (clamped; NaN means the extreme),
/// interpolated linearly between ranks. The result is ordered even if
/// `p_lo > p_hi`.
pub fn percentile_range(data: &[f32], p_lo: f64, p_hi: f64) -> Option<(f32, f32)> {
    let mut v: Vec<f32> = data.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f32::total_cmp);
    let q = |p: f64, default: f64| {
        let p = if p.is_nan() {
            default
        } else {
            p.clamp(0.0, 1.0)
        };
        let x = p * (v.len() - 1) as f64;
        let i = (x.floor() as usize).min(v.len() - 1);
        let j = (i + 1).min(v.len() - 1);
        let f = x - i as f64;
        (v[i] as f64 + (v[j] as f64 - v[i] as f64) * f) as f32
    };
    let (a, b) = (q(p_lo, 0.0), q(p_hi, 1.0));
    Some((a.min(b), a.max(b)))
}

/// Standard base64 (RFC 4648, with padding), for data URIs.
fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(A[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// Three significant digits, switching to exponent form outside
/// 0.001..1e6 so that colour-bar labels stay short.
fn sig3(v: f32) -> String {
    let v = v as f64;
    if v.is_nan() {
        return "nan".into();
    }
    if v.is_infinite() {
        return if v > 0.0 { "inf" } else { "-inf" }.into();
    }
    if v == 0.0 {
        return "0".into();
    }
    let e = v.abs().log10().floor() as i32;
    let scale = 10f64.powi(e - 2);
    let r = (v / scale).round() * scale;
    // Rounding may carry into the next power of ten (999.6 -> 1000).
    let e = if r != 0.0 {
        r.abs().log10().floor() as i32
    } else {
        e
    };
    if (-3..=5).contains(&e) {
        let d = (2 - e).max(0) as usize;
        format!("{r:.d$}")
    } else {
        format!("{r:.2e}")
    }
}

fn f2(v: f64) -> String {
    format!("{v:.2}")
}

fn hex(c: [u8; 3]) -> String {
    format!("#{:02x}{:02x}{:02x}", c[0], c[1], c[2])
}

fn escape(t: &str) -> String {
    let mut out = String::with_capacity(t.len());
    for ch in t.chars() {
        match ch {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            // Not allowed in XML 1.0 at all; dropping beats an unreadable file.
            c if (c as u32) < 0x20 && !matches!(c, '\t' | '\n' | '\r') => {}
            c => out.push(c),
        }
    }
    out
}

fn svg_open(s: &mut String, w: f64, h: f64) {
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}">"#
    );
}

/// A `<text>` element; `extra` is raw attributes (leading space included).
fn text(s: &mut String, x: f64, y: f64, size: u32, anchor: &str, extra: &str, content: &str) {
    if content.is_empty() {
        return;
    }
    let _ = writeln!(
        s,
        r#"<text x="{}" y="{}" {FONT} font-size="{size}" text-anchor="{anchor}"{extra}>{}</text>"#,
        f2(x),
        f2(y),
        escape(content)
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plot(series: Vec<Series>) -> LinePlot {
        LinePlot {
            title: "t".into(),
            x_label: "x [m]".into(),
            y_label: "y [m]".into(),
            series,
            equal_aspect: false,
            mark_start: true,
            width: 640,
            height: 480,
        }
    }

    fn series(name: &str, i: usize, points: Vec<(f64, f64)>) -> Series {
        Series {
            name: name.into(),
            color: palette(i),
            dashed: i == 0,
            points,
        }
    }

    #[test]
    fn base64_known_vectors() {
        for (i, o) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(i.as_bytes()), o, "{i:?}");
        }
        assert_eq!(base64(&[0xff, 0xfe, 0xfd]), "//79");
    }

    #[test]
    fn png_round_trips() {
        let (w, h) = (5, 3);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 17 % 256) as u8).collect();
        let png = png_bytes(w, h, &rgb).unwrap();
        let back = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!((back.width(), back.height()), (w as u32, h as u32));
        assert_eq!(back.into_raw(), rgb);
        assert!(png_bytes(w, h, &rgb[1..]).is_err());
        assert!(png_bytes(0, 3, &[]).is_err());
    }

    #[test]
    fn colorize_ends_and_nan() {
        for map in [ColorMap::Viridis, ColorMap::Magma, ColorMap::Gray] {
            let st = map.stops();
            let c = colorize(
                &[2.0, 6.0, f32::NAN, -10.0, 99.0, f32::INFINITY],
                map,
                2.0,
                6.0,
            );
            assert_eq!(&c[0..3], &st[0]);
            assert_eq!(&c[3..6], &st[st.len() - 1]);
            assert_eq!(&c[6..9], &INVALID_COLOR);
            assert_eq!(&c[9..12], &st[0]);
            assert_eq!(&c[12..15], &st[st.len() - 1]);
            assert_eq!(&c[15..18], &INVALID_COLOR);
        }
        assert_eq!(
            colorize(&[0.5], ColorMap::Gray, 0.0, 1.0),
            vec![128, 128, 128]
        );
        // Degenerate range: no panic, middle colour.
        assert_eq!(colorize(&[1.0], ColorMap::Gray, 1.0, 1.0).len(), 3);
        assert_eq!(colorize(&[1.0], ColorMap::Gray, f32::NAN, 1.0).len(), 3);
    }

    #[test]
    fn plot_has_names_is_deterministic_and_escapes() {
        let mut p = plot(vec![
            series("ground truth", 0, vec![(0.0, 0.0), (1.0, 2.0), (3.0, 1.0)]),
            series("estimate", 1, vec![(0.0, 0.1), (1.1, 2.2), (2.9, 0.8)]),
        ]);
        p.title = "a<b & c>d".into();
        let a = p.to_svg();
        assert_eq!(a, p.to_svg());
        assert!(a.contains("ground truth"));
        assert!(a.contains("estimate"));
        assert!(a.contains("a&lt;b &amp; c&gt;d"));
        assert!(!a.contains("a<b"));
        assert!(a.contains("stroke-dasharray"));
        assert!(a.contains(r#"font-family="sans-serif""#));
        assert_eq!(a.matches("<polyline").count(), 2);
        assert!(a.starts_with("<svg") && a.trim_end().ends_with("</svg>"));
    }

    #[test]
    fn nan_points_break_lines_without_nan_text() {
        let p = plot(vec![series(
            "s",
            1,
            vec![
                (0.0, 0.0),
                (1.0, 1.0),
                (f64::NAN, 2.0),
                (2.0, f64::INFINITY),
                (3.0, 1.0),
                (4.0, 0.0),
            ],
        )]);
        let svg = p.to_svg();
        assert!(!svg.contains("NaN") && !svg.contains("inf"));
        assert_eq!(svg.matches("<polyline").count(), 2);
    }

    #[test]
    fn odd_plots_do_not_panic() {
        let empty = plot(vec![]).to_svg();
        assert!(empty.contains("no data"));
        let nan_only = plot(vec![series("s", 1, vec![(f64::NAN, 1.0)])]).to_svg();
        assert!(nan_only.contains("no data"));
        // Zero extent on both axes, then on one.
        let point = plot(vec![series("s", 1, vec![(5.0, 5.0), (5.0, 5.0)])]);
        let m = point.mapping().unwrap();
        assert!(m.x1 > m.x0 && m.y1 > m.y0);
        assert!(point.to_svg().contains("<polyline"));
        let mut flat = plot(vec![series("s", 1, vec![(0.0, 0.0), (10.0, 0.0)])]);
        flat.equal_aspect = true;
        assert!(flat.mapping().is_some());
        let huge = plot(vec![series("s", 1, vec![(-1e308, 0.0), (1e308, 1.0)])]);
        assert!(!huge.to_svg().contains("NaN"));
        let mut tiny = plot(vec![series("s", 1, vec![(0.0, 0.0), (1.0, 1.0)])]);
        tiny.width = 0;
        tiny.height = 0;
        assert!(tiny.to_svg().contains("<polyline"));
    }

    #[test]
    fn equal_aspect_same_pixels_per_unit() {
        let mut p = plot(vec![series(
            "s",
            0,
            vec![(0.0, 0.0), (100.0, 3.0), (40.0, -2.0)],
        )]);
        p.equal_aspect = true;
        let m = p.mapping().unwrap();
        let sx = m.pw / (m.x1 - m.x0);
        let sy = m.ph / (m.y1 - m.y0);
        assert!((sx - sy).abs() <= 1e-9 * sx, "{sx} vs {sy}");
        // Data still inside, and centred.
        assert!(m.x0 < 0.0 && m.x1 > 100.0 && m.y0 < -2.0 && m.y1 > 3.0);
        assert!((0.5 * (m.y0 + m.y1) - 0.5).abs() < 1e-9);
        // Pixel distances agree too.
        let dx = m.px(10.0) - m.px(0.0);
        let dy = m.py(0.0) - m.py(10.0);
        assert!((dx - dy).abs() < 1e-9);
    }

    #[test]
    fn ticks_are_round_and_few() {
        for (lo, hi) in [
            (0.0, 1.0),
            (-3.2, 17.9),
            (1000.0, 1000.5),
            (0.0, 4543.0),
            (-1e-3, 2e-3),
        ] {
            let t = nice_ticks(lo, hi);
            assert!((4..=10).contains(&t.len()), "{lo} {hi}: {t:?}");
            assert!(t.iter().all(|(v, _)| *v >= lo - 1e-12 && *v <= hi + 1e-12));
        }
        let t = nice_ticks(0.0, 1.0);
        assert!(t.iter().any(|(_, l)| l == "0.2"), "{t:?}");
        let t = nice_ticks(-0.05, 100.0);
        assert_eq!(t[0].1, "0");
    }

    #[test]
    fn panel_figure_checks_and_embeds() {
        let rgb = Panel {
            title: "frame <0>".into(),
            data: PanelData::Rgb {
                width: 4,
                height: 2,
                data: vec![200; 4 * 2 * 3],
            },
        };
        let depth = Panel {
            title: "depth".into(),
            data: PanelData::Scalar {
                width: 3,
                height: 2,
                data: vec![1.0, 2.0, f32::NAN, 4.0, 5.0, 60.0],
                map: ColorMap::Magma,
                lo: 1.0,
                hi: 5.0,
                unit: "m".into(),
            },
        };
        let svg = panel_figure("fig & co", &[rgb.clone(), depth.clone()], 2).unwrap();
        assert_eq!(
            svg,
            panel_figure("fig & co", &[rgb.clone(), depth.clone()], 2).unwrap()
        );
        assert_eq!(svg.matches("data:image/png;base64,").count(), 2);
        assert!(svg.contains("fig &amp; co") && svg.contains("frame &lt;0&gt;"));
        assert!(svg.contains("1.00 m") && svg.contains("5.00 m"));
        assert!(svg.contains("url(#ovo-cmap-magma)"));

        let mut bad = depth.clone();
        if let PanelData::Scalar { data, .. } = &mut bad.data {
            data.pop();
        }
        assert!(panel_figure("f", &[rgb.clone(), bad], 2).is_err());
        let bad_rgb = Panel {
            title: "x".into(),
            data: PanelData::Rgb {
                width: 4,
                height: 2,
                data: vec![0; 4 * 2],
            },
        };
        assert!(panel_figure("f", &[bad_rgb], 1).is_err());
        let zero = Panel {
            title: "x".into(),
            data: PanelData::Rgb {
                width: 0,
                height: 2,
                data: vec![],
            },
        };
        assert!(panel_figure("f", &[zero], 1).is_err());
        assert!(panel_figure("f", &[rgb], 0).is_err());
        assert!(panel_figure("f", &[], 3).unwrap().contains("no panels"));
    }

    #[test]
    fn percentile_range_ignores_nan() {
        let d = [f32::NAN, 0.0, 1.0, 2.0, 3.0, 4.0, f32::INFINITY, f32::NAN];
        assert_eq!(percentile_range(&d, 0.0, 1.0), Some((0.0, 4.0)));
        assert_eq!(percentile_range(&d, 0.25, 0.75), Some((1.0, 3.0)));
        assert_eq!(percentile_range(&d, 0.9, 0.1), Some((0.4, 3.6)));
        assert_eq!(percentile_range(&[f32::NAN, f32::NAN], 0.02, 0.98), None);
        assert_eq!(percentile_range(&[], 0.02, 0.98), None);
        assert_eq!(percentile_range(&[7.0], 0.02, 0.98), Some((7.0, 7.0)));
    }

    #[test]
    fn sig3_formats() {
        assert_eq!(sig3(0.5), "0.500");
        assert_eq!(sig3(12.34), "12.3");
        assert_eq!(sig3(-999.6), "-1000");
        assert_eq!(sig3(0.0), "0");
        assert_eq!(sig3(1.5e-5), "1.50e-5");
        assert_eq!(sig3(f32::NAN), "nan");
    }

    #[test]
    fn palette_starts_black_and_cycles() {
        assert_eq!(palette(0), [0, 0, 0]);
        assert_eq!(palette(10), palette(0));
        assert_ne!(palette(1), palette(2));
    }
}
