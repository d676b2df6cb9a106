//! Where a learner's big buffers live.
//!
//! A learner with capacity M keeps the dictionary (M×D), two packed M×M triangles (the
//! Cholesky factor of the Gram matrix and the posterior covariance of the dictionary values)
//! and a few length-M vectors. [`ArrayStorage`] holds them in fixed-size arrays whose sizes
//! are const generics checked at compile time, so a learner can be a `static` and its
//! construction is a `const fn` that never touches the stack. Any other owner (for example
//! heap vectors on a host) implements [`Storage`] by handing out [`BuffersMut`], whose
//! constructor checks every length once, so the learner never indexes out of bounds. A
//! `&mut S` is itself a [`Storage`], so the buffers can live in a `static` of their own
//! (zero-initialised, hence in `.bss` on a microcontroller) while the learner only borrows them.
//!
//! The learner never reads a buffer entry it has not written since the dictionary was last
//! emptied, so the initial contents of the buffers do not matter (zero-filling is still the
//! cheapest initialiser for a `static`).

use crate::linalg::checked_packed_len;
use crate::scalar::Real;

/// Number of length-M vectors a learner needs.
pub const VECTOR_COUNT: usize = 8;

/// Read-only views of a learner's buffers.
pub struct Buffers<'a, T, const D: usize> {
    pub(crate) dictionary: &'a [[T; D]],
    pub(crate) tags: &'a [u16],
    pub(crate) cholesky: &'a [T],
    pub(crate) covariance: &'a [T],
    pub(crate) mean: &'a [T],
    pub(crate) weights: &'a [T],
}

/// Mutable views of a learner's buffers, with lengths checked against one capacity.
pub struct BuffersMut<'a, T, const D: usize> {
    pub(crate) dictionary: &'a mut [[T; D]],
    pub(crate) tags: &'a mut [u16],
    pub(crate) cholesky: &'a mut [T],
    pub(crate) covariance: &'a mut [T],
    pub(crate) mean: &'a mut [T],
    pub(crate) gain: &'a mut [T],
    pub(crate) previous: &'a mut [T],
    pub(crate) weights: &'a mut [T],
    pub(crate) row: &'a mut [T],
    pub(crate) kvec: &'a mut [T],
    pub(crate) coeffs: &'a mut [T],
    pub(crate) product: &'a mut [T],
}

impl<'a, T: Real, const D: usize> BuffersMut<'a, T, D> {
    /// Bundles caller-owned buffers for a learner of capacity `capacity`.
    ///
    /// `dictionary` and `tags` need `capacity` entries, `cholesky` and `covariance`
    /// `capacity·(capacity+1)/2`, and each of the [`VECTOR_COUNT`] vectors `capacity`, with
    /// 1 ≤ `capacity` ≤ 65535. Returns `None` if any length differs. The contents need not be
    /// zero-filled (see the module docs).
    pub fn new(
        capacity: usize,
        dictionary: &'a mut [[T; D]],
        tags: &'a mut [u16],
        cholesky: &'a mut [T],
        covariance: &'a mut [T],
        vectors: [&'a mut [T]; VECTOR_COUNT],
    ) -> Option<Self> {
        let packed = packed_for(capacity)?;
        let ok = dictionary.len() == capacity
            && tags.len() == capacity
            && cholesky.len() == packed
            && covariance.len() == packed
            && vectors.iter().all(|v| v.len() == capacity);
        if !ok {
            return None;
        }
        let [mean, gain, previous, weights, row, kvec, coeffs, product] = vectors;
        Some(BuffersMut {
            dictionary,
            tags,
            cholesky,
            covariance,
            mean,
            gain,
            previous,
            weights,
            row,
            kvec,
            coeffs,
            product,
        })
    }
}

impl<'a, T: Real, const D: usize> Buffers<'a, T, D> {
    /// Read-only counterpart of [`BuffersMut::new`]; same length rules.
    pub fn new(
        capacity: usize,
        dictionary: &'a [[T; D]],
        tags: &'a [u16],
        cholesky: &'a [T],
        covariance: &'a [T],
        vectors: [&'a [T]; VECTOR_COUNT],
    ) -> Option<Self> {
        let packed = packed_for(capacity)?;
        let ok = dictionary.len() == capacity
            && tags.len() == capacity
            && cholesky.len() == packed
            && covariance.len() == packed
            && vectors.iter().all(|v| v.len() == capacity);
        if !ok {
            return None;
        }
        let [mean, _gain, _previous, weights, ..] = vectors;
        Some(Buffers { dictionary, tags, cholesky, covariance, mean, weights })
    }

    /// The dictionary capacity these buffers were checked against.
    pub fn capacity(&self) -> usize {
        self.tags.len()
    }
}

impl<T: Real, const D: usize> BuffersMut<'_, T, D> {
    /// The dictionary capacity these buffers were checked against.
    pub fn capacity(&self) -> usize {
        self.tags.len()
    }
}

/// The packed length for a valid capacity (1 ≤ capacity ≤ 65535), tested in this order so
/// that an absurd capacity can never overflow the packed-length arithmetic, even with a
/// 32-bit `usize`.
fn packed_for(capacity: usize) -> Option<usize> {
    if capacity == 0 || capacity > usize::from(u16::MAX) {
        return None;
    }
    checked_packed_len(capacity)
}

/// An owner of a learner's buffers.
///
/// Both methods should report the same capacity every time. The learner does not rely on it:
/// it checks the capacity of the views it actually obtained before every access, and an
/// inconsistent storage makes the operation fail with [`crate::LearnError::Storage`] instead
/// of panicking.
pub trait Storage<T: Real, const D: usize> {
    /// Read-only views; `None` only if the implementation's lengths are inconsistent.
    fn buffers(&self) -> Option<Buffers<'_, T, D>>;
    /// Mutable views; `None` only if the implementation's lengths are inconsistent.
    fn buffers_mut(&mut self) -> Option<BuffersMut<'_, T, D>>;
}

/// A borrowed storage: the buffers can live in a `static` of their own while a learner
/// (`Learner<T, K, &mut S, D>`) borrows them, or behind a `&mut dyn Storage<T, D>`.
impl<T: Real, const D: usize, S: Storage<T, D> + ?Sized> Storage<T, D> for &mut S {
    fn buffers(&self) -> Option<Buffers<'_, T, D>> {
        (**self).buffers()
    }

    fn buffers_mut(&mut self) -> Option<BuffersMut<'_, T, D>> {
        (**self).buffers_mut()
    }
}

/// Fixed-size storage for a learner of capacity `M` on inputs of dimension `D`.
///
/// `P` must equal `M·(M+1)/2` (write it as `{ gptd_core::packed_len(M) }`); this, `M ≥ 1`,
/// `D ≥ 1` and `M ≤ 65535` are checked at compile time.
///
/// ```
/// use gptd_core::{packed_len, ArrayStorage};
/// static STORAGE: std::sync::Mutex<ArrayStorage<f32, 88, 64, { packed_len(64) }>> =
///     std::sync::Mutex::new(ArrayStorage::new());
/// ```
///
/// A wrong packed size is a compile error, not a run-time surprise:
///
/// ```compile_fail
/// use gptd_core::ArrayStorage;
/// let storage: ArrayStorage<f32, 4, 8, 35> = ArrayStorage::new(); // 8·9/2 = 36
/// # let _ = storage;
/// ```
pub struct ArrayStorage<T, const D: usize, const M: usize, const P: usize> {
    dictionary: [[T; D]; M],
    tags: [u16; M],
    cholesky: [T; P],
    covariance: [T; P],
    vectors: [[T; M]; VECTOR_COUNT],
}

impl<T: Real, const D: usize, const M: usize, const P: usize> ArrayStorage<T, D, M, P> {
    /// Zero-filled storage; usable in `static` initialisers (all-zero bits, so such a
    /// `static` lands in `.bss` and costs no flash).
    pub const fn new() -> Self {
        const {
            assert!(M >= 1, "dictionary capacity M must be at least 1");
            assert!(D >= 1, "input dimension D must be at least 1");
            assert!(M <= u16::MAX as usize, "dictionary capacity M must fit in u16");
            assert!(P == M * (M + 1) / 2, "P must equal packed_len(M) = M(M+1)/2");
        }
        ArrayStorage {
            dictionary: [[T::ZERO; D]; M],
            tags: [0; M],
            cholesky: [T::ZERO; P],
            covariance: [T::ZERO; P],
            vectors: [[T::ZERO; M]; VECTOR_COUNT],
        }
    }
}

impl<T: Real, const D: usize, const M: usize, const P: usize> Default for ArrayStorage<T, D, M, P> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Real, const D: usize, const M: usize, const P: usize> Storage<T, D> for ArrayStorage<T, D, M, P> {
    fn buffers(&self) -> Option<Buffers<'_, T, D>> {
        let [v0, v1, v2, v3, v4, v5, v6, v7] = &self.vectors;
        Buffers::new(
            M,
            &self.dictionary,
            &self.tags,
            &self.cholesky,
            &self.covariance,
            [v0, v1, v2, v3, v4, v5, v6, v7],
        )
    }

    fn buffers_mut(&mut self) -> Option<BuffersMut<'_, T, D>> {
        let [v0, v1, v2, v3, v4, v5, v6, v7] = &mut self.vectors;
        BuffersMut::new(
            M,
            &mut self.dictionary,
            &mut self.tags,
            &mut self.cholesky,
            &mut self.covariance,
            [v0, v1, v2, v3, v4, v5, v6, v7],
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Whether read-only and mutable views accept buffers for `capacity` with each length
    /// grown by `grow[i]` entries: 0 dictionary, 1 tags, 2 Cholesky factor, 3 covariance,
    /// 4.. the vectors.
    fn views_fit(capacity: usize, grow: [usize; 4 + VECTOR_COUNT]) -> (bool, bool) {
        let packed = capacity * (capacity + 1) / 2;
        let mut dictionary = std::vec![[0.0f64; 2]; capacity + grow[0]];
        let mut tags = std::vec![0u16; capacity + grow[1]];
        let mut cholesky = std::vec![0.0f64; packed + grow[2]];
        let mut covariance = std::vec![0.0f64; packed + grow[3]];
        let mut vectors: std::vec::Vec<std::vec::Vec<f64>> =
            (0..VECTOR_COUNT).map(|i| std::vec![0.0; capacity + grow[4 + i]]).collect();
        let read = {
            let v: std::vec::Vec<&[f64]> = vectors.iter().map(|v| &v[..]).collect();
            let v: [&[f64]; VECTOR_COUNT] = v.try_into().unwrap();
            Buffers::<f64, 2>::new(capacity, &dictionary, &tags, &cholesky, &covariance, v).is_some()
        };
        let v: std::vec::Vec<&mut [f64]> = vectors.iter_mut().map(|v| &mut v[..]).collect();
        let v: [&mut [f64]; VECTOR_COUNT] = v.try_into().unwrap();
        let write = BuffersMut::<f64, 2>::new(capacity, &mut dictionary, &mut tags, &mut cholesky, &mut covariance, v)
            .is_some();
        (read, write)
    }

    #[test]
    fn every_buffer_length_is_checked_against_the_capacity() {
        assert_eq!(views_fit(3, [0; 4 + VECTOR_COUNT]), (true, true));
        for i in 0..4 + VECTOR_COUNT {
            let mut grow = [0; 4 + VECTOR_COUNT];
            grow[i] = 1;
            assert_eq!(views_fit(3, grow), (false, false), "buffer {i} one entry too long");
        }
        // Capacity 0 is refused even though every (empty) buffer matches it.
        assert_eq!(views_fit(0, [0; 4 + VECTOR_COUNT]), (false, false));
    }

    #[test]
    fn capacity_is_bounded_by_the_u16_tags() {
        assert!(packed_for(usize::from(u16::MAX)).is_some());
        assert!(packed_for(usize::from(u16::MAX) + 1).is_none());
        assert!(packed_for(usize::MAX).is_none());
    }
}
