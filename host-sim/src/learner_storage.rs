//! Heap storage for `gptd-core` learners, so that host learners of any capacity never sit
//! on a thread's stack (a 1000-point learner on 88-dimensional states is about 9 MB in f64).

use gptd_core::storage::VECTOR_COUNT;
use gptd_core::{Buffers, BuffersMut, Real, Storage, packed_len};

/// Bytes of the two packed triangles (Cholesky factor and posterior covariance) of an `f64`
/// learner of capacity `capacity`: a lower bound on its storage, exact to within the
/// dictionary's M·(D + 8) values, and the part that grows as M².
pub fn triangle_bytes(capacity: usize) -> u64 {
    2 * 8 * packed_len(capacity) as u64
}

/// The machine's memory and swap, where the system tells (Linux: `MemTotal` plus
/// `SwapTotal` from /proc/meminfo, about the most its default overcommit heuristic lets one
/// allocation have); `None` elsewhere.
pub fn memory_and_swap_bytes() -> Option<u64> {
    meminfo_memory_and_swap_bytes(&std::fs::read_to_string("/proc/meminfo").ok()?)
}

/// `MemTotal` plus `SwapTotal` (absent: none) in bytes, from the text of /proc/meminfo.
fn meminfo_memory_and_swap_bytes(meminfo: &str) -> Option<u64> {
    let kib = |key: &str| -> Option<u64> {
        let line = meminfo.lines().find(|l| l.starts_with(key))?;
        line[key.len()..].trim().trim_end_matches("kB").trim().parse().ok()
    };
    Some((kib("MemTotal:")? + kib("SwapTotal:").unwrap_or(0)) * 1024)
}

/// Learner buffers in boxed slices, sized once at construction.
pub struct HeapStorage<T, const D: usize> {
    capacity: usize,
    dictionary: Box<[[T; D]]>,
    tags: Box<[u16]>,
    cholesky: Box<[T]>,
    covariance: Box<[T]>,
    vectors: [Box<[T]>; VECTOR_COUNT],
}

impl<T: Real, const D: usize> HeapStorage<T, D> {
    /// Zero-filled storage for a dictionary of up to `capacity` points (1 ≤ capacity ≤ 65535).
    pub fn new(capacity: usize) -> Self {
        let zeros = |n: usize| vec![T::ZERO; n].into_boxed_slice();
        HeapStorage {
            capacity,
            dictionary: vec![[T::ZERO; D]; capacity].into_boxed_slice(),
            tags: vec![0; capacity].into_boxed_slice(),
            cholesky: zeros(packed_len(capacity)),
            covariance: zeros(packed_len(capacity)),
            vectors: std::array::from_fn(|_| zeros(capacity)),
        }
    }
}

impl<T: Real, const D: usize> Storage<T, D> for HeapStorage<T, D> {
    fn buffers(&self) -> Option<Buffers<'_, T, D>> {
        let vectors = self.vectors.each_ref().map(|v| &v[..]);
        Buffers::new(self.capacity, &self.dictionary, &self.tags, &self.cholesky, &self.covariance, vectors)
    }

    fn buffers_mut(&mut self) -> Option<BuffersMut<'_, T, D>> {
        let vectors = self.vectors.each_mut().map(|v| &mut v[..]);
        BuffersMut::new(
            self.capacity,
            &mut self.dictionary,
            &mut self.tags,
            &mut self.cholesky,
            &mut self.covariance,
            vectors,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn memory_and_swap_sum_the_meminfo_totals_in_bytes() {
        // The layout of /proc/meminfo: `SwapFree` and `MemFree` must not be taken for totals.
        let meminfo = "MemTotal:       24576000 kB\nMemFree:         1000000 kB\n\
                       SwapFree:          12000 kB\nSwapTotal:        2048000 kB\n";
        assert_eq!(meminfo_memory_and_swap_bytes(meminfo), Some((24_576_000 + 2_048_000) * 1024));
        let no_swap = "MemTotal:       24576000 kB\nMemFree:         1000000 kB\n";
        assert_eq!(meminfo_memory_and_swap_bytes(no_swap), Some(24_576_000 * 1024));
        assert_eq!(meminfo_memory_and_swap_bytes("SwapTotal: 5 kB\n"), None);
        assert_eq!(meminfo_memory_and_swap_bytes("MemTotal: lots\n"), None);
    }
}
