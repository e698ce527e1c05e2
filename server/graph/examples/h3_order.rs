use af_graph::load::{load, AnyGraph};
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::sparse::linalg::cholesky::*;
use faer::sparse::linalg::{amd, SupernodalThreshold, SymbolicSupernodalParams};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Par, Side};
use std::time::Instant;
fn main() {
    let path = std::env::args().nth(1).unwrap();
    let l = load(std::path::Path::new(&path)).unwrap();
    let (n, ends, d): (usize, Vec<(usize,usize)>, usize) = match &l.graph {
        AnyGraph::Se3(g) => (g.num_nodes(), (0..g.num_edges()).map(|k| g.edge_ends(k)).collect(), 6),
        AnyGraph::Se2(g) => (g.num_nodes(), (0..g.num_edges()).map(|k| g.edge_ends(k)).collect(), 3),
    };
    let nv = n - 1; // node 0 fixed
    let mut pairs: Vec<(usize,usize)> = ends.iter().filter(|(i,j)| *i>0 && *j>0).map(|&(i,j)| (i.min(j)-1, i.max(j)-1)).collect();
    pairs.sort(); pairs.dedup();
    let which: usize = std::env::args().nth(2).map(|a| a.parse().unwrap()).unwrap_or(99);
    let reps: usize = std::env::args().nth(3).map(|a| a.parse().unwrap()).unwrap_or(5);
    for (dense, aggressive) in [(10.0, true)] {
        // block AMD
        let mut cols: Vec<Vec<usize>> = vec![vec![]; nv];
        for &(a,b) in &pairs { cols[b].push(a); }
        let mut cp = vec![0]; let mut ri = vec![];
        for (c, r) in cols.iter_mut().enumerate() { r.sort(); ri.extend_from_slice(r); ri.push(c); cp.push(ri.len()); }
        let mut perm = vec![0usize; nv]; let mut inv = vec![0usize; nv];
        let bm = SymbolicSparseColMatRef::new_checked(nv, nv, &cp, None, &ri);
        let mut mem = MemBuffer::new(amd::order_scratch::<usize>(nv, ri.len()));
        amd::order(&mut perm, &mut inv, bm, amd::Control { dense, aggressive }, MemStack::new(&mut mem)).unwrap();
        if std::env::var_os("H3_ND").is_some() {
            let mut adj: Vec<Vec<usize>> = vec![vec![]; nv];
            for &(a,b) in &pairs { adj[a].push(b); adj[b].push(a); }
            let leaf: usize = std::env::var("H3_ND").unwrap().parse().unwrap();
            let order = nd_order(&adj, leaf);
            for (k, &v) in order.iter().enumerate() { perm[k] = v; inv[v] = k; }
        }
        let mut below: Vec<Vec<usize>> = vec![vec![]; nv];
        for &(a,b) in &pairs { let (x,y)=(inv[a],inv[b]); below[x.min(y)].push(x.max(y)); }
        for r in &mut below { r.sort(); }
        // upper scalar pattern = transpose of lower; build upper directly: column of block y has rows of x<y.
        let mut above: Vec<Vec<usize>> = vec![vec![]; nv];
        for (x, r) in below.iter().enumerate() { for &y in r { above[y].push(x); } }
        let nn = nv*d;
        let mut ucp = vec![0]; let mut uri = vec![];
        let mut lcp = vec![0]; let mut lri = vec![];
        for y in 0..nv { for k in 0..d {
            for &x in &above[y] { uri.extend(x*d..x*d+d); }
            uri.extend(y*d..y*d+k+1); ucp.push(uri.len());
            lri.extend(y*d+k..y*d+d); for &x in &below[y] { lri.extend(x*d..x*d+d); } lcp.push(lri.len());
        }}
        let up = SymbolicSparseColMatRef::new_checked(nn, nn, &ucp, None, &uri);
        let lo = SymbolicSparseColMatRef::new_checked(nn, nn, &lcp, None, &lri);
        let mut vals = vec![0.01; lri.len()];
        for c in 0..nn { vals[lcp[c]] = 100.0 + c as f64 * 1e-3; }
        let relaxes: [(&str, Option<&[(usize, f64)]>); 4] = [("default", None), ("none", Some(&[])), ("more", Some(&[(8, 1.0), (32, 0.8), (96, 0.2), (usize::MAX, 0.1)])), ("less", Some(&[(6,1.0),(usize::MAX, 0.0)]))];
        for (ri_, (rname, relax)) in relaxes.into_iter().enumerate() {
            if which != 99 && ri_ != which { continue; }
            let mut params = CholeskySymbolicParams { supernodal_flop_ratio_threshold: SupernodalThreshold::FORCE_SUPERNODAL, ..Default::default() };
            if let Some(r) = relax { params.supernodal_params = SymbolicSupernodalParams { relax: Some(r) }; }
            let s = factorize_symbolic_cholesky(up, Side::Upper, SymmetricOrdering::Identity, params).unwrap();
            let mut lv = vec![0.0; s.len_val()];
            let mut mem = MemBuffer::new(StackReq::or(s.factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default()), s.solve_in_place_scratch::<f64>(1, Par::Seq)));
            let a = SparseColMatRef::new(lo, &vals);
            let mut best = f64::MAX;
            for _ in 0..reps {
                let t = Instant::now();
                s.factorize_numeric_llt(&mut lv, a, Side::Lower, Default::default(), Par::Seq, MemStack::new(&mut mem), Default::default()).unwrap();
                best = best.min(t.elapsed().as_secs_f64()*1e3);
            }
            let mut flops = 0f64;
            if let SymbolicCholeskyRaw::Supernodal(sn) = s.raw() {
                for k in 0..sn.n_supernodes() {
                    let b = sn.supernode_begin()[k]; let e = sn.supernode_end()[k];
                    let p = sn.supernode(k).pattern().len();
                    for c in 0..(e-b) { let cnt = (e-b-c + p) as f64; flops += cnt*cnt; }
                }
            }
            println!("amd dense={dense} aggr={aggressive} relax={rname}: L {} flops {:.3e} factor {best:.1} ms", s.len_val(), flops);
        }
    }
}

fn bfs_levels(adj: &[Vec<usize>], inset: &[bool], start: usize, level: &mut [usize]) -> Vec<Vec<usize>> {
    let mut levels = vec![vec![start]];
    level[start] = 0;
    loop {
        let mut next = vec![];
        for &v in levels.last().unwrap() { for &w in &adj[v] { if inset[w] && level[w] == usize::MAX { level[w] = levels.len(); next.push(w); } } }
        if next.is_empty() { break; }
        levels.push(next);
    }
    levels
}

fn nd_order(adj: &[Vec<usize>], leaf: usize) -> Vec<usize> {
    let n = adj.len();
    let mut inset = vec![false; n];
    let mut level = vec![usize::MAX; n];
    let mut out = Vec::with_capacity(n);
    let mut stack: Vec<Vec<usize>> = vec![(0..n).collect()];
    // post-order: process (part, separator) -> we emit in reverse at the end
    let mut rev: Vec<Vec<usize>> = vec![];
    while let Some(set) = stack.pop() {
        for &v in &set { inset[v] = true; }
        // components
        let mut comps = vec![];
        for &v in &set { level[v] = usize::MAX; }
        for &v in &set { if level[v] == usize::MAX { let lv = bfs_levels(adj, &inset, v, &mut level); comps.push(lv.concat()); } }
        for &v in &set { inset[v] = false; }
        for comp in comps {
            if comp.len() <= leaf { rev.push(amd_leaf(adj, &comp)); continue; }
            for &v in &comp { inset[v] = true; level[v] = usize::MAX; }
            let lv = bfs_levels(adj, &inset, comp[0], &mut level);
            let far = *lv.last().unwrap().iter().min_by_key(|&&v| adj[v].len()).unwrap();
            for &v in &comp { level[v] = usize::MAX; }
            let lv = bfs_levels(adj, &inset, far, &mut level);
            let half = comp.len() / 2;
            let mut acc = 0; let mut m = 0;
            for (k, l) in lv.iter().enumerate() { acc += l.len(); if acc >= half { m = k; break; } }
            if m + 1 >= lv.len() { m = lv.len().saturating_sub(2); }
            let sep: Vec<usize> = lv[m].iter().copied().filter(|&v| adj[v].iter().any(|&w| inset[w] && level[w] == m + 1)).collect();
            let sepset: std::collections::HashSet<usize> = sep.iter().copied().collect();
            let a: Vec<usize> = lv[..=m].concat().into_iter().filter(|v| !sepset.contains(v)).collect();
            let b: Vec<usize> = lv[m+1..].concat();
            for &v in &comp { inset[v] = false; }
            rev.push(sep);
            if !a.is_empty() { stack.push(a); }
            if !b.is_empty() { stack.push(b); }
        }
    }
    // rev holds separators before their parts (pre-order); reversing gives parts before separators.
    for part in rev.into_iter().rev() { out.extend(part); }
    out
}

fn amd_leaf(adj: &[Vec<usize>], comp: &[usize]) -> Vec<usize> {
    let m = comp.len();
    let local: std::collections::HashMap<usize, usize> = comp.iter().enumerate().map(|(k, &v)| (v, k)).collect();
    let mut cols: Vec<Vec<usize>> = vec![vec![]; m];
    for (k, &v) in comp.iter().enumerate() { for &w in &adj[v] { if let Some(&l) = local.get(&w) { if l < k { cols[k].push(l); } } } cols[k].sort(); cols[k].dedup(); cols[k].push(k); }
    let mut cp = vec![0]; let mut ri = vec![];
    for c in &cols { ri.extend_from_slice(c); cp.push(ri.len()); }
    let bm = SymbolicSparseColMatRef::new_checked(m, m, &cp, None, &ri);
    let mut perm = vec![0usize; m]; let mut inv = vec![0usize; m];
    let mut mem = MemBuffer::new(amd::order_scratch::<usize>(m, ri.len()));
    amd::order(&mut perm, &mut inv, bm, amd::Control::default(), MemStack::new(&mut mem)).unwrap();
    perm.iter().map(|&p| comp[p]).collect()
}
