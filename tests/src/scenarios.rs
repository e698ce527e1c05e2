//! Simulated datasets for the end-to-end tests, generated once per target directory with af-sim and
//! shared by the tests that need the same scenario (test binaries run one after another).

use std::path::PathBuf;
use std::process::Command;

use crate::bins::bin;
use crate::fleet_link::repo_root;

/// The dataset of `configs/scenarios/<name>.toml` (default seed), generated if absent. A half-written
/// dataset from an interrupted run is never used: generation goes to a temporary folder that is renamed
/// when complete.
pub fn generated(name: &str) -> PathBuf {
    let root = PathBuf::from(option_env!("CARGO_TARGET_TMPDIR").unwrap_or("/tmp")).join("af-scenarios");
    let dir = root.join(name);
    if dir.join("fleet.toml").is_file() {
        return dir;
    }
    let partial = root.join(format!("{name}.partial-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&partial);
    std::fs::create_dir_all(&root).expect("create the scenario cache");
    let scenario = format!("configs/scenarios/{name}.toml");
    let status = Command::new(bin("af-sim"))
        .args(["generate", "--scenario", &scenario, "--out"])
        .arg(&partial)
        .current_dir(repo_root())
        .status()
        .expect("run af-sim");
    assert!(status.success(), "af-sim generate --scenario {scenario} failed");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::rename(&partial, &dir).expect("move the generated scenario into place");
    dir
}
