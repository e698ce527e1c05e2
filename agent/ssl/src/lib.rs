//! Sound source localisation for AcousticFusion: the online multi-speaker DP-RTF method of Li et al.
//! ("Online Localization and Tracking of Multiple Moving Speakers in Reverberant Environments", IEEE JSTSP 2019)
//! as used by the AcousticFusion paper, with the paper's obstacle regions. See ../shared/docs/ssl-reference.md.
//!
//! Pipeline per STFT frame (16 kHz, 256-sample Hamming window, hop 128, bins 1..63):
//! [`stft`] -> [`psd`] (smoothed cross-PSD, minimum tracking with MCMT thresholds from [`mcmt`], inter-frame
//! spectral subtraction) -> [`ctf`] (CTF cross-relation RLS for all references at once) -> [`mixture`]
//! (DP-RTF features with the consistency test, complex Gaussian mixture over D azimuths, exponentiated-gradient
//! update; also each frame's own evidence, the mean over bins of each bin's posterior) -> [`tracker`] (one
//! constant-velocity Kalman filter per source on the evidence's maxima: birth, association, coasting through
//! pauses, rate and uncertainty) -> [`peaks`] (one peak per reported track, weight and region from the weights). [`Localizer`] is the streaming front door; [`srp::SrpPhat`] is the
//! SRP-PHAT baseline on the same frames.
//!
//! Azimuths are in the mic frame (x, y in the array plane, z up), counter-clockwise from +x, in (-180, 180].
//! Frame times are window centres: (index * hop + window / 2) / fs after the first sample pushed (plus an
//! optional start time). Peak regions are reported as `left_deg <= azimuth_deg <= right_deg`, unwrapped.
//!
//! # Where this departs from the reference, and why
//! - CTF solve: the information form with a partial Cholesky in place of 21 Sherman-Morrison steps on P (same
//!   result, checked against the direct form in `ctf` tests; cheaper and numerically steadier). Pivots are floored
//!   at 1e-14 of the diagonal so a nearly singular bin stays finite; a bin that still goes non-finite (NaN input)
//!   restarts its recursion.
//! - Minimum tracking ignores the L warm-up frames: the recursive averages ramp up from zero there and would pin
//!   the noise floor far too low for the next 3 s.
//! - The template fold is applied to the features only: every template has modulus 0.5, which the fold maps to
//!   itself.
//! - The exponentiated-gradient step is 0.2, not 0.07. With the reference's step the weights trail a moving
//!   talker by about 0.6 s (the features themselves by ~0.1 s), and a talker who starts while a steady source
//!   sounds 35 degrees away (a peer robot's motor) shifts the existing peak towards himself instead of raising
//!   his own. With 0.2: 0.47 s latency, both of two talkers 60 degrees apart found in 84 % of double-talk frames
//!   instead of 65 %, static and reverberant accuracy unchanged (`accuracy` tests on CMU ARCTIC speech).
//! - On a robot the array itself turns, which the reference method cannot tell from sources moving:
//!   [`Localizer::rotate_array`] takes the array's yaw (from the robot's odometry) and shifts the weights by it, so
//!   a source standing in the room stays where it is in them (test `turning_array_told_its_rotation_keeps_the_talker`:
//!   at 90 deg/s, mean error 8.7 deg told vs 24.8 deg not told). It shifts by whole steps once the turn reaches
//!   three quarters of one ([`localizer::SHIFT_AT_STEPS`]), so the odometry's own yaw errors of a few degrees
//!   are not fed back.
//! - The reported peaks are not the weights' maxima but tracks (issue 18): the weights' memory made a talker
//!   walking at 45 deg/s trail by 0.42 s (18 deg), two talkers 35 degrees apart blur into one peak, and a still
//!   talker sit on the 5-degree grid. The tracker reads each frame's evidence, interpolates its maxima between
//!   grid directions and leads by its rate the features' own lag (~0.15 s). On pyroomacoustics scenes
//!   (tests/pra.rs, 17 scenes): 45 deg/s MAE 18.4 -> 3.2 deg, latency 0.42 -> 0.02 s; still off-grid 2.1 -> 0.55
//!   deg; false peaks in 5 dB diffuse noise 17.5 -> 0.4 per second; two talkers 35 degrees apart both found in
//!   26 -> 60 % of double-talk frames. The cost: a talker beside a louder steady motor, or in 5 dB noise, is
//!   reported in fewer of his frames (35 % / 63 % against 88 % / 95 % from the weights). `[tracker] enabled =
//!   false` gives the weights' maxima back.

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
pub mod tracker;

pub use audio::Audio;
pub use config::{Derived, RegionConfig, RegionMode, SslConfig, TrackerConfig};
pub use error::{Result, SslError};
pub use geometry::ArrayGeometry;
pub use localizer::{Frame, FrameStatus, Localizer, Sample};
pub use peaks::Peak;
