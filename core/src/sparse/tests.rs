//! Compiled only under #[cfg(test)]: the tracker on synthetic images whose
//! true motion is known exactly (the texture is a closed-form function,
//! rendered at the inverse-warped coordinates).

use super::*;
use crate::geometry::correspondences::Correspondence;

const W: usize = 160;
const H: usize = 120;

/// A smooth, well-textured, non-periodic function of the plane: two
/// octaves of value noise (seeded lattice values, smoothstep-interpolated,
/// so it is C1 and defined at every sub-pixel point) plus a gentle ramp.
/// Periodic textures would let LK lock onto a neighbouring period.
fn texture(x: f32, y: f32) -> f32 {
    fn lattice(i: i32, j: i32, octave: u32) -> f32 {
        let mut h = (i as u32).wrapping_mul(0x9e37_79b1) ^ (j as u32).wrapping_mul(0x85eb_ca77) ^ octave.wrapping_mul(0xc2b2_ae3d);
        h ^= h >> 15;
        h = h.wrapping_mul(0x2c1b_3c6d);
        h ^= h >> 12;
        (h & 0xffff) as f32 / 65535.0
    }
    fn noise(x: f32, y: f32, cell: f32, octave: u32) -> f32 {
        let (u, v) = (x / cell + 100.0, y / cell + 100.0);
        let (i, j) = (u.floor(), v.floor());
        let (fx, fy) = (u - i, v - j);
        let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
        let (i, j) = (i as i32, j as i32);
        let top = lattice(i, j, octave) * (1.0 - sx) + lattice(i + 1, j, octave) * sx;
        let bot = lattice(i, j + 1, octave) * (1.0 - sx) + lattice(i + 1, j + 1, octave) * sx;
        top * (1.0 - sy) + bot * sy
    }
    0.1 + 0.35 * noise(x, y, 19.0, 0) + 0.3 * noise(x, y, 7.0, 1) + 0.2 * noise(x, y, 3.0, 2) + 0.001 * (x + y)
}

/// The image of `texture` seen through `x_src = m (x - c) + c - t`: the
/// scene moved by `t` and rotated/scaled about the centre `c`.
fn render(m: [[f32; 2]; 2], t: [f32; 2]) -> Vec<f32> {
    let (cx, cy) = (W as f32 / 2.0, H as f32 / 2.0);
    let mut out = vec![0.0f32; W * H];
    for y in 0..H {
        for x in 0..W {
            let (dx, dy) = (x as f32 - cx - t[0], y as f32 - cy - t[1]);
            out[y * W + x] = texture(m[0][0] * dx + m[0][1] * dy + cx, m[1][0] * dx + m[1][1] * dy + cy);
        }
    }
    out
}

const I2: [[f32; 2]; 2] = [[1.0, 0.0], [0.0, 1.0]];

/// Where a keyframe pixel moves under `render(m, t)` (the forward map: the
/// inverse of `m` applied about the centre, then the shift).
fn truth(m: [[f32; 2]; 2], t: [f32; 2], p: [f32; 2]) -> [f32; 2] {
    let (cx, cy) = (W as f32 / 2.0, H as f32 / 2.0);
    let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
    let inv = [[m[1][1] / det, -m[0][1] / det], [-m[1][0] / det, m[0][0] / det]];
    let (dx, dy) = (p[0] - cx, p[1] - cy);
    [inv[0][0] * dx + inv[0][1] * dy + cx + t[0], inv[1][0] * dx + inv[1][1] * dy + cy + t[1]]
}

fn tracker(cfg: &KltConfig) -> (Vec<f32>, KltConfig) {
    (vec![0.0f32; KltTracker::memory_len(cfg).unwrap()], *cfg)
}

fn errors(matches: &[Correspondence], m: [[f32; 2]; 2], t: [f32; 2]) -> Vec<f32> {
    let mut e: Vec<f32> = matches
        .iter()
        .map(|c| {
            let g = truth(m, t, c.p0);
            let (dx, dy) = (c.p1[0] - g[0], c.p1[1] - g[1]);
            libm::sqrtf(dx * dx + dy * dy)
        })
        .collect();
    e.sort_by(|a, b| a.total_cmp(b));
    e
}

#[test]
fn subpixel_translation_rotation_and_scale_are_tracked_to_a_twentieth_of_a_pixel() {
    let cfg = KltConfig::new(W, H);
    let (mut mem, cfg) = tracker(&cfg);
    let mut klt = KltTracker::new(&cfg, &mut mem).unwrap();
    let key = render(I2, [0.0, 0.0]);
    let n = klt.set_keyframe(&key).unwrap();
    assert!(n > 300, "only {n} corners");
    assert!(klt.corners().iter().all(|p| p[0] == p[0].floor() && p[1] == p[1].floor()));
    let (c, s) = (libm::cosf(0.01), libm::sinf(0.01));
    let cases: [([[f32; 2]; 2], [f32; 2]); 4] = [
        (I2, [0.37, -0.61]),
        (I2, [6.3, 2.8]),
        (I2, [-17.4, 9.7]),
        // 0.6 degrees and 1% zoom, plus a shift (the translation-only
        // window model is off by 0.1 px at its corners).
        ([[c * 1.01, -s * 1.01], [s * 1.01, c * 1.01]], [2.2, -1.4]),
    ];
    for (m, t) in cases {
        klt.set_keyframe(&key).unwrap();
        let stats = klt.track(&render(m, t)).unwrap();
        let e = errors(klt.matches(), m, t);
        let (median, p95) = (e[e.len() / 2], e[e.len() * 95 / 100]);
        println!("motion {m:?} {t:?}: {} of {} tracked, EPE median {median:.4} p95 {p95:.4}, FB median {:?}", stats.tracked, stats.active, stats.median_fb);
        // Points whose true position leaves the image are rightly lost.
        let visible = klt.corners().iter().filter(|p| {
            let g = truth(m, t, **p);
            g[0] >= 0.0 && g[1] >= 0.0 && g[0] <= (W - 1) as f32 && g[1] <= (H - 1) as f32
        });
        let visible = visible.count();
        assert!(stats.tracked as f32 > 0.85 * visible as f32, "{visible} visible: {stats:?}");
        let bound = if m == I2 { (0.02, 0.05) } else { (0.05, 0.1) };
        assert!(median < bound.0 && p95 < bound.1, "median {median}, p95 {p95}");
        assert!(klt.matches().iter().all(|c| c.inconsistency <= cfg.fb_threshold && c.inconsistency.is_finite()));
        assert_eq!(stats.tracked, stats.active - stats.lost_fb - stats.lost_left_image - stats.lost_ill_conditioned - stats.lost_non_finite);
    }
}

#[test]
fn the_previous_position_is_the_next_guess() {
    // 60 px in three steps of 20: beyond one pyramid's reach from the
    // keyframe position alone for a 7x7 window and one level, but tracked
    // frame by frame because each frame starts from the last position.
    let cfg = KltConfig { levels: 1, window_radius: 3, ..KltConfig::new(W, H) };
    let (mut mem, cfg) = tracker(&cfg);
    let mut klt = KltTracker::new(&cfg, &mut mem).unwrap();
    klt.set_keyframe(&render(I2, [0.0, 0.0])).unwrap();
    for k in 1..=6 {
        let t = [3.0 * k as f32, 0.0];
        let stats = klt.track(&render(I2, t)).unwrap();
        let e = errors(klt.matches(), I2, t);
        assert!(stats.tracked > 100 && e[e.len() / 2] < 0.05, "step {k}: {stats:?}");
    }
    // Directly from the keyframe, 18 px is out of reach for this window.
    klt.set_keyframe(&render(I2, [0.0, 0.0])).unwrap();
    let stats = klt.track(&render(I2, [18.0, 0.0])).unwrap();
    let e = errors(klt.matches(), I2, [18.0, 0.0]);
    assert!(stats.tracked < stats.active / 2 || e[e.len() / 2] > 1.0, "{stats:?}");
}

#[test]
fn corners_cover_the_grid_keep_their_distance_and_are_deterministic() {
    let cfg = KltConfig::new(W, H);
    let (mut mem, cfg) = tracker(&cfg);
    let mut klt = KltTracker::new(&cfg, &mut mem).unwrap();
    let key = render(I2, [0.0, 0.0]);
    klt.set_keyframe(&key).unwrap();
    let corners: Vec<[f32; 2]> = klt.corners().to_vec();
    let mut cells = vec![0usize; cfg.grid * cfg.grid];
    for p in &corners {
        let (x, y) = (p[0] as usize, p[1] as usize);
        let gx = (0..cfg.grid).find(|g| x < (g + 1) * W / cfg.grid).unwrap();
        let gy = (0..cfg.grid).find(|g| y < (g + 1) * H / cfg.grid).unwrap();
        cells[gy * cfg.grid + gx] += 1;
    }
    let per_cell = cfg.max_corners / (cfg.grid * cfg.grid);
    assert!(cells.iter().all(|&c| c >= 1 && c <= per_cell), "{cells:?}");
    for (i, a) in corners.iter().enumerate() {
        for b in &corners[i + 1..] {
            let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
            let d2 = dx * dx + dy * dy;
            assert!(d2 >= cfg.min_distance * cfg.min_distance, "{a:?} {b:?}");
        }
    }
    klt.set_keyframe(&key).unwrap();
    assert_eq!(klt.corners(), &corners[..]);
}

#[test]
fn forward_backward_check_rejects_an_occluded_region() {
    let cfg = KltConfig::new(W, H);
    let (mut mem, cfg) = tracker(&cfg);
    let mut klt = KltTracker::new(&cfg, &mut mem).unwrap();
    klt.set_keyframe(&render(I2, [0.0, 0.0])).unwrap();
    // Frame: shifted by 2 px, with an 80x60 block replaced by seeded noise.
    let t = [2.0, 1.0];
    let mut frame = render(I2, t);
    let mut rng = crate::rng::Pcg32::new(7, 1);
    let (x0, y0, x1, y1) = (40usize, 30usize, 120usize, 90usize);
    for y in y0..y1 {
        for x in x0..x1 {
            frame[y * W + x] = rng.next_f32();
        }
    }
    let stats = klt.track(&frame).unwrap();
    let deep = |p: [f32; 2]| {
        // The whole window inside the noise.
        let m = (cfg.window_radius + 1) as f32;
        p[0] >= x0 as f32 + m && p[0] < x1 as f32 - m && p[1] >= y0 as f32 + m && p[1] < y1 as f32 - m
    };
    let occluded = klt.corners().iter().filter(|p| deep(truth(I2, t, **p))).count();
    let kept = klt.matches().iter().filter(|c| deep(c.p1)).count();
    println!("occlusion: {occluded} corners land deep inside, {kept} kept; {stats:?}");
    assert!(occluded > 20 && stats.lost_fb > 0);
    assert!(kept * 10 <= occluded, "{kept} of {occluded} occluded points survived");
    // Everything kept is where the true motion puts it, to a pixel.
    let e = errors(klt.matches(), I2, t);
    println!("kept errors: median {} p99 {} worst {:?}", e[e.len() / 2], e[e.len() * 99 / 100], &e[e.len() - 3..]);
    // The check is not perfect: a few percent of the kept points (next to
    // the noise block, whose blurred coarse levels mislead both ways)
    // converge consistently onto a wrong place; 90% are exact.
    assert!(e[e.len() * 9 / 10] < 0.1, "p90 kept error {}", e[e.len() * 9 / 10]);
    // Garbage instead of the frame: nothing consistent survives.
    let garbage: Vec<f32> = (0..W * H).map(|_| rng.next_f32()).collect();
    let stats = klt.track(&garbage).unwrap();
    assert!(stats.tracked * 20 <= stats.active, "{stats:?}");
}

#[test]
fn a_constant_image_gives_no_corners_and_no_matches() {
    let cfg = KltConfig::new(W, H);
    let (mut mem, cfg) = tracker(&cfg);
    let mut klt = KltTracker::new(&cfg, &mut mem).unwrap();
    assert_eq!(klt.track(&vec![0.0; W * H]), Err(KltError::NoKeyframe));
    for v in [0.0f32, 0.5, 1.0] {
        assert_eq!(klt.set_keyframe(&vec![v; W * H]).unwrap(), 0);
        let stats = klt.track(&render(I2, [1.0, 0.0])).unwrap();
        assert_eq!((stats.active, stats.tracked, stats.median_fb), (0, 0, None));
        assert!(klt.matches().is_empty());
    }
    // Textured keyframe, black frame: every point is lost (flat window).
    klt.set_keyframe(&render(I2, [0.0, 0.0])).unwrap();
    let stats = klt.track(&vec![0.0; W * H]).unwrap();
    assert_eq!(stats.tracked, 0, "{stats:?}");
    assert!(stats.active > 0 && stats.lost_ill_conditioned + stats.lost_left_image + stats.lost_fb == stats.active);
}

#[test]
fn non_finite_pixels_never_give_a_non_finite_match() {
    let cfg = KltConfig::new(W, H);
    let (mut mem, cfg) = tracker(&cfg);
    let mut klt = KltTracker::new(&cfg, &mut mem).unwrap();
    let mut key = render(I2, [0.0, 0.0]);
    key[30 * W + 30] = f32::NAN;
    let n = klt.set_keyframe(&key).unwrap();
    assert!(n > 100);
    let bad = [(40usize, 60usize), (100, 20), (130, 90)];
    let mut frame = render(I2, [1.5, -0.5]);
    for (i, (x, y)) in bad.iter().enumerate() {
        frame[y * W + x] = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY][i];
    }
    let stats = klt.track(&frame).unwrap();
    assert!(stats.tracked > 100 && stats.lost_non_finite > 0, "{stats:?}");
    let r = cfg.window_radius as f32;
    for c in klt.matches() {
        assert!(c.p0.iter().chain(&c.p1).all(|v| v.is_finite()) && c.inconsistency.is_finite());
        for (x, y) in bad.iter().copied().chain([(30, 30)]) {
            // A window of radius r around p1 (or p0) never reached the bad pixel.
            // (Bilinear samples reach floor(p) + r + 1.)
            let near = |p: [f32; 2]| (p[0] - x as f32).abs() < r + 1.0 && (p[1] - y as f32).abs() < r + 1.0;
            assert!(!near(c.p1) && !near(c.p0), "{c:?} next to the bad pixel ({x}, {y})");
        }
    }
    // An all-NaN frame: nothing tracked, nothing panics.
    let stats = klt.track(&vec![f32::NAN; W * H]).unwrap();
    assert_eq!(stats.tracked, 0);
    // An all-NaN keyframe: no corner.
    assert_eq!(klt.set_keyframe(&vec![f32::NAN; W * H]).unwrap(), 0);
}

#[test]
fn wrong_sizes_and_bad_configs_are_errors_that_change_nothing() {
    let cfg = KltConfig::new(W, H);
    let (mut mem, cfg) = tracker(&cfg);
    assert!(matches!(KltTracker::new(&cfg, &mut mem[..10]), Err(KltError::MemoryTooSmall { .. })));
    let mut klt = KltTracker::new(&cfg, &mut mem).unwrap();
    klt.set_keyframe(&render(I2, [0.0, 0.0])).unwrap();
    klt.track(&render(I2, [1.0, 1.0])).unwrap();
    let before: Vec<Correspondence> = klt.matches().to_vec();
    let corners: Vec<[f32; 2]> = klt.corners().to_vec();
    assert_eq!(klt.track(&[0.0; 10]), Err(KltError::LengthMismatch { expected: W * H, got: 10 }));
    assert_eq!(klt.set_keyframe(&vec![0.0; W * H + 1]), Err(KltError::LengthMismatch { expected: W * H, got: W * H + 1 }));
    assert_eq!(klt.matches(), &before[..]);
    assert_eq!(klt.corners(), &corners[..]);
    let bad = [
        KltConfig { levels: MAX_LEVELS + 1, ..cfg },
        KltConfig { levels: 6, ..cfg }, // 120 / 64 < 4
        KltConfig { window_radius: 0, ..cfg },
        KltConfig { window_radius: MAX_WINDOW_RADIUS + 1, ..cfg },
        KltConfig { max_corners: MAX_POINTS + 1, ..cfg },
        KltConfig { max_corners: 99, ..cfg }, // less than one per cell
        KltConfig { grid: 0, ..cfg },
        KltConfig { fb_threshold: f32::NAN, ..cfg },
        KltConfig { epsilon: 0.0, ..cfg },
        KltConfig { quality: 0.0, ..cfg },
        KltConfig { corner_radius: 0, ..cfg },
        KltConfig { width: 1, ..cfg },
    ];
    for b in bad {
        assert_eq!(KltTracker::memory_len(&b), Err(KltError::BadConfig), "{b:?}");
    }
}

#[test]
fn planar_rgb_to_gray_uses_the_fixed_weights_unfused() {
    let (w, h) = (3, 2);
    let rgb: Vec<f32> = (0..18).map(|i| i as f32 / 17.0).collect();
    let mut gray = vec![0.0f32; 6];
    rgb_planar_to_gray(&rgb, w, h, &mut gray).unwrap();
    for i in 0..6 {
        let rg = 0.299f32 * rgb[i] + 0.587f32 * rgb[6 + i];
        assert_eq!(gray[i].to_bits(), (rg + 0.114f32 * rgb[12 + i]).to_bits());
    }
    assert_eq!(rgb_planar_to_gray(&rgb[..17], w, h, &mut gray), Err(KltError::LengthMismatch { expected: 18, got: 17 }));
    assert_eq!(rgb_planar_to_gray(&rgb, w, h, &mut gray[..5]), Err(KltError::LengthMismatch { expected: 6, got: 5 }));
}
