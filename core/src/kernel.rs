//! Kernels (prior covariances of the value process) and the fixed input scaling.
//!
//! A kernel is evaluated in two stages: a *pair statistic* accumulated coordinate by
//! coordinate (a dot product or a squared distance), then a scalar map. The split lets the
//! same kernel run against a dictionary held as little-endian bytes in flash
//! ([`crate::FrozenModel`]) without copying it into RAM.

use crate::error::ConfigError;
use crate::scalar::Real;

/// The coordinate-wise statistic a kernel depends on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PairStatistic {
    /// xᵀy.
    Dot,
    /// ‖x − y‖².
    SquaredDistance,
}

/// A positive-definite kernel on scaled inputs.
pub trait Kernel<T: Real>: Copy {
    /// Which pair statistic [`Kernel::of_statistic`] expects.
    fn statistic(&self) -> PairStatistic;
    /// The kernel value for a pair whose statistic is `s`.
    fn of_statistic(&self, s: T) -> T;
    /// The same kernel as a runtime-tagged value (used when freezing a model).
    fn to_any(&self) -> AnyKernel<T>;
    /// Checks that the parameters describe a valid positive-definite kernel.
    fn validate(&self) -> Result<(), ConfigError>;

    /// k(x, y) for two scaled inputs of equal length.
    #[inline]
    fn eval(&self, x: &[T], y: &[T]) -> T {
        self.of_statistic(pair_statistic(self.statistic(), x, y))
    }
}

/// The polynomial kernel `amplitude · (xᵀy + offset)^degree`; the paper uses offset 1, degree 3.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Polynomial<T> {
    /// The constant c added to the dot product (c ≥ 0). With c = 0 (a homogeneous kernel)
    /// k(0, 0) = 0: the origin has prior variance zero, so its value is known to be 0. The
    /// learner handles that exactly (δ = 0, the origin never joins the dictionary, and its
    /// projection is a = 0), but the paper's c = 1 is the better-conditioned choice.
    pub offset: T,
    /// The integer power p (1 ≤ p ≤ [`Polynomial::MAX_DEGREE`]).
    pub degree: u32,
    /// A positive factor that sets the prior variance scale.
    pub amplitude: T,
}

impl<T: Real> Polynomial<T> {
    /// Largest supported degree; higher powers are numerically useless on 88-dimensional inputs.
    pub const MAX_DEGREE: u32 = 8;

    /// The paper's kernel (xᵀy + 1)³.
    pub const fn paper() -> Self {
        Polynomial { offset: T::ONE, degree: 3, amplitude: T::ONE }
    }
}

impl<T: Real> Kernel<T> for Polynomial<T> {
    #[inline]
    fn statistic(&self) -> PairStatistic {
        PairStatistic::Dot
    }
    #[inline]
    fn of_statistic(&self, s: T) -> T {
        self.amplitude * (s + self.offset).powu(self.degree)
    }
    fn to_any(&self) -> AnyKernel<T> {
        AnyKernel::Polynomial(*self)
    }
    fn validate(&self) -> Result<(), ConfigError> {
        let ok = self.offset.is_finite()
            && self.offset >= T::ZERO
            && self.amplitude.is_finite()
            && self.amplitude > T::ZERO
            && (1..=Self::MAX_DEGREE).contains(&self.degree);
        if ok { Ok(()) } else { Err(ConfigError::Kernel) }
    }
}

/// The Gaussian RBF kernel `amplitude · exp(−‖x − y‖² / (2·length_scale²))`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gaussian<T> {
    /// The length scale ℓ > 0, in scaled input units.
    pub length_scale: T,
    /// A positive factor that sets the prior variance.
    pub amplitude: T,
}

impl<T: Real> Kernel<T> for Gaussian<T> {
    #[inline]
    fn statistic(&self) -> PairStatistic {
        PairStatistic::SquaredDistance
    }
    #[inline]
    fn of_statistic(&self, s: T) -> T {
        let l = self.length_scale;
        self.amplitude * (-(s / (l * l + l * l))).exp()
    }
    fn to_any(&self) -> AnyKernel<T> {
        AnyKernel::Gaussian(*self)
    }
    fn validate(&self) -> Result<(), ConfigError> {
        let l = self.length_scale;
        // 2ℓ² is the divisor: it must neither underflow to zero nor overflow (in f32, ℓ below
        // about 3e-23 or above 1.3e19), or every k(x, x) would be NaN or a constant.
        let two_l2 = l * l + l * l;
        let ok = l.is_finite()
            && l > T::ZERO
            && two_l2.is_finite()
            && two_l2 > T::ZERO
            && self.amplitude.is_finite()
            && self.amplitude > T::ZERO;
        if ok { Ok(()) } else { Err(ConfigError::Kernel) }
    }
}

/// A kernel whose kind is known only at run time, as read from a model file.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum AnyKernel<T> {
    /// See [`Polynomial`].
    Polynomial(Polynomial<T>),
    /// See [`Gaussian`].
    Gaussian(Gaussian<T>),
}

impl AnyKernel<f64> {
    /// The same kernel with its parameters rounded to `T`, as a model file stored in `T`
    /// evaluates it. Validate the result: a parameter valid in f64 can be out of range in f32
    /// (an amplitude of 1e-50 rounds to 0, a length scale of 1e-30 squares to 0).
    pub fn narrowed<T: Real>(&self) -> AnyKernel<T> {
        match *self {
            AnyKernel::Polynomial(k) => AnyKernel::Polynomial(Polynomial {
                offset: T::from_f64(k.offset),
                degree: k.degree,
                amplitude: T::from_f64(k.amplitude),
            }),
            AnyKernel::Gaussian(k) => AnyKernel::Gaussian(Gaussian {
                length_scale: T::from_f64(k.length_scale),
                amplitude: T::from_f64(k.amplitude),
            }),
        }
    }
}

impl<T: Real> Kernel<T> for AnyKernel<T> {
    #[inline]
    fn statistic(&self) -> PairStatistic {
        match self {
            AnyKernel::Polynomial(k) => k.statistic(),
            AnyKernel::Gaussian(k) => k.statistic(),
        }
    }
    #[inline]
    fn of_statistic(&self, s: T) -> T {
        match self {
            AnyKernel::Polynomial(k) => k.of_statistic(s),
            AnyKernel::Gaussian(k) => k.of_statistic(s),
        }
    }
    fn to_any(&self) -> AnyKernel<T> {
        *self
    }
    fn validate(&self) -> Result<(), ConfigError> {
        match self {
            AnyKernel::Polynomial(k) => k.validate(),
            AnyKernel::Gaussian(k) => k.validate(),
        }
    }
}

/// The action factor of the GPSARSA product kernel k((x,a),(x′,a′)) = k_x(x,x′)·k_a(a,a′).
///
/// k_a(a, a) = 1 and k_a(a, a′) = `cross` for a ≠ a′. With `cross = 0` every action has
/// its own independent GP (sharing one dictionary); `0 < cross < 1` lets values learned
/// for one action inform the others.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActionKernel<T> {
    /// Correlation between the values of two different actions, in [0, 1).
    pub cross: T,
}

impl<T: Real> ActionKernel<T> {
    /// Independent actions (a Kronecker-δ action kernel).
    pub const fn independent() -> Self {
        ActionKernel { cross: T::ZERO }
    }

    /// k_a(a, b).
    #[inline]
    pub fn eval(&self, a: u16, b: u16) -> T {
        if a == b { T::ONE } else { self.cross }
    }

    /// Checks 0 ≤ cross < 1 (cross = 1 would make all actions indistinguishable).
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.cross.is_finite() && self.cross >= T::ZERO && self.cross < T::ONE {
            Ok(())
        } else {
            Err(ConfigError::ActionKernel)
        }
    }
}

/// A fixed per-dimension affine map applied to raw inputs before the kernel:
/// `scaled_i = (x_i − offset_i) · scale_i`. It is part of the model and travels with it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InputScaling<T, const D: usize> {
    /// Subtracted from each raw coordinate.
    pub offset: [T; D],
    /// Multiplies each centred coordinate; every entry must be finite and non-zero.
    pub scale: [T; D],
}

impl<T: Real, const D: usize> InputScaling<T, D> {
    /// The identity map.
    pub const fn identity() -> Self {
        InputScaling { offset: [T::ZERO; D], scale: [T::ONE; D] }
    }

    /// A validated scaling.
    pub fn new(offset: [T; D], scale: [T; D]) -> Result<Self, ConfigError> {
        let scaling = InputScaling { offset, scale };
        scaling.validate()?;
        Ok(scaling)
    }

    /// Checks that offsets are finite and scales finite and non-zero.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let offsets_ok = self.offset.iter().all(|o| o.is_finite());
        let scales_ok = self.scale.iter().all(|s| s.is_finite() && *s != T::ZERO);
        if offsets_ok && scales_ok { Ok(()) } else { Err(ConfigError::Scaling) }
    }

    /// Writes the scaled `x` into `out`; returns false if any result is not finite.
    #[inline]
    pub fn apply(&self, x: &[T; D], out: &mut [T; D]) -> bool {
        let mut finite = true;
        for i in 0..D {
            let v = (x[i] - self.offset[i]) * self.scale[i];
            finite &= v.is_finite();
            out[i] = v;
        }
        finite
    }
}

/// The pair statistic of two equal-length slices, summed in four interleaved lanes.
///
/// Four lanes break the dependency chain of a plain left-to-right sum (about 4× faster on
/// an out-of-order core) while keeping a fixed, platform-independent summation order.
#[inline]
pub fn pair_statistic<T: Real>(stat: PairStatistic, x: &[T], y: &[T]) -> T {
    match stat {
        PairStatistic::Dot => lanes(x, y, |a, b| a * b),
        PairStatistic::SquaredDistance => lanes(x, y, |a, b| {
            let d = a - b;
            d * d
        }),
    }
}

#[inline(always)]
fn lanes<T: Real>(x: &[T], y: &[T], term: impl Fn(T, T) -> T) -> T {
    let n = x.len().min(y.len());
    let (x, y) = (&x[..n], &y[..n]);
    let mut acc = [T::ZERO; 4];
    let mut xc = x.chunks_exact(4);
    let mut yc = y.chunks_exact(4);
    for (a, b) in (&mut xc).zip(&mut yc) {
        acc[0] += term(a[0], b[0]);
        acc[1] += term(a[1], b[1]);
        acc[2] += term(a[2], b[2]);
        acc[3] += term(a[3], b[3]);
    }
    for (k, (a, b)) in xc.remainder().iter().zip(yc.remainder()).enumerate() {
        acc[k] += term(*a, *b);
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

/// The pair statistic of a slice and a little-endian encoded row of the same length.
///
/// Same summation order as [`pair_statistic`], so a frozen model in the learner's own scalar
/// type reproduces the learner's kernel values bit for bit.
#[inline]
pub fn pair_statistic_le<T: Real>(stat: PairStatistic, x: &[T], row: &[u8]) -> T {
    match stat {
        PairStatistic::Dot => lanes_le(x, row, |a, b| a * b),
        PairStatistic::SquaredDistance => lanes_le(x, row, |a, b| {
            let d = a - b;
            d * d
        }),
    }
}

#[inline(always)]
fn lanes_le<T: Real>(x: &[T], row: &[u8], term: impl Fn(T, T) -> T) -> T {
    let read = |raw: &[u8]| T::read_le(raw).unwrap_or(T::ZERO);
    let n = x.len().min(row.len() / T::BYTES);
    let (x, row) = (&x[..n], &row[..n * T::BYTES]);
    let mut acc = [T::ZERO; 4];
    let mut xc = x.chunks_exact(4);
    let mut rc = row.chunks_exact(4 * T::BYTES);
    for (a, r) in (&mut xc).zip(&mut rc) {
        let (r0, rest) = r.split_at(T::BYTES);
        let (r1, rest) = rest.split_at(T::BYTES);
        let (r2, r3) = rest.split_at(T::BYTES);
        acc[0] += term(a[0], read(r0));
        acc[1] += term(a[1], read(r1));
        acc[2] += term(a[2], read(r2));
        acc[3] += term(a[3], read(r3));
    }
    for (k, (a, raw)) in xc.remainder().iter().zip(rc.remainder().chunks_exact(T::BYTES)).enumerate() {
        acc[k] += term(*a, read(raw));
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polynomial_matches_closed_form() {
        let k = Polynomial::<f64>::paper();
        let x = [0.5, -1.0, 2.0, 0.25, 1.5];
        let y = [1.0, 0.5, -0.5, 2.0, 0.1];
        let dot: f64 = x.iter().zip(&y).map(|(a, b)| a * b).sum();
        let expected = (dot + 1.0).powi(3);
        assert!((k.eval(&x, &y) - expected).abs() < 1e-12 * expected.abs());
    }

    #[test]
    fn gaussian_length_scales_whose_square_leaves_the_type_are_refused() {
        let valid = |length_scale: f32| Gaussian { length_scale, amplitude: 1.0 }.validate().is_ok();
        assert!(valid(1e-15) && valid(0.5) && valid(1e15));
        // 2ℓ² underflows to 0 (k(x, x) = exp(−0/0) = NaN) or overflows (k constant).
        assert!(!valid(1e-23) && !valid(f32::MIN_POSITIVE) && !valid(1e20));
        assert!(!valid(0.0) && !valid(-1.0) && !valid(f32::NAN) && !valid(f32::INFINITY));
        let k = Gaussian { length_scale: 1e-15f32, amplitude: 1.0 };
        assert_eq!(k.eval(&[0.0], &[0.0]), 1.0);
    }

    #[test]
    fn gaussian_matches_closed_form() {
        let k = Gaussian { length_scale: 0.7f64, amplitude: 2.0 };
        let x = [0.5, -1.0, 2.0];
        let y = [1.0, 0.5, -0.5];
        let d2: f64 = x.iter().zip(&y).map(|(a, b)| (a - b) * (a - b)).sum();
        let expected = 2.0 * (-d2 / (2.0 * 0.49)).exp();
        assert!((k.eval(&x, &y) - expected).abs() < 1e-14);
        assert_eq!(k.eval(&x, &x), 2.0);
    }

    #[test]
    fn byte_rows_give_identical_statistics() {
        let x = [0.5f32, -1.0, 2.0, 0.25, 1.5, -0.75, 3.0];
        let y = [1.0f32, 0.5, -0.5, 2.0, 0.1, 0.2, -1.0];
        let mut bytes = [0u8; 28];
        for (i, v) in y.iter().enumerate() {
            v.write_le(&mut bytes[4 * i..]);
        }
        for stat in [PairStatistic::Dot, PairStatistic::SquaredDistance] {
            assert_eq!(pair_statistic(stat, &x, &y), pair_statistic_le(stat, &x, &bytes));
        }
        // Bit for bit at every length and remainder, on values whose sums round: the two
        // paths must add the same terms into the same lanes in the same order.
        let value = |i: usize, salt: f32| ((i as f32 + salt) * 0.618_034).sin() * 3.3;
        for n in 1..=12 {
            let x: [f32; 12] = core::array::from_fn(|i| value(i, 0.1));
            let y: [f32; 12] = core::array::from_fn(|i| value(i, 7.3));
            let mut bytes = [0u8; 48];
            for (i, v) in y.iter().enumerate() {
                v.write_le(&mut bytes[4 * i..]);
            }
            for stat in [PairStatistic::Dot, PairStatistic::SquaredDistance] {
                let (direct, from_bytes) =
                    (pair_statistic(stat, &x[..n], &y[..n]), pair_statistic_le(stat, &x[..n], &bytes[..4 * n]));
                assert_eq!(direct.to_bits(), from_bytes.to_bits(), "n = {n}, {stat:?}");
            }
        }
    }

    #[test]
    fn invalid_parameters_are_rejected() {
        assert!(Polynomial { offset: 1.0f32, degree: 0, amplitude: 1.0 }.validate().is_err());
        assert!(Polynomial { offset: -1.0f32, degree: 3, amplitude: 1.0 }.validate().is_err());
        assert!(Polynomial { offset: 1.0f32, degree: 3, amplitude: f32::NAN }.validate().is_err());
        assert!(Gaussian { length_scale: 0.0f64, amplitude: 1.0 }.validate().is_err());
        assert!(ActionKernel { cross: 1.0f64 }.validate().is_err());
        assert!(ActionKernel { cross: -0.1f64 }.validate().is_err());
        assert!(ActionKernel { cross: 0.0f64 }.validate().is_ok());
        let degree = |degree| Polynomial { offset: 1.0f64, degree, amplitude: 1.0 }.validate().is_ok();
        assert!(degree(1) && degree(Polynomial::<f64>::MAX_DEGREE) && !degree(Polynomial::<f64>::MAX_DEGREE + 1));
        assert!(InputScaling::<f64, 2>::new([0.0; 2], [1.0, 0.0]).is_err());
    }

    /// A NaN or infinite offset turns every scaled input into NaN: refused like a bad scale,
    /// while any finite offset, however large, is a valid centre.
    #[test]
    fn scalings_with_non_finite_offsets_are_refused() {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(InputScaling::<f64, 2>::new([0.0, bad], [1.0, 1.0]), Err(ConfigError::Scaling), "{bad}");
        }
        assert!(InputScaling::<f64, 2>::new([-3.0, 1e300], [1.0, 1.0]).is_ok());
    }

    #[test]
    fn scaling_centres_then_scales_and_reports_overflow() {
        let scaling = InputScaling::new([1.0f64, 2.0], [2.0, -0.5]).unwrap();
        let mut out = [0.0; 2];
        assert!(scaling.apply(&[3.0, 1.0], &mut out));
        assert_eq!(out, [4.0, 0.5]);
        assert!(!scaling.apply(&[f64::MAX, 1.0], &mut out));
    }
}
