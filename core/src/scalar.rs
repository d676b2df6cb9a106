//! The floating-point types the crate computes in.
//!
//! Everything numeric is generic over [`Real`], implemented for `f32` and `f64` only. The
//! transcendental functions come from `libm`, so host tests run exactly the maths that a
//! microcontroller runs (no std shadowing, unlike extension traits such as micromath's).

use core::fmt::{Debug, Display};
use core::ops::{Add, AddAssign, Div, DivAssign, Mul, MulAssign, Neg, Sub, SubAssign};

mod sealed {
    pub trait Sealed {}
    impl Sealed for f32 {}
    impl Sealed for f64 {}
}

/// The scalar type of a stored model or a learner, as recorded in the frozen-model header.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ScalarKind {
    /// IEEE 754 binary32.
    F32,
    /// IEEE 754 binary64.
    F64,
}

impl ScalarKind {
    /// Size of one value in bytes.
    pub const fn size(self) -> usize {
        match self {
            ScalarKind::F32 => 4,
            ScalarKind::F64 => 8,
        }
    }

    /// The code of this kind in the frozen-model header (its size in bytes).
    pub const fn code(self) -> u8 {
        self.size() as u8
    }

    /// The kind whose header code is `code`, if any.
    pub const fn from_code(code: u8) -> Option<Self> {
        match code {
            4 => Some(ScalarKind::F32),
            8 => Some(ScalarKind::F64),
            _ => None,
        }
    }
}

impl Display for ScalarKind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            ScalarKind::F32 => "f32",
            ScalarKind::F64 => "f64",
        })
    }
}

/// A real floating-point scalar: `f32` or `f64` (sealed).
pub trait Real:
    sealed::Sealed
    + Copy
    + Default
    + Debug
    + Display
    + PartialEq
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + DivAssign
    + Send
    + Sync
    + 'static
{
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;
    /// Machine epsilon.
    const EPSILON: Self;
    /// The largest finite value.
    const MAX: Self;
    /// Which type this is.
    const KIND: ScalarKind;
    /// Size in bytes of the little-endian encoding.
    const BYTES: usize;

    /// Nearest value of this type to `x`.
    fn from_f64(x: f64) -> Self;
    /// Exact widening (f32) or identity (f64).
    fn to_f64(self) -> f64;
    /// Square root (libm).
    fn sqrt(self) -> Self;
    /// Exponential (libm).
    fn exp(self) -> Self;
    /// Absolute value.
    fn abs(self) -> Self;
    /// True unless NaN or infinite.
    fn is_finite(self) -> bool;
    /// Decodes `bytes[..Self::BYTES]` as little-endian, or `None` if `bytes` is too short.
    fn read_le(bytes: &[u8]) -> Option<Self>;
    /// Encodes into `out[..Self::BYTES]` as little-endian; returns false if `out` is too short.
    fn write_le(self, out: &mut [u8]) -> bool;

    /// The larger of two values; NaN-free inputs assumed.
    #[inline]
    fn max_of(self, other: Self) -> Self {
        if other > self { other } else { self }
    }

    /// `self` raised to a small non-negative integer power, by repeated squaring.
    #[inline]
    fn powu(self, mut exponent: u32) -> Self {
        let mut base = self;
        let mut acc = Self::ONE;
        while exponent > 0 {
            if exponent & 1 == 1 {
                acc *= base;
            }
            base *= base;
            exponent >>= 1;
        }
        acc
    }
}

macro_rules! impl_real {
    ($t:ty, $kind:expr, $sqrt:path, $exp:path) => {
        impl Real for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            const EPSILON: Self = <$t>::EPSILON;
            const MAX: Self = <$t>::MAX;
            const KIND: ScalarKind = $kind;
            const BYTES: usize = core::mem::size_of::<$t>();

            #[inline]
            fn from_f64(x: f64) -> Self {
                x as $t
            }
            #[inline]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline]
            fn sqrt(self) -> Self {
                $sqrt(self)
            }
            #[inline]
            fn exp(self) -> Self {
                $exp(self)
            }
            #[inline]
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
            #[inline]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
            #[inline]
            fn read_le(bytes: &[u8]) -> Option<Self> {
                let raw = bytes.get(..Self::BYTES)?;
                let mut buf = [0u8; core::mem::size_of::<$t>()];
                buf.copy_from_slice(raw);
                Some(<$t>::from_le_bytes(buf))
            }
            #[inline]
            fn write_le(self, out: &mut [u8]) -> bool {
                match out.get_mut(..Self::BYTES) {
                    Some(dst) => {
                        dst.copy_from_slice(&self.to_le_bytes());
                        true
                    }
                    None => false,
                }
            }
        }
    };
}

impl_real!(f32, ScalarKind::F32, libm::sqrtf, libm::expf);
impl_real!(f64, ScalarKind::F64, libm::sqrt, libm::exp);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn powu_matches_repeated_multiplication() {
        for e in 0..9u32 {
            let mut expected = 1.0f64;
            for _ in 0..e {
                expected *= 1.7;
            }
            assert!((1.7f64.powu(e) - expected).abs() <= 1e-12 * expected);
        }
    }

    #[test]
    fn little_endian_round_trip_and_short_buffers() {
        let mut buf = [0u8; 8];
        assert!(1.25f64.write_le(&mut buf));
        assert_eq!(f64::read_le(&buf), Some(1.25));
        assert!(!1.0f64.write_le(&mut buf[..7]));
        assert_eq!(f64::read_le(&buf[..7]), None);
        assert!((-3.5f32).write_le(&mut buf));
        assert_eq!(f32::read_le(&buf[..4]), Some(-3.5));
    }

    #[test]
    fn scalar_codes_round_trip() {
        for kind in [ScalarKind::F32, ScalarKind::F64] {
            assert_eq!(ScalarKind::from_code(kind.code()), Some(kind));
        }
        assert_eq!(ScalarKind::from_code(2), None);
    }
}
