// The AVX2 + FMA lanes two registers wide: every value of the kernel is a pair of `__m256`
// (16 pixels), and every operation is issued on both halves back to back. The kernel's math is
// one long chain of dependent operations per pixel (DFT, blur factor, alias factors, rotation,
// arctangent); on one register each step waits for the previous one's latency, while two
// independent halves keep both FMA pipes busy. Each lane computes exactly what the one-register
// lanes compute (the same intrinsic on the same values), so the outputs are the same bits.
// A child of `avx2`: its halves are that module's `F`, `U` and `B`.

use std::ops::{Add, BitAnd, BitOr, BitXor, Div, Mul, Neg, Not, Sub};

use super::{Select as _, B as B1, F as F1, U as U1};
use crate::decode::cpu::*;

/// Pixels per half.
const H: usize = super::L;
/// Pixels per step: two halves.
const L: usize = 2 * H;

#[derive(Clone, Copy)]
pub struct F(F1, F1);
#[derive(Clone, Copy)]
pub struct U(U1, U1);
#[derive(Clone, Copy)]
pub struct B(B1, B1);

macro_rules! op {
    ($tr:ident, $f:ident, $t:ident) => {
        impl $tr for $t {
            type Output = $t;
            #[inline(always)]
            fn $f(self, o: $t) -> $t {
                $t(self.0.$f(o.0), self.1.$f(o.1))
            }
        }
    };
}
op!(Add, add, F);
op!(Sub, sub, F);
op!(Mul, mul, F);
op!(Div, div, F);
op!(Add, add, U);
op!(Sub, sub, U);
op!(BitAnd, bitand, U);
op!(BitOr, bitor, U);
op!(BitXor, bitxor, U);
op!(BitAnd, bitand, B);
op!(BitOr, bitor, B);

splat_op!(Add, add);
splat_op!(Sub, sub);
splat_op!(Mul, mul);

impl Neg for F {
    type Output = F;
    #[inline(always)]
    fn neg(self) -> F {
        F(-self.0, -self.1)
    }
}
impl Not for U {
    type Output = U;
    #[inline(always)]
    fn not(self) -> U {
        U(!self.0, !self.1)
    }
}
impl Not for B {
    type Output = B;
    #[inline(always)]
    fn not(self) -> B {
        B(!self.0, !self.1)
    }
}

/// WGSL `select(f, t, c)`: `t` where `c`, else `f`.
pub trait Select: Sized {
    fn select(f: Self, t: Self, c: B) -> Self;
}
impl Select for F {
    #[inline(always)]
    fn select(f: F, t: F, c: B) -> F {
        F(F1::select(f.0, t.0, c.0), F1::select(f.1, t.1, c.1))
    }
}
impl Select for U {
    #[inline(always)]
    fn select(f: U, t: U, c: B) -> U {
        U(U1::select(f.0, t.0, c.0), U1::select(f.1, t.1, c.1))
    }
}
#[inline(always)]
fn select<T: Select>(f: T, t: T, c: B) -> T {
    T::select(f, t, c)
}

/// A method of both halves.
macro_rules! both {
    ($name:ident -> $r:ident) => {
        #[inline(always)]
        fn $name(self) -> $r {
            $r(self.0.$name(), self.1.$name())
        }
    };
    ($name:ident($t:ident) -> $r:ident) => {
        #[inline(always)]
        fn $name(self, o: $t) -> $r {
            $r(self.0.$name(o.0), self.1.$name(o.1))
        }
    };
}

impl F {
    #[inline(always)]
    pub fn splat(x: f32) -> F {
        F(F1::splat(x), F1::splat(x))
    }
    both!(lt(F) -> B);
    both!(ge(F) -> B);
    both!(gt(F) -> B);
    both!(eq(F) -> B);
    both!(max(F) -> F);
    both!(min(F) -> F);
    both!(abs -> F);
    both!(sqrt -> F);
    both!(rsqrt -> F);
    both!(floor -> F);
    both!(to_i -> U);
    both!(to_bits -> U);
    #[inline(always)]
    fn clamp(self, lo: f32, hi: f32) -> F {
        F(self.0.clamp(lo, hi), self.1.clamp(lo, hi))
    }
    #[inline(always)]
    fn mul_add(self, b: F, c: F) -> F {
        F(self.0.mul_add(b.0, c.0), self.1.mul_add(b.1, c.1))
    }
    #[inline(always)]
    fn from_u(u: U) -> F {
        F(F1::from_u(u.0), F1::from_u(u.1))
    }
    #[inline(always)]
    fn from_bits(u: U) -> F {
        F(F1::from_bits(u.0), F1::from_bits(u.1))
    }
    #[inline(always)]
    fn store(self, dst: &mut [f32]) {
        let n = dst.len();
        self.0.store(&mut dst[..n.min(H)]);
        if n > H {
            self.1.store(&mut dst[H..]);
        }
    }
}

impl U {
    #[inline(always)]
    pub fn splat(x: u32) -> U {
        U(U1::splat(x), U1::splat(x))
    }
    both!(eq(U) -> B);
    both!(gt(U) -> B);
    both!(lt(U) -> B);
    both!(ge(U) -> B);
    both!(lowbit -> U);
    #[inline(always)]
    fn shl(self, b: u32) -> U {
        U(self.0.shl(b), self.1.shl(b))
    }
    #[inline(always)]
    fn shr(self, b: u32) -> U {
        U(self.0.shr(b), self.1.shr(b))
    }
    #[inline(always)]
    fn from_mask(b: B) -> U {
        U(U1::from_mask(b.0), U1::from_mask(b.1))
    }
    #[inline(always)]
    fn store(self, dst: &mut [u32]) {
        let n = dst.len();
        self.0.store(&mut dst[..n.min(H)]);
        if n > H {
            self.1.store(&mut dst[H..]);
        }
    }
    /// The low byte of each lane.
    #[inline(always)]
    fn store_bytes(self, dst: &mut [u8]) {
        let n = dst.len();
        self.0.store_bytes(&mut dst[..n.min(H)]);
        if n > H {
            self.1.store_bytes(&mut dst[H..]);
        }
    }
    /// Bytes `b[0..L]`, one per lane.
    #[inline(always)]
    fn from_bytes(b: &[u8]) -> U {
        U(U1::from_bytes(&b[..H]), U1::from_bytes(&b[H..L]))
    }
}

/// Pixels i .. i + L of `frame` (zero past the end).
#[inline(always)]
fn sample<T: Sample>(fr: &Frames<T>, frame: u32, i: usize) -> F {
    F(super::sample(fr, frame, i), super::sample(fr, frame, i + H))
}

#[inline(always)]
fn gray_bytes(
    params: &DecodeParams,
    plan: &GrayPlan,
    th: Option<&GrayThr>,
    a: usize,
    i: usize,
) -> GrayBytes {
    super::gray_bytes(params, plan, th, a, i)
}

/// The default lanes: also compiled for [`SPECIAL_SHIFTS`] line shifts.
const SPECIALISED: bool = true;

include!("kernel.rs");

avx2_entry!(pub(in crate::decode::cpu));
