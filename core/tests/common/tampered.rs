//! Storage that overwrites chosen buffer entries, to reach the guards for a broken model.
//!
//! Several guards of the learner can only fire if S̃, μ̃ or L have already gone wrong (an
//! indefinite S̃, a posterior mean at the edge of the type's range, a factor that no longer
//! matches the dictionary): exact arithmetic rules such states out, and no short input
//! stream reaches them. Writing the broken entry into the buffers directly is then the
//! honest way to check that the learner refuses such a model instead of propagating it.

use std::cell::RefCell;
use std::rc::Rc;

use gptd_core::{Buffers, BuffersMut, Real, Storage};

use super::VecStorage;

/// One buffer entry to overwrite.
#[derive(Clone, Copy, Debug)]
pub enum Edit<T> {
    /// Entry at this packed index of the posterior covariance S̃.
    Covariance(usize, T),
    /// Entry i of the posterior mean μ̃.
    Mean(usize, T),
    /// Entry at this packed index of the Cholesky factor L.
    Cholesky(usize, T),
}

/// Heap storage that applies the queued [`Edit`]s when the learner next asks for its mutable
/// views, that is at the start of its next learning step, query or weight refresh, before it
/// reads anything. The read-only accessors see an edit only after that.
pub struct TamperedStorage<T, const D: usize> {
    inner: VecStorage<T, D>,
    queued: Rc<RefCell<Vec<Edit<T>>>>,
}

/// The test's handle on a [`TamperedStorage`] moved into a learner.
pub struct Tamper<T>(Rc<RefCell<Vec<Edit<T>>>>);

impl<T> Tamper<T> {
    /// Queues `edits` for the learner's next mutable access.
    pub fn queue(&self, edits: impl IntoIterator<Item = Edit<T>>) {
        self.0.borrow_mut().extend(edits);
    }
}

impl<T: Real, const D: usize> TamperedStorage<T, D> {
    pub fn new(capacity: usize) -> (Self, Tamper<T>) {
        let queued = Rc::new(RefCell::new(Vec::new()));
        (TamperedStorage { inner: VecStorage::new(capacity), queued: queued.clone() }, Tamper(queued))
    }
}

impl<T: Real, const D: usize> Storage<T, D> for TamperedStorage<T, D> {
    fn buffers(&self) -> Option<Buffers<'_, T, D>> {
        self.inner.buffers()
    }

    fn buffers_mut(&mut self) -> Option<BuffersMut<'_, T, D>> {
        let inner = &mut self.inner;
        for edit in self.queued.borrow_mut().drain(..) {
            match edit {
                Edit::Covariance(at, v) => inner.covariance[at] = v,
                // VecStorage keeps μ̃ first among the vectors, as BuffersMut::new takes them.
                Edit::Mean(i, v) => inner.vectors[0][i] = v,
                Edit::Cholesky(at, v) => inner.cholesky[at] = v,
            }
        }
        inner.buffers_mut()
    }
}
