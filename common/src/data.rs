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

/// Name of the switch (set by CI) under which a test whose real data is missing fails instead of skipping.
pub const REQUIRE_ENV: &str = "AF_REQUIRE_DATA";

/// Whether [`REQUIRE_ENV`] is set to anything but empty or `0`.
pub fn data_required() -> bool {
    std::env::var(REQUIRE_ENV).is_ok_and(|v| !v.is_empty() && v != "0")
}

/// Path of `rel` under the data root, if it exists; quiet, for programs that can do without it.
pub fn locate(rel: impl AsRef<Path>) -> Option<PathBuf> {
    let rel = rel.as_ref();
    data_root().map(|root| root.join(rel)).filter(|p| p.exists())
}

/// Path of `rel` under the data root, for tests. When it is missing, the test skips with a message naming
/// `AF_DATA`, or, with `AF_REQUIRE_DATA=1` (as CI runs), panics: a test that cannot run its checks must not
/// pass where the data is supposed to be.
pub fn data_path(rel: impl AsRef<Path>) -> Option<PathBuf> {
    let rel = rel.as_ref();
    if let Some(p) = locate(rel) {
        return Some(p);
    }
    let msg = format!(
        "real data {} not found; set {DATA_ENV} to the shared data folder (default ../shared/data)",
        rel.display()
    );
    missing(&msg);
    None
}

/// Reports a missing test prerequisite (data, a browser): panics under [`REQUIRE_ENV`], else prints loudly.
pub fn missing(what: &str) {
    if data_required() {
        panic!("{what} ({REQUIRE_ENV} is set, so this fails instead of skipping)");
    }
    eprintln!("SKIPPING: {what}");
}
