//! The pose graph: nodes keyed by [`NodeKey`], relative-pose edges with full information matrices.

use std::collections::HashMap;

use nalgebra::{Isometry2, Isometry3, SMatrix};

use crate::GraphError;
use crate::kernel::Kernel;
use crate::key::NodeKey;
use crate::lie::{ErrorModel, GraphPose};

/// A relative-pose measurement `T_from_to` between two nodes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Edge<P, const D: usize> {
    pub from: NodeKey,
    pub to: NodeKey,
    pub t_from_to: P,
    /// Information matrix of the error, ordered translation then rotation (g2o's order).
    pub information: SMatrix<f64, D, D>,
    pub kernel: Kernel,
    /// Odometry and other edges known to be correct: graduated non-convexity never down-weights them.
    pub known_inlier: bool,
}

impl<P, const D: usize> Edge<P, D> {
    /// A plain least-squares edge that robust methods may reject.
    pub fn new(from: NodeKey, to: NodeKey, t_from_to: P, information: SMatrix<f64, D, D>) -> Self {
        Self { from, to, t_from_to, information, kernel: Kernel::None, known_inlier: false }
    }
}

/// A pose graph over poses of type `P` with tangent dimension `D`.
///
/// Node poses are `T_world_node`. The optimiser keeps one node per connected component fixed (the gauge)
/// unless the component already contains a node fixed by the user.
#[derive(Debug, Clone)]
pub struct PoseGraph<P, const D: usize> {
    keys: Vec<NodeKey>,
    index: HashMap<NodeKey, usize>,
    pub(crate) poses: Vec<P>,
    pub(crate) fixed: Vec<bool>,
    edges: Vec<Edge<P, D>>,
    /// Node indices of each edge's ends.
    pub(crate) ends: Vec<(usize, usize)>,
    /// Inverse measurements, cached because every error evaluation needs them.
    pub(crate) z_inv: Vec<P>,
    /// Changes whenever nodes, edges or fixed flags change (the optimiser then checks its sparsity pattern).
    revision: u64,
}

/// SE(3) pose graph.
pub type PoseGraph3 = PoseGraph<Isometry3<f64>, 6>;
/// SE(2) pose graph.
pub type PoseGraph2 = PoseGraph<Isometry2<f64>, 3>;

impl<P: GraphPose<D>, const D: usize> Default for PoseGraph<P, D> {
    fn default() -> Self {
        Self::new()
    }
}

impl<P: GraphPose<D>, const D: usize> PoseGraph<P, D> {
    pub fn new() -> Self {
        Self {
            keys: Vec::new(),
            index: HashMap::new(),
            poses: Vec::new(),
            fixed: Vec::new(),
            edges: Vec::new(),
            ends: Vec::new(),
            z_inv: Vec::new(),
            revision: 0,
        }
    }

    /// Adds a node with its initial pose `T_world_node`; returns its index.
    pub fn add_node(&mut self, key: NodeKey, t_world_node: P) -> Result<usize, GraphError> {
        if self.index.contains_key(&key) {
            return Err(GraphError::DuplicateNode(key));
        }
        let i = self.keys.len();
        self.keys.push(key);
        self.index.insert(key, i);
        self.poses.push(t_world_node);
        self.fixed.push(false);
        self.revision += 1;
        Ok(i)
    }

    /// Adds an edge between existing nodes; returns its index. The information matrix must be symmetric
    /// positive definite.
    pub fn add_edge(&mut self, edge: Edge<P, D>) -> Result<usize, GraphError> {
        let i = self.node_index(edge.from).ok_or(GraphError::UnknownNode(edge.from))?;
        let j = self.node_index(edge.to).ok_or(GraphError::UnknownNode(edge.to))?;
        if i == j {
            return Err(GraphError::SelfEdge(edge.from));
        }
        let info = &edge.information;
        let symmetric = (info - info.transpose()).abs().max() <= 1e-9 * info.abs().max();
        if !symmetric || !info.iter().all(|v| v.is_finite()) || info.cholesky().is_none() {
            return Err(GraphError::NotPositiveDefinite { from: edge.from, to: edge.to });
        }
        self.ends.push((i, j));
        self.z_inv.push(edge.t_from_to.inverse());
        self.edges.push(edge);
        self.revision += 1;
        Ok(self.edges.len() - 1)
    }

    /// Holds a node constant (or releases it).
    pub fn set_fixed(&mut self, key: NodeKey, fixed: bool) -> Result<(), GraphError> {
        let i = self.node_index(key).ok_or(GraphError::UnknownNode(key))?;
        if self.fixed[i] != fixed {
            self.fixed[i] = fixed;
            self.revision += 1;
        }
        Ok(())
    }

    /// Changes an edge's kernel or inlier flag (the sparsity pattern is unaffected).
    pub fn set_edge_kernel(&mut self, edge: usize, kernel: Kernel) {
        self.edges[edge].kernel = kernel;
    }

    pub fn set_edge_known_inlier(&mut self, edge: usize, known_inlier: bool) {
        self.edges[edge].known_inlier = known_inlier;
    }

    pub fn node_index(&self, key: NodeKey) -> Option<usize> {
        self.index.get(&key).copied()
    }

    pub fn contains(&self, key: NodeKey) -> bool {
        self.index.contains_key(&key)
    }

    pub fn num_nodes(&self) -> usize {
        self.keys.len()
    }

    pub fn num_edges(&self) -> usize {
        self.edges.len()
    }

    pub fn keys(&self) -> &[NodeKey] {
        &self.keys
    }

    pub fn key(&self, node: usize) -> NodeKey {
        self.keys[node]
    }

    pub fn poses(&self) -> &[P] {
        &self.poses
    }

    pub fn pose(&self, key: NodeKey) -> Option<&P> {
        self.node_index(key).map(|i| &self.poses[i])
    }

    /// Sets a node's pose `T_world_node` (a new initial guess, or a warm start).
    pub fn set_pose(&mut self, key: NodeKey, t_world_node: P) -> Result<(), GraphError> {
        let i = self.node_index(key).ok_or(GraphError::UnknownNode(key))?;
        self.poses[i] = t_world_node;
        Ok(())
    }

    pub fn is_fixed(&self, node: usize) -> bool {
        self.fixed[node]
    }

    pub fn edges(&self) -> &[Edge<P, D>] {
        &self.edges
    }

    /// Node indices of an edge's ends.
    pub fn edge_ends(&self, edge: usize) -> (usize, usize) {
        self.ends[edge]
    }

    pub fn revision(&self) -> u64 {
        self.revision
    }

    /// Squared error `e^T Omega e` of one edge at the current poses.
    pub fn edge_chi2(&self, edge: usize, model: ErrorModel) -> f64 {
        let (i, j) = self.ends[edge];
        let e = P::error(model, &self.z_inv[edge], &self.poses[i], &self.poses[j]);
        (e.transpose() * self.edges[edge].information * e)[(0, 0)]
    }

    /// `sum e^T Omega e` over all edges, without kernels. With [`ErrorModel::G2o`] this is the chi2 g2o reports.
    pub fn chi2(&self, model: ErrorModel) -> f64 {
        (0..self.edges.len()).map(|k| self.edge_chi2(k, model)).sum()
    }

    /// GTSAM's `NonlinearFactorGraph::error`: `sum e^T Omega e / 2` with geodesic errors, without kernels.
    pub fn gtsam_error(&self) -> f64 {
        0.5 * self.chi2(ErrorModel::Geodesic)
    }

    /// Connected components: a component label per node.
    pub fn components(&self) -> Vec<usize> {
        self.components_of(None)
    }

    /// Components over the edges marked active (all edges for `None`).
    fn components_of(&self, active: Option<&[bool]>) -> Vec<usize> {
        let n = self.keys.len();
        let mut parent: Vec<usize> = (0..n).collect();
        fn find(parent: &mut [usize], mut x: usize) -> usize {
            while parent[x] != x {
                parent[x] = parent[parent[x]];
                x = parent[x];
            }
            x
        }
        for (k, &(i, j)) in self.ends.iter().enumerate() {
            if active.is_some_and(|a| !a[k]) {
                continue;
            }
            let (a, b) = (find(&mut parent, i), find(&mut parent, j));
            if a != b {
                parent[a.max(b)] = a.min(b);
            }
        }
        (0..n).map(|i| find(&mut parent, i)).collect()
    }

    /// The nodes the optimiser holds constant: user-fixed nodes plus, in every connected component without
    /// one, the node with the smallest key.
    pub fn gauge_fixed(&self) -> Vec<bool> {
        self.gauge_fixed_over(None)
    }

    /// [`PoseGraph::gauge_fixed`] with components taken over the active edges only (edges a robust solve has
    /// switched off may split the graph; each part then needs its own gauge).
    pub(crate) fn gauge_fixed_over(&self, active: Option<&[bool]>) -> Vec<bool> {
        let comp = self.components_of(active);
        let mut has_fixed = vec![false; self.keys.len()];
        let mut smallest: Vec<Option<usize>> = vec![None; self.keys.len()];
        for (i, &c) in comp.iter().enumerate() {
            has_fixed[c] |= self.fixed[i];
            match smallest[c] {
                Some(s) if self.keys[s] <= self.keys[i] => {}
                _ => smallest[c] = Some(i),
            }
        }
        let mut fixed = self.fixed.clone();
        for (c, s) in smallest.iter().enumerate() {
            if let Some(i) = *s
                && !has_fixed[c]
            {
                fixed[i] = true;
            }
        }
        fixed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Vector2};

    fn k(seq: u64) -> NodeKey {
        NodeKey::new(0, 0, seq)
    }

    #[test]
    fn rejects_bad_edges_and_nodes() {
        let mut g = PoseGraph2::new();
        g.add_node(k(0), Isometry2::identity()).unwrap();
        g.add_node(k(1), Isometry2::identity()).unwrap();
        assert!(matches!(g.add_node(k(1), Isometry2::identity()), Err(GraphError::DuplicateNode(_))));
        let z = Isometry2::new(Vector2::new(1.0, 0.0), 0.0);
        assert!(matches!(g.add_edge(Edge::new(k(0), k(2), z, Matrix3::identity())), Err(GraphError::UnknownNode(_))));
        assert!(matches!(g.add_edge(Edge::new(k(0), k(0), z, Matrix3::identity())), Err(GraphError::SelfEdge(_))));
        let indefinite = Matrix3::new(1.0, 2.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0, 1.0);
        assert!(matches!(
            g.add_edge(Edge::new(k(0), k(1), z, indefinite)),
            Err(GraphError::NotPositiveDefinite { .. })
        ));
        let asymmetric = Matrix3::new(1.0, 0.5, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);
        assert!(g.add_edge(Edge::new(k(0), k(1), z, asymmetric)).is_err());
        g.add_edge(Edge::new(k(0), k(1), z, Matrix3::identity())).unwrap();
        assert_eq!(g.num_edges(), 1);
        // Unit translation error with identity information: chi2 1 in both models.
        assert!((g.chi2(ErrorModel::G2o) - 1.0).abs() < 1e-15);
        assert!((g.gtsam_error() - 0.5).abs() < 1e-15);
    }

    #[test]
    fn one_gauge_node_per_component() {
        let mut g = PoseGraph2::new();
        for s in [5, 3, 9, 7, 8] {
            g.add_node(k(s), Isometry2::identity()).unwrap();
        }
        let z = Isometry2::identity();
        g.add_edge(Edge::new(k(5), k(3), z, Matrix3::identity())).unwrap();
        g.add_edge(Edge::new(k(9), k(7), z, Matrix3::identity())).unwrap();
        // Components {5,3}, {9,7}, {8}: smallest keys 3, 7, 8 are fixed.
        assert_eq!(g.gauge_fixed(), vec![false, true, false, true, true]);
        g.set_fixed(k(9), true).unwrap();
        assert_eq!(g.gauge_fixed(), vec![false, true, true, false, true]);
    }
}
