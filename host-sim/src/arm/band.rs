//! Banded matrices and their LU factorisation without pivoting, for the implicit
//! integrator's iteration matrix M − γhC − γ²h²K. Unknowns are ordered pair by pair, so each
//! node pair couples only with its neighbours and the half-bandwidth is 7 (the base angle
//! couples with pair 1 only): one factorisation costs O(n·b²), a solve O(n·b). The matrix is
//! dominated by M + γh·(damping) on the diagonal, so pivoting is not needed; a vanishing or
//! non-finite pivot is reported, never divided by.

// Index loops mirror the matrix and node index arithmetic of the equations.
#![allow(clippy::needless_range_loop)]

/// n×n matrix with half-bandwidth `b`; row i holds columns i−b ..= i+b, the diagonal at
/// slot b. After [`Band::factor_lu`], `inv_pivot` holds the reciprocals of U's diagonal, so
/// that a solve multiplies instead of dividing.
#[derive(Debug, Clone)]
pub(crate) struct Band {
    pub n: usize,
    pub b: usize,
    pub a: Vec<f64>,
    inv_pivot: Vec<f64>,
}

impl Band {
    pub fn new(n: usize, b: usize) -> Self {
        Band { n, b, a: vec![0.0; n * (2 * b + 1)], inv_pivot: vec![0.0; n] }
    }

    pub fn clear(&mut self) {
        self.a.iter_mut().for_each(|x| *x = 0.0);
    }

    #[inline(always)]
    fn idx(&self, i: usize, j: usize) -> usize {
        i * (2 * self.b + 1) + self.b + j - i
    }

    /// Adds `v` to entry (i, j), which must lie in the band.
    #[inline(always)]
    pub fn add(&mut self, i: usize, j: usize, v: f64) {
        debug_assert!(i.abs_diff(j) <= self.b, "entry outside the band");
        let k = self.idx(i, j);
        self.a[k] += v;
    }

    /// Entry (i, j) (zero outside the band).
    #[cfg(test)]
    pub fn get(&self, i: usize, j: usize) -> f64 {
        if i.abs_diff(j) > self.b { 0.0 } else { self.a[self.idx(i, j)] }
    }

    /// out = self · x.
    pub fn mul_vec(&self, x: &[f64], out: &mut [f64]) {
        let (n, b) = (self.n, self.b);
        let w = 2 * b + 1;
        for i in 0..n {
            let j0 = i.saturating_sub(b);
            let j1 = (i + b + 1).min(n);
            let row = &self.a[i * w..(i + 1) * w];
            let mut s = 0.0;
            for j in j0..j1 {
                s += row[b + j - i] * x[j];
            }
            out[i] = s;
        }
    }

    /// In-place LU (Doolittle, no pivoting): afterwards the strict lower band holds L (unit
    /// diagonal implied) and the rest U. Returns the row and value of the first pivot that is
    /// not finite or whose magnitude is below 1e-300.
    pub fn factor_lu(&mut self) -> Result<(), (usize, f64)> {
        let (n, b) = (self.n, self.b);
        let w = 2 * b + 1;
        for i in 0..n {
            let piv = self.a[i * w + b];
            if !(piv.is_finite() && piv.abs() > 1e-300) {
                return Err((i, piv));
            }
            let inv = 1.0 / piv;
            self.inv_pivot[i] = inv;
            let r1 = (i + b + 1).min(n);
            let (upper, below) = self.a.split_at_mut((i + 1) * w);
            // Row i of U right of the diagonal: columns i+1 .. r1.
            let u_row = &upper[i * w + b + 1..i * w + b + (r1 - i)];
            for r in i + 1..r1 {
                let row = &mut below[(r - i - 1) * w..(r - i) * w];
                let li = b + i - r;
                let l = row[li] * inv;
                if l == 0.0 {
                    continue;
                }
                row[li] = l;
                // Columns i+1 .. r1 of row r start at slot b + (i + 1) − r.
                let start = li + 1;
                for (dst, &u) in row[start..start + u_row.len()].iter_mut().zip(u_row) {
                    *dst -= l * u;
                }
            }
        }
        Ok(())
    }

    /// Solves (L U) x = rhs in place after [`Band::factor_lu`].
    pub fn solve_in_place(&self, x: &mut [f64]) {
        self.solve_from(x, 0);
    }

    /// [`Band::solve_in_place`] for a right-hand side that is zero above row `first`: the
    /// forward substitution starts there.
    pub fn solve_from(&self, x: &mut [f64], first: usize) {
        let (n, b) = (self.n, self.b);
        let w = 2 * b + 1;
        for i in first..n {
            let j0 = i.saturating_sub(b).max(first);
            let row = &self.a[i * w + b - (i - j0)..i * w + b];
            let s: f64 = row.iter().zip(&x[j0..i]).map(|(l, v)| l * v).sum();
            x[i] -= s;
        }
        for i in (0..n).rev() {
            let j1 = (i + b + 1).min(n);
            let row = &self.a[i * w + b + 1..i * w + b + (j1 - i)];
            let s: f64 = row.iter().zip(&x[i + 1..j1]).map(|(u, v)| u * v).sum();
            x[i] = (x[i] - s) * self.inv_pivot[i];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Band;

    #[test]
    fn lu_solves_a_banded_system() {
        let (n, b) = (13, 3);
        let mut m = Band::new(n, b);
        for i in 0..n {
            for j in i.saturating_sub(b)..(i + b + 1).min(n) {
                let v = if i == j { 10.0 + i as f64 } else { ((i * 7 + j * 3) % 5) as f64 - 2.0 };
                m.add(i, j, v);
            }
        }
        let x: Vec<f64> = (0..n).map(|i| (i as f64).sin()).collect();
        let mut rhs = vec![0.0; n];
        m.mul_vec(&x, &mut rhs);
        let mut f = m.clone();
        f.factor_lu().unwrap();
        f.solve_in_place(&mut rhs);
        for i in 0..n {
            assert!((rhs[i] - x[i]).abs() < 1e-12, "{i}: {} vs {}", rhs[i], x[i]);
        }
        assert_eq!(m.get(0, n - 1), 0.0);
        // A right-hand side that is zero above row 5 gives the same solution from there.
        let mut sparse = vec![0.0; n];
        sparse[5..9].copy_from_slice(&[1.0, -2.0, 0.5, 3.0]);
        let mut full = sparse.clone();
        f.solve_in_place(&mut full);
        f.solve_from(&mut sparse, 5);
        assert_eq!(sparse, full);
    }
}
