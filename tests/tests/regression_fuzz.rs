//! Regression tests for the crashes `ovo-fuzz` found, one per crash, named
//! after what broke. Each input is the minimised one the fuzzer saved,
//! committed under `fixtures/bad/fuzz/`; each test checks the parser now
//! returns an error naming the file and line, and that the fuzz target
//! that found it replays it without a crash.

use std::path::{Path, PathBuf};

use ovo_tests::fuzz;

fn bad(name: &str) -> PathBuf {
    ovo_tests::fixtures().join("bad/fuzz").join(name)
}

fn replays_clean(target: &str, input: &Path) {
    let t = fuzz::find_target(target).unwrap();
    let data = std::fs::read(input).unwrap();
    match fuzz::replay(&t, &data).unwrap() {
        Ok(_) => {}
        Err(crash) => panic!("{target} still crashes on {}: {crash}", input.display()),
    }
}

/// `rgb.txt` line `, r`: the timestamp field `,` parsed as zero numbers
/// and `read_file_list` indexed the first one (index out of bounds).
#[test]
fn tum_file_list_timestamp_that_is_only_a_separator() {
    let input = bad("tum-rgb-comma-timestamp.txt");
    let dir = tempfile_dir("tum-comma");
    let list = dir.join("rgb.txt");
    std::fs::copy(&input, &list).unwrap();
    let e = format!("{:#}", ovo::datasets::tum::read_file_list(&list).unwrap_err());
    assert!(e.contains("rgb.txt:1") && e.contains("is not one timestamp"), "{e}");
    // `1,2 file` is two numbers, not one timestamp, either.
    std::fs::write(&list, "1,2 a.png\n").unwrap();
    let e = format!("{:#}", ovo::datasets::tum::read_file_list(&list).unwrap_err());
    assert!(e.contains("rgb.txt:1") && e.contains("`1,2` is not one timestamp"), "{e}");
    replays_clean("tum-rgb", &input);
    replays_clean("tum-depth", &input);
    std::fs::remove_dir_all(&dir).ok();
}

fn tempfile_dir(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("regression-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// KITTI estimates whose 3x3 parts were not rotations (entries such as
/// -1e308 or 94359, all finite): `read_kitti` accepted them and
/// `report::evaluate` returned a per-frame RPE of NaN (one file) and inf
/// (the other) instead of an error.
#[test]
fn kitti_trajectory_whose_matrix_is_not_a_rotation() {
    use ovo::eval::trajectory::read_kitti;
    for name in ["eval-kitti-not-a-rotation-nan-rpe.txt", "eval-kitti-not-a-rotation-inf-rpe.txt"] {
        let input = bad(name);
        let e = format!("{:#}", read_kitti(&input).unwrap_err());
        assert!(e.contains(name) && e.contains("is not a rotation"), "{e}");
        replays_clean("eval-kitti", &input);
    }
    // The same refusal, built by hand: one line of the golden estimate with
    // one rotation entry replaced, names its line.
    let dir = tempfile_dir("kitti-rotation");
    let gt = std::fs::read_to_string(ovo_tests::fixtures().join("golden/eval/kitti06_gt.txt")).unwrap();
    let mut lines: Vec<String> = gt.lines().map(String::from).collect();
    let mut f: Vec<&str> = lines[3].split_whitespace().collect();
    f[1] = "-1e308";
    lines[3] = f.join(" ");
    let p = dir.join("est.txt");
    std::fs::write(&p, lines.join("\n")).unwrap();
    let e = format!("{:#}", read_kitti(&p).unwrap_err());
    assert!(e.contains("est.txt:4: the 3x3 part is not a rotation"), "{e}");
    // Rotations as precise as the devkit's ground truth still read.
    assert_eq!(read_kitti(&ovo_tests::fixtures().join("golden/eval/kitti06_gt.txt")).unwrap().len(), 51);
    std::fs::remove_dir_all(&dir).ok();
}

/// A `.npy` header with shape `(3, 9223372036854775808, 1)`: `h * w * 4`
/// overflowed (a panic with overflow checks; without them the product
/// wrapped, and a shape whose wrapped size matched the data, such as
/// `(4611686018427387904, 16)` with no data, was accepted with no values).
/// Found by `ovo-fuzz npy` built with overflow checks.
#[test]
fn npy_shape_whose_byte_size_overflows() {
    let input = bad("npy-shape-product-overflows.npy");
    let e = format!("{:#}", ovo::imageio::read_npy_f32(&input).unwrap_err());
    assert!(e.contains("npy-shape-product-overflows.npy") && e.contains("is too large"), "{e}");
    replays_clean("npy", &input);
    // The wrapped case: 2^62 x 16 x 4 bytes is 0 modulo 2^64.
    let dir = tempfile_dir("npy-overflow");
    let p = dir.join("wrap.npy");
    std::fs::write(&p, fuzz::targets::npy_bytes("4611686018427387904, 16", &[], 1)).unwrap();
    let e = format!("{:#}", ovo::imageio::read_npy_f32(&p).unwrap_err());
    assert!(e.contains("wrap.npy: shape 4611686018427387904x16 is too large"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}
