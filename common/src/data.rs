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

/// Path of `rel` under the data root, if it exists. Tests call this and skip, with a message naming
/// `AF_DATA`, when it returns `None`.
pub fn data_path(rel: impl AsRef<Path>) -> Option<PathBuf> {
    let rel = rel.as_ref();
    match data_root() {
        Some(root) if root.join(rel).exists() => Some(root.join(rel)),
        _ => {
            eprintln!(
                "skipping: real data {} not found; set {DATA_ENV} to the shared data folder (default ../shared/data)",
                rel.display()
            );
            None
        }
    }
}
