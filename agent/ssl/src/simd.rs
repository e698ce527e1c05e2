//! Run-time selection of the instruction set for the hot kernels. Kernels are written as plain lane loops,
//! `#[inline(always)]` and generic over whether FMA is available; thin `#[target_feature]` wrappers compile them
//! for AVX-512 and AVX2+FMA, and the portable build runs everywhere else.

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Isa {
    #[cfg(target_arch = "x86_64")]
    Avx512,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    Portable,
}

impl Isa {
    pub(crate) fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            if has!("avx512f") && has!("avx512dq") && has!("avx512vl") && has!("fma") {
                return Isa::Avx512;
            }
            if has!("avx2") && has!("fma") {
                return Isa::Avx2;
            }
        }
        Isa::Portable
    }

    pub(crate) fn name(self) -> &'static str {
        match self {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => "avx512",
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => "avx2+fma",
            Isa::Portable => "portable",
        }
    }
}

/// Whether the portable build may use `mul_add` (hardware FMA is baseline on aarch64; elsewhere a software fma
/// would be far slower than two roundings).
pub(crate) const PORTABLE_FMA: bool = cfg!(target_arch = "aarch64");

/// a * b + c, fused when the target has FMA.
#[inline(always)]
pub(crate) fn madd<const FMA: bool>(a: f64, b: f64, c: f64) -> f64 {
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

/// exp(x) for x <= 0 to about 1e-14 relative, in straight-line code that vectorises (no table, no branch).
/// Arguments below -700 are clamped (the result is then ~1e-304, far below anything the callers compare to).
#[inline(always)]
pub(crate) fn exp_nonpos<const FMA: bool>(x: f64) -> f64 {
    const SHIFT: f64 = 6_755_399_441_055_744.0; // 1.5 * 2^52: adding it rounds to an integer in the low bits
    const LN2_HI: f64 = 6.931_471_803_691_238e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_6e-10;
    let x = if x < -700.0 { -700.0 } else { x };
    let kf = madd::<FMA>(x, std::f64::consts::LOG2_E, SHIFT);
    let k = kf - SHIFT;
    let r = madd::<FMA>(k, -LN2_HI, x);
    let r = madd::<FMA>(k, -LN2_LO, r);
    // Taylor series to degree 11 on |r| <= ln2/2: truncation error below 1e-14.
    let mut p = 1.0 / 39_916_800.0;
    p = madd::<FMA>(p, r, 1.0 / 3_628_800.0);
    p = madd::<FMA>(p, r, 1.0 / 362_880.0);
    p = madd::<FMA>(p, r, 1.0 / 40_320.0);
    p = madd::<FMA>(p, r, 1.0 / 5_040.0);
    p = madd::<FMA>(p, r, 1.0 / 720.0);
    p = madd::<FMA>(p, r, 1.0 / 120.0);
    p = madd::<FMA>(p, r, 1.0 / 24.0);
    p = madd::<FMA>(p, r, 1.0 / 6.0);
    p = madd::<FMA>(p, r, 0.5);
    p = madd::<FMA>(p, r, 1.0);
    p = madd::<FMA>(p, r, 1.0);
    let ki = kf.to_bits() as i64 - SHIFT.to_bits() as i64;
    p * f64::from_bits(((ki + 1023) as u64) << 52)
}

/// `exp_nonpos` on eight lanes, written as one simple lane loop per step: small isomorphic loops are what the
/// SLP vectoriser reliably turns into full-width vector instructions.
#[inline(always)]
pub(crate) fn exp_nonpos8<const FMA: bool>(x: [f64; 8]) -> [f64; 8] {
    const SHIFT: f64 = 6_755_399_441_055_744.0;
    const LN2_HI: f64 = 6.931_471_803_691_238e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_6e-10;
    const C: [f64; 12] = [
        1.0 / 39_916_800.0,
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ];
    let mut xc = [0.0; 8];
    for l in 0..8 {
        xc[l] = x[l].max(-700.0);
    }
    let mut kf = [0.0; 8];
    for l in 0..8 {
        kf[l] = madd::<FMA>(xc[l], std::f64::consts::LOG2_E, SHIFT);
    }
    let mut r = [0.0; 8];
    for l in 0..8 {
        let k = kf[l] - SHIFT;
        r[l] = madd::<FMA>(k, -LN2_LO, madd::<FMA>(k, -LN2_HI, xc[l]));
    }
    let mut p = [C[0]; 8];
    for c in &C[1..] {
        for l in 0..8 {
            p[l] = madd::<FMA>(p[l], r[l], *c);
        }
    }
    let mut out = [0.0; 8];
    for l in 0..8 {
        let ki = kf[l].to_bits().wrapping_sub(SHIFT.to_bits());
        out[l] = p[l] * f64::from_bits(ki.wrapping_add(1023) << 52);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_matches_std() {
        let mut worst = 0.0f64;
        let mut x = -700.0;
        while x <= 0.0 {
            for fma in [false, true] {
                let got = if fma { exp_nonpos::<true>(x) } else { exp_nonpos::<false>(x) };
                worst = worst.max((got / x.exp() - 1.0).abs());
            }
            x += 0.0137;
        }
        assert!(worst < 1e-13, "worst relative error {worst:e}");
        let xs = [-700.5, -100.0, -10.0, -1.0, -0.3, -1e-9, 0.0, -35.25];
        for (i, v) in exp_nonpos8::<false>(xs).iter().enumerate() {
            assert!((v / xs[i].max(-700.0).exp() - 1.0).abs() < 1e-13);
        }
        assert_eq!(exp_nonpos::<false>(0.0), 1.0);
        assert!(exp_nonpos::<false>(-1e6) > 0.0);
    }
}
