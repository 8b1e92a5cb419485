//! The floating-point type the fluid stores its fields in: `f64` (default) or `f32`.
//!
//! Only storage and the stencil arithmetic use `T`; every reduction (dot products in CG,
//! fluxes through ports, norms) accumulates in f64, so f32 storage costs accuracy only at the
//! level of its own rounding (≈ 6·10⁻⁸ relative), not through long sums.

use std::fmt::{Debug, Display};
use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

/// A real scalar for grid fields (implemented for `f32` and `f64`).
pub trait Real:
    Copy
    + Send
    + Sync
    + 'static
    + Default
    + Debug
    + Display
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + crate::persist::Stored
{
    const ZERO: Self;
    const ONE: Self;
    /// "f32" or "f64", for reports.
    const NAME: &'static str;
    /// Machine epsilon of the type, as f64.
    const EPSILON: f64;
    fn from_f64(x: f64) -> Self;
    fn to_f64(self) -> f64;
    fn abs(self) -> Self;
    fn is_finite(self) -> bool;
    /// The slice itself when `Self` is f64 (no copy), else None.
    fn as_f64_slice(s: &[Self]) -> Option<&[f64]>;
    /// The slice itself when `Self` is f32 (no copy), else None.
    fn as_f32_slice(s: &[Self]) -> Option<&[f32]>;
    /// The mutable slice itself when `Self` is f64, else None.
    fn as_f64_slice_mut(s: &mut [Self]) -> Option<&mut [f64]>;
    /// The mutable slice itself when `Self` is f32, else None.
    fn as_f32_slice_mut(s: &mut [Self]) -> Option<&mut [f32]>;
}

/// `v` as f64: the slice itself for f64, else converted into `buf`.
pub fn f64_view<'a, T: Real>(v: &'a [T], buf: &'a mut Vec<f64>) -> &'a [f64] {
    match T::as_f64_slice(v) {
        Some(s) => s,
        None => {
            buf.clear();
            buf.extend(v.iter().map(|x| x.to_f64()));
            buf
        }
    }
}

macro_rules! impl_real {
    ($t:ty, $name:expr, |$s:ident| $as64:expr, $as32:expr, $as64m:expr, $as32m:expr) => {
        // Each type answers `Some` for itself and `None` for the other: one of the two argument
        // names goes unused.
        #[allow(unused_variables)]
        impl Real for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            const NAME: &'static str = $name;
            const EPSILON: f64 = <$t>::EPSILON as f64;
            #[inline(always)]
            fn from_f64(x: f64) -> Self {
                x as $t
            }
            #[inline(always)]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline(always)]
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
            #[inline(always)]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
            #[inline(always)]
            fn as_f64_slice($s: &[Self]) -> Option<&[f64]> {
                $as64
            }
            #[inline(always)]
            fn as_f32_slice($s: &[Self]) -> Option<&[f32]> {
                $as32
            }
            #[inline(always)]
            fn as_f64_slice_mut($s: &mut [Self]) -> Option<&mut [f64]> {
                $as64m
            }
            #[inline(always)]
            fn as_f32_slice_mut($s: &mut [Self]) -> Option<&mut [f32]> {
                $as32m
            }
        }
    };
}

impl_real!(f64, "f64", |s| Some(s), None, Some(s), None);
impl_real!(f32, "f32", |s| None, Some(s), None, Some(s));
