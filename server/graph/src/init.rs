//! Initial guesses for graphs given only as edges.
//!
//! Each odometry chain (the nodes joined by known-inlier edges, one per robot epoch) is placed by composing
//! its measurements outwards from its smallest key. Chains are then placed relative to each other through
//! their loop closures. Because loop closures between chains may be wrong, a chain pair is not joined through
//! an arbitrary loop: every loop between the two chains proposes a relative transform of their frames, and the
//! proposal that most other loops of the pair agree with wins; chains are joined along a maximum spanning tree
//! of that agreement.

use std::collections::{BTreeMap, VecDeque};

use crate::graph::PoseGraph;
use crate::lie::{ErrorModel, GraphPose};

/// Two proposed chain-to-chain transforms agree when their difference is below these bounds. They are loose
/// because odometry drifts between the places where the loops were closed.
const AGREE_TRANSLATION: f64 = 2.0;
const AGREE_ROTATION: f64 = 0.2;

/// Overwrites every pose with the odometry-chain initial guess (see the module documentation). Node poses of
/// the first chain (the one holding the smallest key) start at the identity.
pub fn initialize_from_edges<P: GraphPose<D>, const D: usize>(graph: &mut PoseGraph<P, D>) {
    let n = graph.num_nodes();
    if n == 0 {
        return;
    }
    let mut adjacency: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n];
    for k in 0..graph.num_edges() {
        if graph.edges()[k].known_inlier {
            let (i, j) = graph.edge_ends(k);
            adjacency[i].push((k, j));
            adjacency[j].push((k, i));
        }
    }
    // Odometry chains, each in its own frame.
    let mut chain = vec![usize::MAX; n];
    let mut local = vec![P::identity(); n];
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&i| graph.key(i));
    let mut n_chains = 0;
    for &root in &order {
        if chain[root] != usize::MAX {
            continue;
        }
        chain[root] = n_chains;
        let mut queue = VecDeque::from([root]);
        while let Some(i) = queue.pop_front() {
            for &(k, j) in &adjacency[i] {
                if chain[j] == usize::MAX {
                    chain[j] = n_chains;
                    local[j] = propagate(graph, k, i, &local[i]);
                    queue.push_back(j);
                }
            }
        }
        n_chains += 1;
    }

    // Proposals T_chainA_chainB from loops between different chains, grouped by chain pair (a < b).
    let mut proposals: BTreeMap<(usize, usize), Vec<P>> = BTreeMap::new();
    for k in 0..graph.num_edges() {
        let (i, j) = graph.edge_ends(k);
        let (ci, cj) = (chain[i], chain[j]);
        if ci == cj {
            continue;
        }
        // Node j in chain i's frame is local_i * Z; its chain frame is that times local_j^-1.
        let t_ci_cj = local[i].compose(&graph.edges()[k].t_from_to).compose(&local[j].inverse());
        if ci < cj {
            proposals.entry((ci, cj)).or_default().push(t_ci_cj);
        } else {
            proposals.entry((cj, ci)).or_default().push(t_ci_cj.inverse());
        }
    }
    let mut links: Vec<(usize, usize, usize, P)> = proposals
        .into_iter()
        .map(|((a, b), ps)| {
            let (support, best) = most_supported(&ps);
            (support, a, b, best)
        })
        .collect();
    // Kruskal on decreasing support (ties: lower chain indices first, so the result is deterministic).
    links.sort_by(|x, y| y.0.cmp(&x.0).then((x.1, x.2).cmp(&(y.1, y.2))));
    let mut parent: Vec<usize> = (0..n_chains).collect();
    fn find(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    let mut tree: Vec<Vec<(usize, P)>> = vec![Vec::new(); n_chains];
    for (_, a, b, t_a_b) in links {
        let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
        if ra != rb {
            parent[ra.max(rb)] = ra.min(rb);
            tree[a].push((b, t_a_b));
            tree[b].push((a, t_a_b.inverse()));
        }
    }
    // Place chains: roots (chains not reached yet, in order) at the identity.
    let mut t_world_chain: Vec<Option<P>> = vec![None; n_chains];
    for root in 0..n_chains {
        if t_world_chain[root].is_some() {
            continue;
        }
        t_world_chain[root] = Some(P::identity());
        let mut queue = VecDeque::from([root]);
        while let Some(a) = queue.pop_front() {
            let t_world_a = t_world_chain[a].expect("placed before queued");
            for &(b, t_a_b) in &tree[a] {
                if t_world_chain[b].is_none() {
                    t_world_chain[b] = Some(t_world_a.compose(&t_a_b));
                    queue.push_back(b);
                }
            }
        }
    }
    for i in 0..n {
        graph.poses[i] = t_world_chain[chain[i]].expect("every chain placed").compose(&local[i]);
    }
}

/// Pose of the other end of edge `k`, given node `from`'s pose.
fn propagate<P: GraphPose<D>, const D: usize>(graph: &PoseGraph<P, D>, k: usize, from: usize, x_from: &P) -> P {
    let (i, _) = graph.edge_ends(k);
    let z = &graph.edges()[k].t_from_to;
    if i == from { x_from.compose(z) } else { x_from.compose(&z.inverse()) }
}

/// The proposal most others agree with, and how many agree (itself included).
fn most_supported<P: GraphPose<D>, const D: usize>(proposals: &[P]) -> (usize, P) {
    let mut best = (0, proposals[0]);
    for p in proposals {
        let p_inv = p.inverse();
        let support = proposals
            .iter()
            .filter(|q| {
                // Size of p^-1 q in translation and rotation, read off the g2o error of the identity edge.
                let d = P::error(ErrorModel::G2o, &p_inv, &P::identity(), q);
                let (t, r) = split_norms::<D>(&d);
                t <= AGREE_TRANSLATION && r <= AGREE_ROTATION
            })
            .count();
        if support > best.0 {
            best = (support, *p);
        }
    }
    best
}

/// Norms of the translation and rotation parts of a g2o error (SE(3): the quaternion vector is sin(theta/2)).
fn split_norms<const D: usize>(d: &nalgebra::SVector<f64, D>) -> (f64, f64) {
    let tdim = if D == 6 { 3 } else { 2 };
    let t = d.rows(0, tdim).norm();
    let r = d.rows(tdim, D - tdim).norm();
    let angle = if D == 6 { 2.0 * r.min(1.0).asin() } else { r };
    (t, angle)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::{Edge, PoseGraph2};
    use crate::key::NodeKey;
    use nalgebra::{Isometry2, Matrix3, Vector2};

    #[test]
    fn chains_odometry_and_joins_robots_through_the_agreeing_loops() {
        // Two robots on the same circle; robot 1 starts a quarter turn later.
        let pose = |a: f64| Isometry2::new(Vector2::new(5.0 * a.cos(), 5.0 * a.sin()), a + std::f64::consts::FRAC_PI_2);
        let truth = |robot: u32, s: u64| pose(0.1 * s as f64 + if robot == 1 { 1.5 } else { 0.0 });
        let mut g = PoseGraph2::new();
        for robot in 0..2u32 {
            for s in 0..30u64 {
                g.add_node(NodeKey::new(robot, 0, s), Isometry2::identity()).unwrap();
                if s > 0 {
                    let z = truth(robot, s - 1).inverse() * truth(robot, s);
                    let mut e =
                        Edge::new(NodeKey::new(robot, 0, s - 1), NodeKey::new(robot, 0, s), z, Matrix3::identity());
                    e.known_inlier = true;
                    g.add_edge(e).unwrap();
                }
            }
        }
        // Three correct loops (robot 0 at s+15 meets robot 1 at s) and two wrong ones.
        for s in [2u64, 6, 10] {
            let z = truth(0, s + 15).inverse() * truth(1, s);
            g.add_edge(Edge::new(NodeKey::new(0, 0, s + 15), NodeKey::new(1, 0, s), z, Matrix3::identity())).unwrap();
        }
        for (a, b) in [(3u64, 20u64), (25, 4)] {
            let z = Isometry2::new(Vector2::new(3.0, -1.0), 2.0);
            g.add_edge(Edge::new(NodeKey::new(0, 0, a), NodeKey::new(1, 0, b), z, Matrix3::identity())).unwrap();
        }
        initialize_from_edges(&mut g);
        let t_world_truth = truth(0, 0);
        for robot in 0..2u32 {
            for s in 0..30u64 {
                let est = g.pose(NodeKey::new(robot, 0, s)).unwrap();
                let expected = t_world_truth.inverse() * truth(robot, s);
                assert!((est.translation.vector - expected.translation.vector).norm() < 1e-9, "robot {robot} seq {s}");
                assert!(est.rotation.angle_to(&expected.rotation).abs() < 1e-9);
            }
        }
    }
}
