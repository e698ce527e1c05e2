//! The web viewer in a headless Chromium: it loads from the server alone (no external resources),
//! fetches the API and draws the merged map, both trajectories, their ground truth and the loops, and
//! fills the tables. The counts it writes into `#viewer-status` are checked against the API's own
//! answers, and the screenshot must show the drawing (kept under the target dir as an artefact).
//!
//! Skips with a message when Chromium is not installed (`apt-get install chromium`).

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use af_server::api::{self, ApiState};
use common::*;

fn chromium() -> Option<PathBuf> {
    let candidates =
        [std::env::var("CHROMIUM").ok(), Some("/usr/bin/chromium".into()), Some("/usr/bin/chromium-browser".into())];
    candidates.into_iter().flatten().map(PathBuf::from).find(|p| p.is_file())
}

/// Runs Chromium headless with `args` and returns its stdout; killed after two minutes.
fn run(browser: &Path, profile: &Path, args: &[String]) -> String {
    let mut child = Command::new(browser)
        .args(["--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--no-first-run"])
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("start chromium");
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("chromium did not finish within two minutes");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let mut out = String::new();
    std::io::Read::read_to_string(child.stdout.as_mut().unwrap(), &mut out).unwrap();
    out
}

fn attribute(dom: &str, name: &str) -> String {
    let key = format!("{name}=\"");
    let start = dom.find(&key).unwrap_or_else(|| panic!("no {name} in the DOM:\n{dom}")) + key.len();
    dom[start..].split('"').next().unwrap().to_string()
}

#[test]
fn viewer_draws_the_map_trajectories_ground_truth_and_loops() {
    let Some(browser) = chromium() else {
        af_common::data::missing(
            "the viewer test needs Chromium at /usr/bin/chromium (apt-get install chromium, or set CHROMIUM)",
        );
        return;
    };
    let dir = temp_dir("viewer");
    let store = dir.join("store.sqlite");
    write_store(&store);
    let state = ApiState::new(&store, truth(), None);
    state.snapshots().publish(snapshot());
    let h = api::spawn(api::bind("127.0.0.1:0").unwrap(), state).unwrap();
    let addr = h.local_addr();
    let url = format!("http://{addr}/");
    let index = get(addr, "/").text();
    assert!(!index.contains("http://") && !index.contains("https://"), "the viewer must not load external resources");

    let dom = run(
        &browser,
        &dir.join("profile-dom"),
        &["--virtual-time-budget=5000".into(), "--dump-dom".into(), url.clone()],
    );
    let count = |name: &str| -> usize {
        attribute(&dom, name).parse().unwrap_or_else(|_| panic!("{name} = {:?}", attribute(&dom, name)))
    };
    assert_eq!(attribute(&dom, "data-error"), "", "the viewer reported an error");
    assert!(count("data-updates") >= 1);
    // The largest merged map is a:0 (a and b); everything in it is drawn.
    assert_eq!(attribute(&dom, "data-merged"), "a:0");
    let map = get(addr, "/api/v1/map?merged=a:0").json();
    assert_eq!(count("data-points"), map["count"].as_u64().unwrap() as usize);
    assert_eq!(count("data-trajectories"), 2);
    assert_eq!(count("data-trajectory-poses"), 2 * KEYFRAMES as usize);
    assert_eq!(count("data-ground-truth"), 2);
    let loops = get(addr, "/api/v1/loops").json();
    let in_a0 = loops["loops"].as_array().unwrap().iter().filter(|l| l["merged_map"] == "a:0").count();
    assert_eq!(count("data-loops"), in_a0);
    assert_eq!(count("data-robots"), 4);
    // a, b, d rows, one joint row, the fleet row.
    assert_eq!(count("data-ate-rows"), 5);
    let rmse = get(addr, "/api/v1/ate").json()["rows"][0]["stats"]["rmse"].as_f64().unwrap();
    assert!(dom.contains(&format!("{rmse:.4}")), "ATE table shows a's rmse {rmse:.4}");

    let shot_dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("viewer");
    std::fs::create_dir_all(&shot_dir).unwrap();
    let shot = shot_dir.join("viewer.png");
    let _ = std::fs::remove_file(&shot);
    run(
        &browser,
        &dir.join("profile-shot"),
        &[
            format!("--screenshot={}", shot.display()),
            "--window-size=1200,800".into(),
            "--virtual-time-budget=5000".into(),
            "--hide-scrollbars".into(),
            url,
        ],
    );
    let img = image::open(&shot).unwrap_or_else(|e| panic!("{}: {e}", shot.display())).to_rgb8();
    assert_eq!(img.dimensions(), (1200, 800));
    // The map canvas sits at the top left under the header; inside it, trajectory colours must show.
    let mut coloured = 0usize;
    let mut colours = std::collections::BTreeSet::new();
    for y in 60..600 {
        for x in 20..610 {
            let p = img.get_pixel(x, y).0;
            let (max, min) = (p.iter().max().unwrap(), p.iter().min().unwrap());
            if max - min > 60 {
                coloured += 1;
                colours.insert([p[0] / 32, p[1] / 32, p[2] / 32]);
            }
        }
    }
    println!("viewer screenshot: {} ({coloured} coloured pixels in the map area)", shot.display());
    assert!(coloured > 500, "the map area is almost blank ({coloured} coloured pixels)");
    assert!(colours.len() >= 3, "expected several drawing colours, found {colours:?}");
}
