//! What users of the command-line tools see at the edges: a reader that stops early (`| head -1`) ends the
//! tool quietly, and a bad input is reported on one line naming what is wrong, with a failure status.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

use af_tests::bins::bin;

#[test]
fn a_closed_pipe_ends_the_tool_quietly() {
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/scenarios/spark.toml");
    // A millisecond timeline of a 45 s scenario is megabytes: far more than a pipe buffers, so the tool is
    // still writing when the reader goes.
    let mut child = Command::new(bin("af-sim"))
        .args(["check", "--scenario", scenario, "--timeline", "0.001"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start af-sim");
    let mut first = String::new();
    BufReader::new(child.stdout.take().expect("piped stdout")).read_line(&mut first).expect("first line");
    assert!(first.contains("valid"), "{first:?}");
    let out = child.wait_with_output().expect("af-sim ends");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "status {:?}, stderr {stderr}", out.status);
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn bad_input_is_one_line_with_a_failure_status() {
    let missing = std::env::temp_dir().join("af-cli-edges-missing");
    let cases: [(&str, Vec<String>, &str); 3] = [
        ("af-sim", vec!["check".into(), "--scenario".into(), missing.join("s.toml").display().to_string()], "s.toml"),
        (
            "af-agent",
            vec![
                "vo".into(),
                "--dataset".into(),
                missing.display().to_string(),
                "--out".into(),
                missing.join("t.txt").display().to_string(),
            ],
            "not a directory",
        ),
        (
            "af-server",
            vec![
                "graph".into(),
                "optimize".into(),
                "--in".into(),
                missing.join("g.g2o").display().to_string(),
                "--out".into(),
                missing.join("o.g2o").display().to_string(),
            ],
            "g.g2o",
        ),
    ];
    for (tool, args, names) in cases {
        let out = Command::new(bin(tool)).args(&args).output().expect("run the tool");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{tool}: {stderr}");
        let lines: Vec<&str> = stderr.lines().collect();
        assert_eq!(lines.len(), 1, "{tool}: {stderr}");
        assert!(lines[0].starts_with(&format!("{tool}: error: ")) && lines[0].contains(names), "{tool}: {stderr}");
        // Each cause once: no part of the message repeats the one before it.
        let parts: Vec<&str> = lines[0].split(": ").collect();
        assert!(parts.windows(2).all(|w| w[0] != w[1]), "{tool}: {stderr}");
    }
}
