//! CPU twin of shaders/decode.wgsl: the same per-pixel math, line for line, over pixels in
//! parallel. Names follow the shader so the two can be read side by side.
//!
//! The shader decodes 4 pixels per invocation as `vec4` lanes with `select` instead of
//! branches; the twin does the same over [`L`] = 8 pixels at a time. The math lives in
//! src/decode/cpu/kernel.rs, which is compiled three times: in [`avx2`] over `__m256` lanes
//! with AVX2 and FMA (picked at run time where the CPU has them), in `avx2::pairs` over two
//! such registers per value (16 pixels a step, the default: the kernel is one long chain of
//! dependent operations per pixel, and two independent registers hide each operation's
//! latency; src/decode/cpu/pairs.rs; compiled a second time for [`SPECIAL_SHIFTS`] line shifts,
//! the default period, with the shift count a constant), and in [`portable`] over arrays (any
//! other CPU). All
//! evaluate every lane with the same operations in the same order as the shader (`mul_add` is
//! the shader's `fma`); the AVX2 lanes give the same bits one register wide or two. With 8-bit samples the Gray code is first read for
//! [`G`] = 32 pixels at a time on byte lanes (`gray_bytes`: 32 u8 lanes per AVX2 register, or
//! 32-byte arrays), which gives the f32 lanes' stripe, weak bits and boundary bits exactly:
//! with inverse frames `d = I - I_inv` is an integer either way; without, each bit is compared
//! with per-pixel bytes ([`GrayThr`], formed in the kernel's lanes from the f32 tests against
//! the pixel's threshold) that give the f32 comparisons for every sample byte. 16-bit stacks
//! keep the f32 reader. [`KernelChoice`] forces the portable lanes, the AVX2 lanes one register
//! wide, or the f32 Gray reader, to test and time each.

use rayon::prelude::*;

use super::params::{DecodeOutput, DecodeParams};
use crate::stack::{SamplesRef, Stack, StackView};

pub use super::params::{
    AMBIGUOUS, INCONSISTENT, LINE_WEAK, MIXED, NO_SIGNAL, NO_STRIPE, OUT_OF_RANGE, SATURATED,
    UNSETTLED_STRIPE, VALID,
};
const TAU: f32 = std::f32::consts::TAU;
/// 1 / (2π²), the shader's `INV_2PI2`: blur σ² = β p² / (2π²).
#[expect(
    clippy::excessive_precision,
    reason = "the shader's constant, digit for digit"
)]
const INV_2PI2: f32 = 0.050_660_591_821_168_89;

/// Pixels decoded together (the shader's vec4, wider).
pub const L: usize = 8;

/// A sample type of the frames (u8 or u16).
pub trait Sample: Copy + Default + Send + Sync + Into<f32> {
    /// The samples as bytes where they are 8-bit (the Gray code is then read on u8 lanes).
    fn as_u8(s: &[Self]) -> Option<&[u8]>;

    /// Lanes `0..L` at `s` as i32 (AVX2; `s` holds at least L samples).
    ///
    /// # Safety
    /// The CPU must have AVX2 and `s` must point at L readable samples.
    #[cfg(target_arch = "x86_64")]
    unsafe fn load_avx2(s: *const Self) -> std::arch::x86_64::__m256i;
}

impl Sample for u8 {
    fn as_u8(s: &[u8]) -> Option<&[u8]> {
        Some(s)
    }

    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn load_avx2(s: *const u8) -> std::arch::x86_64::__m256i {
        use std::arch::x86_64::*;
        // SAFETY: the caller guarantees AVX2 and 8 readable bytes at `s`.
        unsafe { _mm256_cvtepu8_epi32(_mm_loadl_epi64(s as *const __m128i)) }
    }
}

impl Sample for u16 {
    fn as_u8(_: &[u16]) -> Option<&[u8]> {
        None
    }

    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn load_avx2(s: *const u16) -> std::arch::x86_64::__m256i {
        use std::arch::x86_64::*;
        // SAFETY: the caller guarantees AVX2 and 16 readable bytes at `s`.
        unsafe { _mm256_cvtepu16_epi32(_mm_loadu_si128(s as *const __m128i)) }
    }
}

/// The frames of a band, in canonical order, at their sample type.
struct Frames<'a, T> {
    frames: Vec<&'a [T]>,
    /// The shortest frame's length (samples): pixels `i..i + L` are in every frame where
    /// `i + L <= len`, so the kernel tests that once for all its frames.
    len: usize,
}

impl<'a, T> Frames<'a, T> {
    /// The frames, checked to hold every frame `params` reads (so that the lanes may index
    /// them unchecked).
    fn new(frames: Vec<&'a [T]>, params: &DecodeParams) -> Self {
        let used = frames_used(params);
        assert!(
            frames.len() >= used,
            "the decode reads {used} frames, the band has {}",
            frames.len()
        );
        let len = frames.iter().map(|f| f.len()).min().unwrap_or(0);
        Frames { frames, len }
    }
}

/// The number of frames the kernel reads: one more than the highest index of white, black
/// and the decoded axes' Gray (and inverse) and line frames.
fn frames_used(params: &DecodeParams) -> usize {
    let mut n = params.white.max(params.black) + 1;
    for a in 0..2 {
        if params.axes_mask & (1 << a) == 0 {
            continue;
        }
        let ax = &params.axis[a];
        if ax.bits > 0 {
            n = n.max(ax.gray_frame0 + ax.bits * (1 + params.has_inverse));
        }
        if ax.shifts > 0 {
            n = n.max(ax.line_frame0 + ax.shifts);
        }
    }
    n as usize
}

/// The line-shift count the kernel is compiled for besides the general one (`decode_chunk`'s
/// `N`): the default pattern's (`gcls patterns --period 8`). With it known the DFT and z^n
/// unroll and the axis's constants fold, the same operations on the same values.
const SPECIAL_SHIFTS: u32 = 8;

/// Whether every decoded axis with a line shift has [`SPECIAL_SHIFTS`] shifts.
fn special_shifts(params: &DecodeParams) -> bool {
    (0..2).all(|a| {
        let s = params.axis[a].shifts;
        params.axes_mask & (1 << a) == 0 || s == 0 || s == SPECIAL_SHIFTS
    })
}

/// One axis's output slices of a chunk.
struct AxisChunk<'a> {
    axis: usize,
    coord: &'a mut [f32],
    sigma: &'a mut [f32],
    stripe: &'a mut [u32],
}

/// A chunk of pixels and its outputs.
struct Chunk<'a> {
    start: usize,
    mask: &'a mut [u8],
    modulation: &'a mut [f32],
    /// In axis order.
    axes: Vec<AxisChunk<'a>>,
}

/// Pixels whose Gray code is read together on u8 lanes (one AVX2 register of bytes).
pub const G: usize = 32;

/// The Gray code of one axis for [`G`] pixels, read on the 8-bit samples directly. With
/// inverse frames `d = I - I_inv` is exact in bytes; without, each bit is the byte compare
/// `I >= gt` and its weak test `lo <= I <= hi` against per-pixel bytes ([`GrayThr`]) that give
/// the f32 comparisons `I - thr > 0` and `|I - thr| < min_bit_margin` for every byte value.
/// The bytes the kernel's `gray` and `fine_gray` would compute in f32 lanes, bit for bit: the
/// period's stripe and its weak bits (low and high byte), the boundary bits (with inverses the
/// absolute differences, without their samples `I`, from which the kernel forms `I - thr` as
/// the f32 reader does), the Gray bits finer than the period (as the low bits of the fine
/// stripe) and whether any of them is weak.
#[derive(Clone, Copy, Default)]
struct GrayBytes {
    stripe_lo: [u8; G],
    stripe_hi: [u8; G],
    weak_lo: [u8; G],
    weak_hi: [u8; G],
    d_lo: [u8; G],
    d_hi: [u8; G],
    fine: [u8; G],
    fine_weak: [u8; G],
}

/// Without inverse frames, the byte tests of [`G`] pixels that give the f32 reader's tests
/// against the pixel's threshold `thr = black + e·(white − black)` for every sample byte `I`:
/// `I - thr > 0` is `I >= gt` where `gt_en` is 0xff (else never), `|I - thr| < min_bit_margin`
/// is `lo <= I <= hi` where `weak_en` is 0xff (else never). Computed in the kernel's lanes
/// (`gray_thresholds` in src/decode/cpu/kernel.rs), from the f32 expressions themselves.
#[derive(Clone, Copy, Default)]
struct GrayThr {
    gt: [u8; G],
    gt_en: [u8; G],
    lo: [u8; G],
    hi: [u8; G],
    weak_en: [u8; G],
}

/// How axis a's Gray code is read on bytes: the 8-bit frames and the weak threshold. `None`
/// where it is not (16-bit samples, more than 16 period bits or more than 8 finer bits): the
/// kernel then reads it in f32 lanes.
struct GrayPlan<'a> {
    frames: Vec<&'a [u8]>,
    /// Whether the stack has inverse frames (else the bits are read against [`GrayThr`]).
    inverse: bool,
    /// With inverses, `|d| < min_bit_margin` as `|d| <= weak_max` on bytes; `None`: no
    /// difference is weak.
    weak_max: Option<u8>,
}

fn gray_plan<'a, T: Sample>(params: &DecodeParams, fr: &Frames<'a, T>) -> Option<GrayPlan<'a>> {
    for a in 0..2 {
        if params.axes_mask & (1 << a) != 0 {
            let ax = &params.axis[a];
            if ax.bits - ax.fine_bits > 16 || ax.fine_bits > 8 {
                return None;
            }
        }
    }
    let frames = fr
        .frames
        .iter()
        .map(|f| T::as_u8(f))
        .collect::<Option<Vec<_>>>()?;
    // The largest byte value below the margin (the f32 comparison of the f32 lanes, per value).
    let weak_max = (0..=255u8)
        .rev()
        .find(|&k| (k as f32) < params.min_bit_margin);
    Some(GrayPlan {
        frames,
        inverse: params.has_inverse == 1,
        weak_max,
    })
}

/// Bytes i .. i + G of `f` (zero past the end).
#[inline(always)]
fn bytes32(f: &[u8], i: usize) -> [u8; G] {
    match f.get(i..i + G) {
        Some(s) => s.try_into().expect("G bytes"),
        None => {
            let mut r = [0u8; G];
            for (l, r) in r.iter_mut().enumerate() {
                *r = f.get(i + l).copied().unwrap_or(0);
            }
            r
        }
    }
}

/// The portable byte Gray reader (loops over G bytes that LLVM vectorises): the same bytes as
/// the AVX2 one. `th`: the thresholds of a stack without inverse frames.
fn gray_bytes_portable(
    params: &DecodeParams,
    plan: &GrayPlan,
    th: Option<&GrayThr>,
    a: usize,
    i: usize,
) -> GrayBytes {
    let ax = &params.axis[a];
    let (bits, fine) = (ax.bits, ax.fine_bits);
    let mut g = GrayBytes::default();
    let mut binary = [0u8; G];
    let (tmax, wen) = match plan.weak_max {
        Some(t) => (t, 0xffu8),
        None => (0, 0),
    };
    let bit = |b: u32, g: &mut GrayBytes, binary: &mut [u8; G]| -> [u8; G] {
        let f = ax.gray_frame0 + b;
        let v = bytes32(plan.frames[f as usize], i);
        let mut weak = [0u8; G];
        if let Some(th) = th {
            for l in 0..G {
                binary[l] ^= if v[l] >= th.gt[l] { th.gt_en[l] } else { 0 };
                let w = v[l] >= th.lo[l] && v[l] <= th.hi[l];
                weak[l] = if w { th.weak_en[l] } else { 0 };
                if binary[l] != 0 {
                    g.d_lo[l] = v[l];
                } else {
                    g.d_hi[l] = v[l];
                }
            }
            return weak;
        }
        let w = bytes32(plan.frames[(f + bits) as usize], i);
        for l in 0..G {
            binary[l] ^= if v[l] > w[l] { 0xff } else { 0 };
            let ad = v[l].abs_diff(w[l]);
            weak[l] = if ad <= tmax { wen } else { 0 };
            if binary[l] != 0 {
                g.d_lo[l] = ad;
            } else {
                g.d_hi[l] = ad;
            }
        }
        weak
    };
    for j in 0..bits - fine {
        let b = bits - 1 - j;
        let weak = bit(b, &mut g, &mut binary);
        let s = b - fine;
        let m = (1u32 << (s & 7)) as u8;
        let (st, wk) = if s < 8 {
            (&mut g.stripe_lo, &mut g.weak_lo)
        } else {
            (&mut g.stripe_hi, &mut g.weak_hi)
        };
        for l in 0..G {
            st[l] |= binary[l] & m;
            wk[l] |= weak[l] & m;
        }
    }
    // The finer bits continue the running XOR; they leave d_lo and d_hi alone.
    let (d_lo, d_hi) = (g.d_lo, g.d_hi);
    for j in 0..fine {
        let b = fine - 1 - j;
        let weak = bit(b, &mut g, &mut binary);
        let m = (1u32 << b) as u8;
        for l in 0..G {
            g.fine[l] |= binary[l] & m;
            g.fine_weak[l] |= weak[l];
        }
    }
    g.d_lo = d_lo;
    g.d_hi = d_hi;
    g
}

fn dft_entry(params: &DecodeParams, e: u32) -> [f32; 2] {
    let v = params.dft[(e >> 1) as usize];
    if e & 1 == 0 {
        [v[0], v[1]]
    } else {
        [v[2], v[3]]
    }
}

fn cmul(a: [f32; 2], b: [f32; 2]) -> [f32; 2] {
    [a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0]]
}

/// Per axis and shift k, the DFT factors e_m = exp(-i 2 pi m k / n) of harmonics 1..3 as
/// (re, im) pairs, formed from the parameter table as the shader forms them.
/// Zero past the axis's shifts (at most [`crate::pattern::MAX_LINE_SHIFTS`]).
fn twiddles(params: &DecodeParams) -> [Twiddles; 2] {
    std::array::from_fn(|a| {
        std::array::from_fn(|k| {
            if k as u32 >= params.axis[a].shifts {
                return [0.0; 6];
            }
            let cs = dft_entry(params, 32 * a as u32 + k as u32);
            let e1 = [cs[0], -cs[1]];
            let e2 = cmul(e1, e1);
            let e3 = cmul(e2, e1);
            [e1[0], e1[1], e2[0], e2[1], e3[0], e3[1]]
        })
    })
}

/// One axis's DFT factors ([`twiddles`]), one row per shift.
type Twiddles = [[f32; 6]; crate::pattern::MAX_LINE_SHIFTS as usize];

/// The entry of an AVX2 lane module (`avx2`, `avx2::pairs`), after its kernel: `run_avx2`
/// carries the target features into `decode_chunk`, `run` (visibility `$vis`) checks the CPU
/// and returns false, having done nothing, where it lacks AVX2 or FMA.
#[cfg(target_arch = "x86_64")]
macro_rules! avx2_entry {
    ($vis:vis) => {
        #[target_feature(enable = "avx2,fma")]
        fn run_avx2<T: Sample>(
            params: &DecodeParams,
            fr: &Frames<T>,
            plan: Option<&GrayPlan>,
            chunk: &mut Chunk,
        ) {
            decode_chunk(params, fr, plan, chunk)
        }

        /// Decodes `chunk` with AVX2 and FMA; false (and nothing done) where the CPU lacks
        /// them.
        $vis fn run<T: Sample>(
            params: &DecodeParams,
            fr: &Frames<T>,
            plan: Option<&GrayPlan>,
            chunk: &mut Chunk,
        ) -> bool {
            if !crate::decode::cpu::avx2::available() {
                return false;
            }
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            unsafe { run_avx2(params, fr, plan, chunk) };
            true
        }
    };
}

/// `F op f32` and `f32 op F` through `F::splat`, for the register lanes (`avx2` and
/// `avx2::pairs`; the portable lanes map the scalar over their array).
macro_rules! splat_op {
    ($tr:ident, $f:ident) => {
        impl $tr<f32> for F {
            type Output = F;
            #[inline(always)]
            fn $f(self, o: f32) -> F {
                self.$f(F::splat(o))
            }
        }
        impl $tr<F> for f32 {
            type Output = F;
            #[inline(always)]
            fn $f(self, o: F) -> F {
                F::splat(self).$f(o)
            }
        }
    };
}

/// Portable lanes: arrays whose element-wise loops LLVM may turn into SIMD.
mod portable {
    use std::ops::{Add, BitAnd, BitOr, BitXor, Div, Mul, Neg, Not, Sub};

    use super::*;

    #[derive(Clone, Copy, Debug, PartialEq)]
    pub struct F(pub [f32; L]);
    #[derive(Clone, Copy, Debug, PartialEq)]
    pub struct U(pub [u32; L]);
    /// Masks: all-ones / all-zeros words.
    #[derive(Clone, Copy, Debug, PartialEq)]
    pub struct B(pub [u32; L]);

    macro_rules! lanes {
        ($t:ident, $e:ty) => {
            impl $t {
                #[inline(always)]
                pub fn splat(x: $e) -> Self {
                    $t([x; L])
                }
                #[inline(always)]
                fn map(self, f: impl Fn($e) -> $e) -> Self {
                    let mut r = self.0;
                    for l in 0..L {
                        r[l] = f(self.0[l]);
                    }
                    $t(r)
                }
                #[inline(always)]
                fn zip(self, o: Self, f: impl Fn($e, $e) -> $e) -> Self {
                    let mut r = self.0;
                    for l in 0..L {
                        r[l] = f(self.0[l], o.0[l]);
                    }
                    $t(r)
                }
                #[inline(always)]
                fn cmp(self, o: Self, f: impl Fn($e, $e) -> bool) -> B {
                    let mut r = [0u32; L];
                    for l in 0..L {
                        r[l] = if f(self.0[l], o.0[l]) { u32::MAX } else { 0 };
                    }
                    B(r)
                }
                #[inline(always)]
                fn lt(self, o: Self) -> B {
                    self.cmp(o, |a, b| a < b)
                }
                #[inline(always)]
                fn ge(self, o: Self) -> B {
                    self.cmp(o, |a, b| a >= b)
                }
                #[inline(always)]
                fn gt(self, o: Self) -> B {
                    self.cmp(o, |a, b| a > b)
                }
                #[inline(always)]
                fn eq(self, o: Self) -> B {
                    self.cmp(o, |a, b| a == b)
                }
                #[inline(always)]
                fn store(self, dst: &mut [$e]) {
                    let n = dst.len();
                    dst.copy_from_slice(&self.0[..n]);
                }
            }
        };
    }
    lanes!(F, f32);
    lanes!(U, u32);

    macro_rules! binop {
        ($tr:ident, $f:ident, $t:ident, $e:ty, $op:tt) => {
            impl $tr for $t {
                type Output = $t;
                #[inline(always)]
                fn $f(self, o: $t) -> $t {
                    self.zip(o, |a, b| a $op b)
                }
            }
        };
    }
    binop!(Add, add, F, f32, +);
    binop!(Sub, sub, F, f32, -);
    binop!(Mul, mul, F, f32, *);
    binop!(Div, div, F, f32, /);
    binop!(Add, add, U, u32, +);
    binop!(Sub, sub, U, u32, -);
    binop!(BitAnd, bitand, U, u32, &);
    binop!(BitOr, bitor, U, u32, |);
    binop!(BitXor, bitxor, U, u32, ^);

    macro_rules! scalar_op {
        ($tr:ident, $f:ident, $op:tt) => {
            impl $tr<f32> for F {
                type Output = F;
                #[inline(always)]
                fn $f(self, o: f32) -> F {
                    self.map(|a| a $op o)
                }
            }
            impl $tr<F> for f32 {
                type Output = F;
                #[inline(always)]
                fn $f(self, o: F) -> F {
                    o.map(|b| self $op b)
                }
            }
        };
    }
    scalar_op!(Add, add, +);
    scalar_op!(Sub, sub, -);
    scalar_op!(Mul, mul, *);

    impl Neg for F {
        type Output = F;
        #[inline(always)]
        fn neg(self) -> F {
            self.map(|a| -a)
        }
    }
    impl Not for U {
        type Output = U;
        #[inline(always)]
        fn not(self) -> U {
            self.map(|a| !a)
        }
    }
    impl BitAnd for B {
        type Output = B;
        #[inline(always)]
        fn bitand(self, o: B) -> B {
            B(U(self.0).bitand(U(o.0)).0)
        }
    }
    impl BitOr for B {
        type Output = B;
        #[inline(always)]
        fn bitor(self, o: B) -> B {
            B(U(self.0).bitor(U(o.0)).0)
        }
    }
    impl Not for B {
        type Output = B;
        #[inline(always)]
        fn not(self) -> B {
            B((!U(self.0)).0)
        }
    }

    /// WGSL `select(f, t, c)`: `t` where `c`, else `f`.
    pub trait Select: Sized {
        fn select(f: Self, t: Self, c: B) -> Self;
    }
    impl Select for U {
        #[inline(always)]
        fn select(f: U, t: U, c: B) -> U {
            (t & U(c.0)) | (f & !U(c.0))
        }
    }
    impl Select for F {
        #[inline(always)]
        fn select(f: F, t: F, c: B) -> F {
            F::from_bits(U::select(f.to_bits(), t.to_bits(), c))
        }
    }
    #[inline(always)]
    fn select<T: Select>(f: T, t: T, c: B) -> T {
        T::select(f, t, c)
    }

    impl F {
        #[inline(always)]
        fn abs(self) -> F {
            self.map(f32::abs)
        }
        #[inline(always)]
        fn sqrt(self) -> F {
            self.map(f32::sqrt)
        }
        #[inline(always)]
        fn rsqrt(self) -> F {
            self.map(|a| 1.0 / a.sqrt())
        }
        #[inline(always)]
        fn floor(self) -> F {
            self.map(f32::floor)
        }
        #[inline(always)]
        fn max(self, o: F) -> F {
            self.zip(o, f32::max)
        }
        #[inline(always)]
        fn min(self, o: F) -> F {
            self.zip(o, f32::min)
        }
        #[inline(always)]
        fn clamp(self, lo: f32, hi: f32) -> F {
            self.map(|a| a.max(lo).min(hi))
        }
        /// `self * b + c` (fused on the AVX2 path; here rounded twice).
        #[inline(always)]
        fn mul_add(self, b: F, c: F) -> F {
            self * b + c
        }
        #[inline(always)]
        fn from_u(u: U) -> F {
            let mut r = [0f32; L];
            for l in 0..L {
                r[l] = u.0[l] as i32 as f32;
            }
            F(r)
        }
        /// Truncation towards zero (of integral values here).
        #[inline(always)]
        fn to_i(self) -> U {
            let mut r = [0u32; L];
            for l in 0..L {
                r[l] = self.0[l] as i32 as u32;
            }
            U(r)
        }
        #[inline(always)]
        fn to_bits(self) -> U {
            let mut r = [0u32; L];
            for l in 0..L {
                r[l] = self.0[l].to_bits();
            }
            U(r)
        }
        #[inline(always)]
        fn from_bits(u: U) -> F {
            let mut r = [0f32; L];
            for l in 0..L {
                r[l] = f32::from_bits(u.0[l]);
            }
            F(r)
        }
    }

    impl U {
        #[inline(always)]
        fn shl(self, b: u32) -> U {
            self.map(|a| a.wrapping_shl(b))
        }
        #[inline(always)]
        fn shr(self, b: u32) -> U {
            self.map(|a| a.wrapping_shr(b))
        }
        /// The lowest set bit (0 for 0).
        #[inline(always)]
        fn lowbit(self) -> U {
            self.map(|a| a & a.wrapping_neg())
        }
        #[inline(always)]
        fn from_mask(b: B) -> U {
            U(b.0)
        }
        #[inline(always)]
        fn store_bytes(self, dst: &mut [u8]) {
            for (d, &s) in dst.iter_mut().zip(&self.0) {
                *d = s as u8;
            }
        }
    }

    impl U {
        /// Bytes `b[0..L]`, one per lane.
        #[inline(always)]
        fn from_bytes(b: &[u8]) -> U {
            let mut r = [0u32; L];
            for l in 0..L {
                r[l] = b[l] as u32;
            }
            U(r)
        }
    }

    #[inline(always)]
    fn gray_bytes(
        params: &DecodeParams,
        plan: &GrayPlan,
        th: Option<&GrayThr>,
        a: usize,
        i: usize,
    ) -> GrayBytes {
        gray_bytes_portable(params, plan, th, a, i)
    }

    /// Pixels i .. i + L of `frame` (zero past the end).
    #[inline(always)]
    fn sample<T: Sample>(fr: &Frames<T>, frame: u32, i: usize) -> F {
        let f = fr.frames[frame as usize];
        let mut r = [0f32; L];
        if let Some(s) = f.get(i..i + L) {
            for l in 0..L {
                r[l] = s[l].into();
            }
        } else {
            for l in 0..L {
                r[l] = f.get(i + l).copied().unwrap_or_default().into();
            }
        }
        F(r)
    }

    /// Whether this module also compiles the kernel for [`SPECIAL_SHIFTS`] (only the default
    /// lanes, `avx2::pairs`, do: each copy of the kernel costs compile time).
    const SPECIALISED: bool = false;

    include!("kernel.rs");

    pub(super) fn run<T: Sample>(
        params: &DecodeParams,
        fr: &Frames<T>,
        plan: Option<&GrayPlan>,
        chunk: &mut Chunk,
    ) {
        decode_chunk(params, fr, plan, chunk)
    }

    /// Scalar atan2 of the shader's polynomial (one lane of `fast_atan2`).
    pub fn fast_atan2_scalar(y: f32, x: f32) -> f32 {
        fast_atan2(F::splat(y), F::splat(x)).0[0]
    }
    /// Scalar `ln_poly` / `exp_poly` (one lane).
    pub fn ln_exp_scalar(x: f32) -> (f32, f32) {
        (ln_poly(F::splat(x)).0[0], exp_poly(F::splat(x)).0[0])
    }
}

/// AVX2 + FMA lanes (`__m256`). Every operation is an `#[inline(always)]` wrapper of an
/// intrinsic, inlined into [`avx2::run`], which enables the features.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;
    use std::ops::{Add, BitAnd, BitOr, BitXor, Div, Mul, Neg, Not, Sub};

    use super::*;

    #[derive(Clone, Copy)]
    pub struct F(__m256);
    #[derive(Clone, Copy)]
    pub struct U(__m256i);
    /// Masks: all-ones / all-zeros words.
    #[derive(Clone, Copy)]
    pub struct B(__m256);

    // SAFETY (for every `unsafe` block in this module): these run only inside `run`, which is
    // entered only where the CPU has AVX2 and FMA.
    macro_rules! op {
        ($tr:ident, $f:ident, $t:ident, $intr:ident) => {
            impl $tr for $t {
                type Output = $t;
                #[inline(always)]
                fn $f(self, o: $t) -> $t {
                    $t(unsafe { $intr(self.0, o.0) })
                }
            }
        };
    }
    op!(Add, add, F, _mm256_add_ps);
    op!(Sub, sub, F, _mm256_sub_ps);
    op!(Mul, mul, F, _mm256_mul_ps);
    op!(Div, div, F, _mm256_div_ps);
    op!(Add, add, U, _mm256_add_epi32);
    op!(Sub, sub, U, _mm256_sub_epi32);
    op!(BitAnd, bitand, U, _mm256_and_si256);
    op!(BitOr, bitor, U, _mm256_or_si256);
    op!(BitXor, bitxor, U, _mm256_xor_si256);
    op!(BitAnd, bitand, B, _mm256_and_ps);
    op!(BitOr, bitor, B, _mm256_or_ps);

    splat_op!(Add, add);
    splat_op!(Sub, sub);
    splat_op!(Mul, mul);

    impl Neg for F {
        type Output = F;
        #[inline(always)]
        fn neg(self) -> F {
            F(unsafe { _mm256_xor_ps(self.0, _mm256_set1_ps(-0.0)) })
        }
    }
    impl Not for U {
        type Output = U;
        #[inline(always)]
        fn not(self) -> U {
            U(unsafe { _mm256_xor_si256(self.0, _mm256_set1_epi32(-1)) })
        }
    }
    impl Not for B {
        type Output = B;
        #[inline(always)]
        fn not(self) -> B {
            B(unsafe { _mm256_xor_ps(self.0, _mm256_castsi256_ps(_mm256_set1_epi32(-1))) })
        }
    }

    /// WGSL `select(f, t, c)`: `t` where `c`, else `f`.
    pub trait Select: Sized {
        fn select(f: Self, t: Self, c: B) -> Self;
    }
    impl Select for F {
        #[inline(always)]
        fn select(f: F, t: F, c: B) -> F {
            F(unsafe { _mm256_blendv_ps(f.0, t.0, c.0) })
        }
    }
    impl Select for U {
        #[inline(always)]
        fn select(f: U, t: U, c: B) -> U {
            U(unsafe {
                _mm256_castps_si256(_mm256_blendv_ps(
                    _mm256_castsi256_ps(f.0),
                    _mm256_castsi256_ps(t.0),
                    c.0,
                ))
            })
        }
    }
    #[inline(always)]
    fn select<T: Select>(f: T, t: T, c: B) -> T {
        T::select(f, t, c)
    }

    impl F {
        #[inline(always)]
        pub fn splat(x: f32) -> F {
            F(unsafe { _mm256_set1_ps(x) })
        }
        #[inline(always)]
        fn cmp<const P: i32>(self, o: F) -> B {
            B(unsafe { _mm256_cmp_ps::<P>(self.0, o.0) })
        }
        #[inline(always)]
        fn lt(self, o: F) -> B {
            self.cmp::<_CMP_LT_OQ>(o)
        }
        #[inline(always)]
        fn ge(self, o: F) -> B {
            self.cmp::<_CMP_GE_OQ>(o)
        }
        #[inline(always)]
        fn gt(self, o: F) -> B {
            self.cmp::<_CMP_GT_OQ>(o)
        }
        #[inline(always)]
        fn eq(self, o: F) -> B {
            self.cmp::<_CMP_EQ_OQ>(o)
        }
        #[inline(always)]
        fn abs(self) -> F {
            F(unsafe { _mm256_andnot_ps(_mm256_set1_ps(-0.0), self.0) })
        }
        #[inline(always)]
        fn sqrt(self) -> F {
            F(unsafe { _mm256_sqrt_ps(self.0) })
        }
        /// 1 / sqrt: the 12-bit estimate and one Newton step.
        #[inline(always)]
        fn rsqrt(self) -> F {
            let y = F(unsafe { _mm256_rsqrt_ps(self.0) });
            let hx = self * -0.5;
            y * (hx * y).mul_add(y, F::splat(1.5))
        }
        #[inline(always)]
        fn floor(self) -> F {
            F(unsafe { _mm256_floor_ps(self.0) })
        }
        #[inline(always)]
        fn max(self, o: F) -> F {
            F(unsafe { _mm256_max_ps(self.0, o.0) })
        }
        #[inline(always)]
        fn min(self, o: F) -> F {
            F(unsafe { _mm256_min_ps(self.0, o.0) })
        }
        #[inline(always)]
        fn clamp(self, lo: f32, hi: f32) -> F {
            self.max(F::splat(lo)).min(F::splat(hi))
        }
        #[inline(always)]
        fn mul_add(self, b: F, c: F) -> F {
            F(unsafe { _mm256_fmadd_ps(self.0, b.0, c.0) })
        }
        #[inline(always)]
        fn from_u(u: U) -> F {
            F(unsafe { _mm256_cvtepi32_ps(u.0) })
        }
        #[inline(always)]
        fn to_i(self) -> U {
            U(unsafe { _mm256_cvttps_epi32(self.0) })
        }
        #[inline(always)]
        fn to_bits(self) -> U {
            U(unsafe { _mm256_castps_si256(self.0) })
        }
        #[inline(always)]
        fn from_bits(u: U) -> F {
            F(unsafe { _mm256_castsi256_ps(u.0) })
        }
        #[inline(always)]
        fn store(self, dst: &mut [f32]) {
            if dst.len() == L {
                unsafe { _mm256_storeu_ps(dst.as_mut_ptr(), self.0) };
            } else {
                let mut a = [0f32; L];
                unsafe { _mm256_storeu_ps(a.as_mut_ptr(), self.0) };
                let n = dst.len();
                dst.copy_from_slice(&a[..n]);
            }
        }
    }

    impl U {
        #[inline(always)]
        pub fn splat(x: u32) -> U {
            U(unsafe { _mm256_set1_epi32(x as i32) })
        }
        #[inline(always)]
        fn eq(self, o: U) -> B {
            B(unsafe { _mm256_castsi256_ps(_mm256_cmpeq_epi32(self.0, o.0)) })
        }
        /// Unsigned `>`.
        #[inline(always)]
        fn gt(self, o: U) -> B {
            unsafe {
                let s = _mm256_set1_epi32(i32::MIN);
                B(_mm256_castsi256_ps(_mm256_cmpgt_epi32(
                    _mm256_xor_si256(self.0, s),
                    _mm256_xor_si256(o.0, s),
                )))
            }
        }
        #[inline(always)]
        fn lt(self, o: U) -> B {
            o.gt(self)
        }
        /// Unsigned `>=`.
        #[inline(always)]
        fn ge(self, o: U) -> B {
            U(unsafe { _mm256_max_epu32(self.0, o.0) }).eq(self)
        }
        #[inline(always)]
        fn shl(self, b: u32) -> U {
            U(unsafe { _mm256_sll_epi32(self.0, _mm_cvtsi32_si128(b as i32)) })
        }
        #[inline(always)]
        fn shr(self, b: u32) -> U {
            U(unsafe { _mm256_srl_epi32(self.0, _mm_cvtsi32_si128(b as i32)) })
        }
        /// The lowest set bit (0 for 0).
        #[inline(always)]
        fn lowbit(self) -> U {
            U(
                unsafe {
                    _mm256_and_si256(self.0, _mm256_sub_epi32(_mm256_setzero_si256(), self.0))
                },
            )
        }
        #[inline(always)]
        fn from_mask(b: B) -> U {
            U(unsafe { _mm256_castps_si256(b.0) })
        }
        #[inline(always)]
        fn to_array(self) -> [u32; L] {
            let mut a = [0u32; L];
            unsafe { _mm256_storeu_si256(a.as_mut_ptr() as *mut __m256i, self.0) };
            a
        }
        #[inline(always)]
        fn store(self, dst: &mut [u32]) {
            if dst.len() == L {
                unsafe { _mm256_storeu_si256(dst.as_mut_ptr() as *mut __m256i, self.0) };
            } else {
                let n = dst.len();
                dst.copy_from_slice(&self.to_array()[..n]);
            }
        }
        /// The low byte of each lane.
        #[inline(always)]
        fn store_bytes(self, dst: &mut [u8]) {
            let b = unsafe {
                let w = _mm256_packus_epi32(self.0, self.0); // words 0-3 | 4-7 per half
                let w = _mm256_packus_epi16(w, w); // bytes 0-3 | 4-7 per half
                let lo = _mm256_castsi256_si128(w);
                let hi = _mm256_extracti128_si256::<1>(w);
                (_mm_cvtsi128_si32(lo) as u32 as u64)
                    | ((_mm_cvtsi128_si32(hi) as u32 as u64) << 32)
            };
            let n = dst.len();
            dst.copy_from_slice(&b.to_le_bytes()[..n]);
        }
    }

    impl U {
        /// Bytes `b[0..L]`, one per lane.
        #[inline(always)]
        fn from_bytes(b: &[u8]) -> U {
            let b: &[u8; L] = b[..L].try_into().expect("L bytes");
            // SAFETY: AVX2 (see above); `b` holds L bytes.
            U(unsafe { _mm256_cvtepu8_epi32(_mm_loadl_epi64(b.as_ptr() as *const __m128i)) })
        }
    }

    /// Bytes i .. i + G of `f` as one register (zero past the end).
    #[inline(always)]
    fn load_bytes(f: &[u8], i: usize) -> __m256i {
        if i + G <= f.len() {
            // SAFETY: AVX2 (see above); G bytes from i are in the slice.
            unsafe { _mm256_loadu_si256(f.as_ptr().add(i) as *const __m256i) }
        } else {
            let b = bytes32(f, i);
            // SAFETY: as above; `b` holds G bytes.
            unsafe { _mm256_loadu_si256(b.as_ptr() as *const __m256i) }
        }
    }

    /// [`gray_bytes_portable`] on 32 byte lanes: per bit, with inverses `I > I_inv` as
    /// `max(I, I_inv) != I_inv`, `|I - I_inv|` as the OR of the two saturated differences, weak
    /// as `|d| - weak_max == 0` saturated; without, `I >= gt` as `max(I, gt) == I` and the weak
    /// range by `max` and `min`; the boundary bits by byte blends.
    #[inline(always)]
    fn gray_bytes(
        params: &DecodeParams,
        plan: &GrayPlan,
        th: Option<&GrayThr>,
        a: usize,
        i: usize,
    ) -> GrayBytes {
        let ax = &params.axis[a];
        let (bits, fine) = (ax.bits, ax.fine_bits);
        let mut g = GrayBytes::default();
        // SAFETY: AVX2 (see above); every store writes G bytes into a G-byte array.
        unsafe {
            let zero = _mm256_setzero_si256();
            let ones = _mm256_set1_epi8(-1);
            let (tmax, wen) = match plan.weak_max {
                Some(t) => (_mm256_set1_epi8(t as i8), ones),
                None => (zero, zero),
            };
            #[inline(always)]
            unsafe fn ld(b: &[u8; G]) -> __m256i {
                // SAFETY: AVX2 (see above); `b` holds G bytes.
                unsafe { _mm256_loadu_si256(b.as_ptr() as *const __m256i) }
            }
            // Without inverses: the per-pixel tests (gt, gt_en, lo, hi, weak_en).
            let thr = th.map(|t| {
                [
                    ld(&t.gt),
                    ld(&t.gt_en),
                    ld(&t.lo),
                    ld(&t.hi),
                    ld(&t.weak_en),
                ]
            });
            let mut binary = zero;
            /// Bit b: updates the running XOR; returns (|d| with inverses, else I; weak).
            #[inline(always)]
            #[expect(
                clippy::too_many_arguments,
                reason = "the reader's state, passed in registers"
            )]
            unsafe fn bit_bytes(
                ax: &crate::decode::params::AxisParams,
                plan: &GrayPlan,
                i: usize,
                b: u32,
                binary: &mut __m256i,
                tmax: __m256i,
                wen: __m256i,
                thr: Option<[__m256i; 5]>,
            ) -> (__m256i, __m256i) {
                let f = ax.gray_frame0 + b;
                let v = load_bytes(plan.frames[f as usize], i);
                if let Some([gt, gt_en, lo, hi, weak_en]) = thr {
                    // SAFETY: AVX2 (see above).
                    unsafe {
                        let ge = _mm256_cmpeq_epi8(_mm256_max_epu8(v, gt), v);
                        *binary = _mm256_xor_si256(*binary, _mm256_and_si256(ge, gt_en));
                        let in_lo = _mm256_cmpeq_epi8(_mm256_max_epu8(v, lo), v);
                        let in_hi = _mm256_cmpeq_epi8(_mm256_min_epu8(v, hi), v);
                        let weak = _mm256_and_si256(_mm256_and_si256(in_lo, in_hi), weak_en);
                        return (v, weak);
                    }
                }
                let w = load_bytes(plan.frames[(f + ax.bits) as usize], i);
                // SAFETY: AVX2 (see above).
                unsafe {
                    let le = _mm256_cmpeq_epi8(_mm256_max_epu8(v, w), w);
                    *binary = _mm256_xor_si256(*binary, _mm256_xor_si256(le, _mm256_set1_epi8(-1)));
                    let ad = _mm256_or_si256(_mm256_subs_epu8(v, w), _mm256_subs_epu8(w, v));
                    let weak = _mm256_and_si256(
                        _mm256_cmpeq_epi8(_mm256_subs_epu8(ad, tmax), _mm256_setzero_si256()),
                        wen,
                    );
                    (ad, weak)
                }
            }
            let (mut s_lo, mut s_hi, mut w_lo, mut w_hi) = (zero, zero, zero, zero);
            let (mut d_lo, mut d_hi) = (zero, zero);
            for j in 0..bits - fine {
                let b = bits - 1 - j;
                let (ad, weak) = bit_bytes(ax, plan, i, b, &mut binary, tmax, wen, thr);
                let s = b - fine;
                let m = _mm256_set1_epi8((1u32 << (s & 7)) as u8 as i8);
                if s < 8 {
                    s_lo = _mm256_or_si256(s_lo, _mm256_and_si256(binary, m));
                    w_lo = _mm256_or_si256(w_lo, _mm256_and_si256(weak, m));
                } else {
                    s_hi = _mm256_or_si256(s_hi, _mm256_and_si256(binary, m));
                    w_hi = _mm256_or_si256(w_hi, _mm256_and_si256(weak, m));
                }
                d_lo = _mm256_blendv_epi8(d_lo, ad, binary);
                d_hi = _mm256_blendv_epi8(ad, d_hi, binary);
            }
            let (mut fb, mut fw) = (zero, zero);
            for j in 0..fine {
                let b = fine - 1 - j;
                let (_, weak) = bit_bytes(ax, plan, i, b, &mut binary, tmax, wen, thr);
                let m = _mm256_set1_epi8((1u32 << b) as u8 as i8);
                fb = _mm256_or_si256(fb, _mm256_and_si256(binary, m));
                fw = _mm256_or_si256(fw, weak);
            }
            #[inline(always)]
            unsafe fn st(dst: &mut [u8; G], v: __m256i) {
                // SAFETY: AVX2 (see above); `dst` holds G bytes.
                unsafe { _mm256_storeu_si256(dst.as_mut_ptr() as *mut __m256i, v) }
            }
            st(&mut g.stripe_lo, s_lo);
            st(&mut g.stripe_hi, s_hi);
            st(&mut g.weak_lo, w_lo);
            st(&mut g.weak_hi, w_hi);
            st(&mut g.d_lo, d_lo);
            st(&mut g.d_hi, d_hi);
            st(&mut g.fine, fb);
            st(&mut g.fine_weak, fw);
        }
        g
    }

    /// Pixels i .. i + L of `frame` (zero past the end).
    #[inline(always)]
    fn sample<T: Sample>(fr: &Frames<T>, frame: u32, i: usize) -> F {
        debug_assert!((frame as usize) < fr.frames.len());
        // SAFETY: `Frames::new` checked that every frame the kernel reads is in `frames`.
        let f = unsafe { *fr.frames.get_unchecked(frame as usize) };
        let v = if i + L <= fr.len {
            // SAFETY: AVX2 (see above); L samples from i are in the slice (`fr.len` is the
            // shortest frame's length).
            unsafe { T::load_avx2(f.as_ptr().add(i)) }
        } else {
            let mut pad = [T::default(); L];
            for l in 0..L {
                pad[l] = f.get(i + l).copied().unwrap_or_default();
            }
            // SAFETY: AVX2 (see above); `pad` holds L samples.
            unsafe { T::load_avx2(pad.as_ptr()) }
        };
        F(unsafe { _mm256_cvtepi32_ps(v) })
    }

    /// As in the portable module.
    const SPECIALISED: bool = false;

    include!("kernel.rs");

    /// The same lanes two registers wide (src/decode/cpu/pairs.rs).
    pub(super) mod pairs {
        include!("pairs.rs");
    }

    avx2_entry!(pub(super));

    /// Whether the CPU has AVX2 and FMA.
    pub fn available() -> bool {
        is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")
    }
}

pub use portable::{fast_atan2_scalar, ln_exp_scalar};

/// Which lanes and Gray reader the CPU kernel uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct KernelChoice {
    /// The portable lanes even where the CPU has AVX2 and FMA.
    pub portable: bool,
    /// The Gray code read in f32 lanes, sample by sample, even where it could be read on bytes
    /// (the reference the byte reader is tested against).
    pub f32_gray: bool,
    /// The AVX2 lanes one register (8 pixels) a step instead of two (16 pixels): the same
    /// bits, slower (to test and time the two).
    pub one_register: bool,
}

impl KernelChoice {
    /// The fastest the CPU allows; `GCLS_CPU_PORTABLE` set, or `GCLS_SIMD=portable` (as for
    /// the ray caster), forces the portable lanes (to test and time them on an AVX2 machine).
    pub fn auto() -> Self {
        static PORTABLE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        KernelChoice {
            portable: *PORTABLE.get_or_init(|| {
                std::env::var_os("GCLS_CPU_PORTABLE").is_some()
                    || std::env::var("GCLS_SIMD").is_ok_and(|v| v == "portable")
            }),
            f32_gray: false,
            one_register: false,
        }
    }

    /// The lanes this choice runs on this CPU: "avx2+fma x2" (two registers a step),
    /// "avx2+fma" (one) or "portable".
    pub fn lanes(&self) -> &'static str {
        #[cfg(target_arch = "x86_64")]
        if !self.portable && avx2::available() {
            return if self.one_register {
                "avx2+fma"
            } else {
                "avx2+fma x2"
            };
        }
        "portable"
    }
}

fn run_chunk<T: Sample>(
    params: &DecodeParams,
    fr: &Frames<T>,
    plan: Option<&GrayPlan>,
    choice: KernelChoice,
    chunk: &mut Chunk,
) {
    #[cfg(target_arch = "x86_64")]
    if !choice.portable {
        let done = if choice.one_register {
            avx2::run(params, fr, plan, chunk)
        } else {
            avx2::pairs::run(params, fr, plan, chunk)
        };
        if done {
            return;
        }
    }
    let _ = choice;
    portable::run(params, fr, plan, chunk)
}

fn decode_typed<T: Sample>(
    frames: Vec<&[T]>,
    params: &DecodeParams,
    out: &mut DecodeOutput,
    pixel0: usize,
    choice: KernelChoice,
) {
    const CHUNK: usize = 16 * 1024;
    let n = frames[0].len();
    let px = pixel0..pixel0 + n;
    let fr = Frames::new(frames, params);
    let plan = if choice.f32_gray {
        None
    } else {
        gray_plan(params, &fr)
    };
    let mut axes: Vec<_> = out
        .axes
        .iter_mut()
        .map(|m| {
            (
                m.axis.index(),
                m.coord_px[px.clone()].chunks_mut(CHUNK),
                m.sigma_px[px.clone()].chunks_mut(CHUNK),
                m.stripe[px.clone()].chunks_mut(CHUNK),
            )
        })
        .collect();
    // The kernel decodes the axes in axis order.
    axes.sort_by_key(|a| a.0);
    let chunks: Vec<Chunk> = out.mask[px.clone()]
        .chunks_mut(CHUNK)
        .zip(out.modulation_lsb[px].chunks_mut(CHUNK))
        .enumerate()
        .map(|(c, (mask, modulation))| Chunk {
            start: c * CHUNK,
            mask,
            modulation,
            axes: axes
                .iter_mut()
                .filter(|(axis, ..)| params.axes_mask & (1 << *axis) != 0)
                .map(|(axis, co, si, st)| AxisChunk {
                    axis: *axis,
                    coord: co.next().expect("same length"),
                    sigma: si.next().expect("same length"),
                    stripe: st.next().expect("same length"),
                })
                .collect(),
        })
        .collect();
    chunks
        .into_par_iter()
        .for_each(|mut chunk| run_chunk(params, &fr, plan.as_ref(), choice, &mut chunk));
}

/// Decodes the whole stack on the CPU: chunks of pixels in parallel, L pixels at a time,
/// written straight into the output maps from pixel `pixel0` on (`out` may be taller than the
/// stack, which is then one band of it).
pub fn decode(stack: &Stack, params: &DecodeParams, out: &mut DecodeOutput, pixel0: usize) {
    decode_view(&stack.view(), params, out, pixel0)
}

/// [`decode`] of a stack whose frames are borrowed.
pub fn decode_view(
    stack: &StackView,
    params: &DecodeParams,
    out: &mut DecodeOutput,
    pixel0: usize,
) {
    decode_view_with(stack, params, out, pixel0, KernelChoice::auto())
}

/// [`decode_view`] on the lanes and Gray reader `choice` names (to test and time each).
pub fn decode_view_with(
    stack: &StackView,
    params: &DecodeParams,
    out: &mut DecodeOutput,
    pixel0: usize,
    choice: KernelChoice,
) {
    let order = super::params::canonical_order(stack.manifest);
    match stack.frames[order[0]] {
        SamplesRef::U8(_) => {
            let frames = order
                .iter()
                .map(|&f| match stack.frames[f] {
                    SamplesRef::U8(v) => v,
                    SamplesRef::U16(_) => panic!("mixed sample types"),
                })
                .collect();
            decode_typed::<u8>(frames, params, out, pixel0, choice)
        }
        SamplesRef::U16(_) => {
            let frames = order
                .iter()
                .map(|&f| match stack.frames[f] {
                    SamplesRef::U16(v) => v,
                    SamplesRef::U8(_) => panic!("mixed sample types"),
                })
                .collect();
            decode_typed::<u16>(frames, params, out, pixel0, choice)
        }
    }
}
