//! Sound source localisation for AcousticFusion: the online multi-speaker DP-RTF method of Li et al.
//! ("Online Localization and Tracking of Multiple Moving Speakers in Reverberant Environments", IEEE JSTSP 2019)
//! as used by the AcousticFusion paper, with the paper's obstacle regions. See ../shared/docs/ssl-reference.md.
//!
//! Pipeline per STFT frame (16 kHz, 256-sample Hamming window, hop 128, bins 1..63):
//! [`stft`] -> [`psd`] (smoothed cross-PSD, minimum tracking with MCMT thresholds from [`mcmt`], inter-frame
//! spectral subtraction) -> [`ctf`] (CTF cross-relation RLS for all references at once) -> [`mixture`]
//! (DP-RTF features with the consistency test, complex Gaussian mixture over D azimuths, exponentiated-gradient
//! update) -> [`peaks`] (peaks and regions). [`Localizer`] is the streaming front door; [`srp::SrpPhat`] is the
//! SRP-PHAT baseline on the same frames.
//!
//! Azimuths are in the mic frame (x, y in the array plane, z up), counter-clockwise from +x, in (-180, 180].

pub mod audio;
pub mod bench;
pub mod config;
pub mod ctf;
pub mod error;
pub mod geometry;
pub mod localizer;
pub mod mcmt;
pub mod mixture;
pub mod peaks;
pub mod psd;
mod simd;
pub mod srp;
pub mod stft;
pub mod synth;

pub use audio::Audio;
pub use config::{Derived, RegionConfig, RegionMode, SslConfig};
pub use error::{Result, SslError};
pub use geometry::ArrayGeometry;
pub use localizer::{Frame, FrameStatus, Localizer, Sample};
pub use peaks::Peak;
