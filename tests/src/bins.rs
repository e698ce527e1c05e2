//! The workspace's binaries for tests that run them as separate processes, as users do.
//!
//! Cargo builds only the package's own binaries for its tests, so `make test` builds every binary first
//! (`cargo build --release --workspace --bins`); they sit beside this test's `deps/` folder.

use std::path::PathBuf;

/// Path of workspace binary `name` (e.g. `af-server`), built in the same target directory and profile
/// as the running test. Panics with what to run when it is missing: a test that cannot find the program
/// it tests must fail, not pass.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test's own path");
    let dir = exe.parent().and_then(|d| d.parent()).expect("target/<profile>/deps/<test>");
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} is missing: build the binaries first with `cargo build --release --workspace --bins` (`make test` does)",
        path.display()
    );
    path
}
