//! `af-agent ssl` and `af-agent ssl-bench`.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use af_common::config::DeviceConfig;
use af_ssl::{ArrayGeometry, Audio, Localizer, SslConfig, SslError};
use anyhow::{Context, Result, bail};

const DEFAULT_DEVICE: &str = "configs/azure_kinect.toml";
const DEFAULT_SSL: &str = "configs/ssl.toml";

#[derive(clap::Args)]
pub struct SslArgs {
    /// Multi-channel WAV (16-, 24- or 32-bit integer or 32-bit float PCM, any rate: resampled to 16 kHz).
    #[arg(long)]
    wav: PathBuf,
    /// Device file with the microphone geometry and channel order.
    #[arg(long, default_value = DEFAULT_DEVICE)]
    device: PathBuf,
    /// SSL constants. When the default file is absent the built-in values (identical) are used.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Peaks CSV: time_s,peak,azimuth_deg,weight,left_deg,right_deg,track_id,rate_deg_s,azimuth_std_deg (one
    /// row per peak per frame; track_id 0 and rate 0 with the tracker disabled).
    #[arg(long)]
    out: PathBuf,
    /// Optional weights CSV: time_s and one column per candidate azimuth.
    #[arg(long)]
    weights: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct SslBenchArgs {
    /// Seconds of generated audio to process.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
}

fn load_ssl_config(path: Option<&Path>) -> Result<SslConfig> {
    match path {
        Some(p) => Ok(SslConfig::load(p)?),
        None if Path::new(DEFAULT_SSL).exists() => Ok(SslConfig::load(Path::new(DEFAULT_SSL))?),
        None => Ok(SslConfig::default()),
    }
}

fn load_geometry(device: &Path) -> Result<ArrayGeometry> {
    let dev: DeviceConfig =
        af_common::config::load(device).with_context(|| format!("reading device file {}", device.display()))?;
    ArrayGeometry::new(dev.microphones.positions_in_channel_order())
        .with_context(|| format!("microphone geometry of {}", device.display()))
}

fn create(path: &Path) -> Result<BufWriter<File>> {
    Ok(BufWriter::new(File::create(path).with_context(|| format!("creating {}", path.display()))?))
}

pub fn run(args: &SslArgs) -> Result<()> {
    let geometry = load_geometry(&args.device)?;
    let cfg = load_ssl_config(args.config.as_deref())?;
    let audio = Audio::read_wav(&args.wav)?;
    if audio.channels.len() != geometry.len() {
        return Err(SslError::ChannelMismatch { expected: geometry.len(), got: audio.channels.len() })
            .with_context(|| format!("{} against {}", args.wav.display(), args.device.display()));
    }
    if audio.frames() == 0 {
        bail!("{} holds no samples", args.wav.display());
    }
    let native = audio.sample_rate_hz;
    let audio = audio.resampled(cfg.sample_rate_hz)?;
    let mut loc = Localizer::new(geometry, cfg)?;
    let mut peaks_out = create(&args.out)?;
    writeln!(peaks_out, "time_s,peak,azimuth_deg,weight,left_deg,right_deg,track_id,rate_deg_s,azimuth_std_deg")?;
    let mut weights_out = match &args.weights {
        Some(p) => {
            let mut w = create(p)?;
            write!(w, "time_s")?;
            for a in loc.azimuths_deg() {
                write!(w, ",w_{a}")?;
            }
            writeln!(w)?;
            Some(w)
        }
        None => None,
    };
    let channels: Vec<&[f64]> = audio.channels.iter().map(|c| c.as_slice()).collect();
    let (mut frames, mut with_peaks) = (0u64, 0u64);
    let mut io_error: Option<std::io::Error> = None;
    let start = Instant::now();
    loc.push_planar(&channels, |f| {
        frames += 1;
        with_peaks += (!f.peaks().is_empty()) as u64;
        let mut write = || -> std::io::Result<()> {
            for (i, p) in f.peaks().iter().enumerate() {
                writeln!(
                    peaks_out,
                    "{:.4},{i},{:.2},{:.6},{:.2},{:.2},{},{:.2},{:.2}",
                    f.time_s,
                    p.azimuth_deg,
                    p.weight,
                    p.left_deg,
                    p.right_deg,
                    p.track_id,
                    p.azimuth_rate_deg_s,
                    p.azimuth_std_deg
                )?;
            }
            if let Some(w) = weights_out.as_mut() {
                write!(w, "{:.4}", f.time_s)?;
                for v in f.weights() {
                    write!(w, ",{v:.6}")?;
                }
                writeln!(w)?;
            }
            Ok(())
        };
        if io_error.is_none()
            && let Err(e) = write()
        {
            io_error = Some(e);
        }
    })?;
    if let Some(e) = io_error {
        return Err(e).context("writing the CSV output");
    }
    peaks_out.flush().with_context(|| format!("writing {}", args.out.display()))?;
    if let (Some(w), Some(p)) = (weights_out.as_mut(), &args.weights) {
        w.flush().with_context(|| format!("writing {}", p.display()))?;
    }
    let wall = start.elapsed().as_secs_f64();
    eprintln!(
        "ssl: {} ({} ch, {native} Hz{}), {:.2} s, {frames} frames, {with_peaks} with peaks; {:.2} s processing (rtf {:.1}, {})",
        args.wav.display(),
        audio.channels.len(),
        if native != audio.sample_rate_hz { format!(" resampled to {}", audio.sample_rate_hz) } else { String::new() },
        audio.duration_s(),
        wall,
        audio.duration_s() / wall,
        loc.isa_name(),
    );
    Ok(())
}

pub fn bench(args: &SslBenchArgs) -> Result<()> {
    if !(args.seconds.is_finite() && args.seconds >= 1.0) {
        bail!("--seconds must be at least 1 (got {})", args.seconds);
    }
    let cfg = SslConfig::default();
    let geometry = af_ssl::bench::bench_geometry();
    let signal = af_ssl::bench::bench_signal(&geometry, &cfg, args.seconds);
    let r = af_ssl::bench::run(&geometry, &cfg, &signal)?;
    eprintln!(
        "ssl-bench: {:.1} s of {}-channel broadband audio, {} frames, {:.1} % speech bins, {:.1} % frames updated, simd {}",
        r.audio_s,
        r.mics,
        r.frames,
        100.0 * r.speech_bin_fraction,
        100.0 * r.updated_fraction,
        r.isa
    );
    match r.cpu_s {
        Some(cpu) => eprintln!(
            "ssl-bench: wall {:.3} s, thread cpu {cpu:.3} s (cpu rtf {:.1}; wall exceeds cpu when other processes share the core)",
            r.wall_s,
            r.audio_s / cpu
        ),
        None => eprintln!("ssl-bench: wall {:.3} s", r.wall_s),
    }
    af_common::outln!("ssl rtf={:.2} mics={} bins={} q={} d={} threads=1", r.rtf, r.mics, r.bins, r.taps, r.directions);
    Ok(())
}
