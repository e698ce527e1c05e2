//! Issue 9's end-to-end check: the default scenario (configs/scenarios/demo.toml) generated with af-sim,
//! replayed through separate processes on loopback (af-server with mapping and API, one af-agent per
//! robot), then the API's ATE table is checked against af-eval run on the very trajectories and ground
//! truth the API serves, the robots must end in one merged map, and the viewer must load and draw in
//! headless Chromium (its screenshot is kept under the target directory).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use af_server::api::client::get;
use af_tests::bins::bin;
use af_tests::fleet_link::{Proc, TempDir, endpoint, free_port, repo_root};
use af_tests::scenarios::generated;
use serde_json::Value;

fn s(p: &Path) -> String {
    p.to_string_lossy().to_string()
}

fn chromium() -> Option<PathBuf> {
    [std::env::var("CHROMIUM").ok(), Some("/usr/bin/chromium".into())]
        .into_iter()
        .flatten()
        .map(PathBuf::from)
        .find(|p| p.is_file())
}

#[test]
fn default_scenario_replays_through_separate_processes() {
    let dir = TempDir::new("fleet-replay");
    let data = generated("demo");

    let (zport, aport) = (free_port(), free_port());
    let api = format!("127.0.0.1:{aport}");
    let zenoh = endpoint(zport);
    // The link runs as shipped, over mutual TLS: the certificates made by the command a user runs.
    let certs = dir.join("certs");
    let made = Command::new(bin("af-server"))
        .args(["fleet", "certs", "--fleet-file", &s(&data.join("fleet.toml")), "--out", &s(&certs)])
        .output()
        .expect("af-server fleet certs");
    assert!(made.status.success(), "af-server fleet certs failed: {}", String::from_utf8_lossy(&made.stderr));
    let server_args: Vec<String> = [
        "serve",
        "--config",
        "configs/server.toml",
        "--listen",
        &zenoh,
        "--store",
        &s(&dir.join("server.sqlite")),
        "--fleet",
        "demo",
        "--api",
        &api,
        "--fleet-file",
        &s(&data.join("fleet.toml")),
        "--tls-dir",
        &s(&certs),
    ]
    .iter()
    .map(|a| a.to_string())
    .collect();
    let mut server = Proc::spawn_in("server", &bin("af-server"), &server_args, &repo_root());
    server.wait_line("af-server ready", Duration::from_secs(60));

    let robots = ["spark1", "spark2"];
    let mut agents: Vec<Proc> = robots
        .iter()
        .map(|r| {
            let args: Vec<String> = [
                "run",
                "--dataset",
                &s(&data.join(r)),
                "--config",
                "configs/agent.toml",
                "--robot",
                r,
                "--fleet",
                "demo",
                "--connect",
                &zenoh,
                "--tls-dir",
                &s(&certs),
                "--outbox",
                &s(&dir.join(&format!("outbox-{r}.sqlite"))),
                "--speed",
                "2",
            ]
            .iter()
            .map(|a| a.to_string())
            .collect();
            Proc::spawn_in(r, &bin("af-agent"), &args, &repo_root())
        })
        .collect();
    for a in &mut agents {
        let status = a.wait(Duration::from_secs(600));
        assert!(status.success(), "{} failed", a.name);
    }

    // The report waits for the map to settle: the table the demo ends with.
    let report =
        Command::new(bin("af-server")).args(["report", "--api", &api, "--settle", "3"]).output().expect("report");
    let text = String::from_utf8_lossy(&report.stdout);
    println!("{text}");
    assert!(report.status.success(), "af-server report failed: {}", String::from_utf8_lossy(&report.stderr));

    let graph: Value = serde_json::from_str(&get(&api, "/api/v1/graph").unwrap()).unwrap();
    assert_eq!(graph["merged_maps"].as_array().unwrap().len(), 1, "both robots must be in one merged map: {graph}");
    let table: Value = serde_json::from_str(&get(&api, "/api/v1/ate").unwrap()).unwrap();
    for r in robots {
        // What the API serves, scored by af-eval, must be what the API's table says.
        let est = dir.join(&format!("{r}-world.txt"));
        let gt = dir.join(&format!("{r}-gt.txt"));
        std::fs::write(&est, get(&api, &format!("/api/v1/robots/{r}/trajectory?format=tum")).unwrap()).unwrap();
        std::fs::write(&gt, get(&api, &format!("/api/v1/robots/{r}/groundtruth?format=tum")).unwrap()).unwrap();
        let out = Command::new(bin("af-eval")).args(["ate", "--gt", &s(&gt), "--est", &s(&est)]).output().unwrap();
        assert!(out.status.success(), "af-eval failed: {}", String::from_utf8_lossy(&out.stderr));
        let line = String::from_utf8_lossy(&out.stdout).to_string();
        let rmse: f64 = line.split("rmse=").nth(1).and_then(|v| v.split_whitespace().next()).unwrap().parse().unwrap();
        let row = table["rows"].as_array().unwrap().iter().find(|x| x["robot"] == r).unwrap();
        let api_rmse = row["stats"]["rmse"].as_f64().unwrap();
        println!("{r}: API rmse {api_rmse:.6} m, af-eval {rmse:.6} m ({})", line.trim());
        assert!((api_rmse - rmse).abs() <= 1e-6 * rmse.max(1e-3), "{r}: API {api_rmse} vs af-eval {rmse}");
        assert!(api_rmse < 0.10, "{r}: ATE {api_rmse} m");
    }
    let fleet = table["fleet"]["stats"]["rmse"].as_f64().expect("a fleet-wide joint ATE");
    assert!(fleet < 0.10, "joint ATE {fleet} m");

    match chromium() {
        None => panic!("headless Chromium is needed for the viewer check (apt-get install chromium; `make test` does)"),
        Some(browser) => {
            let shot = PathBuf::from(option_env!("CARGO_TARGET_TMPDIR").map_or_else(|| s(dir.path()), str::to_string))
                .join("fleet-replay-viewer.png");
            let base = [
                "--headless".to_string(),
                "--no-sandbox".into(),
                "--disable-gpu".into(),
                format!("--user-data-dir={}", s(&dir.join("chromium"))),
                "--window-size=1200,800".into(),
                "--virtual-time-budget=8000".into(),
            ];
            let dom =
                Command::new(&browser).args(&base).arg("--dump-dom").arg(format!("http://{api}/")).output().unwrap();
            let dom = String::from_utf8_lossy(&dom.stdout).to_string();
            let attr = |name: &str| -> String {
                let key = format!("{name}=\"");
                dom.find(&key)
                    .map(|i| dom[i + key.len()..].split('"').next().unwrap_or("").to_string())
                    .unwrap_or_default()
            };
            assert_eq!(attr("data-error"), "", "the viewer reported an error");
            let points: usize = attr("data-points").parse().unwrap_or(0);
            let trajectories: usize = attr("data-trajectories").parse().unwrap_or(0);
            println!("viewer: {points} points, {trajectories} trajectories");
            assert!(points > 100, "the viewer drew {points} map points");
            assert_eq!(trajectories, robots.len());
            let st = Command::new(&browser)
                .args(&base)
                .arg(format!("--screenshot={}", s(&shot)))
                .arg(format!("http://{api}/"))
                .output()
                .unwrap();
            assert!(st.status.success() && shot.is_file(), "no screenshot: {}", String::from_utf8_lossy(&st.stderr));
            println!("viewer screenshot: {}", shot.display());
        }
    }
    let status = server.terminate(Duration::from_secs(30));
    assert!(status.success(), "af-server did not shut down cleanly: {status}");
}
