//! g2o pose-graph files: `VERTEX_SE3:QUAT`, `EDGE_SE3:QUAT`, `VERTEX_SE2`, `EDGE_SE2` and `FIX`.
//!
//! The text format, as g2o writes it:
//! - `VERTEX_SE3:QUAT id x y z qx qy qz qw`: the vertex pose `T_world_vertex`.
//! - `EDGE_SE3:QUAT i j x y z qx qy qz qw I11 I12 .. I16 I22 .. I66`: the measured `T_i_j` and the upper triangle
//!   (row by row) of its 6x6 information matrix, translation first, then rotation.
//! - `VERTEX_SE2 id x y theta`, `EDGE_SE2 i j dx dy dtheta I11 I12 I13 I22 I23 I33`: the same in the plane.
//! - `FIX id [id ...]`: vertices held constant by the optimiser.
//!
//! Ids are unsigned 64-bit integers, so GTSAM `Symbol` keys (a character in the top byte) survive unchanged.
//! Every problem found while reading is an error naming the line: malformed lines, unknown tags, information
//! matrices that are not symmetric positive definite, vertices declared twice, and (for files that declare
//! vertices) edges or FIX lines that refer to vertices that were never declared. Files without any vertex are
//! accepted, because several published benchmarks ship only edges and expect the odometry chain as initial guess.

use std::collections::HashMap;
use std::fmt;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use nalgebra::{
    Isometry2, Isometry3, Matrix3, Matrix6, Quaternion, SMatrix, Translation3, UnitComplex, UnitQuaternion, Vector2,
};

/// Tag of a 3D vertex.
pub const TAG_VERTEX_SE3: &str = "VERTEX_SE3:QUAT";
/// Tag of a 3D relative-pose edge.
pub const TAG_EDGE_SE3: &str = "EDGE_SE3:QUAT";
/// Tag of a planar vertex.
pub const TAG_VERTEX_SE2: &str = "VERTEX_SE2";
/// Tag of a planar relative-pose edge.
pub const TAG_EDGE_SE2: &str = "EDGE_SE2";
/// Tag of a list of fixed vertices.
pub const TAG_FIX: &str = "FIX";

/// What is wrong with one line of a g2o file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LineError {
    #[error("unknown tag {0:?} (supported: VERTEX_SE3:QUAT, EDGE_SE3:QUAT, VERTEX_SE2, EDGE_SE2, FIX)")]
    UnknownTag(String),
    #[error("{tag} needs {expected} values after the tag, found {found}")]
    FieldCount { tag: &'static str, expected: usize, found: usize },
    #[error("{tag}: value {index} ({text:?}) is not {what}")]
    BadValue { tag: &'static str, index: usize, text: String, what: &'static str },
    #[error("{tag}: quaternion has (near) zero norm")]
    ZeroQuaternion { tag: &'static str },
    #[error("{tag}: information matrix is not positive definite")]
    NotPositiveDefinite { tag: &'static str },
    #[error("vertex {id} is declared twice (first on line {first_line})")]
    DuplicateVertex { id: u64, first_line: usize },
    #[error("edge connects vertex {0} to itself")]
    SelfEdge(u64),
    #[error("refers to vertex {0}, which is never declared")]
    Dangling(u64),
    #[error("{tag} refers to vertex {id}, which is declared as a {vertex_tag}")]
    KindMismatch { tag: &'static str, id: u64, vertex_tag: &'static str },
}

/// Error reading or writing a g2o file.
#[derive(Debug, thiserror::Error)]
pub enum G2oError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: io::Error },
    #[error("{}line {line}: {kind}", file_prefix(file))]
    Line { file: Option<PathBuf>, line: usize, kind: LineError },
}

fn file_prefix(file: &Option<PathBuf>) -> String {
    file.as_ref().map(|p| format!("{}: ", p.display())).unwrap_or_default()
}

impl G2oError {
    /// The offending line's problem, if this is a content error.
    pub fn line_error(&self) -> Option<(usize, &LineError)> {
        match self {
            G2oError::Line { line, kind, .. } => Some((*line, kind)),
            G2oError::Io { .. } => None,
        }
    }

    /// Attaches a file name to a content error (parsing works on text and does not know it).
    pub fn in_file(self, path: &Path) -> Self {
        match self {
            G2oError::Line { file: None, line, kind } => G2oError::Line { file: Some(path.to_path_buf()), line, kind },
            other => other,
        }
    }
}

fn line_err(line: usize, kind: LineError) -> G2oError {
    G2oError::Line { file: None, line, kind }
}

/// Pose of a vertex, `T_world_vertex`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pose {
    Se2(Isometry2<f64>),
    Se3(Isometry3<f64>),
}

impl Pose {
    fn tag(&self) -> &'static str {
        match self {
            Pose::Se2(_) => TAG_VERTEX_SE2,
            Pose::Se3(_) => TAG_VERTEX_SE3,
        }
    }
}

/// A relative-pose measurement `T_from_to` with its information matrix in g2o's ordering
/// (translation first, then rotation).
#[derive(Debug, Clone, Copy, PartialEq)]
#[allow(clippy::large_enum_variant)] // plain values, read once per line; boxing would only add allocations
pub enum Measurement {
    Se2 { t_from_to: Isometry2<f64>, information: Matrix3<f64> },
    Se3 { t_from_to: Isometry3<f64>, information: Matrix6<f64> },
}

impl Measurement {
    fn tag(&self) -> &'static str {
        match self {
            Measurement::Se2 { .. } => TAG_EDGE_SE2,
            Measurement::Se3 { .. } => TAG_EDGE_SE3,
        }
    }

    fn vertex_tag(&self) -> &'static str {
        match self {
            Measurement::Se2 { .. } => TAG_VERTEX_SE2,
            Measurement::Se3 { .. } => TAG_VERTEX_SE3,
        }
    }
}

/// A vertex and the line it was read from (0 when built in memory).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vertex {
    pub id: u64,
    pub t_world_vertex: Pose,
    pub line: usize,
}

/// An edge `from -> to` and the line it was read from (0 when built in memory).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Edge {
    pub from: u64,
    pub to: u64,
    pub measurement: Measurement,
    pub line: usize,
}

/// A fixed vertex id and the line of its FIX statement (0 when built in memory).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fixed {
    pub id: u64,
    pub line: usize,
}

/// Content of a g2o file, in file order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct G2oGraph {
    pub vertices: Vec<Vertex>,
    pub edges: Vec<Edge>,
    pub fixed: Vec<Fixed>,
}

struct Fields<'a> {
    tag: &'static str,
    values: Vec<&'a str>,
}

impl<'a> Fields<'a> {
    fn new(tag: &'static str, values: Vec<&'a str>, expected: usize) -> Result<Self, LineError> {
        if values.len() != expected {
            return Err(LineError::FieldCount { tag, expected, found: values.len() });
        }
        Ok(Self { tag, values })
    }

    fn id(&self, index: usize) -> Result<u64, LineError> {
        let text = self.values[index];
        text.parse::<u64>().map_err(|_| LineError::BadValue {
            tag: self.tag,
            index: index + 1,
            text: text.to_string(),
            what: "a non-negative integer id",
        })
    }

    fn num(&self, index: usize) -> Result<f64, LineError> {
        let text = self.values[index];
        match text.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(LineError::BadValue {
                tag: self.tag,
                index: index + 1,
                text: text.to_string(),
                what: "a finite number",
            }),
        }
    }

    fn quaternion(&self, first: usize) -> Result<UnitQuaternion<f64>, LineError> {
        let (x, y, z, w) = (self.num(first)?, self.num(first + 1)?, self.num(first + 2)?, self.num(first + 3)?);
        let q = Quaternion::new(w, x, y, z);
        let norm = q.norm();
        if norm < 1e-9 {
            return Err(LineError::ZeroQuaternion { tag: self.tag });
        }
        // Leave already-normalised quaternions bit-identical so that write/read round trips are exact.
        if (norm - 1.0).abs() <= 4.0 * f64::EPSILON {
            Ok(UnitQuaternion::new_unchecked(q))
        } else {
            Ok(UnitQuaternion::new_unchecked(q / norm))
        }
    }

    fn isometry3(&self, first: usize) -> Result<Isometry3<f64>, LineError> {
        let t = Translation3::new(self.num(first)?, self.num(first + 1)?, self.num(first + 2)?);
        Ok(Isometry3::from_parts(t, self.quaternion(first + 3)?))
    }

    fn isometry2(&self, first: usize) -> Result<Isometry2<f64>, LineError> {
        Ok(Isometry2::from_parts(
            Vector2::new(self.num(first)?, self.num(first + 1)?).into(),
            UnitComplex::new(self.num(first + 2)?),
        ))
    }

    fn information<const D: usize>(&self, first: usize) -> Result<SMatrix<f64, D, D>, LineError> {
        let mut m = SMatrix::<f64, D, D>::zeros();
        let mut k = first;
        for r in 0..D {
            for c in r..D {
                let v = self.num(k)?;
                m[(r, c)] = v;
                m[(c, r)] = v;
                k += 1;
            }
        }
        if m.cholesky().is_none() {
            return Err(LineError::NotPositiveDefinite { tag: self.tag });
        }
        Ok(m)
    }
}

#[allow(clippy::large_enum_variant)]
enum Statement {
    Vertex(u64, Pose),
    Edge(u64, u64, Measurement),
    Fix(Vec<u64>),
}

fn parse_statement(tag: &str, values: Vec<&str>) -> Result<Statement, LineError> {
    match tag {
        TAG_VERTEX_SE3 => {
            let f = Fields::new(TAG_VERTEX_SE3, values, 8)?;
            Ok(Statement::Vertex(f.id(0)?, Pose::Se3(f.isometry3(1)?)))
        }
        TAG_VERTEX_SE2 => {
            let f = Fields::new(TAG_VERTEX_SE2, values, 4)?;
            Ok(Statement::Vertex(f.id(0)?, Pose::Se2(f.isometry2(1)?)))
        }
        TAG_EDGE_SE3 => {
            let f = Fields::new(TAG_EDGE_SE3, values, 2 + 7 + 21)?;
            let m = Measurement::Se3 { t_from_to: f.isometry3(2)?, information: f.information::<6>(9)? };
            Ok(Statement::Edge(f.id(0)?, f.id(1)?, m))
        }
        TAG_EDGE_SE2 => {
            let f = Fields::new(TAG_EDGE_SE2, values, 2 + 3 + 6)?;
            let m = Measurement::Se2 { t_from_to: f.isometry2(2)?, information: f.information::<3>(5)? };
            Ok(Statement::Edge(f.id(0)?, f.id(1)?, m))
        }
        TAG_FIX => {
            if values.is_empty() {
                return Err(LineError::FieldCount { tag: TAG_FIX, expected: 1, found: 0 });
            }
            let n = values.len();
            let f = Fields::new(TAG_FIX, values, n)?;
            Ok(Statement::Fix((0..n).map(|i| f.id(i)).collect::<Result<_, _>>()?))
        }
        other => Err(LineError::UnknownTag(other.to_string())),
    }
}

impl G2oGraph {
    /// Parses g2o text. Checks every line on its own and duplicate vertices; references between lines are
    /// checked by [`G2oGraph::check_references`] (separately, because multi-robot graphs split over several files
    /// refer to vertices of other files).
    pub fn parse(text: &str) -> Result<Self, G2oError> {
        let mut graph = G2oGraph::default();
        let mut first_line: HashMap<u64, usize> = HashMap::new();
        for (index, raw) in text.lines().enumerate() {
            let line = index + 1;
            let content = raw.split('#').next().unwrap_or("").trim();
            let mut tokens = content.split_whitespace();
            let Some(tag) = tokens.next() else { continue };
            match parse_statement(tag, tokens.collect()).map_err(|k| line_err(line, k))? {
                Statement::Vertex(id, pose) => {
                    if let Some(&first) = first_line.get(&id) {
                        return Err(line_err(line, LineError::DuplicateVertex { id, first_line: first }));
                    }
                    first_line.insert(id, line);
                    graph.vertices.push(Vertex { id, t_world_vertex: pose, line });
                }
                Statement::Edge(from, to, measurement) => {
                    if from == to {
                        return Err(line_err(line, LineError::SelfEdge(from)));
                    }
                    graph.edges.push(Edge { from, to, measurement, line });
                }
                Statement::Fix(ids) => graph.fixed.extend(ids.into_iter().map(|id| Fixed { id, line })),
            }
        }
        Ok(graph)
    }

    /// Reads and checks a file: [`G2oGraph::parse`] plus [`G2oGraph::check_references`]; errors name the file.
    pub fn read(path: &Path) -> Result<Self, G2oError> {
        let text = std::fs::read_to_string(path).map_err(|source| G2oError::Io { path: path.to_path_buf(), source })?;
        let graph = Self::parse(&text).map_err(|e| e.in_file(path))?;
        graph.check_references().map_err(|e| e.in_file(path))?;
        Ok(graph)
    }

    /// Checks that every edge and FIX line refers to a declared vertex of the matching kind (SE(2) edges to
    /// SE(2) vertices, SE(3) to SE(3)). A graph without any vertex passes: its poses are to be initialised
    /// from the edges.
    pub fn check_references(&self) -> Result<(), G2oError> {
        if self.vertices.is_empty() {
            return Ok(());
        }
        let kinds: HashMap<u64, &'static str> = self.vertices.iter().map(|v| (v.id, v.t_world_vertex.tag())).collect();
        for e in &self.edges {
            for id in [e.from, e.to] {
                match kinds.get(&id) {
                    None => return Err(line_err(e.line, LineError::Dangling(id))),
                    Some(&vertex_tag) if vertex_tag != e.measurement.vertex_tag() => {
                        return Err(line_err(
                            e.line,
                            LineError::KindMismatch { tag: e.measurement.tag(), id, vertex_tag },
                        ));
                    }
                    Some(_) => {}
                }
            }
        }
        for f in &self.fixed {
            if !kinds.contains_key(&f.id) {
                return Err(line_err(f.line, LineError::Dangling(f.id)));
            }
        }
        Ok(())
    }

    /// Writes the graph as g2o text: vertices, then edges, then one FIX line. Numbers are printed with the
    /// shortest representation that reads back to the same `f64`.
    pub fn write<W: Write>(&self, mut w: W) -> io::Result<()> {
        for v in &self.vertices {
            writeln!(w, "{} {} {}", v.t_world_vertex.tag(), v.id, PoseText(&v.t_world_vertex))?;
        }
        for e in &self.edges {
            write!(w, "{} {} {} ", e.measurement.tag(), e.from, e.to)?;
            match &e.measurement {
                Measurement::Se2 { t_from_to, information } => {
                    write!(w, "{}", PoseText(&Pose::Se2(*t_from_to)))?;
                    write_upper(&mut w, information)?;
                }
                Measurement::Se3 { t_from_to, information } => {
                    write!(w, "{}", PoseText(&Pose::Se3(*t_from_to)))?;
                    write_upper(&mut w, information)?;
                }
            }
            writeln!(w)?;
        }
        if !self.fixed.is_empty() {
            write!(w, "{TAG_FIX}")?;
            for f in &self.fixed {
                write!(w, " {}", f.id)?;
            }
            writeln!(w)?;
        }
        Ok(())
    }

    /// Writes the graph to a file (see [`G2oGraph::write`]).
    pub fn write_file(&self, path: &Path) -> Result<(), G2oError> {
        let io_err = |source| G2oError::Io { path: path.to_path_buf(), source };
        let file = std::fs::File::create(path).map_err(io_err)?;
        let mut w = io::BufWriter::new(file);
        self.write(&mut w).map_err(io_err)?;
        w.flush().map_err(io_err)
    }
}

fn write_upper<W: Write, const D: usize>(w: &mut W, m: &SMatrix<f64, D, D>) -> io::Result<()> {
    for r in 0..D {
        for c in r..D {
            write!(w, " {}", m[(r, c)])?;
        }
    }
    Ok(())
}

struct PoseText<'a>(&'a Pose);

impl fmt::Display for PoseText<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Pose::Se2(p) => write!(f, "{} {} {}", p.translation.x, p.translation.y, p.rotation.angle()),
            Pose::Se3(p) => {
                let (t, q) = (&p.translation, p.rotation.quaternion());
                write!(f, "{} {} {} {} {} {} {}", t.x, t.y, t.z, q.i, q.j, q.k, q.w)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    const INFO6: &str = "10000 1 1 1 1 1 10000 2 2 2 2 10000 3 3 3 400 4 4 400 5 400";

    fn se3_text() -> String {
        format!(
            "# a comment line\n\
             VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\n\
             VERTEX_SE3:QUAT 1 1.001367 0.015390 0.004948 0.190253 0.283162 -0.392318 0.854230\n\
             \n\
             VERTEX_SE3:QUAT 7061644215716937730 1 2 3 0 0 0 2  # unnormalised\n\
             EDGE_SE3:QUAT 0 1 1.001367 0.015390 0.004948 0.190253 0.283162 -0.392318 0.854230 {INFO6}\n\
             EDGE_SE3:QUAT 1 7061644215716937730 0.5 0.1 -0.2 0 0 0.1 1 {INFO6}\n\
             FIX 0\n"
        )
    }

    #[test]
    fn reads_se3_vertices_edges_and_fix() {
        let g = G2oGraph::parse(&se3_text()).unwrap();
        g.check_references().unwrap();
        assert_eq!(g.vertices.len(), 3);
        assert_eq!(g.edges.len(), 2);
        assert_eq!(g.fixed, vec![Fixed { id: 0, line: 8 }]);
        assert_eq!(g.vertices[2].id, 7061644215716937730);
        assert_eq!(g.vertices[2].line, 5);
        let Pose::Se3(p) = g.vertices[2].t_world_vertex else { panic!("not SE3") };
        assert_eq!(p.translation.vector, Vector3::new(1.0, 2.0, 3.0));
        assert!((p.rotation.quaternion().norm() - 1.0).abs() < 1e-15);
        let Measurement::Se3 { information, t_from_to } = g.edges[0].measurement else { panic!("not SE3") };
        // Upper triangle row by row, mirrored: (0,1)=1, (1,2)=2, (3,4)=4, (4,5)=5.
        assert_eq!(information[(0, 0)], 10000.0);
        assert_eq!(information[(1, 0)], 1.0);
        assert_eq!(information[(2, 1)], 2.0);
        assert_eq!(information[(4, 3)], 4.0);
        assert_eq!(information[(5, 4)], 5.0);
        assert_eq!(information[(5, 5)], 400.0);
        assert_eq!(information, information.transpose());
        assert!((t_from_to.translation.x - 1.001367).abs() < 1e-15);
    }

    #[test]
    fn reads_se2_with_g2o_information_order() {
        let text = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0.5 -0.3\nEDGE_SE2 0 1 1 0.5 -0.3 11 1 2 22 3 33\n";
        let g = G2oGraph::parse(text).unwrap();
        let Measurement::Se2 { information, t_from_to } = g.edges[0].measurement else { panic!("not SE2") };
        assert_eq!(information, Matrix3::new(11.0, 1.0, 2.0, 1.0, 22.0, 3.0, 2.0, 3.0, 33.0));
        assert!((t_from_to.rotation.angle() + 0.3).abs() < 1e-15);
    }

    fn assert_same(a: &G2oGraph, b: &G2oGraph) {
        assert_eq!(a.vertices.len(), b.vertices.len());
        assert_eq!(a.edges.len(), b.edges.len());
        assert_eq!(a.fixed.iter().map(|f| f.id).collect::<Vec<_>>(), b.fixed.iter().map(|f| f.id).collect::<Vec<_>>());
        let close = |x: &Pose, y: &Pose| match (x, y) {
            (Pose::Se3(p), Pose::Se3(q)) => (p.to_homogeneous() - q.to_homogeneous()).abs().max() < 1e-15,
            (Pose::Se2(p), Pose::Se2(q)) => (p.to_homogeneous() - q.to_homogeneous()).abs().max() < 1e-15,
            _ => false,
        };
        for (v, w) in a.vertices.iter().zip(&b.vertices) {
            assert_eq!(v.id, w.id);
            assert!(close(&v.t_world_vertex, &w.t_world_vertex), "{v:?} vs {w:?}");
        }
        for (e, f) in a.edges.iter().zip(&b.edges) {
            assert_eq!((e.from, e.to), (f.from, f.to));
            match (&e.measurement, &f.measurement) {
                (
                    Measurement::Se3 { t_from_to: p, information: i },
                    Measurement::Se3 { t_from_to: q, information: j },
                ) => {
                    assert!(close(&Pose::Se3(*p), &Pose::Se3(*q)));
                    assert_eq!(i, j);
                }
                (
                    Measurement::Se2 { t_from_to: p, information: i },
                    Measurement::Se2 { t_from_to: q, information: j },
                ) => {
                    assert!(close(&Pose::Se2(*p), &Pose::Se2(*q)));
                    assert_eq!(i, j);
                }
                _ => panic!("edge kind changed"),
            }
        }
    }

    #[test]
    fn se3_round_trip() {
        let g = G2oGraph::parse(&se3_text()).unwrap();
        let mut out = Vec::new();
        g.write(&mut out).unwrap();
        let text = String::from_utf8(out).unwrap();
        let h = G2oGraph::parse(&text).unwrap();
        assert_same(&g, &h);
        // A second cycle reproduces the text exactly: nothing drifts.
        let mut again = Vec::new();
        h.write(&mut again).unwrap();
        assert_eq!(text, String::from_utf8(again).unwrap());
    }

    #[test]
    fn se2_round_trip_through_a_file() {
        let mut g = G2oGraph::default();
        for i in 0..5u64 {
            let a = 0.7 * i as f64 - 1.3;
            g.vertices.push(Vertex {
                id: i,
                t_world_vertex: Pose::Se2(Isometry2::new(Vector2::new(i as f64 * 0.3, -1.0 / (i + 1) as f64), a)),
                line: 0,
            });
        }
        for i in 0..4u64 {
            let info = Matrix3::new(50.0, 1.5, -0.25, 1.5, 40.0, 0.125, -0.25, 0.125, 900.0);
            g.edges.push(Edge {
                from: i,
                to: i + 1,
                measurement: Measurement::Se2 {
                    t_from_to: Isometry2::new(Vector2::new(0.3, 0.1), 0.7),
                    information: info,
                },
                line: 0,
            });
        }
        g.fixed.push(Fixed { id: 0, line: 0 });
        let dir = std::env::temp_dir().join(format!("af-g2o-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("se2.g2o");
        g.write_file(&path).unwrap();
        let h = G2oGraph::read(&path).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_same(&g, &h);
        assert_eq!(h.vertices[3].line, 4);
        assert_eq!(h.fixed[0].line, 10);
    }

    fn error_of(text: &str) -> (usize, LineError) {
        let err = G2oGraph::parse(text).and_then(|g| g.check_references().map(|_| g)).unwrap_err();
        let (line, kind) = err.line_error().expect("content error");
        (line, kind.clone())
    }

    #[test]
    fn malformed_lines_name_their_line() {
        let ok = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\n";
        let (line, kind) = error_of(&format!("{ok}EDGE_SE2 0 1 1 0 0 1 0 0 1 0\n"));
        assert_eq!(line, 3);
        assert_eq!(kind, LineError::FieldCount { tag: TAG_EDGE_SE2, expected: 11, found: 10 });
        let (line, kind) = error_of(&format!("{ok}\n\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1 7\n"));
        assert_eq!(line, 5);
        assert!(matches!(kind, LineError::FieldCount { found: 12, .. }));
        let (line, kind) = error_of(&format!("{ok}EDGE_SE2 0 1 1 zero 0 1 0 0 1 0 1\n"));
        assert_eq!(line, 3);
        assert_eq!(
            kind,
            LineError::BadValue { tag: TAG_EDGE_SE2, index: 4, text: "zero".into(), what: "a finite number" }
        );
        let (line, kind) = error_of("VERTEX_SE2 -4 0 0 0\n");
        assert_eq!(line, 1);
        assert!(matches!(kind, LineError::BadValue { index: 1, .. }));
        let (_, kind) = error_of("VERTEX_SE2 0 0 nan 0\n");
        assert!(matches!(kind, LineError::BadValue { index: 3, .. }));
        let (line, kind) = error_of("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 0\n");
        assert_eq!((line, kind), (1, LineError::ZeroQuaternion { tag: TAG_VERTEX_SE3 }));
        let (line, kind) = error_of("FIX\n");
        assert_eq!(line, 1);
        assert!(matches!(kind, LineError::FieldCount { tag: TAG_FIX, .. }));
    }

    #[test]
    fn unknown_tags_are_rejected() {
        let (line, kind) = error_of("VERTEX_SE2 0 0 0 0\nPARAMS_SE3OFFSET 0 0 0 0 0 0 0 1\n");
        assert_eq!((line, kind), (2, LineError::UnknownTag("PARAMS_SE3OFFSET".into())));
    }

    #[test]
    fn information_must_be_positive_definite() {
        let v = "VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nVERTEX_SE3:QUAT 1 1 0 0 0 0 0 1\n";
        let bad = [
            "1 0 0 0 0 0 1 0 0 0 0 1 0 0 0 1 0 0 1 0 0",  // singular: last diagonal zero
            "1 0 0 0 0 0 1 0 0 0 0 1 0 0 0 1 0 0 1 0 -3", // negative diagonal
            "1 2 0 0 0 0 1 0 0 0 0 1 0 0 0 1 0 0 1 0 1",  // indefinite 2x2 block
        ];
        for info in bad {
            let (line, kind) = error_of(&format!("{v}EDGE_SE3:QUAT 0 1 1 0 0 0 0 0 1 {info}\n"));
            assert_eq!((line, kind), (3, LineError::NotPositiveDefinite { tag: TAG_EDGE_SE3 }));
        }
        let (line, kind) = error_of("EDGE_SE2 0 1 1 0 0 1 0 0 -1 0 1\n");
        assert_eq!((line, kind), (1, LineError::NotPositiveDefinite { tag: TAG_EDGE_SE2 }));
    }

    #[test]
    fn references_are_checked() {
        let v = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\n";
        let e = "1 0 0 1 0 0 1 0 1";
        assert_eq!(error_of(&format!("{v}EDGE_SE2 0 2 {e}\n")), (3, LineError::Dangling(2)));
        assert_eq!(error_of(&format!("{v}EDGE_SE2 1 1 {e}\n")), (3, LineError::SelfEdge(1)));
        assert_eq!(error_of(&format!("{v}FIX 0 5\n")), (3, LineError::Dangling(5)));
        assert_eq!(
            error_of(&format!("{v}VERTEX_SE2 1 0 0 0\n")),
            (3, LineError::DuplicateVertex { id: 1, first_line: 2 })
        );
        let mixed = format!("{v}VERTEX_SE3:QUAT 2 0 0 0 0 0 0 1\nEDGE_SE2 1 2 {e}\n");
        assert_eq!(
            error_of(&mixed),
            (4, LineError::KindMismatch { tag: TAG_EDGE_SE2, id: 2, vertex_tag: TAG_VERTEX_SE3 })
        );
        // Edge-only files are fine: the optimiser chains odometry for the initial guess.
        let edges_only = G2oGraph::parse(&format!("EDGE_SE2 0 1 {e}\nEDGE_SE2 1 2 {e}\n")).unwrap();
        edges_only.check_references().unwrap();
    }

    #[test]
    fn errors_name_the_file() {
        let dir = std::env::temp_dir().join(format!("af-g2o-err-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.g2o");
        std::fs::write(&path, "VERTEX_SE2 0 0 0 0\nVERTEX_XY 1 0 0\n").unwrap();
        let msg = G2oGraph::read(&path).unwrap_err().to_string();
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(msg.contains("bad.g2o: line 2: unknown tag \"VERTEX_XY\""), "{msg}");
        let missing = G2oGraph::read(Path::new("/nonexistent/x.g2o")).unwrap_err();
        assert!(matches!(missing, G2oError::Io { .. }));
    }

    #[test]
    fn reads_every_published_benchmark() {
        let files = [
            ("posegraph/sphere2500.g2o", 2500, 4949),
            ("posegraph/parking-garage.g2o", 1661, 6275),
            ("posegraph/smallGrid3D.g2o", 125, 297),
            ("posegraph/tinyGrid3D.g2o", 9, 11),
            ("posegraph/intel.g2o", 1728, 2512),
            ("posegraph/MIT.g2o", 808, 827),
            ("posegraph/M3500.g2o", 3500, 5453),
        ];
        for (rel, nv, ne) in files {
            let Some(path) = crate::data::data_path(rel) else {
                return;
            };
            let g = G2oGraph::read(&path).unwrap();
            assert_eq!((g.vertices.len(), g.edges.len()), (nv, ne), "{rel}");
            // Writing and reading back the published graphs changes nothing.
            let mut out = Vec::new();
            g.write(&mut out).unwrap();
            assert_same(&g, &G2oGraph::parse(std::str::from_utf8(&out).unwrap()).unwrap());
        }
    }
}
