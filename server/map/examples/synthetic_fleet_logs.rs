//! Writes the synthetic three-robot fleet of the mapping tests as keyframe logs, for trying the offline
//! tools without recorded data:
//!
//! ```text
//! cargo run --release -p af-map --example synthetic_fleet_logs -- OUT_DIR
//! af-server vocab train --keyframes OUT_DIR/a.afkl OUT_DIR/b.afkl OUT_DIR/c.afkl --out OUT_DIR/vocab.afbw
//! af-server map --keyframes OUT_DIR/*.afkl --vocab OUT_DIR/vocab.afbw --out OUT_DIR/map
//! ```
//!
//! Also writes each robot's ground truth (`<robot>_gt.txt`, TUM, world frame) and a `fleet.toml` holding
//! their start poses with `known_starts = true` (pass it with `--fleet` to place the robots in the world).

use af_map::synthetic as common;

use std::path::PathBuf;

use af_common::config::PoseConfig;
use af_common::protocol::Limits;
use af_common::protocol::log::LogWriter;
use af_common::tum::{Trajectory, write_tum};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = PathBuf::from(std::env::args().nth(1).ok_or("usage: synthetic_fleet_logs OUT_DIR")?);
    std::fs::create_dir_all(&out)?;
    let runs = common::aliasing_fleet(0);
    let mut fleet = String::from("name = \"synthetic\"\nknown_starts = true\n");
    for run in &runs {
        let robot = &run.robot;
        let mut log = LogWriter::create(&out.join(format!("{robot}.afkl")), robot, &run.hello, &Limits::default())?;
        for (id, kf) in &run.keyframes {
            log.append(*id, kf)?;
        }
        log.finish()?;
        let stamps: Vec<f64> = run.keyframes.iter().map(|(_, kf)| kf.stamp).collect();
        write_tum(out.join(format!("{robot}_gt.txt")), &Trajectory::from_parts(stamps, run.gt.clone())?)?;
        let start = PoseConfig::from_isometry(&run.gt[0]);
        let list = |v: &[f64]| v.iter().map(|x| format!("{x:.12}")).collect::<Vec<_>>().join(", ");
        fleet.push_str(&format!(
            "\n[[robot]]\nid = \"{robot}\"\ntype = \"spark\"\nfootprint = {{ size = [0.5, 0.4, 0.8] }}\nstart = {{ translation = [{}], rotation = [{}] }}\n",
            list(&start.translation),
            list(&start.rotation)
        ));
        println!("{robot}: {} keyframes", run.keyframes.len());
    }
    std::fs::write(out.join("fleet.toml"), fleet)?;
    Ok(())
}
