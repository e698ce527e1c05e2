//! Simulated datasets for the end-to-end tests, generated once per target directory with af-sim and
//! shared by the tests that need the same scenario (test binaries run one after another).

use std::path::PathBuf;
use std::process::Command;

use crate::bins::bin;
use crate::fleet_link::repo_root;

/// The dataset of `configs/scenarios/<name>.toml` (default seed), generated if absent or stale. A dataset is
/// reused only when it was made by the same af-sim binary from the same scenario file (a fingerprint of both
/// is stored beside it): a cache left by an older simulator would otherwise test today's code on yesterday's
/// data. A half-written dataset from an interrupted run is never used: generation goes to a temporary folder
/// that is renamed when complete.
pub fn generated(name: &str) -> PathBuf {
    // Beside the test binaries (target/<profile>/af-scenarios): each target directory has its own af-sim, and
    // two checkouts testing at once must not regenerate one shared cache under each other's readers.
    let exe = std::env::current_exe().expect("the test binary's path");
    let root = exe.ancestors().nth(2).map_or_else(|| PathBuf::from("/tmp"), PathBuf::from).join("af-scenarios");
    let dir = root.join(name);
    let scenario = format!("configs/scenarios/{name}.toml");
    // The device file and the shipped speech clips are read by the simulator too.
    let mut inputs = vec![bin("af-sim"), repo_root().join(&scenario), repo_root().join("configs/azure_kinect.toml")];
    let mut speech: Vec<PathBuf> = std::fs::read_dir(repo_root().join("configs/scenarios/speech"))
        .expect("the shipped speech clips")
        .map(|e| e.expect("list the speech clips").path())
        .collect();
    speech.sort();
    inputs.extend(speech);
    let stamp = fingerprint(&inputs);
    let stamp_file = root.join(format!("{name}.fingerprint"));
    if dir.join("fleet.toml").is_file() && std::fs::read_to_string(&stamp_file).is_ok_and(|s| s == stamp) {
        return dir;
    }
    let partial = root.join(format!("{name}.partial-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&partial);
    std::fs::create_dir_all(&root).expect("create the scenario cache");
    let status = Command::new(bin("af-sim"))
        .args(["generate", "--scenario", &scenario, "--out"])
        .arg(&partial)
        .current_dir(repo_root())
        .status()
        .expect("run af-sim");
    assert!(status.success(), "af-sim generate --scenario {scenario} failed");
    let _ = std::fs::remove_file(&stamp_file);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::rename(&partial, &dir).expect("move the generated scenario into place");
    std::fs::write(&stamp_file, &stamp).expect("write the scenario fingerprint");
    dir
}

/// FNV-1a over the files' bytes: stable across runs and toolchains (std's hasher promises neither).
fn fingerprint(files: &[PathBuf]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for f in files {
        let bytes = std::fs::read(f).unwrap_or_else(|e| panic!("cannot read {}: {e}", f.display()));
        for b in bytes.iter().chain(&[0xff]) {
            h = (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3);
        }
    }
    format!("{h:016x}")
}
