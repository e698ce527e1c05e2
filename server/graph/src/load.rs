//! Reading graphs from g2o files, folders of per-robot g2o files and Kimera-Multi CSV folders, and writing the
//! optimised graph back as g2o.
//!
//! Node keys come from the g2o ids ([`NodeKey::from_g2o_id`]); files keep their original ids on output. An edge
//! from `(robot, epoch, seq)` to `(robot, epoch, seq + 1)` is odometry and marked as a known inlier (Kimera CSV
//! files say so explicitly). Files without any vertex get the odometry-chain initial guess of [`crate::init`].

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use af_common::g2o::{self, G2oError, G2oGraph, LineError, Measurement, Pose};
use af_common::kimera::{self, KimeraError};
use nalgebra::Isometry3;

use crate::GraphError;
use crate::graph::{Edge, PoseGraph, PoseGraph2, PoseGraph3};
use crate::init::initialize_from_edges;
use crate::key::{KeyError, NodeKey};
use crate::lie::GraphPose;

/// Error loading or saving a graph.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error(transparent)]
    G2o(#[from] G2oError),
    #[error(transparent)]
    Kimera(#[from] KimeraError),
    #[error("{}: line {line}: {source}", file.display())]
    Key { file: PathBuf, line: usize, source: KeyError },
    #[error("{}: line {line}: {source}", file.display())]
    Graph { file: PathBuf, line: usize, source: GraphError },
    #[error("{}: line {line}: {what} in a graph that started with {first} (SE(2) and SE(3) cannot be mixed)", file.display())]
    MixedDimensions { file: PathBuf, line: usize, what: &'static str, first: &'static str },
    #[error("{}: line {line}: vertex {id} was already declared in {} line {first_line}", file.display(), first_file.display())]
    DuplicateVertex { file: PathBuf, line: usize, id: u64, first_file: PathBuf, first_line: usize },
    #[error("{}: no vertices and no edges", path.display())]
    Empty { path: PathBuf },
    #[error("{}: neither a g2o file nor a folder of .g2o files or robot*/measurements.csv", path.display())]
    NotAGraph { path: PathBuf },
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
}

/// A graph of either dimension.
#[derive(Debug, Clone)]
pub enum AnyGraph {
    Se2(PoseGraph2),
    Se3(PoseGraph3),
}

impl AnyGraph {
    pub fn num_nodes(&self) -> usize {
        match self {
            AnyGraph::Se2(g) => g.num_nodes(),
            AnyGraph::Se3(g) => g.num_nodes(),
        }
    }

    pub fn num_edges(&self) -> usize {
        match self {
            AnyGraph::Se2(g) => g.num_edges(),
            AnyGraph::Se3(g) => g.num_edges(),
        }
    }
}

/// Where an edge was read from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Source {
    pub file: PathBuf,
    pub line: usize,
}

/// A loaded graph with the ids and origins needed to report on it and write it back.
#[derive(Debug, Clone)]
pub struct LoadedGraph {
    pub graph: AnyGraph,
    /// g2o id of every node (by node index): the file's id, or the GTSAM Symbol id of the key for CSV input.
    pub ids: Vec<u64>,
    /// Origin of every edge (by edge index).
    pub sources: Vec<Source>,
    /// False when no file had vertices and the poses are the odometry-chain initial guess.
    pub had_vertices: bool,
    /// Edges dropped because another file listed the same measurement.
    pub duplicates_dropped: usize,
}

/// Loads a g2o file, a folder of g2o files (one per robot, as distributed-mapper writes them; inter-robot
/// edges listed by both robots are kept once) or a Kimera-Multi CSV folder.
pub fn load(path: &Path) -> Result<LoadedGraph, LoadError> {
    if !path.exists() {
        let source = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or folder");
        return Err(LoadError::Io { path: path.to_path_buf(), source });
    }
    if path.is_file() {
        let g = G2oGraph::parse(&read_text(path)?).map_err(|e| e.in_file(path))?;
        return from_g2o(vec![(path.to_path_buf(), g)], path);
    }
    if !path.is_dir() {
        return Err(LoadError::NotAGraph { path: path.to_path_buf() });
    }
    if kimera::is_folder(path) {
        return from_kimera(path);
    }
    let entries = std::fs::read_dir(path).map_err(|source| LoadError::Io { path: path.to_path_buf(), source })?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "g2o"))
        .collect();
    if files.is_empty() {
        return Err(LoadError::NotAGraph { path: path.to_path_buf() });
    }
    files.sort();
    let mut parts = Vec::with_capacity(files.len());
    for f in files {
        let g = G2oGraph::parse(&read_text(&f)?).map_err(|e| e.in_file(&f))?;
        parts.push((f, g));
    }
    from_g2o(parts, path)
}

fn read_text(path: &Path) -> Result<String, LoadError> {
    std::fs::read_to_string(path).map_err(|source| LoadError::G2o(G2oError::Io { path: path.to_path_buf(), source }))
}

fn line_error(file: &Path, line: usize, kind: LineError) -> LoadError {
    LoadError::G2o(G2oError::Line { file: Some(file.to_path_buf()), line, kind })
}

fn key_of(id: u64, file: &Path, line: usize) -> Result<NodeKey, LoadError> {
    NodeKey::from_g2o_id(id).map_err(|source| LoadError::Key { file: file.to_path_buf(), line, source })
}

/// Consecutive keyframes of one robot epoch.
fn is_odometry(from: NodeKey, to: NodeKey) -> bool {
    from.robot == to.robot && from.epoch == to.epoch && to.seq == from.seq + 1
}

struct Builder<P, const D: usize> {
    graph: PoseGraph<P, D>,
    ids: Vec<u64>,
    sources: Vec<Source>,
}

impl<P: GraphPose<D>, const D: usize> Builder<P, D> {
    fn new() -> Self {
        Self { graph: PoseGraph::new(), ids: Vec::new(), sources: Vec::new() }
    }

    fn node(&mut self, key: NodeKey, id: u64, pose: P, file: &Path, line: usize) -> Result<(), LoadError> {
        self.graph.add_node(key, pose).map_err(|source| LoadError::Graph { file: file.to_path_buf(), line, source })?;
        self.ids.push(id);
        Ok(())
    }

    fn edge(&mut self, edge: Edge<P, D>, file: &Path, line: usize) -> Result<(), LoadError> {
        self.graph.add_edge(edge).map_err(|source| LoadError::Graph { file: file.to_path_buf(), line, source })?;
        self.sources.push(Source { file: file.to_path_buf(), line });
        Ok(())
    }
}

fn kind_name(m: &Measurement) -> &'static str {
    match m {
        Measurement::Se2 { .. } => "an SE(2) edge",
        Measurement::Se3 { .. } => "an SE(3) edge",
    }
}

fn from_g2o(parts: Vec<(PathBuf, G2oGraph)>, path: &Path) -> Result<LoadedGraph, LoadError> {
    // The dimension is that of the first vertex or, in edge-only graphs, the first edge.
    let first = parts.iter().find_map(|(_, g)| g.vertices.first().map(|v| matches!(v.t_world_vertex, Pose::Se3(_))));
    let first = first.or_else(|| {
        parts.iter().find_map(|(_, g)| g.edges.first().map(|e| matches!(e.measurement, Measurement::Se3 { .. })))
    });
    let Some(is_3d) = first else {
        return Err(LoadError::Empty { path: path.to_path_buf() });
    };
    if is_3d {
        let (graph, rest) = build_g2o::<Isometry3<f64>, 6>(
            &parts,
            true,
            |p| match p {
                Pose::Se3(p) => Some(*p),
                Pose::Se2(_) => None,
            },
            |m| match m {
                Measurement::Se3 { t_from_to, information } => Some((*t_from_to, *information)),
                Measurement::Se2 { .. } => None,
            },
        )?;
        Ok(LoadedGraph { graph: AnyGraph::Se3(graph), ..rest })
    } else {
        let (graph, rest) = build_g2o::<nalgebra::Isometry2<f64>, 3>(
            &parts,
            false,
            |p| match p {
                Pose::Se2(p) => Some(*p),
                Pose::Se3(_) => None,
            },
            |m| match m {
                Measurement::Se2 { t_from_to, information } => Some((*t_from_to, *information)),
                Measurement::Se3 { .. } => None,
            },
        )?;
        Ok(LoadedGraph { graph: AnyGraph::Se2(graph), ..rest })
    }
}

type MeasurementOf<P, const D: usize> = (P, nalgebra::SMatrix<f64, D, D>);

fn build_g2o<P: GraphPose<D>, const D: usize>(
    parts: &[(PathBuf, G2oGraph)],
    is_3d: bool,
    pose_of: impl Fn(&Pose) -> Option<P>,
    measurement_of: impl Fn(&Measurement) -> Option<MeasurementOf<P, D>>,
) -> Result<(PoseGraph<P, D>, LoadedGraph), LoadError> {
    let first = if is_3d { "SE(3)" } else { "SE(2)" };
    let mut b = Builder::<P, D>::new();
    let mut vertex_line: HashMap<u64, (usize, usize)> = HashMap::new();
    for (f, (file, g)) in parts.iter().enumerate() {
        for v in &g.vertices {
            let Some(pose) = pose_of(&v.t_world_vertex) else {
                let what = if is_3d { "an SE(2) vertex" } else { "an SE(3) vertex" };
                return Err(LoadError::MixedDimensions { file: file.clone(), line: v.line, what, first });
            };
            if let Some(&(pf, pl)) = vertex_line.get(&v.id) {
                // parse() already rejects duplicates within one file.
                return Err(LoadError::DuplicateVertex {
                    file: file.clone(),
                    line: v.line,
                    id: v.id,
                    first_file: parts[pf].0.clone(),
                    first_line: pl,
                });
            }
            vertex_line.insert(v.id, (f, v.line));
            b.node(key_of(v.id, file, v.line)?, v.id, pose, file, v.line)?;
        }
    }
    let had_vertices = !vertex_line.is_empty();
    if !had_vertices {
        // Nodes are every id the edges mention, in key order.
        let mut ids: Vec<(NodeKey, u64, usize, usize)> = Vec::new();
        let mut seen = HashSet::new();
        for (f, (file, g)) in parts.iter().enumerate() {
            for e in &g.edges {
                for id in [e.from, e.to] {
                    if seen.insert(id) {
                        ids.push((key_of(id, file, e.line)?, id, f, e.line));
                    }
                }
            }
        }
        ids.sort();
        for (key, id, f, line) in ids {
            b.node(key, id, P::identity(), &parts[f].0, line)?;
        }
    }
    let mut seen_edges: HashSet<(u64, u64, Vec<u64>)> = HashSet::new();
    let mut duplicates_dropped = 0;
    for (file, g) in parts {
        for e in &g.edges {
            let Some((t_from_to, information)) = measurement_of(&e.measurement) else {
                return Err(LoadError::MixedDimensions {
                    file: file.clone(),
                    line: e.line,
                    what: kind_name(&e.measurement),
                    first,
                });
            };
            let (from, to) = (key_of(e.from, file, e.line)?, key_of(e.to, file, e.line)?);
            for (id, key) in [(e.from, from), (e.to, to)] {
                if !b.graph.contains(key) {
                    return Err(line_error(file, e.line, LineError::Dangling(id)));
                }
            }
            if parts.len() > 1 && !measurement_is_new(&mut seen_edges, e) {
                duplicates_dropped += 1;
                continue;
            }
            let mut edge = Edge::new(from, to, t_from_to, information);
            edge.known_inlier = is_odometry(from, to);
            b.edge(edge, file, e.line)?;
        }
        for fx in &g.fixed {
            let key = key_of(fx.id, file, fx.line)?;
            if !b.graph.contains(key) {
                return Err(line_error(file, fx.line, LineError::Dangling(fx.id)));
            }
            b.graph.set_fixed(key, true).map_err(|source| LoadError::Graph {
                file: file.clone(),
                line: fx.line,
                source,
            })?;
        }
    }
    if !had_vertices {
        initialize_from_edges(&mut b.graph);
    }
    let rest = LoadedGraph {
        graph: AnyGraph::Se2(PoseGraph2::new()),
        ids: b.ids,
        sources: b.sources,
        had_vertices,
        duplicates_dropped,
    };
    Ok((b.graph, rest))
}

/// True the first time a measurement (ends and exact values) is seen across files.
fn measurement_is_new(seen: &mut HashSet<(u64, u64, Vec<u64>)>, e: &g2o::Edge) -> bool {
    let values: Vec<f64> = match &e.measurement {
        Measurement::Se2 { t_from_to, information } => {
            let mut v = vec![t_from_to.translation.x, t_from_to.translation.y, t_from_to.rotation.angle()];
            v.extend(information.iter());
            v
        }
        Measurement::Se3 { t_from_to, information } => {
            let q = t_from_to.rotation.quaternion();
            let t = &t_from_to.translation;
            let mut v = vec![t.x, t.y, t.z, q.i, q.j, q.k, q.w];
            v.extend(information.iter());
            v
        }
    };
    seen.insert((e.from, e.to, values.iter().map(|x| x.to_bits()).collect()))
}

fn from_kimera(dir: &Path) -> Result<LoadedGraph, LoadError> {
    let measurements = kimera::read_folder(dir)?;
    let mut keys: Vec<(NodeKey, &Path, usize)> = Vec::new();
    let mut seen = HashSet::new();
    for m in &measurements {
        for key in [NodeKey::new(m.robot_src, 0, m.pose_src), NodeKey::new(m.robot_dst, 0, m.pose_dst)] {
            if seen.insert(key) {
                keys.push((key, &m.path, m.line));
            }
        }
    }
    keys.sort_by_key(|k| k.0);
    let mut b = Builder::<Isometry3<f64>, 6>::new();
    for (key, file, line) in keys {
        let id = key.to_g2o_id().map_err(|source| LoadError::Key { file: file.to_path_buf(), line, source })?;
        b.node(key, id, Isometry3::identity(), file, line)?;
    }
    for m in &measurements {
        let mut edge = Edge::new(
            NodeKey::new(m.robot_src, 0, m.pose_src),
            NodeKey::new(m.robot_dst, 0, m.pose_dst),
            m.t_src_dst,
            m.information(),
        );
        edge.known_inlier = m.is_known_inlier;
        b.edge(edge, &m.path, m.line)?;
    }
    initialize_from_edges(&mut b.graph);
    Ok(LoadedGraph {
        graph: AnyGraph::Se3(b.graph),
        ids: b.ids,
        sources: b.sources,
        had_vertices: false,
        duplicates_dropped: 0,
    })
}

impl LoadedGraph {
    /// The graph with its current poses as g2o content (original ids, all edges, user-fixed nodes).
    pub fn to_g2o(&self) -> G2oGraph {
        let mut out = G2oGraph::default();
        match &self.graph {
            AnyGraph::Se2(g) => self.fill(g, &mut out, Pose::Se2, |e| Measurement::Se2 {
                t_from_to: e.t_from_to,
                information: e.information,
            }),
            AnyGraph::Se3(g) => self.fill(g, &mut out, Pose::Se3, |e| Measurement::Se3 {
                t_from_to: e.t_from_to,
                information: e.information,
            }),
        }
        out
    }

    fn fill<P: GraphPose<D>, const D: usize>(
        &self,
        g: &PoseGraph<P, D>,
        out: &mut G2oGraph,
        pose: impl Fn(P) -> Pose,
        measurement: impl Fn(&Edge<P, D>) -> Measurement,
    ) {
        for (i, p) in g.poses().iter().enumerate() {
            out.vertices.push(g2o::Vertex { id: self.ids[i], t_world_vertex: pose(*p), line: 0 });
            if g.is_fixed(i) {
                out.fixed.push(g2o::Fixed { id: self.ids[i], line: 0 });
            }
        }
        for (k, e) in g.edges().iter().enumerate() {
            let (i, j) = g.edge_ends(k);
            out.edges.push(g2o::Edge { from: self.ids[i], to: self.ids[j], measurement: measurement(e), line: 0 });
        }
    }

    /// Writes [`LoadedGraph::to_g2o`] to a file.
    pub fn write_g2o(&self, path: &Path) -> Result<(), LoadError> {
        Ok(self.to_g2o().write_file(path)?)
    }
}
