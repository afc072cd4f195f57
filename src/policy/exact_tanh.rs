//! `tanh` over a slice, bit for bit glibc 2.36's `tanhf` (Debian 12, on which every committed
//! skill was trained), but branch-free so the loop vectorises: 8 lanes with AVX2, chosen at run
//! time. Training spends a large share of its time in `tanhf`; computing the same bits faster
//! keeps every trained weight unchanged (a test checks every finite f32 against the
//! machine's `tanhf`).
//!
//! The method is fdlibm's (Sun, 1993), as glibc's `flt-32` files carry it: for |x| ≥ 1,
//! `1 − 2 / (expm1(2|x|) + 2)`; below, `−t / (t + 2)` with `t = expm1(−2|x|)`; `expm1` reduces
//! its argument by k·ln 2 (split into a high and a low part) and corrects a rational
//! approximation on the reduced range. Every path the branchy original takes is computed for
//! every lane and the right one is selected; the operations are the same IEEE single-precision
//! operations in the same order (Rust never contracts a multiply and an add into an FMA), so
//! the results are the same bits on any CPU.

/// ln 2's leading bits (6.9313812e-1): k · LN2_HI is exact for |k| < 2^8.
const LN2_HI: f32 = f32::from_bits(0x3f31_7180);
/// ln 2 − LN2_HI (9.0580006e-6).
const LN2_LO: f32 = f32::from_bits(0x3717_f7d1);
/// 1 / ln 2 rounded to f32.
const INV_LN2: f32 = f32::from_bits(0x3fb8_aa3b);
/// The expm1 correction's polynomial in `x²/2`: fdlibm's Q1..Q5 (−3.3333335072e-2,
/// 1.5873016091e-3, −7.9365076090e-5, 4.0082177293e-6, −2.0109921195e-7), bit for bit.
const Q: [f32; 5] = [
    f32::from_bits(0xbd08_8889),
    f32::from_bits(0x3ad0_0d01),
    f32::from_bits(0xb8a6_70cd),
    f32::from_bits(0x3686_7e54),
    f32::from_bits(0xb457_edbb),
];

/// `tanh` of every value, in place.
pub fn tanh_in_place(values: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked on the line above.
        unsafe { tanh_in_place_avx2(values) };
        return;
    }
    values.iter_mut().for_each(|v| *v = tanh(*v));
}

/// The same loop compiled for 8-lane registers (SSE2's 4 lanes make the branch-free form no
/// faster than glibc's branchy scalar one).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn tanh_in_place_avx2(values: &mut [f32]) {
    values.iter_mut().for_each(|v| *v = tanh(*v));
}

/// glibc's `tanhf(x)`, branch-free.
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    let ix = x.to_bits() & 0x7fff_ffff;
    let above_one = ix >= 0x3f80_0000;
    // Beyond 22 the result is ±1; clamping keeps the unused lanes' arithmetic in range. On
    // the bits, so a NaN clamps too (0x41b0_0000 is 22.0).
    let a = f32::from_bits(ix.min(0x41b0_0000));
    let t = expm1_of_tanh_argument(if above_one { 2.0 * a } else { -2.0 * a });
    let z = if above_one {
        1.0 - 2.0 / (t + 2.0)
    } else {
        -t / (t + 2.0)
    };
    let z = if ix >= 0x41b0_0000 { 1.0 } else { z };
    let z = f32::from_bits(z.to_bits() | (x.to_bits() & 0x8000_0000));
    let z = if ix > 0x7f80_0000 { x + x } else { z }; // NaN stays NaN
    // Below 2^-55 glibc returns x·(1 + x), which rounds to x.
    if ix < 0x2400_0000 { x } else { z }
}

/// glibc's `expm1f(u)` for the arguments `tanh` passes: `u` in [2, 44] or in [−2, 0].
#[inline(always)]
fn expm1_of_tanh_argument(u: f32) -> f32 {
    let hu = u.to_bits() & 0x7fff_ffff;
    let reduced = hu > 0x3eb1_7218; // |u| > ln2 / 2
    let near = hu < 0x3f85_1592; // |u| < 1.5 ln2: only negative u here, so k = −1
    let half = if u < 0.0 { -0.5 } else { 0.5 };
    // SAFETY: |u| ≤ 44, so the value is within ±64, far inside i32.
    let k_far: i32 = unsafe { (INV_LN2 * u + half).to_int_unchecked() };
    let k = if reduced {
        if near { -1 } else { k_far }
    } else {
        0
    };
    let kf = k as f32;
    let hi = u - kf * LN2_HI;
    let lo = kf * LN2_LO;
    let r = hi - lo;
    let (x, c) = if reduced {
        (r, (hi - r) - lo)
    } else {
        (u, 0.0)
    };

    let hfx = 0.5f32 * x;
    let hxs = x * hfx;
    let r1 = 1.0 + hxs * (Q[0] + hxs * (Q[1] + hxs * (Q[2] + hxs * (Q[3] + hxs * Q[4]))));
    let t = 3.0f32 - r1 * hfx;
    let e = hxs * ((r1 - t) / (6.0f32 - x * t));
    let unreduced = x - (x * e - hxs);

    let e = x * (e - c) - c - hxs;
    let two_pow_k = f32::from_bits(((0x7f + k) as u32) << 23);
    let two_pow_minus_k = f32::from_bits(((0x7f - k) as u32) << 23);
    let k_minus_one = 0.5 * (x - e) - 0.5;
    let k_wide = (1.0 - (e - x)) * two_pow_k - 1.0;
    let k_up_to_22 = ((1.0 - two_pow_minus_k) - (e - x)) * two_pow_k;
    let k_from_23 = ((x - (e + two_pow_minus_k)) + 1.0) * two_pow_k;
    let y = if k <= -2 || k > 56 {
        k_wide
    } else if k < 23 {
        k_up_to_22
    } else {
        k_from_23
    };
    let y = if k == -1 { k_minus_one } else { y };
    let y = if k == 0 { unreduced } else { y };
    if hu < 0x3300_0000 { u } else { y }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `tanh_in_place` against the machine's `tanhf` on every `stride`-th bit pattern (both
    /// signs), plus every pattern within 64 of each threshold the method branches on.
    fn check(stride: u32) {
        let thresholds: [u32; 7] = [
            0x2400_0000, // 2^-55
            0x3280_0000, // 2^-26: expm1's own small-argument cut
            0x3e31_7218, // ln2 / 4
            0x3f05_1592, // 0.75 ln2
            0x3f80_0000, // 1
            0x4195_b844, // 27 ln2 / 2
            0x41b0_0000, // 22
        ];
        let mut near: Vec<u32> = thresholds.iter().flat_map(|&t| t - 64..t + 64).collect();
        near.extend([0x7f80_0000, 0x7fc0_0000, 0x0000_0001]);
        check_patterns(&near);
        let sampled = (0..0x7f80_0000u32).step_by(stride as usize);
        let mut chunk = Vec::with_capacity(1 << 20);
        for b in sampled {
            chunk.push(b);
            if chunk.len() == 1 << 20 {
                check_patterns(&chunk);
                chunk.clear();
            }
        }
        check_patterns(&chunk);
    }

    fn check_patterns(patterns: &[u32]) {
        let inputs: Vec<f32> = patterns
            .iter()
            .flat_map(|&b| [f32::from_bits(b), f32::from_bits(b | 0x8000_0000)])
            .collect();
        let mut ours = inputs.clone();
        tanh_in_place(&mut ours);
        for (x, y) in inputs.iter().zip(&ours) {
            let want = x.tanh();
            assert!(
                want.to_bits() == y.to_bits() || (want.is_nan() && y.is_nan()),
                "tanh({x:e}) = {y:e}, glibc {want:e}"
            );
        }
        // The scalar form (the fallback without AVX2) gives the same bits.
        for (x, y) in inputs.iter().zip(&ours).step_by(7) {
            assert!(tanh(*x).to_bits() == y.to_bits() || y.is_nan());
        }
    }

    #[test]
    fn matches_glibc_tanhf_on_a_sample_of_every_range() {
        check(257);
    }

    /// Every finite f32: `cargo test --release --lib exact_tanh -- --ignored` (about 1 min).
    #[test]
    #[ignore = "exhaustive; run in release"]
    fn matches_glibc_tanhf_on_every_f32() {
        check(1);
    }
}
