//! The normal equations in block-sparse form and their faer sparse Cholesky factorisation.
//!
//! Variables are the non-fixed nodes, ordered by an approximate-minimum-degree ordering of the block graph
//! (a 2500-node problem orders 2500 blocks, not 15000 scalars, and supernodes stay aligned with blocks). The
//! lower triangle of the Hessian is stored in CSC form in that order, so faer factorises it without permuting or
//! transposing. Every edge knows where its blocks live in the value array: assembling the Hessian is a scatter
//! with no allocation, search or sort, and the symbolic factorisation is computed once per sparsity pattern.

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::sparse::linalg::cholesky::supernodal::{SupernodalLltRef, SymbolicSupernodalCholesky};
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LltRef, SymbolicCholesky, SymbolicCholeskyRaw, SymmetricOrdering,
    factorize_symbolic_cholesky,
};
use faer::sparse::linalg::{SupernodalThreshold, amd};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Par, Side};
use std::collections::HashMap;

use nalgebra::{SMatrix, SVector};

use crate::GraphError;
use crate::lie::Linearization;

const NONE: usize = usize::MAX;

/// Where one edge writes into the system.
#[derive(Debug, Clone, Copy)]
struct EdgeSlot {
    /// Variable (block) index of each end, NONE for fixed nodes.
    var_i: usize,
    var_j: usize,
    /// Position of the off-diagonal block among the stored blocks of the lower-index column, NONE if one end
    /// is fixed.
    off_pos: usize,
}

/// Sparsity pattern, normal-equation values and factorisation workspace for one graph structure.
pub(crate) struct LinearSystem<const D: usize> {
    /// Structure this system was built for: active edges, fixed flags and the sorted node-index pairs joined
    /// by active edges.
    active: Vec<bool>,
    fixed: Vec<bool>,
    pairs: Vec<(usize, usize)>,
    revision: u64,
    var_of_node: Vec<usize>,
    col_ptr: Vec<usize>,
    /// Lower triangle of `J^T W J`: pattern (checked once) and values.
    pattern: SymbolicSparseColMat<usize>,
    values: Vec<f64>,
    diag_slots: Vec<usize>,
    /// Undamped diagonal, restored after each damped factorisation.
    diagonal: Vec<f64>,
    edge_slots: Vec<EdgeSlot>,
    /// `J^T W e`, and the step (solved in place from `-gradient`).
    pub(crate) gradient: Vec<f64>,
    pub(crate) step: Vec<f64>,
    /// Diagonal added by the last damping.
    damping: Vec<f64>,
    symbolic: SymbolicCholesky<usize>,
    l_values: Vec<f64>,
    mem: MemBuffer,
    par: Par,
    /// Nodes and edges the system covered when `l_values` last became a valid factor (None: no valid factor).
    factored: Option<(usize, usize)>,
    /// Supernode of every scalar column and the supernodal elimination tree (parent, NONE at a root).
    supernode_of: Vec<usize>,
    supernode_parent: Vec<usize>,
    /// `L^-1 E_v` for interface nodes `v` and their products, for the held factor only (see
    /// [`LinearSystem::interface_column`]).
    interface: HashMap<usize, SparseColumns<D>>,
    interface_products: HashMap<(usize, usize), SMatrix<f64, D, D>>,
}

/// `D` columns of `L^-1 E_v` (`E_v` the identity columns of one variable block). Forward substitution of a
/// unit vector only reaches the supernodes on the path from its own to the root of the supernodal
/// elimination tree, so the columns are stored over those supernodes only.
pub(crate) struct SparseColumns<const D: usize> {
    /// Reached supernodes, increasing, with the first scalar column of each and its width.
    supernodes: Vec<(usize, usize, usize)>,
    /// Per reached supernode, `width * D` values: column `c` of the block at `offset + c * width`.
    offsets: Vec<usize>,
    values: Vec<f64>,
}

fn parallelism(threads: usize) -> Par {
    if threads <= 1 { Par::Seq } else { Par::rayon(threads) }
}

/// Node-index pairs joined by an active edge with both ends free, sorted and unique.
fn free_pairs(ends: &[(usize, usize)], active: &[bool], fixed: &[bool]) -> Vec<(usize, usize)> {
    let mut pairs: Vec<(usize, usize)> = ends
        .iter()
        .zip(active)
        .filter(|&(&(i, j), &a)| a && !fixed[i] && !fixed[j])
        .map(|(&(i, j), _)| (i.min(j), i.max(j)))
        .collect();
    pairs.sort_unstable();
    pairs.dedup();
    pairs
}

/// Column pointers and (sorted) row indices of the transpose of a square CSC pattern.
fn transpose_pattern(n: usize, col_ptr: &[usize], row_idx: &[usize]) -> (Vec<usize>, Vec<usize>) {
    let mut count = vec![0usize; n + 1];
    for &r in row_idx {
        count[r + 1] += 1;
    }
    for c in 0..n {
        count[c + 1] += count[c];
    }
    let mut next = count.clone();
    let mut rows = vec![0usize; row_idx.len()];
    for c in 0..n {
        for &r in &row_idx[col_ptr[c]..col_ptr[c + 1]] {
            rows[next[r]] = c;
            next[r] += 1;
        }
    }
    (count, rows)
}

impl<const D: usize> LinearSystem<D> {
    /// Builds the pattern and symbolic factorisation for a graph with the given edge ends, active edges (the
    /// others contribute nothing) and fixed nodes.
    pub(crate) fn new(
        ends: &[(usize, usize)],
        active: Vec<bool>,
        fixed: Vec<bool>,
        revision: u64,
        threads: usize,
    ) -> Result<Self, GraphError> {
        let n_nodes = fixed.len();
        let pairs = free_pairs(ends, &active, &fixed);
        let free: Vec<usize> = (0..n_nodes).filter(|&i| !fixed[i]).collect();
        let n_vars = free.len();
        let mut natural = vec![NONE; n_nodes];
        for (v, &i) in free.iter().enumerate() {
            natural[i] = v;
        }

        // Fill-reducing order of the block graph (upper triangle with diagonal, column by column).
        let mut adjacency: Vec<Vec<usize>> = vec![Vec::new(); n_vars];
        for &(i, j) in &pairs {
            let (a, b) = (natural[i], natural[j]);
            adjacency[a.max(b)].push(a.min(b));
        }
        let mut b_col_ptr = Vec::with_capacity(n_vars + 1);
        let mut b_row_idx = Vec::with_capacity(pairs.len() + n_vars);
        b_col_ptr.push(0);
        for (c, rows) in adjacency.iter_mut().enumerate() {
            rows.sort_unstable();
            b_row_idx.extend_from_slice(rows);
            b_row_idx.push(c);
            b_col_ptr.push(b_row_idx.len());
        }
        let mut perm = vec![0usize; n_vars];
        let mut perm_inv = vec![0usize; n_vars];
        if n_vars > 0 {
            let block = SymbolicSparseColMatRef::new_checked(n_vars, n_vars, &b_col_ptr, None, &b_row_idx);
            let mut mem = MemBuffer::try_new(amd::order_scratch::<usize>(n_vars, b_row_idx.len()))
                .map_err(|_| GraphError::LinearSolver("out of memory for the ordering".into()))?;
            amd::order(&mut perm, &mut perm_inv, block, amd::Control::default(), MemStack::new(&mut mem))
                .map_err(|e| GraphError::LinearSolver(format!("ordering failed: {e:?}")))?;
        }
        // perm[new] = old, so the block of natural variable v goes to position perm_inv[v].
        let var_of_node: Vec<usize> = natural.iter().map(|&v| if v == NONE { NONE } else { perm_inv[v] }).collect();

        // Lower-triangle neighbours (larger ordered index) of every block column.
        let mut below: Vec<Vec<usize>> = vec![Vec::new(); n_vars];
        for &(i, j) in &pairs {
            let (a, b) = (var_of_node[i], var_of_node[j]);
            below[a.min(b)].push(a.max(b));
        }
        for rows in &mut below {
            rows.sort_unstable();
        }

        let n = n_vars * D;
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        let mut diag_slots = vec![0; n];
        col_ptr.push(0);
        for (a, rows) in below.iter().enumerate() {
            for k in 0..D {
                diag_slots[a * D + k] = row_idx.len();
                row_idx.extend(a * D + k..(a + 1) * D);
                for &b in rows {
                    row_idx.extend(b * D..(b + 1) * D);
                }
                col_ptr.push(row_idx.len());
            }
        }

        // With the identity ordering faer's symbolic analysis reads the upper triangle whatever the side
        // argument says, so it gets the transposed pattern; the numeric factorisation takes the lower one.
        let (up_col_ptr, up_row_idx) = transpose_pattern(n, &col_ptr, &row_idx);
        let pattern = SymbolicSparseColMatRef::new_checked(n, n, &up_col_ptr, None, &up_row_idx);
        let symbolic = factorize_symbolic_cholesky(
            pattern,
            Side::Upper,
            SymmetricOrdering::Identity,
            CholeskySymbolicParams {
                // Every column belongs to a dense D-column block, so supernodes exist even where faer's flop
                // heuristic would pick the simplicial (column by column) factorisation, and they are faster.
                supernodal_flop_ratio_threshold: SupernodalThreshold::FORCE_SUPERNODAL,
                ..Default::default()
            },
        )
        .map_err(|e| GraphError::LinearSolver(format!("symbolic factorisation failed: {e:?}")))?;
        let par = parallelism(threads);
        let req = StackReq::or(
            symbolic.factorize_numeric_llt_scratch::<f64>(par, Default::default()),
            symbolic.solve_in_place_scratch::<f64>(1, par),
        );
        let mem = MemBuffer::try_new(req)
            .map_err(|_| GraphError::LinearSolver("out of memory for the factorisation".into()))?;
        let nnz = row_idx.len();
        let pattern = SymbolicSparseColMat::new_checked(n, n, col_ptr.clone(), None, row_idx);
        let mut system = Self {
            active,
            fixed,
            pairs,
            revision,
            var_of_node,
            col_ptr,
            pattern,
            values: vec![0.0; nnz],
            diag_slots,
            diagonal: vec![0.0; n],
            edge_slots: Vec::new(),
            gradient: vec![0.0; n],
            step: vec![0.0; n],
            damping: vec![0.0; n],
            l_values: vec![0.0; symbolic.len_val()],
            symbolic,
            mem,
            par,
            factored: None,
            supernode_of: Vec::new(),
            supernode_parent: Vec::new(),
            interface: HashMap::new(),
            interface_products: HashMap::new(),
        };
        system.index_supernodes();
        system.map_edges(ends, &below);
        Ok(system)
    }

    fn map_edges(&mut self, ends: &[(usize, usize)], below: &[Vec<usize>]) {
        self.edge_slots = ends
            .iter()
            .zip(&self.active)
            .map(|(&(i, j), &active)| {
                if !active {
                    return EdgeSlot { var_i: NONE, var_j: NONE, off_pos: NONE };
                }
                let (var_i, var_j) = (self.var_of_node[i], self.var_of_node[j]);
                let off_pos = if var_i == NONE || var_j == NONE {
                    NONE
                } else {
                    let (a, b) = (var_i.min(var_j), var_i.max(var_j));
                    below[a].binary_search(&b).expect("pair is in the pattern")
                };
                EdgeSlot { var_i, var_j, off_pos }
            })
            .collect();
    }

    fn below_lists(&self) -> Vec<Vec<usize>> {
        let n_vars = self.n() / D;
        let mut below: Vec<Vec<usize>> = vec![Vec::new(); n_vars];
        for &(i, j) in &self.pairs {
            let (a, b) = (self.var_of_node[i], self.var_of_node[j]);
            below[a.min(b)].push(a.max(b));
        }
        for rows in &mut below {
            rows.sort_unstable();
        }
        below
    }

    /// Brings the system up to date with the graph. Keeps the symbolic factorisation when the fixed nodes and
    /// the set of node pairs joined by active edges are unchanged (new edges parallel to old ones, kernel or
    /// weight changes); returns whether it had to redo the analysis.
    pub(crate) fn update(
        this: &mut Option<Self>,
        ends: &[(usize, usize)],
        active: Vec<bool>,
        fixed: Vec<bool>,
        revision: u64,
        threads: usize,
    ) -> Result<bool, GraphError> {
        if let Some(s) = this.as_mut() {
            if s.revision == revision && s.active == active && s.fixed == fixed {
                return Ok(false);
            }
            if s.fixed == fixed && s.pairs == free_pairs(ends, &active, &fixed) {
                s.active = active;
                let below = s.below_lists();
                s.map_edges(ends, &below);
                s.revision = revision;
                return Ok(false);
            }
        }
        *this = Some(Self::new(ends, active, fixed, revision, threads)?);
        Ok(true)
    }

    /// Whether an edge contributes to the system.
    pub(crate) fn is_active(&self, edge: usize) -> bool {
        self.active[edge]
    }

    pub(crate) fn n(&self) -> usize {
        self.gradient.len()
    }

    /// The block (variable) index of a node, if it is free.
    pub(crate) fn var(&self, node: usize) -> Option<usize> {
        let v = self.var_of_node[node];
        (v != NONE).then_some(v)
    }

    pub(crate) fn clear(&mut self) {
        self.values.fill(0.0);
        self.gradient.fill(0.0);
    }

    /// Adds one edge's contribution: `J^T Omega_h J` to the Hessian and `J^T Omega e_w` to the gradient, with
    /// `J_i = -J_E Ad`, `J_j = J_E` (see [`Linearization`]), `omega_e = w Omega e` and `omega_h` the Hessian's
    /// weighted information.
    pub(crate) fn add_edge(
        &mut self,
        edge: usize,
        lin: &Linearization<D>,
        omega_e: &SVector<f64, D>,
        omega_h: &SMatrix<f64, D, D>,
    ) {
        let slot = self.edge_slots[edge];
        let (b, adt_b) = lin.gradient_blocks(omega_e);
        let (m, n, h_ii) = lin.hessian_blocks(omega_h);
        if slot.var_j != NONE {
            self.add_gradient(slot.var_j, &b, 1.0);
            self.add_diagonal(slot.var_j, &m);
        }
        if slot.var_i != NONE {
            self.add_gradient(slot.var_i, &adt_b, -1.0);
            self.add_diagonal(slot.var_i, &h_ii);
        }
        if slot.off_pos != NONE {
            // Stored block: rows of the higher-ordered variable, columns of the lower one.
            let transposed = slot.var_i < slot.var_j;
            let col_var = slot.var_i.min(slot.var_j);
            for k in 0..D {
                let base = self.col_ptr[col_var * D + k] + (D - k) + slot.off_pos * D;
                let dst = &mut self.values[base..base + D];
                for r in 0..D {
                    dst[r] -= if transposed { n[(k, r)] } else { n[(r, k)] };
                }
            }
        }
    }

    fn add_gradient(&mut self, var: usize, g: &SVector<f64, D>, sign: f64) {
        let dst = &mut self.gradient[var * D..(var + 1) * D];
        for r in 0..D {
            dst[r] += sign * g[r];
        }
    }

    fn add_diagonal(&mut self, var: usize, h: &SMatrix<f64, D, D>) {
        for k in 0..D {
            let base = self.diag_slots[var * D + k];
            let dst = &mut self.values[base..base + (D - k)];
            for r in k..D {
                dst[r - k] += h[(r, k)];
            }
        }
    }

    /// Factorises `H + lambda I` (or `H + lambda clamp(diag H)` when `relative`; Gauss-Newton: `lambda = 0`)
    /// and solves for the step `-(H + damping)^-1 g` into `self.step`. Returns false when the matrix is not
    /// numerically positive definite (the caller raises the damping).
    pub(crate) fn solve(&mut self, lambda: f64, relative: bool) -> bool {
        let n = self.n();
        if n == 0 {
            return true;
        }
        for (k, &s) in self.diag_slots.iter().enumerate() {
            let h = self.values[s];
            self.diagonal[k] = h;
            self.damping[k] = if relative { lambda * h.clamp(1e-6, 1e32) } else { lambda };
            self.values[s] = h + self.damping[k];
        }
        let matrix = SparseColMatRef::new(self.pattern.as_ref(), &self.values);
        self.interface.clear();
        self.interface_products.clear();
        self.factored = None;
        let factored = self.symbolic.factorize_numeric_llt(
            &mut self.l_values,
            matrix,
            Side::Lower,
            LltRegularization::default(),
            self.par,
            MemStack::new(&mut self.mem),
            Default::default(),
        );
        for (k, &s) in self.diag_slots.iter().enumerate() {
            self.values[s] = self.diagonal[k];
        }
        // An error means the matrix is not numerically positive definite (faer's only failure once the
        // workspace exists): the caller raises the damping.
        let Ok(factor) = factored else {
            return false;
        };
        let factor: LltRef<'_, usize, f64> = factor;
        self.factored = Some((self.var_of_node.len(), self.edge_slots.len()));
        for (s, g) in self.step.iter_mut().zip(&self.gradient) {
            *s = -g;
        }
        let rhs = MatMut::from_column_major_slice_mut(&mut self.step, n, 1);
        factor.solve_in_place_with_conj(Conj::No, rhs, self.par, MemStack::new(&mut self.mem));
        self.step.iter().all(|v| v.is_finite())
    }

    /// Decrease of the quadratic model for the last step: `-g^T d - d^T H d / 2 = d^T (damping d - g) / 2`.
    pub(crate) fn predicted_decrease(&self) -> f64 {
        let mut sum = 0.0;
        for k in 0..self.n() {
            let d = self.step[k];
            sum += d * (self.damping[k] * d - self.gradient[k]);
        }
        0.5 * sum
    }

    pub(crate) fn gradient_norm_max(&self) -> f64 {
        self.gradient.iter().fold(0.0f64, |m, v| m.max(v.abs()))
    }

    pub(crate) fn step_of(&self, var: usize) -> SVector<f64, D> {
        SVector::<f64, D>::from_column_slice(&self.step[var * D..(var + 1) * D])
    }

    /// Nodes and edges covered by the last successful factorisation, if its factor is still held.
    pub(crate) fn factored(&self) -> Option<(usize, usize)> {
        self.factored.filter(|_| self.supernodal().is_some())
    }

    /// Drops the held factor: the next extended step refactorises instead.
    pub(crate) fn forget_factor(&mut self) {
        self.factored = None;
        self.interface.clear();
        self.interface_products.clear();
    }

    /// The fixed flags the system was built for.
    pub(crate) fn fixed(&self) -> &[bool] {
        &self.fixed
    }

    fn supernodal(&self) -> Option<&SymbolicSupernodalCholesky<usize>> {
        match self.symbolic.raw() {
            SymbolicCholeskyRaw::Supernodal(s) => Some(s),
            SymbolicCholeskyRaw::Simplicial(_) => None,
        }
    }

    fn index_supernodes(&mut self) {
        let Some(sym) = self.supernodal() else {
            return;
        };
        let n = sym.nrows();
        let ns = sym.n_supernodes();
        let mut of = vec![NONE; n];
        for s in 0..ns {
            let (b, e) = (sym.supernode_begin()[s], sym.supernode_end()[s]);
            of[b..e].fill(s);
        }
        let parent = (0..ns).map(|s| sym.supernode(s).pattern().first().map_or(NONE, |&r| of[r])).collect();
        self.supernode_of = of;
        self.supernode_parent = parent;
    }

    fn factor_ref(&self) -> Result<SupernodalLltRef<'_, usize, f64>, GraphError> {
        match (self.factored, self.supernodal()) {
            (Some(_), Some(sym)) => Ok(SupernodalLltRef::new(sym, &self.l_values)),
            _ => Err(GraphError::LinearSolver("no supernodal factorisation is held".into())),
        }
    }

    /// `b <- L^-1 b` (forward substitution with the held factor `M = L L^T`), one column of length
    /// [`LinearSystem::n`].
    pub(crate) fn forward(&mut self, b: &mut [f64]) -> Result<(), GraphError> {
        self.sweep(b, true)
    }

    /// `b <- L^-T b`.
    pub(crate) fn backward(&mut self, b: &mut [f64]) -> Result<(), GraphError> {
        self.sweep(b, false)
    }

    fn sweep(&mut self, b: &mut [f64], forward: bool) -> Result<(), GraphError> {
        let n = self.n();
        if n == 0 {
            return Ok(());
        }
        let mut mem = std::mem::replace(&mut self.mem, MemBuffer::new(StackReq::EMPTY));
        let result = self.factor_ref().map(|factor| {
            let rhs = MatMut::from_column_major_slice_mut(b, n, 1);
            if forward {
                factor.l_solve_with_conj(Conj::No, rhs, self.par, MemStack::new(&mut mem));
            } else {
                factor.l_transpose_solve_with_conj(Conj::No, rhs, self.par, MemStack::new(&mut mem));
            }
        });
        self.mem = mem;
        result
    }

    /// `L^-1 E_v` for a free node `v`, computed once per factor.
    pub(crate) fn interface_column(&mut self, node: usize) -> Result<&SparseColumns<D>, GraphError> {
        if !self.interface.contains_key(&node) {
            let var = self.var_of_node[node];
            if var == NONE {
                return Err(GraphError::LinearSolver("interface node is not free".into()));
            }
            let columns = self.forward_unit(var)?;
            self.interface.insert(node, columns);
        }
        Ok(&self.interface[&node])
    }

    fn forward_unit(&self, var: usize) -> Result<SparseColumns<D>, GraphError> {
        let factor = self.factor_ref()?;
        let sym = factor.symbolic();
        // The union of the paths from the block's supernode(s) to the root (increasing: parents come later).
        let mut path = std::collections::BTreeSet::new();
        for k in 0..D {
            let mut s = self.supernode_of[var * D + k];
            while s != NONE && path.insert(s) {
                s = self.supernode_parent[s];
            }
        }
        let mut supernodes = Vec::with_capacity(path.len());
        // Packed rows of supernode i start at offsets[i] / D.
        let mut offsets = Vec::with_capacity(path.len());
        let mut row_of: HashMap<usize, usize> = HashMap::new();
        let (mut total, mut rows) = (0, 0);
        for &s in &path {
            let (b, e) = (sym.supernode_begin()[s], sym.supernode_end()[s]);
            supernodes.push((s, b, e - b));
            offsets.push(total);
            for (k, r) in (b..e).enumerate() {
                row_of.insert(r, rows + k);
            }
            total += (e - b) * D;
            rows += e - b;
        }
        // Forward substitution on the reached rows, stored row-major (D values per row).
        let mut x = vec![0.0; rows * D];
        for c in 0..D {
            let r = row_of[&(var * D + c)];
            x[r * D + c] = 1.0;
        }
        let col_ptr_for_val = sym.col_ptr_for_val();
        let mut targets: Vec<usize> = Vec::new();
        for (i, &(s, _, w)) in supernodes.iter().enumerate() {
            let pattern = sym.supernode(s).pattern();
            // The supernode's values: column-major, (w + pattern) rows by w columns.
            let nrows = w + pattern.len();
            let vals = &self.l_values[col_ptr_for_val[s]..col_ptr_for_val[s + 1]];
            targets.clear();
            for &row in pattern {
                targets.push(
                    *row_of
                        .get(&row)
                        .ok_or_else(|| GraphError::LinearSolver("supernodal path is not closed".into()))?,
                );
            }
            let base = offsets[i] / D;
            for k in 0..w {
                let col = &vals[k * nrows..(k + 1) * nrows];
                let mut xk = [0.0; D];
                for (c, v) in xk.iter_mut().enumerate() {
                    x[(base + k) * D + c] /= col[k];
                    *v = x[(base + k) * D + c];
                }
                if xk.iter().all(|&v| v == 0.0) {
                    continue;
                }
                // x_top below k, then x[pattern] -= L_bot[:, k] x_k.
                for r in k + 1..w {
                    let l = col[r];
                    for c in 0..D {
                        x[(base + r) * D + c] -= l * xk[c];
                    }
                }
                for (&t, &l) in targets.iter().zip(&col[w..]) {
                    for c in 0..D {
                        x[t * D + c] -= l * xk[c];
                    }
                }
            }
        }
        // Pack column-major per supernode.
        let mut values = vec![0.0; total];
        for (i, &(_, _, w)) in supernodes.iter().enumerate() {
            for k in 0..w {
                for c in 0..D {
                    values[offsets[i] + c * w + k] = x[(offsets[i] / D + k) * D + c];
                }
            }
        }
        Ok(SparseColumns { supernodes, offsets, values })
    }

    /// `X_a^T X_b` for two interface nodes (their columns computed), cached per factor.
    pub(crate) fn interface_product(&mut self, a: usize, b: usize) -> SMatrix<f64, D, D> {
        let key = (a.min(b), a.max(b));
        let p = match self.interface_products.get(&key) {
            Some(p) => *p,
            None => {
                let p = self.interface[&key.0].dot(&self.interface[&key.1]);
                self.interface_products.insert(key, p);
                p
            }
        };
        if a <= b { p } else { p.transpose() }
    }

    pub(crate) fn interface(&self, node: usize) -> &SparseColumns<D> {
        &self.interface[&node]
    }

    /// Number of stored nonzeros of the Hessian's lower triangle and of its Cholesky factor.
    pub(crate) fn sizes(&self) -> (usize, usize) {
        (self.values.len(), self.l_values.len())
    }
}

impl<const D: usize> SparseColumns<D> {
    /// `self^T other` over the supernodes both reach.
    fn dot(&self, other: &Self) -> SMatrix<f64, D, D> {
        let mut out = SMatrix::<f64, D, D>::zeros();
        let (mut i, mut j) = (0, 0);
        while i < self.supernodes.len() && j < other.supernodes.len() {
            let (sa, sb) = (self.supernodes[i].0, other.supernodes[j].0);
            if sa < sb {
                i += 1;
            } else if sb < sa {
                j += 1;
            } else {
                let w = self.supernodes[i].2;
                let (oa, ob) = (self.offsets[i], other.offsets[j]);
                for r in 0..D {
                    let xa = &self.values[oa + r * w..oa + (r + 1) * w];
                    for c in 0..D {
                        let xb = &other.values[ob + c * w..ob + (c + 1) * w];
                        out[(r, c)] += xa.iter().zip(xb).map(|(p, q)| p * q).sum::<f64>();
                    }
                }
                i += 1;
                j += 1;
            }
        }
        out
    }

    /// `self^T u` for a dense column `u`.
    pub(crate) fn dot_dense(&self, u: &[f64]) -> SVector<f64, D> {
        let mut out = SVector::<f64, D>::zeros();
        for (i, &(_, b, w)) in self.supernodes.iter().enumerate() {
            let o = self.offsets[i];
            for c in 0..D {
                out[c] +=
                    self.values[o + c * w..o + (c + 1) * w].iter().zip(&u[b..b + w]).map(|(p, q)| p * q).sum::<f64>();
            }
        }
        out
    }

    /// `u += self w`.
    pub(crate) fn add_to(&self, w: &SVector<f64, D>, u: &mut [f64]) {
        for (i, &(_, b, width)) in self.supernodes.iter().enumerate() {
            let o = self.offsets[i];
            for c in 0..D {
                let wc = w[c];
                for (dst, v) in u[b..b + width].iter_mut().zip(&self.values[o + c * width..o + (c + 1) * width]) {
                    *dst += wc * v;
                }
            }
        }
    }
}
