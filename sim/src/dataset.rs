//! Writes the AcousticFusion dataset format (see the design document), one folder per robot:
//! `rgb/` and `depth/` PNGs with `rgb.txt` and `depth.txt` (TUM: `timestamp path`), `groundtruth.txt`
//! (TUM, T_world_cam), `audio.wav` (M-channel 16-bit PCM, channel c = microphone `channels[c]`) with
//! `audio.txt` (its start time on the image clock), `calibration.toml`, `masks/` with `masks.txt` (255 = moving
//! body), and `sources.csv` (`time_s,source,azimuth_deg,distance_m,in_view`). The root holds `fleet.toml`.

use std::fmt::Write as _;
use std::fs;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use af_common::config::{Calibration, FleetConfig};
use image::ImageEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use nalgebra::Isometry3;

use crate::SimError;

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SimError + '_ {
    move |source| SimError::Io { path: path.to_path_buf(), source }
}

/// Writes `bytes` to `path`, naming the file on error.
pub fn write_file(path: &Path, bytes: impl AsRef<[u8]>) -> Result<(), SimError> {
    fs::write(path, bytes).map_err(io_err(path))
}

/// Encodes an 8-bit RGB, 8-bit grey or 16-bit grey PNG.
pub fn write_png(path: &Path, width: usize, height: usize, data: PngData) -> Result<(), SimError> {
    let file = fs::File::create(path).map_err(io_err(path))?;
    let enc = PngEncoder::new_with_quality(BufWriter::new(file), CompressionType::Fast, FilterType::Sub);
    let (w, h) = (width as u32, height as u32);
    let res = match data {
        PngData::Rgb8(d) => enc.write_image(d, w, h, image::ExtendedColorType::Rgb8),
        PngData::Grey8(d) => enc.write_image(d, w, h, image::ExtendedColorType::L8),
        PngData::Grey16(d) => {
            let bytes: Vec<u8> = d.iter().flat_map(|v| v.to_ne_bytes()).collect();
            enc.write_image(&bytes, w, h, image::ExtendedColorType::L16)
        }
    };
    res.map_err(|e| SimError::Image { path: path.to_path_buf(), message: e.to_string() })
}

/// Pixel data of a PNG.
pub enum PngData<'a> {
    Rgb8(&'a [u8]),
    Grey8(&'a [u8]),
    Grey16(&'a [u16]),
}

/// A TUM trajectory line: `timestamp tx ty tz qx qy qz qw`.
pub fn tum_line(t: f64, pose: &Isometry3<f64>) -> String {
    let p = pose.translation.vector;
    let q = pose.rotation.quaternion();
    // One sign convention (qw >= 0) so identical poses print identically.
    let s = if q.w < 0.0 { -1.0 } else { 1.0 };
    format!("{t:.6} {:.6} {:.6} {:.6} {:.7} {:.7} {:.7} {:.7}\n", p.x, p.y, p.z, s * q.i, s * q.j, s * q.k, s * q.w)
}

/// One row of sources.csv.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceRow {
    pub time: f64,
    pub source: String,
    pub azimuth_deg: f64,
    pub distance_m: f64,
    pub in_view: bool,
}

/// Text files of one robot folder, accumulated frame by frame.
pub struct RobotFolder {
    pub dir: PathBuf,
    rgb: String,
    depth: String,
    masks: String,
    groundtruth: String,
    sources: String,
}

impl RobotFolder {
    /// Creates `root/id` with its image folders. `origin` describes the data in the list headers.
    pub fn create(root: &Path, id: &str, origin: &str) -> Result<Self, SimError> {
        let dir = root.join(id);
        for sub in ["rgb", "depth", "masks"] {
            let p = dir.join(sub);
            fs::create_dir_all(&p).map_err(io_err(&p))?;
        }
        let header = |what: &str| format!("# {what}\n# {origin}\n# timestamp filename\n");
        Ok(Self {
            dir,
            rgb: header("color images"),
            depth: header("depth maps (16-bit, raw = metres * depth.scale of calibration.toml, 0 = no measurement)"),
            masks: header("dynamic-object masks (255 = pixel of a moving robot or person)"),
            groundtruth: format!("# ground truth trajectory T_world_cam\n# {origin}\n# timestamp tx ty tz qx qy qz qw\n"),
            sources: "time_s,source,azimuth_deg,distance_m,in_view\n".to_string(),
        })
    }

    /// Relative paths of frame `index`'s images.
    pub fn frame_paths(index: usize) -> [String; 3] {
        [format!("rgb/{index:06}.png"), format!("depth/{index:06}.png"), format!("masks/{index:06}.png")]
    }

    /// Records the list lines, pose and sources of a frame (the images are written separately).
    pub fn add_frame(&mut self, index: usize, t: f64, t_world_cam: &Isometry3<f64>, rows: &[SourceRow]) {
        let [rgb, depth, mask] = Self::frame_paths(index);
        let _ = writeln!(self.rgb, "{t:.6} {rgb}");
        let _ = writeln!(self.depth, "{t:.6} {depth}");
        let _ = writeln!(self.masks, "{t:.6} {mask}");
        self.groundtruth.push_str(&tum_line(t, t_world_cam));
        for r in rows {
            let _ = writeln!(
                self.sources,
                "{:.6},{},{:.3},{:.4},{}",
                r.time,
                r.source,
                r.azimuth_deg,
                r.distance_m,
                u8::from(r.in_view)
            );
        }
    }

    /// Writes the lists, the calibration and the audio.
    pub fn finish(self, calibration: &Calibration, audio: &[i16], channels: u16, sample_rate: u32, audio_start: f64) -> Result<(), SimError> {
        let d = &self.dir;
        write_file(&d.join("rgb.txt"), &self.rgb)?;
        write_file(&d.join("depth.txt"), &self.depth)?;
        write_file(&d.join("masks.txt"), &self.masks)?;
        write_file(&d.join("groundtruth.txt"), &self.groundtruth)?;
        write_file(&d.join("sources.csv"), &self.sources)?;
        let cal = toml::to_string(calibration).map_err(|e| SimError::Write { path: d.join("calibration.toml"), message: e.to_string() })?;
        write_file(
            &d.join("calibration.toml"),
            format!("# Calibration of robot {} (af_common::config::Calibration), written by af-sim.\n{cal}", calibration.robot.id),
        )?;
        write_file(&d.join("audio.txt"), format!("# start time of audio.wav in seconds on the image clock\n{audio_start:.6}\n"))?;
        write_wav(&d.join("audio.wav"), audio, channels, sample_rate)
    }
}

/// Writes interleaved 16-bit PCM.
pub fn write_wav(path: &Path, interleaved: &[i16], channels: u16, sample_rate: u32) -> Result<(), SimError> {
    let spec = hound::WavSpec { channels, sample_rate, bits_per_sample: 16, sample_format: hound::SampleFormat::Int };
    let err = |e: hound::Error| SimError::Audio { path: path.to_path_buf(), message: e.to_string() };
    let mut w = hound::WavWriter::create(path, spec).map_err(err)?;
    {
        let mut w16 = w.get_i16_writer(interleaved.len() as u32);
        for &s in interleaved {
            w16.write_sample(s);
        }
        w16.flush().map_err(err)?;
    }
    w.finalize().map_err(err)
}

/// Writes `fleet.toml` at the output root.
pub fn write_fleet(root: &Path, fleet: &FleetConfig) -> Result<(), SimError> {
    let path = root.join("fleet.toml");
    let text = toml::to_string(fleet).map_err(|e| SimError::Write { path: path.clone(), message: e.to_string() })?;
    write_file(
        &path,
        format!(
            "# Fleet of a generated dataset (af_common::config::FleetConfig), written by af-sim.\n\
             # start = T_world_cam of each robot's first frame; known_starts = false keeps them for evaluation only.\n{text}"
        ),
    )
}
