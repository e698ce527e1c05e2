//! Payload layouts, feature quantisation and the bounded reader that decodes them.
//!
//! Payload structs without lists are decoded with their serde derive: every field is a number, an
//! array, an option, or a string / byte string borrowed from the input, so decoding them allocates
//! nothing. Payloads with lists are written with the derive (postcard: varint length, then elements)
//! and read element by element by [`Cursor`], which checks the length first.

use nalgebra::{Isometry3, Matrix6, Quaternion, Translation3, Unit, Vector3};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::messages::{
    Ack, AckWatermark, Correction, EpochCorrection, Feature, FleetState, Hello, Keyframe, KeyframeId, OdometryEdge,
    Pose, RobotState,
};
use super::{Limits, MessageKind, Payload, WireError};
use crate::config::{CameraIntrinsics, Footprint, is_valid_id};
use crate::keyexpr::clip;

/// Bytes per feature on the wire.
pub const FEATURE_WIRE_BYTES: usize = 39;
/// Pixel coordinates are sent in steps of this many pixels.
pub const PIXEL_STEP: f32 = 0.25;
/// Smallest encodable pixel coordinate.
pub const PIXEL_MIN: f32 = i16::MIN as f32 * PIXEL_STEP;
/// Largest encodable pixel coordinate.
pub const PIXEL_MAX: f32 = i16::MAX as f32 * PIXEL_STEP;
/// Keypoint angles are sent in steps of this many degrees.
pub const ANGLE_STEP_DEG: f32 = 360.0 / 256.0;
/// Largest encodable pyramid level.
pub const MAX_OCTAVE: u8 = 7;
/// Nearest encodable depth in metres.
pub const DEPTH_MIN: f32 = 0.1;
/// Farthest encodable depth in metres.
pub const DEPTH_MAX: f32 = 100.0;

const DEPTH_BITS: u32 = 13;
const DEPTH_CODES: u16 = (1 << DEPTH_BITS) - 1; // codes 1..=8191 are depths, 0 is "no depth"

/// Logarithmic depth step: code `c >= 1` means `DEPTH_MIN * exp((c - 1) * step)`.
fn depth_step() -> f64 {
    (f64::from(DEPTH_MAX) / f64::from(DEPTH_MIN)).ln() / f64::from(DEPTH_CODES - 1)
}

/// Smallest encodings of list elements, used to reject a list length the remaining bytes cannot hold
/// before anything is reserved for it. The unit tests check them against real encodings.
const MIN_ACK_WATERMARK_BYTES: usize = 2;
const MIN_EPOCH_CORRECTION_BYTES: usize = 1 + POSE_BYTES;
const MIN_ROBOT_STATE_BYTES: usize = 2 + 1 + 8 + 1 + 25 + 1;
const POSE_BYTES: usize = 7 * 8;

/// A byte string, written with postcard's byte-string encoding and borrowed on decoding.
pub(super) struct Bytes<'a>(pub &'a [u8]);

impl Serialize for Bytes<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(self.0)
    }
}

impl<'de: 'a, 'a> Deserialize<'de> for Bytes<'a> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        <&'a [u8]>::deserialize(d).map(Bytes)
    }
}

/// Reads postcard values one after another from a slice, mapping postcard's errors to [`WireError`].
pub(super) struct Cursor<'a> {
    rest: &'a [u8],
}

impl<'a> Cursor<'a> {
    pub(super) fn new(bytes: &'a [u8]) -> Self {
        Cursor { rest: bytes }
    }

    /// Decodes one value of a type whose decoding allocates nothing (see the module documentation).
    pub(super) fn take<T: Deserialize<'a>>(&mut self, what: &'static str) -> Result<T, WireError> {
        let (value, rest) = postcard::take_from_bytes(self.rest).map_err(|e| postcard_error(e, what))?;
        self.rest = rest;
        Ok(value)
    }

    /// Reads a list length and checks it against `max` and against what the remaining bytes can hold
    /// when every element needs at least `min_bytes`.
    fn list_len(&mut self, what: &'static str, max: usize, min_bytes: usize) -> Result<usize, WireError> {
        let count: u64 = self.take(what)?;
        if count > max as u64 {
            return Err(WireError::TooMany { what, count, max });
        }
        // count <= max fits in usize.
        let count = count as usize;
        if count.saturating_mul(min_bytes) > self.rest.len() {
            return Err(WireError::Truncated { what });
        }
        Ok(count)
    }

    fn list<T: Deserialize<'a>, U>(
        &mut self,
        what: &'static str,
        max: usize,
        min_bytes: usize,
        mut convert: impl FnMut(T) -> Result<U, WireError>,
    ) -> Result<Vec<U>, WireError> {
        let n = self.list_len(what, max, min_bytes)?;
        let mut out = Vec::with_capacity(n);
        for _ in 0..n {
            out.push(convert(self.take(what)?)?);
        }
        Ok(out)
    }

    pub(super) fn finish(self, what: &'static str) -> Result<(), WireError> {
        if self.rest.is_empty() { Ok(()) } else { Err(WireError::TrailingBytes { what, count: self.rest.len() }) }
    }
}

fn postcard_error(e: postcard::Error, what: &'static str) -> WireError {
    use postcard::Error as E;
    let reason = match e {
        E::DeserializeUnexpectedEnd => return WireError::Truncated { what },
        E::DeserializeBadVarint => "bad varint",
        E::DeserializeBadBool => "bad bool",
        E::DeserializeBadUtf8 => "invalid UTF-8",
        E::DeserializeBadOption => "bad option tag",
        E::DeserializeBadEnum => "bad enum tag",
        _ => "undecodable",
    };
    WireError::Malformed { what, reason }
}

/// Translation, then quaternion `(x, y, z, w)`.
#[derive(Serialize, Deserialize)]
struct PoseWire {
    t: [f64; 3],
    q: [f64; 4],
}

impl PoseWire {
    fn new(t: &Isometry3<f64>) -> Self {
        let q = t.rotation.quaternion();
        let v = &t.translation.vector;
        PoseWire { t: [v.x, v.y, v.z], q: [q.i, q.j, q.k, q.w] }
    }

    fn get(&self, field: &'static str) -> Result<Isometry3<f64>, WireError> {
        if !self.t.iter().chain(&self.q).all(|v| v.is_finite()) {
            return Err(WireError::NonFinite { field });
        }
        let [x, y, z, w] = self.q;
        let q = Quaternion::new(w, x, y, z);
        let n2 = q.norm_squared();
        // Keep a quaternion that is unit to rounding bit for bit (so re-encoding gives the same bytes) and
        // renormalise one that is close; anything else was not meant as a rotation.
        let rotation = if (n2 - 1.0).abs() <= 8.0 * f64::EPSILON {
            Unit::new_unchecked(q)
        } else if (n2.sqrt() - 1.0).abs() <= 1e-6 {
            Unit::new_normalize(q)
        } else {
            return Err(WireError::Invalid { field, reason: format!("quaternion norm {} is not 1", n2.sqrt()) });
        };
        Ok(Isometry3::from_parts(Translation3::from(Vector3::from(self.t)), rotation))
    }
}

#[derive(Serialize, Deserialize)]
struct CameraWire {
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
}

impl CameraWire {
    fn new(c: &CameraIntrinsics) -> Self {
        CameraWire { width: c.width, height: c.height, fx: c.fx, fy: c.fy, cx: c.cx, cy: c.cy }
    }

    fn get(&self) -> CameraIntrinsics {
        CameraIntrinsics { width: self.width, height: self.height, fx: self.fx, fy: self.fy, cx: self.cx, cy: self.cy }
    }
}

#[derive(Serialize, Deserialize)]
struct FootprintWire {
    size: [f64; 3],
    center: Option<[f64; 3]>,
}

impl FootprintWire {
    fn new(f: &Footprint) -> Self {
        FootprintWire { size: f.size, center: f.center }
    }

    fn get(&self) -> Footprint {
        Footprint { size: self.size, center: self.center }
    }
}

#[derive(Serialize, Deserialize)]
struct HelloWire<'a> {
    robot_type: &'a str,
    footprint: FootprintWire,
    t_base_cam: PoseWire,
    camera: CameraWire,
    device: &'a str,
    microphones: u8,
    software_version: &'a str,
    oldest_unacked: Option<(u32, u64)>,
}

#[derive(Serialize, Deserialize)]
struct OdometryWire {
    prev_seq: u64,
    t_prev_cur: PoseWire,
    /// Upper triangle, row by row.
    information: [f64; 21],
}

#[derive(Serialize, Deserialize)]
struct KeyframeWire<'a> {
    stamp: f64,
    t_odom_cam: PoseWire,
    odometry: Option<OdometryWire>,
    camera: CameraWire,
    masked_fraction: f32,
    #[serde(borrow)]
    features: Bytes<'a>,
}

#[derive(Serialize, Deserialize)]
struct PoseMsgWire {
    stamp: f64,
    t_odom_cam: PoseWire,
}

#[derive(Serialize)]
struct AckWire {
    watermarks: Vec<(u32, u64)>,
}

#[derive(Serialize)]
struct CorrectionWire {
    graph_version: u64,
    epochs: Vec<(u32, PoseWire)>,
}

#[derive(Serialize, Deserialize)]
struct RobotStateWire<'a> {
    robot: &'a str,
    epoch: u32,
    stamp: f64,
    t_world_base: Option<PoseWire>,
    footprint: FootprintWire,
    connected: bool,
}

#[derive(Serialize)]
struct FleetStateWire<'a> {
    graph_version: u64,
    robots: Vec<RobotStateWire<'a>>,
}

fn upper_triangle(m: &Matrix6<f64>) -> [f64; 21] {
    let mut out = [0.0; 21];
    let mut k = 0;
    for r in 0..6 {
        for c in r..6 {
            out[k] = m[(r, c)];
            k += 1;
        }
    }
    out
}

fn from_upper_triangle(v: &[f64; 21]) -> Matrix6<f64> {
    let mut m = Matrix6::zeros();
    let mut k = 0;
    for r in 0..6 {
        for c in r..6 {
            m[(r, c)] = v[k];
            m[(c, r)] = v[k];
            k += 1;
        }
    }
    m
}

fn quantise_pixel(field: &'static str, v: f32) -> Result<i16, WireError> {
    if !v.is_finite() {
        return Err(WireError::NonFinite { field });
    }
    let code = (v / PIXEL_STEP).round();
    if code < f32::from(i16::MIN) || code > f32::from(i16::MAX) {
        return Err(WireError::OutOfRange { field, value: f64::from(v) });
    }
    Ok(code as i16)
}

fn quantise_depth(depth: Option<f32>) -> Result<u16, WireError> {
    let field = "keyframe.features.depth";
    let Some(z) = depth else { return Ok(0) };
    if !z.is_finite() {
        return Err(WireError::NonFinite { field });
    }
    // Decoded depths are within rounding of the range ends; accept those so decoding then re-encoding
    // is exact.
    if !(DEPTH_MIN * (1.0 - 1e-6)..=DEPTH_MAX * (1.0 + 1e-6)).contains(&z) {
        return Err(WireError::OutOfRange { field, value: f64::from(z) });
    }
    let steps = (f64::from(z) / f64::from(DEPTH_MIN)).ln() / depth_step();
    Ok(1 + (steps.round().max(0.0) as u16).min(DEPTH_CODES - 1))
}

fn depth_from_code(code: u16) -> Option<f32> {
    (code != 0).then(|| (f64::from(DEPTH_MIN) * (f64::from(code - 1) * depth_step()).exp()) as f32)
}

fn encode_features(features: &[Feature]) -> Result<Vec<u8>, WireError> {
    let mut out = Vec::with_capacity(features.len() * FEATURE_WIRE_BYTES);
    for f in features {
        let x = quantise_pixel("keyframe.features.x", f.x)?;
        let y = quantise_pixel("keyframe.features.y", f.y)?;
        if !f.angle.is_finite() {
            return Err(WireError::NonFinite { field: "keyframe.features.angle" });
        }
        let turns = f64::from(f.angle).rem_euclid(360.0) / 360.0;
        let angle = ((turns * 256.0).round() as u32 % 256) as u8;
        if f.octave > MAX_OCTAVE {
            return Err(WireError::OutOfRange { field: "keyframe.features.octave", value: f64::from(f.octave) });
        }
        let packed = (u16::from(f.octave) << DEPTH_BITS) | quantise_depth(f.depth)?;
        out.extend_from_slice(&f.descriptor);
        out.extend_from_slice(&x.to_le_bytes());
        out.extend_from_slice(&y.to_le_bytes());
        out.push(angle);
        out.extend_from_slice(&packed.to_le_bytes());
    }
    Ok(out)
}

fn decode_features(blob: &[u8], limits: &Limits) -> Result<Vec<Feature>, WireError> {
    let what = "keyframe.features";
    if !blob.len().is_multiple_of(FEATURE_WIRE_BYTES) {
        return Err(WireError::Malformed { what, reason: "length is not a whole number of feature records" });
    }
    let n = blob.len() / FEATURE_WIRE_BYTES;
    if n > limits.max_features {
        return Err(WireError::TooMany { what, count: n as u64, max: limits.max_features });
    }
    let mut out = Vec::with_capacity(n);
    for r in blob.chunks_exact(FEATURE_WIRE_BYTES) {
        let le16 = |i: usize| [r[i], r[i + 1]];
        let packed = u16::from_le_bytes(le16(37));
        let mut descriptor = [0u8; 32];
        descriptor.copy_from_slice(&r[..32]);
        out.push(Feature {
            x: f32::from(i16::from_le_bytes(le16(32))) * PIXEL_STEP,
            y: f32::from(i16::from_le_bytes(le16(34))) * PIXEL_STEP,
            angle: f32::from(r[36]) * ANGLE_STEP_DEG,
            octave: (packed >> DEPTH_BITS) as u8,
            depth: depth_from_code(packed & DEPTH_CODES),
            descriptor,
        });
    }
    Ok(out)
}

fn serialise<T: Serialize>(value: &T) -> Result<Vec<u8>, WireError> {
    postcard::to_stdvec(value)
        .map_err(|_| WireError::Invalid { field: "payload", reason: "postcard serialisation failed".into() })
}

/// Encodes a payload; the caller has validated it.
pub(super) fn encode_payload(payload: &Payload) -> Result<Vec<u8>, WireError> {
    match payload {
        Payload::Hello(h) => serialise(&HelloWire {
            robot_type: &h.robot_type,
            footprint: FootprintWire::new(&h.footprint),
            t_base_cam: PoseWire::new(&h.t_base_cam),
            camera: CameraWire::new(&h.camera),
            device: &h.device,
            microphones: h.microphones,
            software_version: &h.software_version,
            oldest_unacked: h.oldest_unacked.map(|k| (k.epoch, k.seq)),
        }),
        Payload::Keyframe(k) => {
            let features = encode_features(&k.features)?;
            serialise(&KeyframeWire {
                stamp: k.stamp,
                t_odom_cam: PoseWire::new(&k.t_odom_cam),
                odometry: k.odometry.as_ref().map(|o| OdometryWire {
                    prev_seq: o.prev_seq,
                    t_prev_cur: PoseWire::new(&o.t_prev_cur),
                    information: upper_triangle(&o.information),
                }),
                camera: CameraWire::new(&k.camera),
                masked_fraction: k.masked_fraction,
                features: Bytes(&features),
            })
        }
        Payload::Pose(p) => serialise(&PoseMsgWire { stamp: p.stamp, t_odom_cam: PoseWire::new(&p.t_odom_cam) }),
        Payload::Ack(a) => {
            serialise(&AckWire { watermarks: a.watermarks.iter().map(|w| (w.epoch, w.next_seq)).collect() })
        }
        Payload::Correction(c) => serialise(&CorrectionWire {
            graph_version: c.graph_version,
            epochs: c.epochs.iter().map(|e| (e.epoch, PoseWire::new(&e.t_world_odom))).collect(),
        }),
        Payload::FleetState(f) => serialise(&FleetStateWire {
            graph_version: f.graph_version,
            robots: f
                .robots
                .iter()
                .map(|r| RobotStateWire {
                    robot: &r.robot,
                    epoch: r.epoch,
                    stamp: r.stamp,
                    t_world_base: r.t_world_base.as_ref().map(PoseWire::new),
                    footprint: FootprintWire::new(&r.footprint),
                    connected: r.connected,
                })
                .collect(),
        }),
    }
}

/// Copies a borrowed string after checking it against the string limit.
fn owned(field: &'static str, s: &str, limits: &Limits) -> Result<String, WireError> {
    if s.len() > limits.max_string_len {
        return Err(WireError::StringTooLong { field, len: s.len(), max: limits.max_string_len });
    }
    Ok(s.to_string())
}

/// Decodes a payload of the given kind, which must fill `bytes` exactly. Values are checked later by
/// [`Envelope::validate`](super::Envelope::validate), except what must be checked before copying.
pub(super) fn decode_payload(kind: MessageKind, bytes: &[u8], limits: &Limits) -> Result<Payload, WireError> {
    let mut cur = Cursor::new(bytes);
    let payload = match kind {
        MessageKind::Hello => {
            let w: HelloWire = cur.take("hello")?;
            Payload::Hello(Hello {
                robot_type: owned("hello.robot_type", w.robot_type, limits)?,
                footprint: w.footprint.get(),
                t_base_cam: w.t_base_cam.get("hello.t_base_cam")?,
                camera: w.camera.get(),
                device: owned("hello.device", w.device, limits)?,
                microphones: w.microphones,
                software_version: owned("hello.software_version", w.software_version, limits)?,
                oldest_unacked: w.oldest_unacked.map(|(epoch, seq)| KeyframeId { epoch, seq }),
            })
        }
        MessageKind::Keyframe => {
            let w: KeyframeWire = cur.take("keyframe")?;
            let odometry = match &w.odometry {
                Some(o) => Some(OdometryEdge {
                    prev_seq: o.prev_seq,
                    t_prev_cur: o.t_prev_cur.get("keyframe.odometry.t_prev_cur")?,
                    information: from_upper_triangle(&o.information),
                }),
                None => None,
            };
            Payload::Keyframe(Keyframe {
                stamp: w.stamp,
                t_odom_cam: w.t_odom_cam.get("keyframe.t_odom_cam")?,
                odometry,
                camera: w.camera.get(),
                masked_fraction: w.masked_fraction,
                features: decode_features(w.features.0, limits)?,
            })
        }
        MessageKind::Pose => {
            let w: PoseMsgWire = cur.take("pose")?;
            Payload::Pose(Pose { stamp: w.stamp, t_odom_cam: w.t_odom_cam.get("pose.t_odom_cam")? })
        }
        MessageKind::Ack => {
            let watermarks =
                cur.list("ack.watermarks", limits.max_epochs, MIN_ACK_WATERMARK_BYTES, |(epoch, next_seq)| {
                    Ok(AckWatermark { epoch, next_seq })
                })?;
            Payload::Ack(Ack { watermarks })
        }
        MessageKind::Correction => {
            let graph_version: u64 = cur.take("correction.graph_version")?;
            let epochs = cur.list(
                "correction.epochs",
                limits.max_epochs,
                MIN_EPOCH_CORRECTION_BYTES,
                |(epoch, pose): (u32, PoseWire)| {
                    Ok(EpochCorrection { epoch, t_world_odom: pose.get("correction.t_world_odom")? })
                },
            )?;
            Payload::Correction(Correction { graph_version, epochs })
        }
        MessageKind::FleetState => {
            let graph_version: u64 = cur.take("fleet.graph_version")?;
            let robots =
                cur.list("fleet.robots", limits.max_fleet_robots, MIN_ROBOT_STATE_BYTES, |w: RobotStateWire| {
                    if !is_valid_id(w.robot) {
                        return Err(WireError::InvalidId { field: "fleet.robots.robot", id: clip(w.robot) });
                    }
                    Ok(RobotState {
                        robot: w.robot.to_string(),
                        epoch: w.epoch,
                        stamp: w.stamp,
                        t_world_base: match &w.t_world_base {
                            Some(p) => Some(p.get("fleet.robots.t_world_base")?),
                            None => None,
                        },
                        footprint: w.footprint.get(),
                        connected: w.connected,
                    })
                })?;
            Payload::FleetState(FleetState { graph_version, robots })
        }
    };
    cur.finish("payload")?;
    Ok(payload)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn len<T: Serialize>(v: &T) -> usize {
        postcard::to_stdvec(v).unwrap().len()
    }

    #[test]
    fn minimum_element_sizes_are_lower_bounds() {
        assert_eq!(len(&(0u32, 0u64)), MIN_ACK_WATERMARK_BYTES);
        let pose = PoseWire { t: [0.0; 3], q: [0.0, 0.0, 0.0, 1.0] };
        assert_eq!(len(&pose), POSE_BYTES);
        assert_eq!(len(&(0u32, &pose)), MIN_EPOCH_CORRECTION_BYTES);
        let smallest = RobotStateWire {
            robot: "a",
            epoch: 0,
            stamp: 0.0,
            t_world_base: None,
            footprint: FootprintWire { size: [1.0; 3], center: None },
            connected: false,
        };
        assert_eq!(len(&smallest), MIN_ROBOT_STATE_BYTES);
    }

    #[test]
    fn depth_codes_cover_the_range() {
        assert_eq!(quantise_depth(None).unwrap(), 0);
        assert_eq!(quantise_depth(Some(DEPTH_MIN)).unwrap(), 1);
        assert_eq!(quantise_depth(Some(DEPTH_MAX)).unwrap(), DEPTH_CODES);
        let top = depth_from_code(DEPTH_CODES).unwrap();
        assert!((top - DEPTH_MAX).abs() < 1e-4, "{top}");
        assert_eq!(quantise_depth(depth_from_code(DEPTH_CODES)).unwrap(), DEPTH_CODES);
        assert!(matches!(quantise_depth(Some(0.05)), Err(WireError::OutOfRange { .. })));
        assert!(matches!(quantise_depth(Some(-1.0)), Err(WireError::OutOfRange { .. })));
        assert!(matches!(quantise_depth(Some(f32::NAN)), Err(WireError::NonFinite { .. })));
        // Every code decodes to a depth that encodes back to it.
        for code in 1..=DEPTH_CODES {
            assert_eq!(quantise_depth(depth_from_code(code)).unwrap(), code);
        }
    }

    #[test]
    fn information_triangle_round_trips() {
        let m = Matrix6::from_fn(|r, c| (r.min(c) * 7 + r.max(c)) as f64 + 1.0);
        assert_eq!(from_upper_triangle(&upper_triangle(&m)), m);
        // Row-by-row order as in g2o: entry 6 is (1, 1).
        assert_eq!(upper_triangle(&m)[6], m[(1, 1)]);
    }
}
