//! Every file in `fixtures/bad/` (written by `tools/make_bad_corpus.py`,
//! each named after what is wrong with it) through the reader that takes
//! it: each gives a clear error that names the file, or the documented
//! fallback (a frame skipped by `ovo run`, a frame flagged), as the table
//! below says. A file in the folder that the table does not list, or a
//! table entry without its file, fails the test: no case goes unchecked.
//! `docs/robustness.md` lists the cases and what each gets.

use std::path::{Path, PathBuf};

use ovo::cli::run::{run_oracle, ResumeFrom, RunOptions};
use ovo::cli::run_log::{read_sidecar, FrameStatus};
use ovo::datasets::{self, ColorMode, Sequence};
use ovo::vo_inputs::DepthSource;

/// What a bad file must get.
#[derive(Clone, Copy, Debug)]
enum Expect {
    /// The reader fails with an error containing the file's name and this.
    Error(&'static str),
    /// `ovo run` (ORACLE mode, not strict) goes on, and the frame that the
    /// file belongs to is skipped, its note containing this.
    Skipped(usize, &'static str),
    /// `ovo run` goes on and flags the frame with a note containing this.
    Flagged(usize, &'static str),
}
use Expect::*;

const CASES: &[(&str, Expect)] = &[
    ("7scenes-pose/five-columns.txt", Error("expected 4 numbers")),
    ("7scenes-pose/nan.txt", Error("non-finite value")),
    ("7scenes-pose/three-rows.txt", Error("expected 4 rows")),
    ("7scenes-pose/zero-rotation.txt", Error("degenerate rotation")),
    ("depth/rgb8-not-16-bit.png", Skipped(5, "16-bit")),
    ("depth/truncated.png", Skipped(5, "truncated or corrupt")),
    ("flow/gray16-not-three-channels.png", Error("found L16")),
    ("flow/rgb8-not-16-bit.png", Error("16-bit")),
    ("flow/truncated.png", Error("truncated or corrupt")),
    ("image/corrupt-idat-crc.png", Error("truncated or corrupt")),
    ("image/empty.png", Error("truncated or corrupt")),
    ("image/huge-dimensions.png", Error("Memory limit exceeded")),
    ("image/jpeg-header-only.jpg", Error("truncated or corrupt")),
    ("image/not-an-image.png", Error("Invalid PNG signature")),
    ("image/truncated.jpg", Error("end-of-image marker")),
    ("image/truncated.png", Error("truncated or corrupt")),
    ("image/zero-width.png", Error("Invalid image dimensions")),
    ("kitti-calib/eleven-numbers.txt", Error("12 numbers")),
    ("kitti-calib/empty.txt", Error("P2")),
    ("kitti-calib/missing-P2.txt", Error("P2")),
    ("kitti-calib/nan-focal.txt", Error("non-finite value")),
    ("kitti-calib/no-colon.txt", Error("KEY: numbers")),
    ("kitti-calib/non-numeric.txt", Error("abc")),
    ("kitti-calib/zero-focal.txt", Error("non-positive focal")),
    ("kitti-poses/eleven-numbers.txt", Error("12 numbers")),
    ("kitti-poses/fewer-lines-than-images.txt", Error("10 poses for 20 frames")),
    ("kitti-poses/nan.txt", Error("non-finite value")),
    ("kitti-poses/text.txt", Error("not a number")),
    ("kitti-times/decreasing.txt", Flagged(6, "does not increase")),
    ("kitti-times/fewer-lines-than-images.txt", Error("20 poses for 10 frames")),
    ("kitti-times/nan.txt", Error("non-finite value")),
    ("kitti-times/non-numeric.txt", Error("zero")),
    ("kitti-times/two-numbers-per-line.txt", Error("one timestamp")),
    ("matches/empty.matches", Error("no matches")),
    ("matches/nan.matches", Error("not finite")),
    ("matches/non-numeric.matches", Error("`x` is not a number")),
    ("matches/three-columns.matches", Error("4 numbers")),
    ("npy/data-shorter-than-shape.npy", Error("truncated?")),
    ("npy/float64.npy", Error("float32")),
    ("npy/fortran-order.npy", Error("C-order")),
    ("npy/not-npy.npy", Error("not a .npy")),
    ("npy/shape-overflows.npy", Error("shape")),
    ("npy/three-dimensions.npy", Error("2-D array")),
    ("npy/truncated-header.npy", Error("truncated")),
    ("points/empty.points", Error("no points")),
    ("points/four-columns.points", Error("5 numbers")),
    ("points/inf.points", Error("not finite")),
    ("sidecar/frames-out-of-order.frames.tsv", Error("was expected")),
    ("sidecar/missing-column-line.frames.tsv", Error("column line")),
    ("sidecar/missing-metadata-line.frames.tsv", Error("metadata line")),
    ("sidecar/nan-pose.frames.tsv", Error("not finite")),
    ("sidecar/no-keyframe-to-resume-from.frames.tsv", Error("no keyframe")),
    ("sidecar/truncated-last-line.frames.tsv", Error("incomplete")),
    ("sidecar/unknown-status.frames.tsv", Error("unknown status")),
    ("trajectory-kitti/eleven-numbers.txt", Error("expected 12 numbers")),
    ("trajectory-kitti/empty.txt", Error("no poses")),
    ("trajectory-kitti/nan.txt", Error("non-finite value")),
    ("trajectory-kitti/thirteen-numbers-with-frame-index.txt", Error("expected 12 numbers")),
    ("trajectory-tum/decreasing-timestamps.txt", Error("does not increase")),
    ("trajectory-tum/seven-numbers.txt", Error("expected 8 numbers")),
    ("trajectory-tum/zero-quaternion.txt", Error("zero quaternion")),
    ("tum-groundtruth/nan-position.txt", Error("non-finite value")),
    ("tum-groundtruth/seven-numbers.txt", Error("expected 8 numbers")),
    ("tum-groundtruth/zero-quaternion.txt", Error("zero quaternion")),
    ("tum-intrinsics/nan.txt", Error("non-finite value")),
    ("tum-intrinsics/negative-focal.txt", Error("positive focal lengths")),
    ("tum-intrinsics/three-numbers.txt", Error("fx fy cx cy")),
    ("tum-rgb/empty.txt", Error("no frames")),
    ("tum-rgb/missing-filename.txt", Error("timestamp filename")),
    ("tum-rgb/missing-image-file.txt", Error("no-such-image.png")),
    ("tum-rgb/nan-timestamp.txt", Error("non-finite value")),
    ("tum-rgb/timestamps-decreasing.txt", Error("do not increase")),
    ("weights/empty.safetensors", Error("not a valid safetensors file")),
    ("weights/f16-dtype.safetensors", Error("expected F32")),
    ("weights/flownet-missing-tensors.safetensors", Error("expected [32, 3, 7, 7]")),
    ("weights/header-length-beyond-file.safetensors", Error("not a valid safetensors file")),
    ("weights/header-not-json.safetensors", Error("not a valid safetensors file")),
    ("weights/nan-in-tensor.safetensors", Error("non-finite")),
    ("weights/offsets-beyond-data.safetensors", Error("not a valid safetensors file")),
    ("weights/shape-disagrees-with-offsets.safetensors", Error("not a valid safetensors file")),
    ("weights/truncated-header.safetensors", Error("not a valid safetensors file")),
];

fn bad() -> PathBuf {
    ovo_tests::fixtures().join("bad")
}

/// A copy of a bundled sequence with one file replaced by `with`.
fn sequence_with(base: &str, replace: &str, with: &Path, tmp: &Path) -> PathBuf {
    let dir = tmp.join(base);
    copy_dir(&ovo_tests::fixtures().join("sequences").join(base), &dir);
    std::fs::copy(with, dir.join(replace)).unwrap();
    dir
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

/// A three-frame 7-Scenes folder (from the real data) with frame 1's pose replaced.
fn seven_scenes_with(with: &Path, tmp: &Path) -> PathBuf {
    let src = ovo_tests::shared_data().join("7scenes/redkitchen/seq-000-199");
    let dir = tmp.join("7scenes");
    std::fs::create_dir_all(&dir).unwrap();
    for i in 0..3 {
        for kind in ["color.jpg", "depth.png", "pose.txt"] {
            let name = format!("frame-{i:06}.{kind}");
            std::fs::copy(src.join(&name), dir.join(&name)).unwrap();
        }
    }
    std::fs::copy(with, dir.join("frame-000001.pose.txt")).unwrap();
    dir
}

fn oracle(seq: &dyn Sequence) -> anyhow::Result<ovo::cli::run::RunOutput> {
    let depth = DepthSource::GtNoisy { amplitude: 0.1, global_scale: 1.5, seed: 0 };
    run_oracle(seq, &RunOptions { frames: None, depth, range: None, seed: 0, force_pnp: false, fb_threshold: 0.1, strict: false, front_end: ovo::cli::run::FrontEnd::Oracle, filter_patch_radius: 1 })
}

/// What happens to `file`: `Err(message)` if its reader (or the run that
/// reads it) fails, `Ok(run)` if `ovo run` goes on.
fn outcome(rel: &str, file: &Path, tmp: &Path) -> Result<Option<ovo::cli::run::RunOutput>, String> {
    let folder = rel.split('/').next().unwrap();
    let err = |e: anyhow::Error| format!("{e:#}");
    let open_and_run = |dir: PathBuf| -> Result<Option<ovo::cli::run::RunOutput>, String> {
        let seq = datasets::open(&dir).map_err(err)?;
        oracle(seq.as_ref()).map(Some).map_err(err)
    };
    match folder {
        "image" => ovo::imageio::read_rgb8(file).map(|_| None).map_err(err),
        "depth" => open_and_run(sequence_with("street-kitti", "depth_2/000005.png", file, tmp)),
        "flow" => ovo::imageio::read_flow_png(file).map(|_| None).map_err(err),
        "npy" => ovo::imageio::read_npy_f32(file).map(|_| None).map_err(err),
        "kitti-calib" => open_and_run(sequence_with("street-kitti", "calib.txt", file, tmp)),
        "kitti-times" => open_and_run(sequence_with("street-kitti", "times.txt", file, tmp)),
        "kitti-poses" => open_and_run(sequence_with("street-kitti", "poses.txt", file, tmp)),
        "tum-rgb" => open_and_run(sequence_with("indoor-tum", "rgb.txt", file, tmp)),
        "tum-groundtruth" => open_and_run(sequence_with("indoor-tum", "groundtruth.txt", file, tmp)),
        "tum-intrinsics" => open_and_run(sequence_with("indoor-tum", "intrinsics.txt", file, tmp)),
        "7scenes-pose" => {
            let seq = datasets::open(&seven_scenes_with(file, tmp)).map_err(err)?;
            seq.frame(1, ColorMode::Rgb, None).map(|_| None).map_err(err)
        }
        "matches" => ovo::geometry_io::read_matches(file).map(|_| None).map_err(err),
        "points" => ovo::geometry_io::read_points(file).map(|_| None).map_err(err),
        "weights" if rel.contains("flownet") => {
            let mut o = ovo::cli::run::NetOptions::new((64, 224), 1);
            o.frames = Some(2);
            o.flow_weights = Some(file.to_path_buf());
            o.scene = ovo::cli::run::SceneArg::Outdoor;
            ovo::cli::run::run_net(&ovo_tests::fixtures().join("sequences/street-kitti"), &o).map(|_| None).map_err(err)
        }
        "weights" => ovo::weights::read_f32(file).map(|_| None).map_err(err),
        "trajectory-kitti" => ovo::eval::trajectory::read_kitti(file).map(|_| None).map_err(err),
        "trajectory-tum" => ovo::eval::trajectory::read_tum(file).map(|_| None).map_err(err),
        "sidecar" => {
            let (_, rows) = read_sidecar(file).map_err(err)?;
            ResumeFrom::from_rows(rows, file).map(|_| None).map_err(err)
        }
        other => panic!("{rel}: no reader for folder {other}"),
    }
}

fn files(dir: &Path, root: &Path, out: &mut Vec<String>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() && p.file_name().unwrap() == "fuzz" {
            // Minimised fuzzer crashes: tests/tests/regression_fuzz.rs.
            continue;
        } else if p.is_dir() {
            files(&p, root, out);
        } else if p.file_name().unwrap() != "README.md" {
            out.push(p.strip_prefix(root).unwrap().to_string_lossy().replace('\\', "/"));
        }
    }
}

#[test]
fn every_bad_input_gets_a_clear_error_or_the_documented_fallback() {
    let root = bad();
    let mut found = Vec::new();
    files(&root, &root, &mut found);
    found.sort();
    let listed: Vec<String> = CASES.iter().map(|(p, _)| p.to_string()).collect();
    assert_eq!(found, listed, "fixtures/bad and the table must list the same files (sorted)");
    let mut failures = Vec::new();
    for (i, (rel, expect)) in CASES.iter().enumerate() {
        let tmp = tempfile::tempdir().unwrap();
        let file = root.join(rel);
        let name = file.file_name().unwrap().to_string_lossy().into_owned();
        let got = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| outcome(rel, &file, tmp.path())));
        let line = match (got, expect) {
            (Err(_), _) => Err("PANICKED".to_string()),
            (Ok(Err(e)), Error(want)) if e.contains(want) && (e.contains(&name) || rel.starts_with("kitti-") || rel.starts_with("tum-") || rel.starts_with("7scenes")) => Ok(format!("error: {e}")),
            (Ok(Ok(Some(run))), Skipped(frame, want)) if run.statuses.get(*frame) == Some(&FrameStatus::Skipped) && run.notes[*frame].contains(want) && run.skipped() == 1 => {
                Ok(format!("frame {frame} skipped: {}", run.notes[*frame]))
            }
            (Ok(Ok(Some(run))), Flagged(frame, want)) if run.notes.get(*frame).is_some_and(|n| n.contains(want)) && run.skipped() == 0 => Ok(format!("frame {frame} flagged: {}", run.notes[*frame])),
            (Ok(Err(e)), _) => Err(format!("error {e:?}")),
            (Ok(Ok(Some(run))), _) => Err(format!("ran: notes {:?}", run.notes.iter().enumerate().filter(|(_, n)| !n.is_empty()).collect::<Vec<_>>())),
            (Ok(Ok(None)), _) => Err("read without error".to_string()),
        };
        match line {
            Ok(l) => println!("{:>2} {rel}: {l}", i + 1),
            Err(l) => failures.push(format!("{rel} (expected {expect:?}): {l}")),
        }
    }
    assert!(failures.is_empty(), "{} of {} cases:\n{}", failures.len(), CASES.len(), failures.join("\n"));
}

/// The reproduction: the bundled street sequence with frame 5's
/// image truncated, run with the networks. It used to abort with "cannot
/// decode image ... unexpected end of file" and write nothing.
#[test]
fn truncated_image_mid_sequence_is_skipped_by_a_network_run_and_nothing_is_lost() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = sequence_with("street-kitti", "image_2/000005.png", &bad().join("image/truncated.png"), tmp.path());
    let out = tmp.path().join("traj.txt");
    let args: Vec<String> = ["run", "--sequence", dir.to_str().unwrap(), "--flow", "net", "--depth", "net", "--untrained", "--size", "64x224", "--iters", "2", "--out", out.to_str().unwrap()]
        .iter()
        .map(|s| s.to_string())
        .collect();
    ovo::cli::run::run(&args).unwrap();
    assert_eq!(ovo::eval::trajectory::read_kitti(&out).unwrap().poses.len(), 20);
    let (_, rows) = read_sidecar(&ovo::cli::run_log::sidecar_path(&out)).unwrap();
    assert_eq!(rows.len(), 20);
    for r in &rows {
        assert_eq!(r.status == FrameStatus::Skipped, r.frame == 5, "frame {}: {:?} {}", r.frame, r.status, r.note);
    }
    assert!(rows[5].note.contains("000005.png") && rows[5].note.contains("truncated or corrupt"), "{}", rows[5].note);
    // --strict keeps the old behaviour.
    let mut strict = args.clone();
    strict.push("--strict".into());
    let e = format!("{:#}", ovo::cli::run::run(&strict).unwrap_err());
    assert!(e.contains("000005.png"), "{e}");
}
