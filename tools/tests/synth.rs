//! ovo-synth: determinism, file formats, and ground truth that agrees with
//! the rendered images (flow = depth + pose + intrinsics; warping with the
//! flow explains the next image). Files are read back from disk with an
//! independent parser, so the conventions of the written formats are tested.

use std::fs;
use std::path::{Path, PathBuf};

use ovo_tools::synth::{generate, Config, Domain, Format};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ovo-synth-test-{}-{name}", std::process::id()));
    let _ = fs::remove_dir_all(&d);
    d
}

fn config(domain: Domain, frames: usize, seed: u64, moving: bool) -> Config {
    let (height, width) = match domain {
        Domain::Street => (48, 156),
        Domain::Indoor => (96, 128),
    };
    Config { domain, frames, seed, height, width, moving_objects: moving, supersampling: 2 }
}

/// Decoded PNG: width, height, channels, samples (8- or 16-bit values).
struct Img {
    w: usize,
    h: usize,
    ch: usize,
    data: Vec<u16>,
}

fn read_png(p: &Path) -> Img {
    let dec = png::Decoder::new(std::io::BufReader::new(fs::File::open(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))));
    let mut r = dec.read_info().unwrap();
    let mut buf = vec![0; r.output_buffer_size().unwrap()];
    let info = r.next_frame(&mut buf).unwrap();
    let ch = info.color_type.samples();
    let data = match info.bit_depth {
        png::BitDepth::Sixteen => buf[..info.buffer_size()].chunks(2).map(|c| u16::from_be_bytes([c[0], c[1]])).collect(),
        png::BitDepth::Eight => buf[..info.buffer_size()].iter().map(|&v| v as u16).collect(),
        d => panic!("unexpected bit depth {d:?}"),
    };
    Img { w: info.width as usize, h: info.height as usize, ch, data }
}

/// Row-major 3x4 camera-to-world pose.
type Pose = [f64; 12];

struct Seq {
    k: [f64; 4],
    poses: Vec<Pose>,
    rgb: Vec<Img>,
    depth: Vec<Vec<f64>>,
    flow: Vec<Vec<(f64, f64, bool)>>,
    /// `flow_back[i]`: flow from frame i + 1 to frame i.
    flow_back: Vec<Vec<(f64, f64, bool)>>,
}

fn decode_depth(img: &Img, per_metre: f64) -> Vec<f64> {
    assert_eq!(img.ch, 1);
    img.data.iter().map(|&v| v as f64 / per_metre).collect()
}

fn decode_flow(img: &Img) -> Vec<(f64, f64, bool)> {
    assert_eq!(img.ch, 3);
    img.data
        .chunks(3)
        .map(|c| ((c[0] as f64 - 32768.0) / 64.0, (c[1] as f64 - 32768.0) / 64.0, c[2] == 1))
        .collect()
}

fn numbers(line: &str) -> Vec<f64> {
    line.split_whitespace().map(|t| t.parse::<f64>().unwrap_or_else(|_| panic!("bad number {t:?} in {line:?}"))).collect()
}

fn read_kitti(dir: &Path, frames: usize) -> Seq {
    let calib = fs::read_to_string(dir.join("calib.txt")).unwrap();
    let lines: Vec<&str> = calib.lines().collect();
    assert_eq!(lines.len(), 4, "calib.txt has P0..P3");
    for (i, l) in lines.iter().enumerate() {
        let (key, rest) = l.split_once(": ").unwrap();
        assert_eq!(key, format!("P{i}"));
        assert_eq!(numbers(rest).len(), 12);
    }
    let p2 = numbers(lines[2].split_once(": ").unwrap().1);
    assert_eq!([p2[3], p2[7], p2[11]], [0.0, 0.0, 0.0], "P2 = [K | 0]");
    let times: Vec<f64> = fs::read_to_string(dir.join("times.txt")).unwrap().lines().map(|l| l.trim().parse().unwrap()).collect();
    assert_eq!(times.len(), frames);
    let poses: Vec<Pose> = fs::read_to_string(dir.join("poses.txt"))
        .unwrap()
        .lines()
        .map(|l| numbers(l).try_into().expect("12 numbers per pose"))
        .collect();
    assert_eq!(poses.len(), frames);
    let name = |i: usize| format!("{i:06}.png");
    let rgb = (0..frames).map(|i| read_png(&dir.join("image_2").join(name(i)))).collect();
    let depth = (0..frames).map(|i| decode_depth(&read_png(&dir.join("depth_2").join(name(i))), 256.0)).collect();
    let flow = (0..frames - 1).map(|i| decode_flow(&read_png(&dir.join("flow_2").join(name(i))))).collect();
    assert!(!dir.join("flow_2").join(name(frames - 1)).exists(), "the last frame has no flow");
    let flow_back = (1..frames).map(|i| decode_flow(&read_png(&dir.join("flow_2_back").join(name(i))))).collect();
    assert!(!dir.join("flow_2_back").join(name(0)).exists(), "the first frame has no backward flow");
    Seq { k: [p2[0], p2[5], p2[2], p2[6]], poses, rgb, depth, flow, flow_back }
}

fn quat_pose(v: &[f64]) -> Pose {
    let (t, q) = (&v[0..3], &v[3..7]);
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let (x, y, z, w) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
    [
        1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w), t[0],
        2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w), t[1],
        2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y), t[2],
    ]
}

/// `(timestamp, filename)` entries of a TUM list, checking the '#' header.
fn tum_list(p: &Path) -> Vec<(String, String)> {
    let text = fs::read_to_string(p).unwrap();
    assert!(text.lines().next().unwrap().starts_with("# "));
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| {
            let (t, f) = l.split_once(' ').unwrap();
            (t.to_string(), f.to_string())
        })
        .collect()
}

fn read_tum(dir: &Path, frames: usize) -> Seq {
    let k = numbers(fs::read_to_string(dir.join("intrinsics.txt")).unwrap().trim());
    assert_eq!(k.len(), 4);
    let rgb_list = tum_list(&dir.join("rgb.txt"));
    let depth_list = tum_list(&dir.join("depth.txt"));
    assert_eq!(rgb_list.len(), frames);
    assert_eq!(depth_list.len(), frames);
    let gt = fs::read_to_string(dir.join("groundtruth.txt")).unwrap();
    assert!(gt.lines().any(|l| l == "# timestamp tx ty tz qx qy qz qw"));
    let gt: Vec<Vec<f64>> = gt.lines().filter(|l| !l.starts_with('#')).map(numbers).collect();
    assert_eq!(gt.len(), frames);
    for ((t, _), g) in rgb_list.iter().zip(&gt) {
        assert!((t.parse::<f64>().unwrap() - g[0]).abs() < 1e-4, "ground truth stamped like the images");
    }
    let poses = gt.iter().map(|g| quat_pose(&g[1..8])).collect();
    let rgb = rgb_list.iter().map(|(_, f)| read_png(&dir.join(f))).collect();
    let depth = depth_list.iter().map(|(_, f)| decode_depth(&read_png(&dir.join(f)), 5000.0)).collect();
    let flow = rgb_list[..frames - 1]
        .iter()
        .map(|(t, _)| decode_flow(&read_png(&dir.join("flow").join(format!("{t}.png")))))
        .collect();
    let flow_back = rgb_list[1..frames]
        .iter()
        .map(|(t, _)| decode_flow(&read_png(&dir.join("flow_back").join(format!("{t}.png")))))
        .collect();
    Seq { k: [k[0], k[1], k[2], k[3]], poses, rgb, depth, flow, flow_back }
}

fn apply(p: &Pose, x: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|r| p[4 * r] * x[0] + p[4 * r + 1] * x[1] + p[4 * r + 2] * x[2] + p[4 * r + 3])
}

fn apply_inv(p: &Pose, x: [f64; 3]) -> [f64; 3] {
    let d = [x[0] - p[3], x[1] - p[7], x[2] - p[11]];
    [0, 1, 2].map(|c| p[c] * d[0] + p[4 + c] * d[1] + p[8 + c] * d[2])
}

/// Flow of pixel `(x, y)` of frame `i` to frame `j`, induced by its depth
/// and the camera motion.
fn induced_flow(s: &Seq, i: usize, j: usize, x: usize, y: usize, z: f64) -> (f64, f64) {
    let [fx, fy, cx, cy] = s.k;
    let pc = [(x as f64 - cx) / fx * z, (y as f64 - cy) / fy * z, z];
    let q = apply_inv(&s.poses[j], apply(&s.poses[i], pc));
    (fx * q[0] / q[2] + cx - x as f64, fy * q[1] / q[2] + cy - y as f64)
}

/// Per pair: (pixels with valid flow and depth, max |gt - induced| over them,
/// count with |gt - induced| > 0.05 px), for the forward flows i -> i + 1.
fn flow_vs_depth_pose(s: &Seq) -> Vec<(usize, f64, usize)> {
    flow_vs_depth_pose_dir(s, false)
}

/// `flow_vs_depth_pose` for the forward flows or, with `back`, for the
/// backward flows i + 1 -> i.
fn flow_vs_depth_pose_dir(s: &Seq, back: bool) -> Vec<(usize, f64, usize)> {
    let (w, h) = (s.rgb[0].w, s.rgb[0].h);
    (0..s.flow.len())
        .map(|i| {
            let (mut n, mut worst, mut off) = (0, 0.0f64, 0);
            let (from, to, field) = if back { (i + 1, i, &s.flow_back[i]) } else { (i, i + 1, &s.flow[i]) };
            for y in 0..h {
                for x in 0..w {
                    let (u, v, ok) = field[y * w + x];
                    let z = s.depth[from][y * w + x];
                    if !ok || z <= 0.0 {
                        continue;
                    }
                    let (iu, iv) = induced_flow(s, from, to, x, y, z);
                    let e = (u - iu).abs().max((v - iv).abs());
                    n += 1;
                    if e > 0.05 {
                        off += 1;
                    } else {
                        worst = worst.max(e);
                    }
                }
            }
            (n, worst, off)
        })
        .collect()
}

/// Where both are valid, the backward flow at the forward flow's end point
/// (its nearest pixel) brings the point back: median round trip under
/// 0.1 px on every pair.
fn assert_forward_backward_consistent(s: &Seq) {
    let (w, h) = (s.rgb[0].w, s.rgb[0].h);
    for i in 0..s.flow.len() {
        let mut trips = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let (u, v, ok) = s.flow[i][y * w + x];
                let (xe, ye) = ((x as f64 + u).round(), (y as f64 + v).round());
                if !ok || xe < 0.0 || ye < 0.0 || xe >= w as f64 || ye >= h as f64 {
                    continue;
                }
                let (ub, vb, okb) = s.flow_back[i][ye as usize * w + xe as usize];
                if okb {
                    // Taking the nearest pixel instead of the end point
                    // costs (its offset) x (the backward field's gradient).
                    let (rx, ry) = (u + ub, v + vb);
                    trips.push((rx * rx + ry * ry).sqrt());
                }
            }
        }
        assert!(trips.len() > 1000, "pair {i}: {} pixels valid both ways", trips.len());
        trips.sort_by(f64::total_cmp);
        let median = trips[trips.len() / 2];
        assert!(median < 0.1, "pair {i}: median forward-backward round trip {median:.3} px");
    }
}

fn grey(img: &Img, x: usize, y: usize) -> f64 {
    let i = (y * img.w + x) * img.ch;
    (img.data[i] as f64 + img.data[i + 1] as f64 + img.data[i + 2] as f64) / 3.0
}

fn bilinear(img: &Img, x: f64, y: f64) -> f64 {
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(img.w - 1), (y0 + 1).min(img.h - 1));
    let (ax, ay) = (x - x0 as f64, y - y0 as f64);
    let top = grey(img, x0, y0) * (1.0 - ax) + grey(img, x1, y0) * ax;
    let bot = grey(img, x0, y1) * (1.0 - ax) + grey(img, x1, y1) * ax;
    top * (1.0 - ay) + bot * ay
}

/// Whether pixel `(x, y)` is away from occlusions and depth edges: its 3x3
/// neighbourhood has valid flow and depths within 3 % of its own.
fn interior(s: &Seq, i: usize, x: usize, y: usize) -> bool {
    let w = s.rgb[i].w;
    let z = s.depth[i][y * w + x];
    if x == 0 || y == 0 || x + 1 >= w || y + 1 >= s.rgb[i].h || z <= 0.0 {
        return false;
    }
    (y - 1..=y + 1).all(|yy| {
        (x - 1..=x + 1).all(|xx| s.flow[i][yy * w + xx].2 && (s.depth[i][yy * w + xx] - z).abs() < 0.03 * z)
    })
}

/// Errors |I_i - I_{i+1}(x + flow)| (mean, median) and the mean of
/// |I_i - I_{i+1}(x)| over interior pixels, after fitting one exposure gain
/// between the frames. Intensity edges (window frames, mortar) keep a tail
/// from resampling, so the median shows the "near zero" part.
fn warp_errors(s: &Seq, i: usize) -> (f64, f64, f64) {
    let (a, b) = (&s.rgb[i], &s.rgb[i + 1]);
    let mut pairs = Vec::new();
    for y in 0..a.h {
        for x in 0..a.w {
            let (u, v, _) = s.flow[i][y * a.w + x];
            if interior(s, i, x, y) {
                pairs.push((grey(a, x, y), bilinear(b, x as f64 + u, y as f64 + v), grey(b, x, y)));
            }
        }
    }
    assert!(pairs.len() > a.w * a.h / 5, "too few interior pixels: {}", pairs.len());
    let gain = pairs.iter().map(|p| p.0).sum::<f64>() / pairs.iter().map(|p| p.1).sum::<f64>();
    let n = pairs.len() as f64;
    let mut err: Vec<f64> = pairs.iter().map(|p| (p.0 - gain * p.1).abs()).collect();
    let warped = err.iter().sum::<f64>() / n;
    err.sort_by(f64::total_cmp);
    let median = err[err.len() / 2];
    let unwarped = pairs.iter().map(|p| (p.0 - p.2).abs()).sum::<f64>() / n;
    eprintln!("pair {i}: {} interior pixels, warped mean {warped:.2} median {median:.2}, unwarped {unwarped:.2}, gain {gain:.4}", pairs.len());
    (warped, median, unwarped)
}

fn all_files(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((p.strip_prefix(dir).unwrap().to_path_buf(), fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn same_seed_gives_identical_bytes_with_any_thread_count() {
    let c = config(Domain::Street, 3, 7, true);
    let (a, b) = (tmp("det-a"), tmp("det-b"));
    generate(&c, Format::Kitti, &a).unwrap();
    let single = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    single.install(|| generate(&c, Format::Kitti, &b)).unwrap();
    let (fa, fb) = (all_files(&a), all_files(&b));
    assert_eq!(fa.len(), 3 + 3 + 2 + 2 + 3, "images, depths, forward and backward flows and the three text files");
    assert!(fa == fb, "same arguments must give the same bytes");
    let other = tmp("det-c");
    generate(&Config { seed: 8, ..c }, Format::Kitti, &other).unwrap();
    let fo = all_files(&other);
    let img = |f: &[(PathBuf, Vec<u8>)]| f.iter().find(|(p, _)| p.ends_with("image_2/000000.png")).unwrap().1.clone();
    assert_ne!(img(&fa), img(&fo), "a different seed must render a different scene");
    for d in [a, b, other] {
        let _ = fs::remove_dir_all(d);
    }
}

#[test]
fn street_kitti_flow_equals_depth_pose_flow_and_warps_images() {
    let frames = 4;
    let dir = tmp("street");
    generate(&config(Domain::Street, frames, 3, false), Format::Kitti, &dir).unwrap();
    let s = read_kitti(&dir, frames);
    assert_eq!(s.poses[0], [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0], "first pose identity");
    assert!(s.poses[frames - 1][11] > 1.0, "the car drives forward along +z");
    for (i, &(n, _, off)) in flow_vs_depth_pose(&s).iter().enumerate() {
        assert!(n > 1000, "pair {i}: {n} valid pixels");
        // Quantisation: depth 1/256 m, flow 1/64 px.
        assert!(off == 0, "pair {i}: static scene flow off by more than 0.05 px at {off} pixels");
    }
    for (i, &(n, _, off)) in flow_vs_depth_pose_dir(&s, true).iter().enumerate() {
        assert!(n > 1000, "backward pair {} -> {i}: {n} valid pixels", i + 1);
        assert!(off == 0, "backward pair {} -> {i}: static scene flow off by more than 0.05 px at {off} pixels", i + 1);
    }
    assert_forward_backward_consistent(&s);
    for i in 0..frames - 1 {
        let (warped, median, unwarped) = warp_errors(&s, i);
        assert!(median < 1.5 && warped < 0.3 * unwarped, "pair {i}: warped {warped:.2} (median {median:.2}) vs unwarped {unwarped:.2}");
    }
    let _ = fs::remove_dir_all(dir);
}

#[test]
fn indoor_tum_flow_equals_depth_pose_flow_and_warps_images() {
    let frames = 4;
    let dir = tmp("indoor");
    generate(&config(Domain::Indoor, frames, 5, false), Format::Tum, &dir).unwrap();
    let s = read_tum(&dir, frames);
    for (i, &(n, _, off)) in flow_vs_depth_pose(&s).iter().enumerate() {
        assert!(n > 2000, "pair {i}: {n} valid pixels");
        assert!(off == 0, "pair {i}: static scene flow off by more than 0.05 px at {off} pixels");
    }
    for (i, &(n, _, off)) in flow_vs_depth_pose_dir(&s, true).iter().enumerate() {
        assert!(n > 2000, "backward pair {} -> {i}: {n} valid pixels", i + 1);
        assert!(off == 0, "backward pair {} -> {i}: static scene flow off by more than 0.05 px at {off} pixels", i + 1);
    }
    assert_forward_backward_consistent(&s);
    for i in 0..frames - 1 {
        let (warped, median, unwarped) = warp_errors(&s, i);
        assert!(median < 1.0 && warped < 0.6 * unwarped, "pair {i}: warped {warped:.2} (median {median:.2}) vs unwarped {unwarped:.2}");
    }
    let _ = fs::remove_dir_all(dir);
}

#[test]
fn moving_objects_move_in_the_flow_but_not_with_the_camera() {
    let frames = 3;
    let dir = tmp("moving");
    generate(&config(Domain::Street, frames, 3, true), Format::Kitti, &dir).unwrap();
    let s = read_kitti(&dir, frames);
    for (i, &(n, _, off)) in flow_vs_depth_pose(&s).iter().enumerate() {
        eprintln!("pair {i}: {off} of {n} valid pixels off the camera-induced flow");
        // The lead car ahead covers some pixels whose flow is not the
        // camera-induced one, but the static scene dominates.
        assert!(off * 200 > n && off * 4 < n, "pair {i}: {off} of {n} pixels move independently");
    }
    for i in 0..frames - 1 {
        let (warped, median, unwarped) = warp_errors(&s, i);
        assert!(median < 1.5 && warped < 0.3 * unwarped, "pair {i}: warped {warped:.2} (median {median:.2}) vs unwarped {unwarped:.2}");
    }
    let _ = fs::remove_dir_all(dir);
}

/// Mean colour (R, G, B) and mean absolute horizontal gradient of a frame.
fn colour_stats(img: &Img) -> ([f64; 3], f64) {
    let n = (img.w * img.h) as f64;
    let mut mean = [0.0; 3];
    let mut grad = 0.0;
    for y in 0..img.h {
        for x in 0..img.w {
            for (c, m) in mean.iter_mut().enumerate() {
                *m += img.data[(y * img.w + x) * 3 + c] as f64 / n;
            }
            if x + 1 < img.w {
                grad += (grey(img, x + 1, y) - grey(img, x, y)).abs() / n;
            }
        }
    }
    (mean, grad)
}

#[test]
fn indoor_and_street_look_different() {
    let (st, ind) = (tmp("look-street"), tmp("look-indoor"));
    generate(&config(Domain::Street, 2, 11, false), Format::Kitti, &st).unwrap();
    generate(&config(Domain::Indoor, 2, 11, false), Format::Tum, &ind).unwrap();
    let s = read_kitti(&st, 2);
    let i = read_tum(&ind, 2);
    let (sm, sg) = colour_stats(&s.rgb[0]);
    let (im, ig) = colour_stats(&i.rgb[0]);
    // Warm lamp light and white balance indoors; daylight and blue sky outside.
    let (warm_s, warm_i) = (sm[0] - sm[2], im[0] - im[2]);
    eprintln!("mean RGB street {sm:.1?} indoor {im:.1?}; mean gradient street {sg:.2} indoor {ig:.2}");
    assert!(warm_i > warm_s + 15.0, "red minus blue: indoor {warm_i:.1}, street {warm_s:.1}");
    // Low-texture walls: weaker gradients indoors.
    assert!(ig < 0.8 * sg, "mean gradient: indoor {ig:.2}, street {sg:.2}");
    // Different cameras.
    assert!((s.k[0] - i.k[0]).abs() > 1.0);
    for d in [st, ind] {
        let _ = fs::remove_dir_all(d);
    }
}

#[test]
fn indoor_exposure_changes_over_time() {
    let c = Config { supersampling: 1, ..config(Domain::Indoor, 1, 2, false) };
    let scene = ovo_tools::synth::build_scene(&Config { frames: 120, ..c }).unwrap();
    let (lo, hi) = scene.exposure.iter().fold((f64::INFINITY, 0.0f64), |(a, b), &e| (a.min(e), b.max(e)));
    assert!(hi / lo > 1.2, "exposure range {lo:.3}..{hi:.3}");
    let steps = scene.exposure.windows(2).map(|w| (w[1] / w[0] - 1.0).abs()).fold(0.0, f64::max);
    assert!(steps < 0.03, "exposure must drift smoothly, max step {steps:.3}");
}

/// Decoded content of every file of a sequence folder: PNGs as pixel values
/// (so the check does not depend on the PNG compressor), text as bytes.
fn decoded(dir: &Path) -> Vec<(PathBuf, Vec<u16>)> {
    all_files(dir)
        .into_iter()
        .filter(|(p, _)| !p.ends_with("README.md"))
        .map(|(p, bytes)| {
            if p.extension().is_some_and(|e| e == "png") {
                let img = read_png(&dir.join(&p));
                let mut v = vec![img.w as u16, img.h as u16, img.ch as u16];
                v.extend(img.data);
                (p, v)
            } else {
                (p, bytes.into_iter().map(u16::from).collect())
            }
        })
        .collect()
}

#[test]
fn bundled_sequences_match_the_renderer() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../fixtures/sequences");
    let cases = [
        ("street-kitti", Domain::Street, 1, Format::Kitti, (64, 208), 20),
        ("indoor-tum", Domain::Indoor, 7, Format::Tum, (96, 128), 20),
        ("street-heldout-901", Domain::Street, 901, Format::Kitti, (128, 416), 30),
    ];
    for (name, domain, seed, format, (height, width), frames) in cases {
        let out = tmp(name);
        let c = Config { domain, frames, seed, height, width, moving_objects: false, supersampling: 3 };
        generate(&c, format, &out).unwrap();
        let (fresh, bundled) = (decoded(&out), decoded(&root.join(name)));
        assert_eq!(fresh.len(), bundled.len(), "{name}: file count");
        for ((pa, a), (pb, b)) in fresh.iter().zip(&bundled) {
            assert_eq!(pa, pb);
            assert!(a == b, "{name}/{}: differs from a fresh render (see fixtures/sequences/README.md)", pa.display());
        }
        let _ = fs::remove_dir_all(out);
    }
}

fn rotation_angle_deg(a: &ovo_tools::synth::math::Pose, b: &ovo_tools::synth::math::Pose) -> f64 {
    let r = a.r.transpose().mul_m(&b.r);
    let tr = r.0[0][0] + r.0[1][1] + r.0[2][2];
    ((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

#[test]
fn street_camera_drives_forward_and_turns() {
    let scene = ovo_tools::synth::build_scene(&config(Domain::Street, 150, 4, false)).unwrap();
    let cam = &scene.camera;
    for w in cam.windows(2) {
        let step = (w[1].t - w[0].t).norm();
        assert!((0.4..1.2).contains(&step), "car-like speed: {step:.3} m per frame");
        let forward = w[0].rotate(ovo_tools::synth::math::v3(0.0, 0.0, 1.0));
        assert!((w[1].t - w[0].t).dot(forward) > 0.9 * step, "moves along its viewing direction");
    }
    // Turns at intersections: at least one quarter turn in 150 frames.
    let heading = |p: &ovo_tools::synth::math::Pose| {
        let f = p.rotate(ovo_tools::synth::math::v3(0.0, 0.0, 1.0));
        f.x.atan2(f.z)
    };
    let turned: f64 = cam
        .windows(2)
        .map(|w| {
            let d = heading(&w[1]) - heading(&w[0]);
            (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
        })
        .map(|d| d.abs().to_degrees())
        .sum();
    let max_rate = cam.windows(2).map(|w| rotation_angle_deg(&w[0], &w[1])).fold(0.0, f64::max);
    eprintln!("heading change {turned:.1} deg, max rate {max_rate:.2} deg per frame");
    assert!(turned > 80.0, "heading change over 150 frames: {turned:.1} deg");
    assert!(max_rate < 6.0, "turn rate {max_rate:.2} deg per frame");
}

#[test]
fn indoor_camera_is_hand_held_with_pure_rotation_stretches() {
    let scene = ovo_tools::synth::build_scene(&config(Domain::Indoor, 200, 4, false)).unwrap();
    let cam = &scene.camera;
    let steps: Vec<(f64, f64)> = cam.windows(2).map(|w| ((w[1].t - w[0].t).norm(), rotation_angle_deg(&w[0], &w[1]))).collect();
    assert!(steps.iter().all(|s| s.0 < 0.03), "small hand-held translations");
    // At least 10 consecutive frames that rotate but hardly translate.
    let mut run = 0;
    let mut longest = 0;
    for &(t, r) in &steps {
        run = if t < 2e-4 && r > 0.05 { run + 1 } else { 0 };
        longest = longest.max(run);
    }
    assert!(longest >= 10, "longest pure-rotation stretch: {longest} frames");
    let moving = steps.iter().filter(|s| s.0 > 2e-3).count();
    assert!(moving > 50, "translating frames: {moving}");
}

#[test]
fn shorter_sequence_is_a_prefix_of_a_longer_one() {
    for (domain, format) in [(Domain::Street, Format::Kitti), (Domain::Indoor, Format::Tum)] {
        let (short, long) = (tmp(&format!("prefix-2-{}", domain.name())), tmp(&format!("prefix-3-{}", domain.name())));
        generate(&config(domain, 2, 5, true), format, &short).unwrap();
        generate(&config(domain, 3, 5, true), format, &long).unwrap();
        let long_files = all_files(&long);
        for (p, bytes) in all_files(&short) {
            let other = &long_files.iter().find(|(q, _)| *q == p).unwrap_or_else(|| panic!("{} missing", p.display())).1;
            if p.extension().is_some_and(|e| e == "txt") {
                let text = String::from_utf8(bytes).unwrap();
                let other = String::from_utf8(other.clone()).unwrap();
                for l in text.lines().filter(|l| !l.starts_with('#')) {
                    assert!(other.lines().any(|o| o == l), "{}: line {l:?} not in the longer sequence", p.display());
                }
            } else {
                assert!(bytes == *other, "{}: differs between 2 and 3 frames", p.display());
            }
        }
        for d in [short, long] {
            let _ = fs::remove_dir_all(d);
        }
        // Trajectories, exposure and movers of 1 or 40 frames are prefixes
        // of those of 200 frames (the layout of later turns and stretches
        // must not change the start).
        let full = ovo_tools::synth::build_scene(&config(domain, 200, 5, true)).unwrap();
        for n in [1, 40] {
            let part = ovo_tools::synth::build_scene(&config(domain, n, 5, true)).unwrap();
            assert!(part.camera[..] == full.camera[..n], "{}: camera of {n} frames", domain.name());
            assert!(part.exposure[..] == full.exposure[..n], "{}: exposure of {n} frames", domain.name());
            for (a, b) in part.movers.iter().zip(&full.movers) {
                assert!(a.poses[..] == b.poses[..n], "{}: mover poses of {n} frames", domain.name());
            }
        }
    }
}
