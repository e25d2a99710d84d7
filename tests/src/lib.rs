//! Helpers shared by ovo's integration tests: where fixtures and data live.

use std::path::PathBuf;

/// The repository's `fixtures/` folder.
pub fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join("fixtures")
}

/// The real datasets (`../shared/data` in CI), named by `OVO_DATA`.
///
/// Tests that need real data call this and fail with a message that says
/// what to set, rather than silently skipping: `.ci/run` sets `OVO_DATA`.
pub fn shared_data() -> PathBuf {
    let dir = std::env::var_os("OVO_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data"));
    assert!(
        dir.join("README.md").is_file(),
        "real data not found at {}: set OVO_DATA to the shared data folder (../shared/data)",
        dir.display()
    );
    dir
}

pub mod counting_alloc;
pub mod faults;
pub mod forward_kinds;
pub mod front_end;
pub mod fuzz;
