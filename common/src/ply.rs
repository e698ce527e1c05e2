//! PLY point clouds: a writer (ASCII and binary little-endian, `float` or `double` coordinates, optional
//! `uchar` colour) and a reader for the same subset.
//!
//! The reader exists so that exported maps can be checked (round-trip tests, the server's map API tests); it
//! accepts one `vertex` element whose scalar properties include `x`, `y`, `z` and optionally `red`, `green`,
//! `blue`, in any order and next to other scalar properties, which it skips. Faces, list properties and
//! big-endian files are rejected with an error rather than misread.

use std::io::{BufRead, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

/// Errors from writing or reading PLY. `origin` is the file path, or `<memory>` for streams.
#[derive(Debug, thiserror::Error)]
pub enum PlyError {
    #[error("{}: {source}", origin.display())]
    Io {
        origin: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: header line {line}: {reason}", origin.display())]
    Header { origin: PathBuf, line: usize, reason: String },
    /// `vertex` is the 0-based vertex index; for ASCII files `line` is the 1-based file line.
    #[error("{}: vertex {vertex}{}: {reason}", origin.display(), line.map(|l| format!(" (line {l})")).unwrap_or_default())]
    Data { origin: PathBuf, vertex: usize, line: Option<usize>, reason: String },
    /// The cloud handed to the writer is unusable (e.g. colour count differs from point count).
    #[error("invalid point cloud: {0}")]
    Invalid(String),
}

/// Encoding of the data section.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyFormat {
    Ascii,
    BinaryLittleEndian,
}

/// Storage type of the coordinates. `Float` halves the file size and keeps ~0.1 mm at 1 km, which is plenty for
/// maps; `Double` keeps `f64` exactly.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyScalar {
    Float,
    Double,
}

/// A point cloud in metres, optionally coloured (8-bit RGB per point).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    pub points: Vec<[f64; 3]>,
    /// When present, exactly one colour per point.
    pub colors: Option<Vec<[u8; 3]>>,
}

impl PointCloud {
    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    fn check(&self) -> Result<(), PlyError> {
        if let Some(c) = &self.colors
            && c.len() != self.points.len()
        {
            return Err(PlyError::Invalid(format!("{} colours for {} points", c.len(), self.points.len())));
        }
        // Non-finite coordinates are a bug upstream, and readers disagree on how to spell them in ASCII.
        if let Some(i) = self.points.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
            return Err(PlyError::Invalid(format!("point {i} has a non-finite coordinate")));
        }
        Ok(())
    }
}

fn memory() -> PathBuf {
    PathBuf::from("<memory>")
}

/// Writes `cloud` as PLY to `w` (buffer it: the binary writer issues one small write per value).
pub fn write_ply<W: Write>(mut w: W, cloud: &PointCloud, format: PlyFormat, scalar: PlyScalar) -> Result<(), PlyError> {
    cloud.check()?;
    if scalar == PlyScalar::Float
        && let Some(i) = cloud.points.iter().position(|p| p.iter().any(|v| v.abs() > f32::MAX as f64))
    {
        return Err(PlyError::Invalid(format!("point {i} does not fit in a float")));
    }
    write_body(&mut w, cloud, format, scalar).map_err(|source| PlyError::Io { origin: memory(), source })
}

fn write_body<W: Write>(w: &mut W, cloud: &PointCloud, format: PlyFormat, scalar: PlyScalar) -> std::io::Result<()> {
    let fmt = match format {
        PlyFormat::Ascii => "ascii",
        PlyFormat::BinaryLittleEndian => "binary_little_endian",
    };
    let ty = match scalar {
        PlyScalar::Float => "float",
        PlyScalar::Double => "double",
    };
    writeln!(w, "ply")?;
    writeln!(w, "format {fmt} 1.0")?;
    writeln!(w, "comment AcousticFusion point cloud, metres")?;
    writeln!(w, "element vertex {}", cloud.points.len())?;
    for axis in ["x", "y", "z"] {
        writeln!(w, "property {ty} {axis}")?;
    }
    if cloud.colors.is_some() {
        for c in ["red", "green", "blue"] {
            writeln!(w, "property uchar {c}")?;
        }
    }
    writeln!(w, "end_header")?;
    for (i, p) in cloud.points.iter().enumerate() {
        let color = cloud.colors.as_ref().map(|c| c[i]);
        match format {
            PlyFormat::Ascii => {
                // `{}` prints the shortest text that parses back to the same value, so ASCII round-trips exactly.
                match scalar {
                    PlyScalar::Float => write!(w, "{} {} {}", p[0] as f32, p[1] as f32, p[2] as f32)?,
                    PlyScalar::Double => write!(w, "{} {} {}", p[0], p[1], p[2])?,
                }
                if let Some([r, g, b]) = color {
                    write!(w, " {r} {g} {b}")?;
                }
                writeln!(w)?;
            }
            PlyFormat::BinaryLittleEndian => {
                for &v in p {
                    match scalar {
                        PlyScalar::Float => w.write_all(&(v as f32).to_le_bytes())?,
                        PlyScalar::Double => w.write_all(&v.to_le_bytes())?,
                    }
                }
                if let Some(c) = color {
                    w.write_all(&c)?;
                }
            }
        }
    }
    w.flush()
}

/// Writes `cloud` to the file at `path`.
pub fn save_ply(
    path: impl AsRef<Path>,
    cloud: &PointCloud,
    format: PlyFormat,
    scalar: PlyScalar,
) -> Result<(), PlyError> {
    let path = path.as_ref();
    let file = std::fs::File::create(path).map_err(|source| PlyError::Io { origin: path.to_path_buf(), source })?;
    write_ply(BufWriter::new(file), cloud, format, scalar).map_err(|e| with_origin(e, path))
}

/// Reads a PLY file written by [`save_ply`] (or any file in the supported subset).
pub fn load_ply(path: impl AsRef<Path>) -> Result<PointCloud, PlyError> {
    let path = path.as_ref();
    let file = std::fs::File::open(path).map_err(|source| PlyError::Io { origin: path.to_path_buf(), source })?;
    let len = file.metadata().ok().map(|m| m.len());
    read_impl(BufReader::new(file), path, len)
}

/// Reads PLY from a stream; errors name `<memory>`.
pub fn read_ply<R: BufRead>(r: R) -> Result<PointCloud, PlyError> {
    read_impl(r, &memory(), None)
}

fn with_origin(e: PlyError, path: &Path) -> PlyError {
    let origin = path.to_path_buf();
    match e {
        PlyError::Io { source, .. } => PlyError::Io { origin, source },
        PlyError::Header { line, reason, .. } => PlyError::Header { origin, line, reason },
        PlyError::Data { vertex, line, reason, .. } => PlyError::Data { origin, vertex, line, reason },
        other => other,
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Ty {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Ty {
    fn parse(s: &str) -> Option<Ty> {
        Some(match s {
            "char" | "int8" => Ty::I8,
            "uchar" | "uint8" => Ty::U8,
            "short" | "int16" => Ty::I16,
            "ushort" | "uint16" => Ty::U16,
            "int" | "int32" => Ty::I32,
            "uint" | "uint32" => Ty::U32,
            "float" | "float32" => Ty::F32,
            "double" | "float64" => Ty::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Ty::I8 | Ty::U8 => 1,
            Ty::I16 | Ty::U16 => 2,
            Ty::I32 | Ty::U32 | Ty::F32 => 4,
            Ty::F64 => 8,
        }
    }

    fn decode_le(self, b: &[u8]) -> f64 {
        match self {
            Ty::I8 => b[0] as i8 as f64,
            Ty::U8 => b[0] as f64,
            Ty::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            Ty::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            Ty::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Ty::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Ty::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Ty::F64 => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
        }
    }
}

struct Header {
    format: PlyFormat,
    count: usize,
    props: Vec<(String, Ty)>,
    /// Indices into `props` of x, y, z and of red, green, blue when all three are present.
    xyz: [usize; 3],
    rgb: Option<[usize; 3]>,
    /// Lines consumed by the header, so ASCII data errors can name file lines.
    lines: usize,
}

fn read_header<R: BufRead>(r: &mut R, origin: &Path) -> Result<Header, PlyError> {
    let err = |line: usize, reason: String| PlyError::Header { origin: origin.to_path_buf(), line, reason };
    let mut format = None;
    let mut vertex: Option<(usize, Vec<(String, Ty)>)> = None;
    // Which element the following property lines belong to: true while inside `vertex`.
    let mut in_vertex = false;
    let mut n = 0usize;
    let mut buf = Vec::new();
    loop {
        buf.clear();
        // A header line is short; cap it so that a binary file without newlines is not read whole.
        let got = r
            .by_ref()
            .take(4096)
            .read_until(b'\n', &mut buf)
            .map_err(|source| PlyError::Io { origin: origin.to_path_buf(), source })?;
        n += 1;
        if got == 0 {
            return Err(err(n, "end of file before end_header".into()));
        }
        if buf.last() != Some(&b'\n') {
            return Err(err(n, "header line too long or not terminated".into()));
        }
        let line = std::str::from_utf8(&buf).map_err(|_| err(n, "header is not text".into()))?.trim();
        let words: Vec<&str> = line.split_whitespace().collect();
        if n == 1 {
            if line != "ply" {
                return Err(err(1, "not a PLY file (first line must be `ply`)".into()));
            }
            continue;
        }
        match words.as_slice() {
            [] => {}
            ["comment", ..] | ["obj_info", ..] => {}
            ["format", f, version] => {
                if *version != "1.0" {
                    return Err(err(n, format!("unsupported PLY version {version}")));
                }
                format = Some(match *f {
                    "ascii" => PlyFormat::Ascii,
                    "binary_little_endian" => PlyFormat::BinaryLittleEndian,
                    other => return Err(err(n, format!("unsupported format {other}"))),
                });
            }
            ["element", name, count] => {
                let count: usize = count.parse().map_err(|_| err(n, format!("bad element count {count:?}")))?;
                if *name == "vertex" {
                    if vertex.is_some() {
                        return Err(err(n, "second vertex element".into()));
                    }
                    vertex = Some((count, Vec::new()));
                    in_vertex = true;
                } else if count == 0 {
                    in_vertex = false;
                } else {
                    return Err(err(n, format!("unsupported element {name} (only point clouds are read)")));
                }
            }
            ["property", "list", ..] => {
                if in_vertex {
                    return Err(err(n, "list properties on vertices are not supported".into()));
                }
            }
            ["property", ty, name] => {
                let ty = Ty::parse(ty).ok_or_else(|| err(n, format!("unknown property type {ty}")))?;
                if in_vertex && let Some((_, props)) = vertex.as_mut() {
                    if props.iter().any(|(p, _)| p == name) {
                        return Err(err(n, format!("duplicate property {name}")));
                    }
                    props.push((name.to_string(), ty));
                }
            }
            ["end_header"] => break,
            _ => return Err(err(n, format!("unrecognised header line {line:?}"))),
        }
    }
    let format = format.ok_or_else(|| err(n, "no format line".into()))?;
    let (count, props) = vertex.ok_or_else(|| err(n, "no vertex element".into()))?;
    let find = |name: &str| props.iter().position(|(p, _)| p == name);
    let xyz = match (find("x"), find("y"), find("z")) {
        (Some(x), Some(y), Some(z)) => [x, y, z],
        _ => return Err(err(n, "vertex element lacks x, y or z".into())),
    };
    let rgb = match (find("red"), find("green"), find("blue")) {
        (Some(r), Some(g), Some(b)) => {
            if [r, g, b].iter().any(|&i| props[i].1 != Ty::U8) {
                return Err(err(n, "colour properties must be uchar".into()));
            }
            Some([r, g, b])
        }
        (None, None, None) => None,
        _ => {
            return Err(err(n, "incomplete colour (need red, green and blue)".into()));
        }
    };
    Ok(Header { format, count, props, xyz, rgb, lines: n })
}

fn read_impl<R: BufRead>(mut r: R, origin: &Path, file_len: Option<u64>) -> Result<PointCloud, PlyError> {
    let h = read_header(&mut r, origin)?;
    let data_err = |vertex: usize, line: Option<usize>, reason: String| PlyError::Data {
        origin: origin.to_path_buf(),
        vertex,
        line,
        reason,
    };
    let stride: usize = h.props.iter().map(|(_, t)| t.size()).sum();
    // The count comes from the file: check it against the file size before reserving memory for it.
    if h.format == PlyFormat::BinaryLittleEndian
        && let Some(len) = file_len
        && (h.count as u128) * (stride as u128) > len as u128
    {
        return Err(data_err(0, None, format!("{} vertices do not fit in a {len}-byte file", h.count)));
    }
    let reserve = h.count.min(1 << 20);
    let mut points = Vec::with_capacity(reserve);
    let mut colors = h.rgb.map(|_| Vec::with_capacity(reserve));
    let mut values = vec![0f64; h.props.len()];
    match h.format {
        PlyFormat::BinaryLittleEndian => {
            let mut rec = vec![0u8; stride];
            for i in 0..h.count {
                r.read_exact(&mut rec).map_err(|e| {
                    data_err(i, None, format!("truncated data ({e}); header announces {} vertices", h.count))
                })?;
                let mut off = 0;
                for (k, (_, ty)) in h.props.iter().enumerate() {
                    values[k] = ty.decode_le(&rec[off..off + ty.size()]);
                    off += ty.size();
                }
                push_vertex(&h, &values, &mut points, colors.as_mut());
            }
        }
        PlyFormat::Ascii => {
            let mut line = String::new();
            for i in 0..h.count {
                let lineno = h.lines + i + 1;
                line.clear();
                let got = r.read_line(&mut line).map_err(|e| data_err(i, Some(lineno), format!("unreadable ({e})")))?;
                if got == 0 {
                    return Err(data_err(i, Some(lineno), format!("file ends; header announces {} vertices", h.count)));
                }
                let mut fields = line.split_whitespace();
                for (k, (name, ty)) in h.props.iter().enumerate() {
                    let f =
                        fields.next().ok_or_else(|| data_err(i, Some(lineno), format!("missing value for {name}")))?;
                    values[k] = parse_ascii(f, *ty)
                        .ok_or_else(|| data_err(i, Some(lineno), format!("bad {name} value {f:?}")))?;
                }
                if fields.next().is_some() {
                    return Err(data_err(i, Some(lineno), "more values than properties".into()));
                }
                push_vertex(&h, &values, &mut points, colors.as_mut());
            }
        }
    }
    if let Some(i) = points.iter().position(|p: &[f64; 3]| p.iter().any(|v| !v.is_finite())) {
        return Err(data_err(i, None, "non-finite coordinate".into()));
    }
    Ok(PointCloud { points, colors })
}

fn parse_ascii(f: &str, ty: Ty) -> Option<f64> {
    match ty {
        // A float property's text is the shortest form of an f32: parsing it as f64 would not give that f32.
        Ty::F32 => f.parse::<f32>().ok().map(f64::from),
        Ty::F64 => f.parse::<f64>().ok(),
        Ty::I8 => f.parse::<i8>().ok().map(f64::from),
        Ty::U8 => f.parse::<u8>().ok().map(f64::from),
        Ty::I16 => f.parse::<i16>().ok().map(f64::from),
        Ty::U16 => f.parse::<u16>().ok().map(f64::from),
        Ty::I32 => f.parse::<i32>().ok().map(f64::from),
        Ty::U32 => f.parse::<u32>().ok().map(f64::from),
    }
}

fn push_vertex(h: &Header, values: &[f64], points: &mut Vec<[f64; 3]>, colors: Option<&mut Vec<[u8; 3]>>) {
    points.push(h.xyz.map(|k| values[k]));
    if let (Some(rgb), Some(c)) = (h.rgb, colors) {
        // uchar values were range-checked by the parser (ASCII) or are single bytes (binary).
        c.push(rgb.map(|k| values[k] as u8));
    }
}

/// A distinct colour per robot index (repeating after eight), so merged maps written by different tools
/// colour a robot the same way.
pub fn robot_color(robot: usize) -> [u8; 3] {
    const PALETTE: [[u8; 3]; 8] = [
        [31, 119, 180],
        [255, 127, 14],
        [44, 160, 44],
        [214, 39, 40],
        [148, 103, 189],
        [140, 86, 75],
        [227, 119, 194],
        [23, 190, 207],
    ];
    PALETTE[robot % PALETTE.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_lists_colour_only_when_present() {
        let cloud = PointCloud { points: vec![[1.0, 2.0, 3.0]], colors: None };
        let mut out = Vec::new();
        write_ply(&mut out, &cloud, PlyFormat::Ascii, PlyScalar::Double).unwrap();
        let text = String::from_utf8(out).unwrap();
        assert!(text.starts_with("ply\nformat ascii 1.0\n"));
        assert!(text.contains("element vertex 1\nproperty double x\n"));
        assert!(!text.contains("red"));
        assert!(text.ends_with("end_header\n1 2 3\n"), "{text}");
    }
}
