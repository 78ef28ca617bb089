//! Row kernels of the fused inference path, written so the compiler vectorises them, and
//! compiled three times — AVX-512, AVX2 + FMA, and the baseline — with the widest the CPU has
//! chosen at run time. `exp` and `erf` are polynomial forms (no libm calls in the loops):
//! - exp: 2^k · e^r with k = round(x·log₂e), |r| ≤ ln2/2 and a degree-5 polynomial fitted for
//!   relative error on that interval (1.1e-7 in exact arithmetic, < 3e-7 as f32; clamped below
//!   at −87), evaluated with fused multiply-adds where the CPU has them;
//! - erf: Abramowitz & Stegun 7.1.26 (|error| ≤ 1.5e-7 in exact arithmetic, ≤ 1e-6 as f32).
//!
//! Sums run over 16 independent lanes and maxima over 64 (four vectors, so that the comparisons
//! do not wait on each other), which lets them vectorise (a single f32 accumulator would force the
//! exact sequential order).

const LANES: usize = 16;

/// Defines `pub fn $name(..)` that runs `$body` compiled for the widest x86-64 vector unit the
/// CPU reports (and as written elsewhere). Inside `$body`, `FMA` says whether that version may
/// fuse multiply-adds (`madd`): a fused one is one instruction there, and a call to a software
/// routine on an x86-64 CPU without FMA.
macro_rules! multiversion {
    ($(#[$meta:meta])* pub fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$meta])*
        pub fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512bw,avx512dq,avx512vl,avx2,fma")]
                unsafe fn v4($($arg: $ty),*) $(-> $ret)? {
                    #[allow(dead_code)]
                    const FMA: bool = true;
                    $body
                }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn v3($($arg: $ty),*) $(-> $ret)? {
                    #[allow(dead_code)]
                    const FMA: bool = true;
                    $body
                }
                if std::is_x86_feature_detected!("avx512f")
                    && std::is_x86_feature_detected!("avx512bw")
                    && std::is_x86_feature_detected!("avx512dq")
                    && std::is_x86_feature_detected!("avx512vl")
                {
                    // SAFETY: the CPU has every feature `v4` is compiled for.
                    return unsafe { v4($($arg),*) };
                }
                if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                    // SAFETY: as above, for `v3`.
                    return unsafe { v3($($arg),*) };
                }
            }
            #[allow(dead_code)]
            const FMA: bool = cfg!(any(target_arch = "aarch64", target_feature = "fma"));
            $body
        }
    };
}

/// a·b + c, fused (one rounding) when `F`.
#[inline(always)]
fn madd<const F: bool>(a: f32, b: f32, c: f32) -> f32 {
    if F { a.mul_add(b, c) } else { a * b + c }
}

#[inline(always)]
fn exp<const F: bool>(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // Adding 1.5·2²³ rounds to the nearest integer k and leaves k in the low mantissa bits, so
    // 2^k is built with integer ops alone (a float→int cast would not vectorise: Rust's `as`
    // saturates).
    const ROUND: f32 = 12_582_912.0;
    // e^r on |r| ≤ ln2/2: least squares in relative error on Chebyshev nodes, e^0 = 1 kept.
    const C: [f32; 6] = [
        1.0,
        0.999_999_5,
        0.499_991_42,
        0.166_681_14,
        0.041_898_753,
        0.008_261_533,
    ];
    let x = x.clamp(-87.0, 88.0);
    let y = madd::<F>(x, LOG2E, ROUND);
    let k = y - ROUND;
    let r = madd::<F>(k, -LN2_LO, madd::<F>(k, -LN2_HI, x));
    let p = C[..5].iter().rev().fold(C[5], |p, &c| madd::<F>(p, r, c));
    let two_k = y.to_bits().wrapping_sub(ROUND.to_bits()).wrapping_add(127) << 23;
    f32::from_bits(two_k) * p
}

#[inline(always)]
fn erf<const F: bool>(x: f32) -> f32 {
    const P: f32 = 0.327_591_1;
    const A: [f32; 5] = [
        0.254_829_6,
        -0.284_496_72,
        1.421_413_8,
        -1.453_152_1,
        1.061_405_4,
    ];
    let a = x.abs();
    let t = 1.0 / madd::<F>(P, a, 1.0);
    let poly = t * A[..4].iter().rev().fold(A[4], |p, &c| madd::<F>(p, t, c));
    (1.0 - poly * exp::<F>(-a * a)).copysign(x)
}

#[inline(always)]
fn sum(x: &[f32]) -> f32 {
    let mut acc = [0f32; LANES];
    let chunks = x.chunks_exact(LANES);
    let tail: f32 = chunks.remainder().iter().sum();
    for c in chunks {
        for (a, v) in acc.iter_mut().zip(c) {
            *a += v;
        }
    }
    acc.iter().sum::<f32>() + tail
}

#[inline(always)]
fn max(x: &[f32]) -> f32 {
    // Four vectors of accumulators, so that the comparisons do not wait on each other; a
    // plain comparison (no NaN rule) is one instruction.
    let bigger = |a: f32, v: f32| if v > a { v } else { a };
    let mut acc = [f32::NEG_INFINITY; 4 * LANES];
    let quads = x.chunks_exact(4 * LANES);
    let rest = quads.remainder();
    for c in quads {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a = bigger(*a, v);
        }
    }
    // What is left, a vector at a time, then at most 15 one at a time.
    let singles = rest.chunks_exact(LANES);
    let tail = singles
        .remainder()
        .iter()
        .fold(f32::NEG_INFINITY, |m, &v| bigger(m, v));
    for c in singles {
        for (a, &v) in acc[..LANES].iter_mut().zip(c) {
            *a = bigger(*a, v);
        }
    }
    acc.iter().fold(tail, |m, &v| bigger(m, v))
}

/// The mean of `x` and 1/√(variance + eps) (biased variance, as LayerNorm).
#[inline(always)]
fn mean_inv_std(x: &[f32], eps: f32) -> (f32, f32) {
    let n = x.len() as f32;
    let mean = sum(x) / n;
    let mut sq = [0f32; LANES];
    let chunks = x.chunks_exact(LANES);
    let tail: f32 = chunks
        .remainder()
        .iter()
        .map(|v| (v - mean) * (v - mean))
        .sum();
    for c in chunks {
        for (a, v) in sq.iter_mut().zip(c) {
            *a += (v - mean) * (v - mean);
        }
    }
    (
        mean,
        1.0 / ((sq.iter().sum::<f32>() + tail) / n + eps).sqrt(),
    )
}

multiversion! {
    /// In place: row ← exp(scale · (row − max row)), returning their sum — the softmax of
    /// `scale · row` before its normalisation, which the attention applies to each P·V output
    /// row (d_h wide) instead of to the scores (N wide). One pass for the maximum, one for the
    /// exponentials and their sum.
    pub fn softmax_unnormalised(row: &mut [f32], scale: f32) -> f32 {
        let m = max(row);
        let mut acc = [0f32; LANES];
        let mut chunks = row.chunks_exact_mut(LANES);
        for c in &mut chunks {
            for (a, v) in acc.iter_mut().zip(c.iter_mut()) {
                *v = exp::<FMA>((*v - m) * scale);
                *a += *v;
            }
        }
        // The last partial chunk through the same vector code, padded (600-wide rows end in
        // 8 of 16: one element at a time they would cost a third of the row).
        let rest = chunks.into_remainder();
        let mut pad = [m; LANES];
        pad[..rest.len()].copy_from_slice(rest);
        for v in &mut pad {
            *v = exp::<FMA>((*v - m) * scale);
        }
        rest.copy_from_slice(&pad[..rest.len()]);
        sum(&acc) + rest.iter().sum::<f32>()
    }
}

multiversion! {
    /// y = LayerNorm(x) · (1 + scale) + shift (no affine parameters of its own).
    pub fn norm_modulate(y: &mut [f32], x: &[f32], shift: &[f32], scale: &[f32], eps: f32) {
        let (mean, inv) = mean_inv_std(x, eps);
        for (((y, x), sh), sc) in y.iter_mut().zip(x).zip(shift).zip(scale) {
            *y = (x - mean) * inv * (1.0 + sc) + sh;
        }
    }
}

multiversion! {
    /// y = LayerNorm(x) · w + b.
    pub fn layer_norm(y: &mut [f32], x: &[f32], w: &[f32], b: &[f32], eps: f32) {
        let (mean, inv) = mean_inv_std(x, eps);
        for (((y, x), w), b) in y.iter_mut().zip(x).zip(w).zip(b) {
            *y = (x - mean) * inv * w + b;
        }
    }
}

multiversion! {
    /// o = x + y.
    pub fn add(o: &mut [f32], x: &[f32], y: &[f32]) {
        for ((o, x), y) in o.iter_mut().zip(x).zip(y) {
            *o = x + y;
        }
    }
}

multiversion! {
    /// o = x + g ⊙ y.
    pub fn gated_residual(o: &mut [f32], x: &[f32], g: &[f32], y: &[f32]) {
        for (((o, x), g), y) in o.iter_mut().zip(x).zip(g).zip(y) {
            *o = x + g * y;
        }
    }
}

multiversion! {
    /// o = a ⊙ GELU(b), GELU(b) = b·(1 + erf(b/√2))/2.
    pub fn geglu(o: &mut [f32], a: &[f32], b: &[f32]) {
        for ((o, a), &b) in o.iter_mut().zip(a).zip(b) {
            *o = a * (0.5 * b * (1.0 + erf::<FMA>(b * std::f32::consts::FRAC_1_SQRT_2)));
        }
    }
}

multiversion! {
    /// o = SiLU(a) ⊙ b = a/(1 + e^(−a)) ⊙ b (SwiGLU).
    pub fn swiglu(o: &mut [f32], a: &[f32], b: &[f32]) {
        for ((o, &a), &b) in o.iter_mut().zip(a).zip(b) {
            *o = a / (1.0 + exp::<FMA>(-a)) * b;
        }
    }
}

multiversion! {
    /// o = SiLU(x + y) = s/(1 + e^(−s)), s = x + y.
    pub fn silu_add(o: &mut [f32], x: &[f32], y: &[f32]) {
        for ((o, &x), &y) in o.iter_mut().zip(x).zip(y) {
            let s = x + y;
            *o = s / (1.0 + exp::<FMA>(-s));
        }
    }
}

multiversion! {
    /// o = GELU(x) (exact, erf form).
    pub fn gelu(o: &mut [f32], x: &[f32]) {
        for (o, &x) in o.iter_mut().zip(x) {
            *o = 0.5 * x * (1.0 + erf::<FMA>(x * std::f32::consts::FRAC_1_SQRT_2));
        }
    }
}

multiversion! {
    /// Rotate-half RoPE of every head of one token: `x`, `o` [heads · 2·half], tables [half].
    pub fn rope(o: &mut [f32], x: &[f32], cos: &[f32], sin: &[f32]) {
        let half = cos.len();
        for (o, x) in o.chunks_exact_mut(2 * half).zip(x.chunks_exact(2 * half)) {
            let (x1, x2) = x.split_at(half);
            let (o1, o2) = o.split_at_mut(half);
            for j in 0..half {
                o1[j] = x1[j] * cos[j] - x2[j] * sin[j];
                o2[j] = x1[j] * sin[j] + x2[j] * cos[j];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_and_erf_match_f64_references() {
        // Fused and unfused multiply-adds (the two kinds of version) alike.
        let mut worst_exp = [0f64; 2];
        let mut worst_erf = [0f64; 2];
        for i in 0..=200_000 {
            let x = -80.0 + i as f32 * 0.00045; // −80 … 10
            let want = (x as f64).exp();
            for (w, got) in worst_exp.iter_mut().zip([exp::<true>(x), exp::<false>(x)]) {
                *w = w.max((got as f64 - want).abs() / want);
            }
            let z = -6.0 + i as f32 * 0.00006;
            let want = reference_erf(z as f64);
            for (w, got) in worst_erf.iter_mut().zip([erf::<true>(z), erf::<false>(z)]) {
                *w = w.max((got as f64 - want).abs());
            }
        }
        assert!(
            worst_exp.iter().all(|w| *w < 3e-7),
            "exp relative error {worst_exp:?}"
        );
        assert!(
            worst_erf.iter().all(|w| *w < 1e-6),
            "erf absolute error {worst_erf:?}"
        );
    }

    /// erf by its series / continued fraction in f64 (independent of the code under test).
    fn reference_erf(x: f64) -> f64 {
        let a = x.abs();
        let v = if a < 3.0 {
            // Maclaurin series: 2/√π Σ (−1)^n x^(2n+1) / (n! (2n+1)).
            let (mut term, mut s, mut n) = (a, a, 0.0);
            while term.abs() > 1e-17 {
                n += 1.0;
                term *= -a * a / n;
                s += term / (2.0 * n + 1.0);
            }
            s * 2.0 / std::f64::consts::PI.sqrt()
        } else {
            // Continued fraction for erfc, accurate far out in the tail.
            let mut f = 0.0;
            for k in (1..60).rev() {
                f = (k as f64 / 2.0) / (a + f);
            }
            1.0 - (-a * a).exp() / std::f64::consts::PI.sqrt() / (a + f)
        };
        v.copysign(x)
    }

    #[test]
    fn row_kernels_equal_their_formulas() {
        let x: Vec<f32> = (0..37)
            .map(|i| ((i * 7919) % 101) as f32 / 13.0 - 3.0)
            .collect();
        let mut s = x.clone();
        let got_z = softmax_unnormalised(&mut s, 0.7) as f64;
        let m = x.iter().cloned().fold(f32::MIN, f32::max) as f64;
        let z: f64 = x.iter().map(|&v| ((v as f64 - m) * 0.7).exp()).sum();
        assert!((got_z - z).abs() < 1e-5 * z, "sum {got_z} against {z}");
        for (got, &v) in s.iter().zip(&x) {
            assert!((*got as f64 - ((v as f64 - m) * 0.7).exp()).abs() < 1e-6);
        }
        let (sh, sc): (Vec<f32>, Vec<f32>) = x.iter().map(|v| (v * 0.3, v * -0.2)).unzip();
        let mut y = vec![0f32; x.len()];
        norm_modulate(&mut y, &x, &sh, &sc, 1e-6);
        let mean = x.iter().map(|&v| v as f64).sum::<f64>() / 37.0;
        let var = x.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / 37.0;
        for i in 0..x.len() {
            let want =
                (x[i] as f64 - mean) / (var + 1e-6).sqrt() * (1.0 + sc[i] as f64) + sh[i] as f64;
            assert!((y[i] as f64 - want).abs() < 1e-5);
        }
    }
}
