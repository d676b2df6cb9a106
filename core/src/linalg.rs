//! Dense kernels on packed triangular storage.
//!
//! A lower-triangular (or symmetric) m×m matrix is stored row by row, row i holding
//! entries (i, 0..=i) at offset i(i+1)/2. Growing the matrix by one row and column is then an
//! append at the end of the buffer: no existing entry moves, which is what a growing
//! dictionary needs. All routines work in place on caller-owned slices and never allocate.
//!
//! Private to the crate: the routines trust their callers for consistent lengths (each
//! caller has checked them once, against the dictionary size), and index out of bounds
//! otherwise; only [`packed_len`] and [`checked_packed_len`] are re-exported.

use crate::scalar::Real;

/// Number of stored entries of a packed m×m triangle, m(m+1)/2.
///
/// Meant for sizes known to be small (a const-generic capacity M ≤ 65535, whose packed
/// length fits even a 32-bit `usize`): an overflow is a compile error in a const context and
/// a panic in a debug build. Use [`checked_packed_len`] for sizes read from untrusted input.
pub const fn packed_len(m: usize) -> usize {
    m * (m + 1) / 2
}

/// m(m+1)/2, or `None` if it overflows `usize`.
pub const fn checked_packed_len(m: usize) -> Option<usize> {
    // Halve the even one of m and m + 1 first, so that the product is the result itself and
    // overflows only if the result does.
    if m.is_multiple_of(2) { (m / 2).checked_mul(m + 1) } else { m.checked_mul(m / 2 + 1) }
}

/// Offset of row `i` in packed storage.
#[inline(always)]
pub const fn row_start(i: usize) -> usize {
    i * (i + 1) / 2
}

/// Row `i` of a packed triangle: entries (i, 0..=i).
#[inline(always)]
pub fn row<T>(packed: &[T], i: usize) -> &[T] {
    &packed[row_start(i)..row_start(i + 1)]
}

/// xᵀy in four interleaved lanes (fixed summation order on every platform).
#[inline]
pub fn dot<T: Real>(x: &[T], y: &[T]) -> T {
    crate::kernel::pair_statistic(crate::kernel::PairStatistic::Dot, x, y)
}

/// y ← y + a·x.
#[inline]
pub fn axpy<T: Real>(a: T, x: &[T], y: &mut [T]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * *xi;
    }
}

/// Read access to the rows of a packed lower triangle, wherever it is stored.
///
/// The triangular solves and the quadratic form are written once against this trait and
/// run on a learner's RAM buffers, on a frozen model's little-endian bytes in flash, and on
/// an `f32` factor widened to `f64` while freezing.
pub trait PackedRows<T: Real> {
    /// Σ_{j<i} A_ij·x_j.
    fn row_dot(&self, i: usize, x: &[T]) -> T;
    /// y_j ← y_j + a·A_ij for j < i.
    fn row_axpy(&self, i: usize, a: T, y: &mut [T]);
    /// A_ii.
    fn diagonal(&self, i: usize) -> T;
}

impl<T: Real> PackedRows<T> for [T] {
    #[inline]
    fn row_dot(&self, i: usize, x: &[T]) -> T {
        dot(&row(self, i)[..i], &x[..i])
    }
    #[inline]
    fn row_axpy(&self, i: usize, a: T, y: &mut [T]) {
        axpy(a, &row(self, i)[..i], &mut y[..i]);
    }
    #[inline]
    fn diagonal(&self, i: usize) -> T {
        self[row_start(i) + i]
    }
}

/// A packed triangle stored as little-endian values of type `T`.
#[derive(Clone, Copy, Debug)]
pub struct LeRows<'a> {
    bytes: &'a [u8],
}

impl<'a> LeRows<'a> {
    /// Wraps `bytes`, which must hold the packed triangle (validated by the caller).
    pub const fn new(bytes: &'a [u8]) -> Self {
        LeRows { bytes }
    }

    /// Row `i`'s bytes, or an empty slice if the row lies outside the buffer. Checked
    /// arithmetic: `i` comes from the trait's public methods and could be anything.
    #[inline]
    fn row_bytes<T: Real>(&self, i: usize) -> &'a [u8] {
        let range = checked_packed_len(i).and_then(|start| {
            let start = start.checked_mul(T::BYTES)?;
            let end = start.checked_add(i.checked_add(1)?.checked_mul(T::BYTES)?)?;
            Some(start..end)
        });
        range.and_then(|r| self.bytes.get(r)).unwrap_or(&[])
    }
}

impl<T: Real> PackedRows<T> for LeRows<'_> {
    #[inline]
    fn row_dot(&self, i: usize, x: &[T]) -> T {
        crate::kernel::pair_statistic_le(crate::kernel::PairStatistic::Dot, &x[..i], self.row_bytes::<T>(i))
    }
    #[inline]
    fn row_axpy(&self, i: usize, a: T, y: &mut [T]) {
        for (yj, raw) in y[..i].iter_mut().zip(self.row_bytes::<T>(i).chunks_exact(T::BYTES)) {
            *yj += a * T::read_le(raw).unwrap_or(T::ZERO);
        }
    }
    #[inline]
    fn diagonal(&self, i: usize) -> T {
        let r = self.row_bytes::<T>(i);
        let diagonal = i.checked_mul(T::BYTES).and_then(|at| r.get(at..));
        T::read_le(diagonal.unwrap_or(&[])).unwrap_or(T::ONE)
    }
}

/// A packed triangle of `T` read as `f64`, so that freezing computes in double precision
/// from an `f32` learner without an m×m copy.
#[derive(Clone, Copy, Debug)]
pub struct Widened<'a, T> {
    packed: &'a [T],
}

impl<'a, T: Real> Widened<'a, T> {
    /// Wraps a packed triangle.
    pub const fn new(packed: &'a [T]) -> Self {
        Widened { packed }
    }
}

impl<T: Real> PackedRows<f64> for Widened<'_, T> {
    #[inline]
    fn row_dot(&self, i: usize, x: &[f64]) -> f64 {
        let r = &row(self.packed, i)[..i];
        let mut acc = [0.0f64; 4];
        for (j, (a, b)) in r.iter().zip(&x[..i]).enumerate() {
            acc[j % 4] += a.to_f64() * b;
        }
        (acc[0] + acc[1]) + (acc[2] + acc[3])
    }
    #[inline]
    fn row_axpy(&self, i: usize, a: f64, y: &mut [f64]) {
        for (yj, l) in y[..i].iter_mut().zip(&row(self.packed, i)[..i]) {
            *yj += a * l.to_f64();
        }
    }
    #[inline]
    fn diagonal(&self, i: usize) -> f64 {
        self.packed[row_start(i) + i].to_f64()
    }
}

/// Solves L·z = b in place (b ← L⁻¹b) for the leading m×m block of the factor `l`.
pub fn forward_solve<T: Real, L: PackedRows<T> + ?Sized>(l: &L, m: usize, b: &mut [T]) {
    for i in 0..m {
        let s = l.row_dot(i, b);
        b[i] = (b[i] - s) / l.diagonal(i);
    }
}

/// Solves Lᵀ·z = b in place (b ← L⁻ᵀb) for the leading m×m block of the factor `l`.
///
/// Column-oriented, so that it reads the row-major packed rows contiguously.
pub fn backward_solve_transposed<T: Real, L: PackedRows<T> + ?Sized>(l: &L, m: usize, b: &mut [T]) {
    for i in (0..m).rev() {
        let zi = b[i] / l.diagonal(i);
        b[i] = zi;
        l.row_axpy(i, -zi, b);
    }
}

/// xᵀSx for the leading m×m block of the packed symmetric matrix `s`.
pub fn quadratic_form<T: Real, S: PackedRows<T> + ?Sized>(s: &S, m: usize, x: &[T]) -> T {
    let mut off = T::ZERO;
    let mut diag = T::ZERO;
    for i in 0..m {
        off += x[i] * s.row_dot(i, x);
        diag += s.diagonal(i) * x[i] * x[i];
    }
    off + off + diag
}

/// y ← S·x for the leading m×m block of the packed symmetric matrix `s`.
pub fn symmetric_matvec<T: Real>(s: &[T], m: usize, x: &[T], y: &mut [T]) {
    for v in y[..m].iter_mut() {
        *v = T::ZERO;
    }
    for i in 0..m {
        let r = row(s, i);
        let xi = x[i];
        // Row i below the diagonal contributes to y_i (as a dot) and, by symmetry, to y_0..i.
        let below = dot(&r[..i], &x[..i]);
        axpy(xi, &r[..i], &mut y[..i]);
        y[i] += below + r[i] * xi;
    }
}

/// S ← S − v·vᵀ/s on the leading m×m block; diagonal entries are clamped at zero, because the
/// exact result is positive semi-definite and a negative diagonal can only be rounding error.
/// Returns the number of clamped diagonal entries.
pub fn symmetric_rank1_downdate<T: Real>(s: &mut [T], m: usize, v: &[T], inv_s: T) -> usize {
    let mut clamped = 0;
    for i in 0..m {
        let start = row_start(i);
        let r = &mut s[start..start + i + 1];
        let c = v[i] * inv_s;
        axpy(-c, &v[..i + 1], r);
        if r[i] < T::ZERO {
            r[i] = T::ZERO;
            clamped += 1;
        }
    }
    clamped
}

#[cfg(test)]
// Dense reference loops read like the matrix formulas they check.
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    fn dense_lower(m: usize, seed: u64) -> [[f64; 6]; 6] {
        let mut state = seed;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let mut l = [[0.0; 6]; 6];
        for i in 0..m {
            for j in 0..i {
                l[i][j] = next();
            }
            l[i][i] = 1.0 + next().abs();
        }
        l
    }

    fn pack(l: &[[f64; 6]; 6], m: usize) -> [f64; 21] {
        let mut p = [0.0; 21];
        for i in 0..m {
            for j in 0..=i {
                p[row_start(i) + j] = l[i][j];
            }
        }
        p
    }

    #[test]
    fn triangular_solves_invert_products() {
        let m = 6;
        let l = dense_lower(m, 7);
        let p = pack(&l, m);
        let z = [0.3, -1.2, 0.5, 2.0, -0.7, 0.1];
        // b = L z, then forward solve must give z back.
        let mut b = [0.0; 6];
        for i in 0..m {
            b[i] = (0..=i).map(|j| l[i][j] * z[j]).sum();
        }
        forward_solve(&p[..], m, &mut b);
        for i in 0..m {
            assert!((b[i] - z[i]).abs() < 1e-12);
        }
        // c = Lᵀ z, then the transposed solve must give z back.
        let mut c = [0.0; 6];
        for i in 0..m {
            c[i] = (i..m).map(|j| l[j][i] * z[j]).sum();
        }
        backward_solve_transposed(&p[..], m, &mut c);
        for i in 0..m {
            assert!((c[i] - z[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn symmetric_products_match_dense() {
        let m = 6;
        let l = dense_lower(m, 11);
        let p = pack(&l, m); // read as the lower triangle of a symmetric matrix
        let full = |i: usize, j: usize| if j <= i { l[i][j] } else { l[j][i] };
        let x = [1.0, -0.5, 0.25, 2.0, -1.5, 0.75];
        let mut y = [0.0; 6];
        symmetric_matvec(&p, m, &x, &mut y);
        let mut q = 0.0;
        for i in 0..m {
            let yi: f64 = (0..m).map(|j| full(i, j) * x[j]).sum();
            assert!((y[i] - yi).abs() < 1e-12);
            q += x[i] * yi;
        }
        assert!((quadratic_form(&p[..], m, &x) - q).abs() < 1e-12);

        let mut s = p;
        let clamped = symmetric_rank1_downdate(&mut s, m, &x, 0.5);
        let mut below_zero = 0;
        for i in 0..m {
            for j in 0..=i {
                let unclamped = full(i, j) - 0.5 * x[i] * x[j];
                below_zero += usize::from(i == j && unclamped < 0.0);
                let expected = unclamped.max(if i == j { 0.0 } else { f64::MIN });
                assert!((s[row_start(i) + j] - expected).abs() < 1e-12);
            }
        }
        // This matrix is not positive semi-definite, so some diagonals go below zero: each
        // is clamped, and counted.
        assert!(below_zero > 0);
        assert_eq!(clamped, below_zero);
    }

    #[test]
    fn a_diagonal_downdated_to_exactly_zero_is_not_counted_as_clamped() {
        // 1 − 1·1·1 = 0 exactly: the exact result, not rounding below zero.
        let mut s = [1.0f64];
        assert_eq!(symmetric_rank1_downdate(&mut s, 1, &[1.0], 1.0), 0);
        assert_eq!(s[0], 0.0);
    }
}
