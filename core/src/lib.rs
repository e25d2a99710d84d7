//! `ovo-core`: the part of ovo that runs on the robot.
//!
//! `#![no_std]` and no `alloc`: every byte is owned by the caller, handed over
//! once at setup (`Thing::memory_len(&config)` then `Thing::new(&config, &mut [f32])`).
//! Nothing in a per-frame path allocates, and capacity problems surface as
//! errors at setup rather than panics later.
//!
//! Numerics are written so the same input gives the same bits on x86_64,
//! aarch64 and thumbv7em: transcendentals through `libm`, every fused
//! multiply-add spelled out (`libm::fmaf`) and every reduction in a fixed
//! order. See `ARCHITECTURE.md` at the repository root for the code map.
//!
//! Only the crate's own unit tests (`cargo test --lib`) are built with std,
//! for `Vec` and `format!` in test helpers; every other build, including
//! the integration tests in `core/tests/` and every dependent, is `no_std`.
#![cfg_attr(not(test), no_std)]
#![deny(unsafe_code)]

pub mod audit;
pub mod exec;
pub mod geometry;
pub mod kernels;
pub mod learn;
pub mod nn;
pub mod refine;
pub mod rng;
pub mod sparse;
pub mod tape;
pub mod vo;
