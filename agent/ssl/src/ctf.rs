//! CTF cross-relation, solved recursively for all reference microphones at once.
//!
//! # What is computed
//! The reference method keeps, per bin, P = Rbar^{-1} for the M*Q CTF unknowns and applies 21 Sherman-Morrison
//! steps per speech frame (one per pair regressor x_ij), then P <- P / lambda. The DP-RTF of microphone m relative
//! to reference r is P[(m,0),(r,0)] / P[(r,0),(r,0)]: only the M x M block of P at the first-tap indices is ever
//! read.
//!
//! # Equivalent form used here (deviation in form, not in result)
//! We keep the information matrix itself, Rbar <- lambda (Rbar + A_p) with A_p = sum_ij conj(x_ij) x_ij^T, starting
//! from I / rls_init (the same recursion as P, inverted). A_p has a closed form that needs no per-pair loop:
//! A[(a,q),(b,q')] = delta_ab S[q,q'] - conj(phi^b_q) phi^a_q' with S = sum_c conj(phi^c) phi^c^T.
//! The first-tap block of P is the inverse of the Schur complement of Rbar onto the first taps; ordering the
//! unknowns with the first taps last, a Cholesky elimination of the other M(Q-1) unknowns leaves exactly that Schur
//! complement in the trailing M x M block. Cost per bin: ~1.6k complex MACs to form Rbar + A, ~29k for the partial
//! Cholesky, a few hundred for the M x M inverse, against ~52k for 21 Hermitian sparse Sherman-Morrison steps. It is
//! also better conditioned numerically: a factorisation of a positive definite matrix instead of a long chain of
//! rank-1 downdates of P.
//!
//! # Layout
//! Every bin runs the same operations, so bins are processed `LANES` = 8 at a time in structure-of-arrays form:
//! each complex matrix element is an 8-lane real part followed by an 8-lane imaginary part, so a complex
//! multiply-add is four lane-wise FMAs with no shuffles. Rbar is stored packed lower-triangular (Hermitian). The
//! kernels are plain lane loops compiled three times (AVX-512, AVX2+FMA, portable) and picked at run time.
//!
//! Bins that are not speech in a frame are not touched (their Rbar is kept as is, no scaling), as in the reference.

// Lane loops index several arrays with the same lane number; that form is what the vectoriser wants.
#![allow(clippy::needless_range_loop)]

use rustfft::num_complex::Complex64;

use crate::simd::{Isa, PORTABLE_FMA, madd};

/// Bins processed side by side.
pub const LANES: usize = 8;

/// One complex value for `LANES` bins.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(64))]
pub struct C8 {
    pub re: [f64; LANES],
    pub im: [f64; LANES],
}

#[inline(always)]
fn off(i: usize) -> usize {
    i * (i + 1) / 2
}

/// Per-bin recursive CTF estimator for `bins` bins, M microphones and Q taps.
pub struct CtfBank {
    mics: usize,
    taps: usize,
    n: usize,
    /// Unknowns eliminated by the partial Cholesky: all but the first taps.
    ne: usize,
    bins: usize,
    groups: usize,
    npack: usize,
    forgetting: f64,
    init_diag: f64,
    /// Variable -> (mic, lag), for variables ordered with the first taps last.
    var_mic: Vec<usize>,
    var_lag: Vec<usize>,
    /// Rbar per group, packed lower.
    r: Vec<C8>,
    /// Work copy of one group's Rbar + A, factored in place.
    w: Vec<C8>,
    /// phiSS per group, [group][m * Q + q]; zero in lanes that are not speech.
    phi: Vec<C8>,
    speech: Vec<bool>,
    valid: Vec<bool>,
    /// First-tap block of P per bin, [bin][r * M + m] = P[(m,0),(r,0)].
    first_tap: Vec<Complex64>,
    isa: Isa,
}

impl CtfBank {
    pub fn new(mics: usize, taps: usize, bins: usize, forgetting: f64, rls_init: f64) -> Self {
        let n = mics * taps;
        let ne = n - mics;
        let groups = bins.div_ceil(LANES);
        let npack = n * (n + 1) / 2;
        let mut var_mic = vec![0; n];
        let mut var_lag = vec![0; n];
        for m in 0..mics {
            for q in 0..taps {
                let v = Self::var_index(mics, taps, m, q);
                var_mic[v] = m;
                var_lag[v] = q;
            }
        }
        let mut bank = Self {
            mics,
            taps,
            n,
            ne,
            bins,
            groups,
            npack,
            forgetting,
            init_diag: 1.0 / rls_init,
            var_mic,
            var_lag,
            r: vec![C8::default(); groups * npack],
            w: vec![C8::default(); npack],
            phi: vec![C8::default(); groups * n],
            speech: vec![false; groups * LANES],
            valid: vec![false; bins],
            first_tap: vec![Complex64::default(); bins * mics * mics],
            isa: Isa::detect(),
        };
        for lane in 0..groups * LANES {
            bank.reset_lane(lane);
        }
        bank
    }

    /// Index of unknown (m, q) with the first taps placed last.
    fn var_index(mics: usize, taps: usize, m: usize, q: usize) -> usize {
        if q == 0 { mics * (taps - 1) + m } else { m * (taps - 1) + q - 1 }
    }

    /// Name of the SIMD path picked at run time.
    pub fn isa_name(&self) -> &'static str {
        self.isa.name()
    }

    /// Force the portable path (for tests comparing the SIMD paths).
    pub fn force_portable(&mut self) {
        self.isa = Isa::Portable;
    }

    fn reset_lane(&mut self, lane: usize) {
        let (g, l) = (lane / LANES, lane % LANES);
        let base = g * self.npack;
        for i in 0..self.n {
            for j in 0..=i {
                let e = &mut self.r[base + off(i) + j];
                e.re[l] = if i == j { self.init_diag } else { 0.0 };
                e.im[l] = 0.0;
            }
        }
    }

    /// Start a frame: no bin is speech until `set_speech_bin` says so.
    pub fn begin_frame(&mut self) {
        self.speech.iter_mut().for_each(|s| *s = false);
        self.valid.iter_mut().for_each(|s| *s = false);
        self.phi.iter_mut().for_each(|p| *p = C8::default());
    }

    /// Mark bin `k` as speech for this frame with spectrally subtracted cross-PSD vectors `phi(m, q)`.
    pub fn set_speech_bin(&mut self, k: usize, mut phi: impl FnMut(usize, usize) -> Complex64) {
        let (g, l) = (k / LANES, k % LANES);
        self.speech[k] = true;
        for m in 0..self.mics {
            for q in 0..self.taps {
                let v = phi(m, q);
                let e = &mut self.phi[g * self.n + m * self.taps + q];
                e.re[l] = v.re;
                e.im[l] = v.im;
            }
        }
    }

    /// Update every speech bin and compute its first-tap block of P.
    pub fn update(&mut self) {
        for g in 0..self.groups {
            let lanes = &self.speech[g * LANES..(g + 1) * LANES];
            if !lanes.iter().any(|&s| s) {
                continue;
            }
            let mut scale = [1.0; LANES];
            for (s, &sp) in scale.iter_mut().zip(lanes) {
                if sp {
                    *s = self.forgetting;
                }
            }
            let mut t = [C8::default(); MAX_MICS * MAX_MICS];
            let mics = self.mics;
            let args = GroupArgs {
                n: self.n,
                ne: self.ne,
                mics,
                taps: self.taps,
                var_mic: &self.var_mic,
                var_lag: &self.var_lag,
                r: &mut self.r[g * self.npack..(g + 1) * self.npack],
                w: &mut self.w,
                phi: &self.phi[g * self.n..(g + 1) * self.n],
                scale,
                p22: &mut t[..mics * mics],
            };
            match self.isa {
                #[cfg(target_arch = "x86_64")]
                // SAFETY: the features were detected at construction.
                Isa::Avx512 => unsafe { group_avx512(args) },
                #[cfg(target_arch = "x86_64")]
                // SAFETY: as above.
                Isa::Avx2 => unsafe { group_avx2(args) },
                Isa::Portable => group_generic::<PORTABLE_FMA>(args),
            }
            for l in 0..LANES {
                let k = g * LANES + l;
                if k >= self.bins || !self.speech[k] {
                    continue;
                }
                let out = &mut self.first_tap[k * mics * mics..(k + 1) * mics * mics];
                let mut finite = true;
                for (o, e) in out.iter_mut().zip(&t[..mics * mics]) {
                    *o = Complex64::new(e.re[l], e.im[l]);
                    finite &= o.re.is_finite() && o.im.is_finite();
                }
                if finite {
                    self.valid[k] = true;
                } else {
                    // Non-finite input (or a numerical breakdown) would poison the recursion forever: restart it.
                    self.reset_lane(k);
                }
            }
        }
    }

    /// The first-tap block of P for bin k after `update`, if the bin was speech and the solve succeeded:
    /// `block[r * M + m] = P[(m,0),(r,0)]`, so the DP-RTF of m relative to r is `block[r*M+m] / block[r*M+r]`.
    pub fn first_tap_block(&self, k: usize) -> Option<&[Complex64]> {
        let mm = self.mics * self.mics;
        self.valid[k].then(|| &self.first_tap[k * mm..(k + 1) * mm])
    }

    pub fn mics(&self) -> usize {
        self.mics
    }

    pub fn bins(&self) -> usize {
        self.bins
    }
}

/// Largest array the fixed-size M x M scratch supports.
pub const MAX_MICS: usize = 16;

struct GroupArgs<'a> {
    n: usize,
    ne: usize,
    mics: usize,
    taps: usize,
    var_mic: &'a [usize],
    var_lag: &'a [usize],
    r: &'a mut [C8],
    w: &'a mut [C8],
    phi: &'a [C8],
    scale: [f64; LANES],
    /// Output: first-tap block of P, [r * M + m].
    p22: &'a mut [C8],
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2,fma")]
unsafe fn group_avx512(a: GroupArgs<'_>) {
    group_generic::<true>(a)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn group_avx2(a: GroupArgs<'_>) {
    group_generic::<true>(a)
}

/// acc += a * conj(b), lane-wise.
#[inline(always)]
fn cmac_conj<const FMA: bool>(acc: &mut C8, a: &C8, b: &C8) {
    for l in 0..LANES {
        acc.re[l] = madd::<FMA>(a.re[l], b.re[l], madd::<FMA>(a.im[l], b.im[l], acc.re[l]));
        acc.im[l] = madd::<FMA>(a.im[l], b.re[l], madd::<FMA>(-a.re[l], b.im[l], acc.im[l]));
    }
}

#[inline(always)]
fn group_generic<const FMA: bool>(a: GroupArgs<'_>) {
    let GroupArgs { n, ne, mics, taps, var_mic, var_lag, r, w, phi, scale, p22 } = a;

    // S[q][q'] = sum_c conj(phi^c_q) phi^c_q'.
    let mut s = [C8::default(); MAX_TAPS * MAX_TAPS];
    for q in 0..taps {
        for q2 in 0..taps {
            let mut acc = C8::default();
            for c in 0..mics {
                cmac_conj::<FMA>(&mut acc, &phi[c * taps + q2], &phi[c * taps + q]);
            }
            s[q * taps + q2] = acc;
        }
    }

    // W = Rbar + A; Rbar <- scale * W (lambda for speech lanes, 1 otherwise, where A = 0).
    for i in 0..n {
        let (ai, qi) = (var_mic[i], var_lag[i]);
        let row = off(i);
        for j in 0..=i {
            let (bj, qj) = (var_mic[j], var_lag[j]);
            // A[(a,q),(b,q')] = delta_ab S[q][q'] - conj(phi^b_q) phi^a_q'
            let mut e = r[row + j];
            let x = &phi[bj * taps + qi];
            let y = &phi[ai * taps + qj];
            let sd = &s[qi * taps + qj];
            let diag = ai == bj;
            for l in 0..LANES {
                // conj(x) y = (xr yr + xi yi) + j (xr yi - xi yr)
                let pr = madd::<FMA>(x.re[l], y.re[l], x.im[l] * y.im[l]);
                let pi = madd::<FMA>(x.re[l], y.im[l], -(x.im[l] * y.re[l]));
                let (sr, si) = if diag { (sd.re[l], sd.im[l]) } else { (0.0, 0.0) };
                e.re[l] += sr - pr;
                e.im[l] += si - pi;
            }
            w[row + j] = e;
            for l in 0..LANES {
                e.re[l] *= scale[l];
                e.im[l] *= scale[l];
            }
            r[row + j] = e;
        }
    }

    // Left-looking Cholesky of the first ne columns; the trailing block becomes the Schur complement.
    let mut diag0 = [[0.0f64; LANES]; MAX_N];
    for j in 0..n {
        diag0[j] = w[off(j) + j].re;
    }
    // Columns are taken two at a time and rows four at a time: each step over k then loads 6 complex lane
    // vectors for 8 complex multiply-adds, enough reuse to keep the FMA units busy rather than the loads.
    let mut j = 0;
    while j < n {
        let kmax = j.min(ne);
        let pair = j + 1 < n && (j + 1 < ne || j >= ne);
        if !pair {
            update_rows::<FMA, 1>(w, [j], j, n, kmax);
            if j < ne {
                scale_column(w, j, n, &diag0[j]);
            }
            j += 1;
            continue;
        }
        // Row j only has column j in the lower triangle.
        update_rows::<FMA, 1>(w, [j], j, j + 1, kmax);
        update_rows::<FMA, 2>(w, [j, j + 1], j + 1, n, kmax);
        if j < ne {
            scale_column(w, j, n, &diag0[j]);
            // Column j+1 still lacks the k = j term: W[i][j+1] -= L[i][j] conj(L[j+1][j]).
            let b = w[off(j + 1) + j];
            for i in j + 1..n {
                let a = w[off(i) + j];
                let mut acc = C8::default();
                cmac_conj::<FMA>(&mut acc, &a, &b);
                let e = &mut w[off(i) + j + 1];
                for l in 0..LANES {
                    e.re[l] -= acc.re[l];
                    e.im[l] -= acc.im[l];
                }
            }
            scale_column(w, j + 1, n, &diag0[j + 1]);
        }
        j += 2;
    }

    // Trailing block T (Hermitian, lower stored) -> P22 = T^{-1} via T = L L^H.
    let mut lt = [C8::default(); MAX_MICS * MAX_MICS];
    let mut dinv = [[0.0f64; LANES]; MAX_MICS];
    for jj in 0..mics {
        for ii in jj..mics {
            let mut e = w[off(ne + ii) + ne + jj];
            for k in 0..jj {
                let mut acc = C8::default();
                cmac_conj::<FMA>(&mut acc, &lt[ii * mics + k], &lt[jj * mics + k]);
                for l in 0..LANES {
                    e.re[l] -= acc.re[l];
                    e.im[l] -= acc.im[l];
                }
            }
            if ii == jj {
                let inv = inv_sqrt_pivot(&e.re, &w[off(ne + jj) + ne + jj].re);
                dinv[jj] = inv;
                for l in 0..LANES {
                    e.re[l] = 1.0 / inv[l];
                    e.im[l] = 0.0;
                }
            } else {
                for l in 0..LANES {
                    e.re[l] *= dinv[jj][l];
                    e.im[l] *= dinv[jj][l];
                }
            }
            lt[ii * mics + jj] = e;
        }
    }
    // Linv = L^{-1}, lower triangular.
    let mut linv = [C8::default(); MAX_MICS * MAX_MICS];
    for jj in 0..mics {
        linv[jj * mics + jj] = C8 { re: dinv[jj], ..C8::default() };
        for ii in jj + 1..mics {
            // Linv[i][j] = -(sum_{k=j}^{i-1} L[i][k] Linv[k][j]) / L[i][i]
            let mut acc = C8::default();
            for k in jj..ii {
                let x = &lt[ii * mics + k];
                let y = &linv[k * mics + jj];
                for l in 0..LANES {
                    acc.re[l] = madd::<FMA>(x.re[l], y.re[l], madd::<FMA>(-x.im[l], y.im[l], acc.re[l]));
                    acc.im[l] = madd::<FMA>(x.re[l], y.im[l], madd::<FMA>(x.im[l], y.re[l], acc.im[l]));
                }
            }
            let mut e = C8::default();
            for l in 0..LANES {
                e.re[l] = -acc.re[l] * dinv[ii][l];
                e.im[l] = -acc.im[l] * dinv[ii][l];
            }
            linv[ii * mics + jj] = e;
        }
    }
    // P22[m][r] = sum_{k >= max(m,r)} conj(Linv[k][m]) Linv[k][r]; stored as p22[r * M + m].
    for rr in 0..mics {
        for m in 0..mics {
            let mut acc = C8::default();
            for k in m.max(rr)..mics {
                cmac_conj::<FMA>(&mut acc, &linv[k * mics + rr], &linv[k * mics + m]);
            }
            p22[rr * mics + m] = acc;
        }
    }
}

/// For rows `rows_from..rows_to` and the C columns `cols`: W[i][c] -= sum_{k < kmax} W[i][k] conj(W[c][k]),
/// rows four at a time.
#[inline(always)]
fn update_rows<const FMA: bool, const C: usize>(
    w: &mut [C8],
    cols: [usize; C],
    rows_from: usize,
    rows_to: usize,
    kmax: usize,
) {
    let col_off = cols.map(off);
    let mut i = rows_from;
    while i + 4 <= rows_to {
        let ro = [off(i), off(i + 1), off(i + 2), off(i + 3)];
        let mut acc = [[C8::default(); C]; 4];
        for k in 0..kmax {
            let b: [C8; C] = col_off.map(|c| w[c + k]);
            for t in 0..4 {
                let a = w[ro[t] + k];
                for c in 0..C {
                    cmac_conj::<FMA>(&mut acc[t][c], &a, &b[c]);
                }
            }
        }
        for t in 0..4 {
            for c in 0..C {
                let e = &mut w[ro[t] + cols[c]];
                for l in 0..LANES {
                    e.re[l] -= acc[t][c].re[l];
                    e.im[l] -= acc[t][c].im[l];
                }
            }
        }
        i += 4;
    }
    while i < rows_to {
        let ri = off(i);
        let mut acc = [C8::default(); C];
        for k in 0..kmax {
            let a = w[ri + k];
            for c in 0..C {
                let b = w[col_off[c] + k];
                cmac_conj::<FMA>(&mut acc[c], &a, &b);
            }
        }
        for c in 0..C {
            let e = &mut w[ri + cols[c]];
            for l in 0..LANES {
                e.re[l] -= acc[c].re[l];
                e.im[l] -= acc[c].im[l];
            }
        }
        i += 1;
    }
}

/// Finish column j of the Cholesky factor: divide the entries below the pivot by sqrt(pivot).
#[inline(always)]
fn scale_column(w: &mut [C8], j: usize, n: usize, diag0: &[f64; LANES]) {
    let inv = inv_sqrt_pivot(&w[off(j) + j].re, diag0);
    for i in j + 1..n {
        let e = &mut w[off(i) + j];
        for l in 0..LANES {
            e.re[l] *= inv[l];
            e.im[l] *= inv[l];
        }
    }
}

/// 1 / sqrt(pivot), with the pivot floored at a tiny fraction of the original diagonal. The first-tap Schur
/// complement is nearly singular by design (the CTF vector is its near-null direction); flooring keeps the inverse
/// finite and dominated by that direction, which is what the DP-RTF ratios read, instead of producing NaN.
#[inline(always)]
fn inv_sqrt_pivot(pivot: &[f64; LANES], diag0: &[f64; LANES]) -> [f64; LANES] {
    let mut out = [0.0; LANES];
    for l in 0..LANES {
        let floor = 1e-14 * diag0[l].abs() + 1e-300;
        let p = if pivot[l] > floor { pivot[l] } else { floor };
        out[l] = 1.0 / p.sqrt();
    }
    out
}

/// Largest Q the fixed-size scratch supports.
pub const MAX_TAPS: usize = 16;
const MAX_N: usize = MAX_MICS * MAX_TAPS;

/// The direct form of the reference: full-storage P per bin, one Sherman-Morrison step per pair regressor,
/// visiting only the 2Q non-zeros of x (about 4.9k complex multiply-adds per bin and pair). Kept to validate
/// `CtfBank` and as the benchmark baseline.
pub struct DirectRls {
    mics: usize,
    taps: usize,
    n: usize,
    forgetting: f64,
    p: Vec<Complex64>,
    x: Vec<Complex64>,
    g: Vec<Complex64>,
    xtp: Vec<Complex64>,
}

impl DirectRls {
    pub fn new(mics: usize, taps: usize, forgetting: f64, rls_init: f64) -> Self {
        let n = mics * taps;
        let mut p = vec![Complex64::default(); n * n];
        for i in 0..n {
            p[i * n + i] = Complex64::new(rls_init, 0.0);
        }
        let z = vec![Complex64::default(); n];
        Self { mics, taps, n, forgetting, p, x: z.clone(), g: z.clone(), xtp: z }
    }

    /// One speech frame: `phi[m * Q + q]` is the spectrally subtracted cross-PSD of microphone m at lag q.
    /// Afterwards `first_tap(m, r)` reads P[(m,0),(r,0)] of the updated P (before the division by lambda, which
    /// leaves ratios unchanged).
    pub fn update(&mut self, phi: &[Complex64]) -> Vec<Complex64> {
        let (n, q) = (self.n, self.taps);
        for i in 0..self.mics {
            for j in i + 1..self.mics {
                // x_ij: block i = phi^j, block j = -phi^i.
                self.x.iter_mut().for_each(|v| *v = Complex64::default());
                for t in 0..q {
                    self.x[i * q + t] = phi[j * q + t];
                    self.x[j * q + t] = -phi[i * q + t];
                }
                // g = P conj(x); g /= 1 + x^T g; P -= g (x^T P). Only the 2Q non-zeros of x are visited.
                let nz = |t: usize| if t < q { i * q + t } else { j * q + t - q };
                for r in 0..n {
                    let mut acc = Complex64::default();
                    for t in 0..2 * q {
                        let c = nz(t);
                        acc += self.p[r * n + c] * self.x[c].conj();
                    }
                    self.g[r] = acc;
                }
                let mut den = Complex64::new(1.0, 0.0);
                for t in 0..2 * q {
                    let c = nz(t);
                    den += self.x[c] * self.g[c];
                }
                self.g.iter_mut().for_each(|v| *v /= den);
                self.xtp.iter_mut().for_each(|v| *v = Complex64::default());
                for t in 0..2 * q {
                    let r = nz(t);
                    for c in 0..n {
                        self.xtp[c] += self.x[r] * self.p[r * n + c];
                    }
                }
                for r in 0..n {
                    for c in 0..n {
                        self.p[r * n + c] -= self.g[r] * self.xtp[c];
                    }
                }
            }
        }
        let m = self.mics;
        let mut block = vec![Complex64::default(); m * m];
        for rr in 0..m {
            for mm in 0..m {
                block[rr * m + mm] = self.p[(mm * q) * n + rr * q];
            }
        }
        for v in self.p.iter_mut() {
            *v /= self.forgetting;
        }
        block
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic pseudo-random complex numbers (xorshift), enough for a numerical cross-check.
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        }
        fn c(&mut self) -> Complex64 {
            Complex64::new(self.next(), self.next())
        }
    }

    /// Cross-PSD vectors that nearly satisfy a cross relation (a common source through random CTFs plus noise),
    /// as real speech bins do: the regression is then close to singular in the CTF direction.
    fn frame_phis(rng: &mut Lcg, ctf: &[Complex64], mics: usize, taps: usize, noise: f64) -> Vec<Complex64> {
        let src: Vec<Complex64> = (0..2 * taps).map(|_| rng.c()).collect();
        let mut phi = vec![Complex64::default(); mics * taps];
        for m in 0..mics {
            for q in 0..taps {
                let mut v = Complex64::default();
                for t in 0..taps {
                    v += ctf[m * taps + t] * src[q + t];
                }
                phi[m * taps + q] = v + rng.c() * noise;
            }
        }
        phi
    }

    fn compare(mics: usize, taps: usize, noise: f64, portable: bool) {
        let bins = 11; // two groups, the second partly padding
        let lambda = 0.6;
        let mut rng = Lcg(0x9e3779b97f4a7c15);
        let ctfs: Vec<Vec<Complex64>> = (0..bins).map(|_| (0..mics * taps).map(|_| rng.c()).collect()).collect();
        let mut bank = CtfBank::new(mics, taps, bins, lambda, 1e3);
        if portable {
            bank.force_portable();
        }
        let mut direct: Vec<DirectRls> = (0..bins).map(|_| DirectRls::new(mics, taps, lambda, 1e3)).collect();
        let mut worst = 0.0f64;
        for frame in 0..60 {
            bank.begin_frame();
            let mut blocks = vec![None; bins];
            for k in 0..bins {
                // Bin 3 is never speech, bin 5 only every other frame: untouched bins must stay untouched.
                if k == 3 || (k == 5 && frame % 2 == 1) {
                    continue;
                }
                let phi = frame_phis(&mut rng, &ctfs[k], mics, taps, noise);
                bank.set_speech_bin(k, |m, q| phi[m * taps + q]);
                blocks[k] = Some(direct[k].update(&phi));
            }
            bank.update();
            for (k, block) in blocks.iter().enumerate() {
                match block {
                    None => assert!(bank.first_tap_block(k).is_none()),
                    Some(want) => {
                        let got = bank.first_tap_block(k).unwrap();
                        for r in 0..mics {
                            for m in 0..mics {
                                let a = got[r * mics + m] / got[r * mics + r];
                                let b = want[r * mics + m] / want[r * mics + r];
                                worst = worst.max((a - b).norm() / (1.0 + b.norm()));
                            }
                        }
                    }
                }
            }
        }
        assert!(worst < 1e-6, "information form vs direct Sherman-Morrison: worst DP-RTF difference {worst:e}");
    }

    #[test]
    fn information_form_equals_direct_rls() {
        compare(7, 8, 1e-2, false);
        compare(7, 8, 1e-2, true);
        compare(4, 3, 1e-1, false);
        compare(2, 8, 1e-2, false);
    }

    #[test]
    fn dp_rtf_recovers_the_first_ctf_ratio() {
        let (mics, taps, bins) = (4, 4, 1);
        let mut rng = Lcg(42);
        let ctf: Vec<Complex64> = (0..mics * taps).map(|_| rng.c()).collect();
        let mut bank = CtfBank::new(mics, taps, bins, 0.6, 1e3);
        for _ in 0..50 {
            bank.begin_frame();
            let phi = frame_phis(&mut rng, &ctf, mics, taps, 1e-6);
            bank.set_speech_bin(0, |m, q| phi[m * taps + q]);
            bank.update();
        }
        let b = bank.first_tap_block(0).unwrap();
        for r in 0..mics {
            for m in 0..mics {
                let est = b[r * mics + m] / b[r * mics + r];
                let want = ctf[m * taps] / ctf[r * taps];
                assert!((est - want).norm() < 1e-4 * want.norm().max(1.0), "m {m} r {r}: {est} vs {want}");
            }
        }
    }
}
