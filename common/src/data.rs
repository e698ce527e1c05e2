//! Where the real data sets live.
//!
//! Real data (7-Scenes frames, TUM trajectories, pose-graph benchmarks, audio) is never committed; it is read
//! from the folder named by `AF_DATA`, which defaults to `shared/data` beside the repository (`../shared/data`
//! seen from the repository root).

use std::path::{Path, PathBuf};

/// Name of the environment variable that points at the real data folder.
pub const DATA_ENV: &str = "AF_DATA";

/// The data root: `$AF_DATA` when set, else the first `shared/data` found beside the current directory or
/// one of its ancestors (so `../shared/data` from the repository root, also when tests run inside a crate).
pub fn data_root() -> Option<PathBuf> {
    if let Some(v) = std::env::var_os(DATA_ENV) {
        let p = PathBuf::from(v);
        return p.is_dir().then_some(p);
    }
    let cwd = std::env::current_dir().ok()?;
    cwd.ancestors().map(|a| a.join("shared").join("data")).find(|p| p.is_dir())
}

/// Name of the environment variable that turns missing real data from a skip into a failure (`1`), for CI
/// machines that are meant to have the data.
pub const REQUIRE_ENV: &str = "AF_REQUIRE_DATA";

/// Whether [`REQUIRE_ENV`] is set to `1`.
pub fn data_required() -> bool {
    std::env::var_os(REQUIRE_ENV).is_some_and(|v| v == "1")
}

/// Path of `rel` under the data root, if it exists. Tests call this and skip, with a message naming
/// `AF_DATA`, when it returns `None`; with `AF_REQUIRE_DATA=1` a missing file panics instead, so that the
/// test fails rather than passes without having run.
pub fn data_path(rel: impl AsRef<Path>) -> Option<PathBuf> {
    let rel = rel.as_ref();
    match data_root() {
        Some(root) if root.join(rel).exists() => Some(root.join(rel)),
        _ => {
            assert!(
                !data_required(),
                "real data {} not found and {REQUIRE_ENV}=1; set {DATA_ENV} to the shared data folder \
                 (default ../shared/data)",
                rel.display()
            );
            eprintln!(
                "SKIPPING (test not run): real data {} not found; set {DATA_ENV} to the shared data folder (default \
                 ../shared/data), and {REQUIRE_ENV}=1 to make this a failure",
                rel.display()
            );
            None
        }
    }
}
