//! Writing the AcousticFusion dataset layout (af-sim, converters and tests).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use image::{GrayImage, RgbImage};
use nalgebra::Isometry3;

use super::text::{SOURCES_HEADER, format_stamp};
use super::{
    AUDIO_FILE, AUDIO_START_FILE, CALIBRATION_FILE, DEPTH_LIST, DatasetError, DepthImage, FLEET_FILE,
    GROUND_TRUTH_FILE, MASK_LIST, RGB_LIST, SOURCES_FILE, SourceRow, image_io,
};
use crate::config::{Calibration, ConfigError, FleetConfig, Validate};
use crate::tum::{self, Trajectory};

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io { path: path.to_path_buf(), source }
}

fn invalid(path: &Path, reason: impl Into<String>) -> DatasetError {
    DatasetError::Invalid { path: path.to_path_buf(), reason: reason.into() }
}

/// An open text file being appended to, remembering its path for error messages.
struct TextOut {
    path: PathBuf,
    w: BufWriter<File>,
}

impl TextOut {
    fn create(path: PathBuf, header: &str) -> Result<Self, DatasetError> {
        let f = File::create(&path).map_err(io_err(&path))?;
        let mut out = Self { path, w: BufWriter::new(f) };
        out.line(header)?;
        Ok(out)
    }

    fn line(&mut self, text: &str) -> Result<(), DatasetError> {
        writeln!(self.w, "{text}").map_err(io_err(&self.path))
    }

    fn finish(mut self) -> Result<(), DatasetError> {
        self.w.flush().map_err(io_err(&self.path))
    }
}

/// Serialises a validated config with a comment header.
fn write_toml<T: serde::Serialize + Validate>(path: &Path, value: &T, header: &str) -> Result<(), DatasetError> {
    value.validate().map_err(|(key, reason)| ConfigError::Invalid { path: path.to_path_buf(), key, reason })?;
    let body = toml::to_string(value).map_err(|e| invalid(path, format!("cannot serialise: {e}")))?;
    std::fs::write(path, format!("{header}\n{body}")).map_err(io_err(path))
}

/// Writes `fleet.toml` into the fleet root `root` (created if needed) and returns its path. Robot `folder`s
/// are relative to `root`.
pub fn write_fleet_config(root: impl AsRef<Path>, fleet: &FleetConfig) -> Result<PathBuf, DatasetError> {
    let root = root.as_ref();
    std::fs::create_dir_all(root).map_err(io_err(root))?;
    let path = root.join(FLEET_FILE);
    write_toml(
        &path,
        fleet,
        "# Fleet description (af_common::config::FleetConfig); robot folders are relative to this file.",
    )?;
    Ok(path)
}

/// Writes one robot's dataset folder. Frames, masks and source rows are appended as they come; call
/// [`DatasetWriter::finish`] at the end to flush the lists and write `groundtruth.txt`. A writer dropped
/// without `finish` leaves lists that may lack their last lines.
pub struct DatasetWriter {
    dir: PathBuf,
    calibration: Calibration,
    rgb_list: TextOut,
    depth_list: TextOut,
    masks: Option<TextOut>,
    sources: Option<TextOut>,
    ground_truth: Trajectory,
    frames: usize,
    mask_count: usize,
    last_stamp: Option<f64>,
    last_mask: Option<f64>,
    last_source: Option<f64>,
    audio_written: bool,
}

impl DatasetWriter {
    /// Starts a dataset in `dir` (created if needed; it must not already hold one) and writes
    /// `calibration.toml`.
    pub fn create(dir: impl AsRef<Path>, calibration: &Calibration) -> Result<Self, DatasetError> {
        let dir = dir.as_ref().to_path_buf();
        for name in [CALIBRATION_FILE, RGB_LIST, DEPTH_LIST] {
            if dir.join(name).exists() {
                return Err(invalid(&dir.join(name), "already exists: refusing to mix two datasets in one folder"));
            }
        }
        for sub in ["rgb", "depth"] {
            let d = dir.join(sub);
            std::fs::create_dir_all(&d).map_err(io_err(&d))?;
        }
        write_toml(
            &dir.join(CALIBRATION_FILE),
            calibration,
            "# Robot calibration (af_common::config::Calibration); keys are documented in configs/azure_kinect.toml.",
        )?;
        let id = &calibration.robot.id;
        Ok(Self {
            rgb_list: TextOut::create(dir.join(RGB_LIST), &format!("# colour images of {id}\n# timestamp filename"))?,
            depth_list: TextOut::create(
                dir.join(DEPTH_LIST),
                &format!("# depth images of {id} (16-bit, metres * {})\n# timestamp filename", calibration.depth.scale),
            )?,
            dir,
            calibration: calibration.clone(),
            masks: None,
            sources: None,
            ground_truth: Trajectory::new(),
            frames: 0,
            mask_count: 0,
            last_stamp: None,
            last_mask: None,
            last_source: None,
            audio_written: false,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Frames written so far.
    pub fn len(&self) -> usize {
        self.frames
    }

    pub fn is_empty(&self) -> bool {
        self.frames == 0
    }

    fn check_size(&self, what: &str, w: u32, h: u32) -> Result<(), DatasetError> {
        let c = &self.calibration.camera;
        if (w, h) != (c.width, c.height) {
            return Err(invalid(&self.dir, format!("{what} is {w}x{h}, calibration says {}x{}", c.width, c.height)));
        }
        Ok(())
    }

    fn check_stamp(&self, what: &str, t: f64, last: Option<f64>) -> Result<(), DatasetError> {
        if !t.is_finite() || last.is_some_and(|l| t <= l) {
            return Err(invalid(&self.dir, format!("{what} timestamp {t} must be finite and after {last:?}")));
        }
        Ok(())
    }

    /// Appends a frame: colour, depth in metres (0 or non-finite = no measurement; values that do not fit
    /// 16 bits at the calibration's scale are written as no measurement) and optionally the ground-truth
    /// pose. Returns the frame's number.
    pub fn write_frame(
        &mut self,
        stamp: f64,
        rgb: &RgbImage,
        depth: &DepthImage,
        t_world_cam: Option<&Isometry3<f64>>,
    ) -> Result<usize, DatasetError> {
        self.check_stamp("frame", stamp, self.last_stamp)?;
        self.check_size("colour image", rgb.width(), rgb.height())?;
        self.check_size("depth image", depth.width, depth.height)?;
        if depth.data.len() != depth.width as usize * depth.height as usize {
            return Err(invalid(&self.dir, "depth image data length is not width * height"));
        }
        let n = self.frames;
        let name = format!("{n:06}.png");
        image_io::save_png(rgb, &self.dir.join("rgb").join(&name))?;
        image_io::save_png(&depth.to_raw(self.calibration.depth.scale), &self.dir.join("depth").join(&name))?;
        if let Some(p) = t_world_cam {
            self.ground_truth.push(stamp, *p).map_err(|e| invalid(&self.dir.join(GROUND_TRUTH_FILE), e.to_string()))?;
        }
        let s = format_stamp(stamp);
        self.rgb_list.line(&format!("{s} rgb/{name}"))?;
        self.depth_list.line(&format!("{s} depth/{name}"))?;
        self.frames += 1;
        self.last_stamp = Some(stamp);
        Ok(n)
    }

    /// Appends a ground-truth dynamic-object mask (0 static, 255 dynamic) at `stamp`.
    pub fn write_mask(&mut self, stamp: f64, mask: &GrayImage) -> Result<(), DatasetError> {
        self.check_stamp("mask", stamp, self.last_mask)?;
        self.check_size("mask", mask.width(), mask.height())?;
        image_io::check_mask_values(mask).map_err(|r| invalid(&self.dir, r))?;
        if self.masks.is_none() {
            let d = self.dir.join("masks");
            std::fs::create_dir_all(&d).map_err(io_err(&d))?;
            self.masks = Some(TextOut::create(
                self.dir.join(MASK_LIST),
                "# ground-truth dynamic-object masks (255 = dynamic)\n# timestamp filename",
            )?);
        }
        let name = format!("masks/{:06}.png", self.mask_count);
        image_io::save_png(mask, &self.dir.join(&name))?;
        if let Some(list) = self.masks.as_mut() {
            list.line(&format!("{} {name}", format_stamp(stamp)))?;
        }
        self.mask_count += 1;
        self.last_mask = Some(stamp);
        Ok(())
    }

    /// Appends rows to `sources.csv` (times non-decreasing across calls).
    pub fn write_sources(&mut self, rows: &[SourceRow]) -> Result<(), DatasetError> {
        let path = self.dir.join(SOURCES_FILE);
        for r in rows {
            if !r.time.is_finite() || self.last_source.is_some_and(|l| r.time < l) {
                return Err(invalid(&path, format!("row time {} goes back or is not finite", r.time)));
            }
            let name_ok = !r.source.is_empty() && r.source.trim() == r.source && !r.source.contains([',', '\n', '\r']);
            if !name_ok {
                return Err(invalid(&path, format!("source name {:?} must be non-empty, without commas", r.source)));
            }
            if !(r.azimuth_deg > -180.0 && r.azimuth_deg <= 180.0) {
                return Err(invalid(&path, format!("azimuth {} outside (-180, 180]", r.azimuth_deg)));
            }
            if !(r.distance_m.is_finite() && r.distance_m > 0.0) {
                return Err(invalid(&path, format!("distance {} must be positive", r.distance_m)));
            }
            if self.sources.is_none() {
                self.sources = Some(TextOut::create(path.clone(), SOURCES_HEADER)?);
            }
            if let Some(out) = self.sources.as_mut() {
                out.line(&format!(
                    "{},{},{},{},{}",
                    format_stamp(r.time),
                    r.source,
                    r.azimuth_deg,
                    r.distance_m,
                    r.in_view
                ))?;
            }
            self.last_source = Some(r.time);
        }
        Ok(())
    }

    /// Writes `audio.wav` (16-bit PCM at the calibration's microphone rate, one channel per microphone in
    /// channel order) from interleaved samples in [-1, 1], and `audio.txt` with `start`, the time of the
    /// first sample on the image clock. Samples outside [-1, 1] are an error rather than clipped: clipping
    /// would corrupt the phase that SSL relies on.
    pub fn write_audio(&mut self, start: f64, interleaved: &[f32]) -> Result<(), DatasetError> {
        let path = self.dir.join(AUDIO_FILE);
        if self.audio_written {
            return Err(invalid(&path, "audio already written"));
        }
        let Some(mics) = &self.calibration.microphones else {
            return Err(invalid(&path, format!("{CALIBRATION_FILE} has no [microphones]")));
        };
        if !start.is_finite() {
            return Err(invalid(&path, format!("start time {start} is not finite")));
        }
        let channels = mics.positions.len();
        if !interleaved.len().is_multiple_of(channels) {
            return Err(invalid(
                &path,
                format!("{} samples is not a multiple of {channels} channels", interleaved.len()),
            ));
        }
        if let Some(i) = interleaved.iter().position(|x| !x.is_finite() || x.abs() > 1.0) {
            return Err(invalid(&path, format!("sample {i} = {} outside [-1, 1]", interleaved[i])));
        }
        let spec = hound::WavSpec {
            channels: channels as u16,
            sample_rate: mics.sample_rate,
            bits_per_sample: 16,
            sample_format: hound::SampleFormat::Int,
        };
        let wav_err = |e: hound::Error| invalid(&path, format!("cannot write WAV: {e}"));
        let mut w = hound::WavWriter::create(&path, spec).map_err(wav_err)?;
        for &x in interleaved {
            w.write_sample((x * i16::MAX as f32).round() as i16).map_err(wav_err)?;
        }
        w.finalize().map_err(wav_err)?;
        let start_path = self.dir.join(AUDIO_START_FILE);
        std::fs::write(
            &start_path,
            format!(
                "# time of the first sample of {AUDIO_FILE}, seconds on the image clock\n{}\n",
                format_stamp(start)
            ),
        )
        .map_err(io_err(&start_path))?;
        self.audio_written = true;
        Ok(())
    }

    /// Flushes every list and writes `groundtruth.txt` (if any frame had a pose). Returns the folder.
    pub fn finish(self) -> Result<PathBuf, DatasetError> {
        if self.frames == 0 {
            return Err(invalid(&self.dir, "no frames written"));
        }
        self.rgb_list.finish()?;
        self.depth_list.finish()?;
        if let Some(m) = self.masks {
            m.finish()?;
        }
        if let Some(s) = self.sources {
            s.finish()?;
        }
        if !self.ground_truth.is_empty() {
            tum::write_tum(self.dir.join(GROUND_TRUTH_FILE), &self.ground_truth)?;
        }
        Ok(self.dir)
    }
}
