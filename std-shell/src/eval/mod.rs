//! Evaluation: trajectory files, alignment, ATE, RPE, the KITTI devkit
//! metric and depth metrics, each matching its reference tool (evo, TUM's
//! scripts, DF-VO's devkit port, Monodepth2); see tools/reference/evo_check.py
//! and fixtures/golden/eval/ for the agreement tests.

pub mod ate;
pub mod depth;
pub mod depth_dir;
pub mod kitti_metric;
pub mod report;
pub mod rpe;
pub mod se3;
pub mod stats;
pub mod trajectory;
pub mod umeyama;
