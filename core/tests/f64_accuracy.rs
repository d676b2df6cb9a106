//! How accurate an f64 model's variance queries are against the relative Cholesky pivot r
//! (the measurement behind the f64 figures in `min_relative_pivot`'s docs), against a
//! reference in double-double arithmetic computed from the values the f64 file stores: its
//! dictionary, scaling, kernel parameters, L and S̃, read back from the bytes. The workload
//! is in `common/workload88.rs`, shared with `f32_accuracy.rs`.
//!
//! The double-double arithmetic (about 106 significand bits) is the few lines below, not a
//! crate: the reference needs only +, −, × and ÷ (and one square root to build a factor),
//! each a textbook error-free transformation (Knuth's two-sum, two-prod through
//! `f64::mul_add`, Dekker's renormalisation), short enough to check by reading. A crate such
//! as `twofloat` would be one more dependency to audit for exactly the property the test
//! relies on (its pull request 42 of 2025, "Fix Precision to match Double-Double", shows
//! that property has needed fixing there). The reference checks itself: every 16th query is
//! also computed by a second route (other loop orders, δ = k(x,x) − kᵀa), and the two must
//! agree far closer than the f64 error they measure. The two routes share the kernel code,
//! and the workload's scaling is the identity, so a kernel or scaling bug would show only as
//! disagreement with the f64 model itself (which is within 2.4·10⁻¹⁵ on the learned files).

mod common;

use common::workload88::{D, freeze, prior_variance, try_train, with_near_duplicates};
use gptd_core::error::{ModelError, Section};
use gptd_core::frozen::format::ModelHeader;
use gptd_core::frozen::{min_relative_pivot, relative_pivot, validate};
use gptd_core::{AnyKernel, FrozenModel, NoiseModel, PredictError, ScalarKind};
use std::ops::{Add, Div, Mul, Neg, Sub};

/// A double-double value hi + lo with |lo| ≤ ulp(hi)/2.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Dd {
    hi: f64,
    lo: f64,
}

/// s + e = a + b exactly (Knuth).
fn two_sum(a: f64, b: f64) -> (f64, f64) {
    let s = a + b;
    let bb = s - a;
    (s, (a - (s - bb)) + (b - bb))
}

/// s + e = a + b exactly, for |a| ≥ |b| or a = 0 (Dekker).
fn fast_two_sum(a: f64, b: f64) -> (f64, f64) {
    let s = a + b;
    (s, b - (s - a))
}

/// p + e = a·b exactly (one fused multiply-add).
fn two_prod(a: f64, b: f64) -> (f64, f64) {
    let p = a * b;
    (p, a.mul_add(b, -p))
}

impl Dd {
    const ZERO: Dd = Dd { hi: 0.0, lo: 0.0 };

    fn from(v: f64) -> Dd {
        Dd { hi: v, lo: 0.0 }
    }

    fn renormalised((hi, lo): (f64, f64)) -> Dd {
        let (hi, lo) = fast_two_sum(hi, lo);
        Dd { hi, lo }
    }

    /// The nearest f64.
    fn to_f64(self) -> f64 {
        self.hi + self.lo
    }

    /// One Newton step from the f64 root.
    fn sqrt(self) -> Dd {
        let q = self.hi.sqrt();
        let r = self - Dd::from(q) * Dd::from(q);
        Dd::renormalised((q, r.hi / (2.0 * q)))
    }

    fn powu(self, n: u32) -> Dd {
        (0..n).fold(Dd::from(1.0), |acc, _| acc * self)
    }
}

impl Add for Dd {
    type Output = Dd;
    /// The accurate double-double sum (relative error about 2⁻¹⁰⁵ + rounding of the tail).
    fn add(self, y: Dd) -> Dd {
        let (s, e) = two_sum(self.hi, y.hi);
        let (t, f) = two_sum(self.lo, y.lo);
        let (s, e) = fast_two_sum(s, e + t);
        Dd::renormalised((s, e + f))
    }
}

impl Neg for Dd {
    type Output = Dd;
    fn neg(self) -> Dd {
        Dd { hi: -self.hi, lo: -self.lo }
    }
}

impl Sub for Dd {
    type Output = Dd;
    fn sub(self, y: Dd) -> Dd {
        self + -y
    }
}

impl Mul for Dd {
    type Output = Dd;
    fn mul(self, y: Dd) -> Dd {
        let (p, e) = two_prod(self.hi, y.hi);
        Dd::renormalised((p, e + (self.hi * y.lo + self.lo * y.hi)))
    }
}

impl Div for Dd {
    type Output = Dd;
    /// Long division with three f64 quotient digits.
    fn div(self, y: Dd) -> Dd {
        let q1 = self.hi / y.hi;
        let r = self - y * Dd::from(q1);
        let q2 = r.hi / y.hi;
        let r = r - y * Dd::from(q2);
        let q3 = r.hi / y.hi;
        Dd::renormalised((q1, q2)) + Dd::from(q3)
    }
}

#[test]
fn double_double_arithmetic_is_exact_where_it_must_be() {
    // 1/3 and 0.1 beyond f64: (1/3)·3 and 0.1·10 come back as 1 to about 2⁻¹⁰⁴.
    let third = Dd::from(1.0) / Dd::from(3.0);
    assert!((third * Dd::from(3.0) - Dd::from(1.0)).to_f64().abs() < 1e-31);
    let tenth = Dd::from(1.0) / Dd::from(10.0);
    assert!((tenth * Dd::from(10.0) - Dd::from(1.0)).to_f64().abs() < 1e-31);
    assert!(third.lo != 0.0 && tenth.lo != 0.0);
    // (1 + 2⁻³⁰)² − 1 = 2⁻²⁹ + 2⁻⁶⁰ exactly; f64 loses the 2⁻⁶⁰.
    let e = 2f64.powi(-30);
    let x = Dd::from(1.0 + e);
    assert_eq!((x * x - Dd::from(1.0) - Dd::from(2.0 * e)).to_f64(), e * e);
    assert_eq!((1.0 + e) * (1.0 + e) - 1.0, 2.0 * e);
    // 1 + 2⁻⁶⁰ is no f64 but is a double-double.
    let tiny = e * e;
    assert_eq!(Dd::from(1.0) + Dd::from(tiny), Dd { hi: 1.0, lo: tiny });
    // A sum that cancels in f64: 1e16 + 1 − 1e16.
    assert_eq!((Dd::from(1e16) + Dd::from(1.0) - Dd::from(1e16)).to_f64(), 1.0);
}

/// A model with variance factors, read back from the bytes of an f64 file: every stored
/// value exactly, as f64.
struct Stored {
    m: usize,
    kernel: AnyKernel<f64>,
    offset: Vec<f64>,
    scale: Vec<f64>,
    dictionary: Vec<f64>,
    cholesky: Vec<f64>,
    covariance: Vec<f64>,
}

fn read_f64s(bytes: &[u8]) -> Vec<f64> {
    bytes.chunks_exact(8).map(|raw| f64::from_le_bytes(raw.try_into().unwrap())).collect()
}

impl Stored {
    fn read(bytes: &[u8]) -> Stored {
        let (header, layout) = validate(bytes).unwrap();
        assert!(header.scalar == ScalarKind::F64 && header.has_variance && !header.state_action);
        assert_eq!(header.dimension as usize, D);
        let scaling = read_f64s(&bytes[layout.scaling..layout.dictionary]);
        Stored {
            m: header.dictionary_len as usize,
            kernel: header.kernel,
            offset: scaling[..D].to_vec(),
            scale: scaling[D..].to_vec(),
            dictionary: read_f64s(&bytes[layout.dictionary..layout.actions]),
            cholesky: read_f64s(&bytes[layout.cholesky..layout.covariance]),
            covariance: read_f64s(&bytes[layout.covariance..layout.checksum]),
        }
    }

    /// Entry (i, j), j ≤ i, of a packed lower triangle stored row by row.
    fn packed(p: &[f64], i: usize, j: usize) -> Dd {
        Dd::from(p[i * (i + 1) / 2 + j])
    }

    fn kernel_of_dot(&self, dot: Dd) -> Dd {
        match self.kernel {
            AnyKernel::Polynomial(k) => Dd::from(k.amplitude) * (dot + Dd::from(k.offset)).powu(k.degree),
            AnyKernel::Gaussian(_) => unreachable!("the workload uses the paper's polynomial kernel"),
        }
    }

    /// The packed Gram matrix of `points`, in double-double.
    fn gram(&self, points: &[[f64; D]]) -> Vec<Dd> {
        let mut k = Vec::with_capacity(points.len() * (points.len() + 1) / 2);
        for (i, x) in points.iter().enumerate() {
            for y in &points[..=i] {
                let dot = x.iter().zip(y).fold(Dd::ZERO, |acc, (a, b)| acc + Dd::from(*a) * Dd::from(*b));
                k.push(self.kernel_of_dot(dot));
            }
        }
        k
    }

    /// k(x, x) and the kernel vector of the raw input `x`, in double-double.
    fn kernel_vector(&self, x: &[f64; D]) -> (Dd, Vec<Dd>) {
        let s: Vec<Dd> =
            (0..D).map(|i| (Dd::from(x[i]) - Dd::from(self.offset[i])) * Dd::from(self.scale[i])).collect();
        let dot_with = |row: &mut dyn Iterator<Item = Dd>| row.zip(&s).fold(Dd::ZERO, |acc, (a, b)| acc + a * *b);
        let self_k = self.kernel_of_dot(dot_with(&mut s.iter().copied()));
        let k = self
            .dictionary
            .chunks_exact(D)
            .map(|row| self.kernel_of_dot(dot_with(&mut row.iter().map(|v| Dd::from(*v)))))
            .collect();
        (self_k, k)
    }

    /// The posterior variance max(δ, 0) + aᵀSa as the f64 model computes it (l = L⁻¹k by
    /// rows, δ = k(x,x) − lᵀl, a = L⁻ᵀl by columns, the quadratic form over packed rows), in
    /// double-double.
    fn variance(&self, x: &[f64; D]) -> Dd {
        let (self_k, mut b) = self.kernel_vector(x);
        let (l, s, m) = (&self.cholesky, &self.covariance, self.m);
        for i in 0..m {
            let dot = (0..i).fold(Dd::ZERO, |acc, j| acc + Self::packed(l, i, j) * b[j]);
            b[i] = (b[i] - dot) / Self::packed(l, i, i);
        }
        let delta = self_k - b.iter().fold(Dd::ZERO, |acc, v| acc + *v * *v);
        for i in (0..m).rev() {
            let z = b[i] / Self::packed(l, i, i);
            b[i] = z;
            for (j, bj) in b[..i].iter_mut().enumerate() {
                *bj = *bj - Self::packed(l, i, j) * z;
            }
        }
        let (mut off, mut diag) = (Dd::ZERO, Dd::ZERO);
        for i in 0..m {
            let row = (0..i).fold(Dd::ZERO, |acc, j| acc + Self::packed(s, i, j) * b[j]);
            off = off + b[i] * row;
            diag = diag + Self::packed(s, i, i) * b[i] * b[i];
        }
        let delta = if delta.hi > 0.0 { delta } else { Dd::ZERO };
        delta + off + off + diag
    }

    /// The same variance by another route, for the reference's self-check: a = (LLᵀ)⁻¹k with
    /// the forward solve by columns and the backward one by rows, δ = k(x,x) − kᵀa, and aᵀSa
    /// as a·(Sa) with the full product.
    fn variance_other_way(&self, x: &[f64; D]) -> Dd {
        let (self_k, k) = self.kernel_vector(x);
        let (l, s, m) = (&self.cholesky, &self.covariance, self.m);
        let mut b = k.clone();
        for j in 0..m {
            let z = b[j] / Self::packed(l, j, j);
            b[j] = z;
            for (i, bi) in b.iter_mut().enumerate().skip(j + 1) {
                *bi = *bi - Self::packed(l, i, j) * z;
            }
        }
        for i in (0..m).rev() {
            let dot = (i + 1..m).fold(Dd::ZERO, |acc, j| acc + Self::packed(l, j, i) * b[j]);
            b[i] = (b[i] - dot) / Self::packed(l, i, i);
        }
        let delta = self_k - k.iter().zip(&b).fold(Dd::ZERO, |acc, (u, v)| acc + *u * *v);
        let spread = (0..m).fold(Dd::ZERO, |acc, i| {
            let row = (0..m)
                .fold(Dd::ZERO, |r, j| r + if j <= i { Self::packed(s, i, j) } else { Self::packed(s, j, i) } * b[j]);
            acc + b[i] * row
        });
        let delta = if delta.hi > 0.0 { delta } else { Dd::ZERO };
        delta + spread
    }
}

fn write_f64s(out: &mut [u8], values: impl IntoIterator<Item = f64>) {
    for (raw, v) in out.chunks_exact_mut(8).zip(values) {
        raw.copy_from_slice(&v.to_le_bytes());
    }
}

/// An f64 file whose dictionary is `points`, with near-duplicates closer than f64 learning
/// admits (its growth floor stops at r ≈ 4·10⁻⁸ here): `template`, a learned file of the same
/// size, with its dictionary, factor and covariance replaced and its CRC recomputed. L is the
/// Cholesky factor of the points' Gram matrix K computed in double-double and rounded to f64
/// (an f64 factorisation could not resolve the small pivots); S̃ = K − K(K + σ²I)⁻¹K =
/// σ²I − σ⁴(K + σ²I)⁻¹, the posterior covariance of the values at the points after one
/// observation of each with noise σ², in f64 (K + σ²I is well conditioned). The weights are
/// the template's (only variances are queried).
fn built_model(template: &[u8], points: &[[f64; D]], sigma2: f64) -> Vec<u8> {
    let mut bytes = template.to_vec();
    let (_, layout) = validate(&bytes).unwrap();
    let stored = Stored::read(&bytes);
    assert!(stored.m == points.len() && stored.offset.iter().all(|o| *o == 0.0));
    assert!(stored.scale.iter().all(|s| *s == 1.0), "the workload's models have identity scaling");
    write_f64s(&mut bytes[layout.dictionary..layout.actions], points.iter().flatten().copied());
    let k = stored.gram(points);
    let m = points.len();
    let mut l = vec![Dd::ZERO; k.len()];
    for i in 0..m {
        for j in 0..=i {
            let at = |r: usize, c: usize| r * (r + 1) / 2 + c;
            let s = (0..j).fold(k[at(i, j)], |acc, c| acc - l[at(i, c)] * l[at(j, c)]);
            l[at(i, j)] = if j < i {
                s / l[at(j, j)]
            } else {
                assert!(s.hi > 0.0, "the Gram matrix is positive definite in double-double");
                s.sqrt()
            };
        }
    }
    write_f64s(&mut bytes[layout.cholesky..layout.covariance], l.iter().map(|v| v.to_f64()));
    let g = nalgebra::DMatrix::from_fn(m, m, |i, j| {
        let (r, c) = if j <= i { (i, j) } else { (j, i) };
        k[r * (r + 1) / 2 + c].to_f64() + if i == j { sigma2 } else { 0.0 }
    });
    let g_inv = g.cholesky().expect("K + σ²I is positive definite").inverse();
    let covariance = (0..m).flat_map(|i| (0..=i).map(move |j| (i, j))).map(|(i, j)| {
        let identity = if i == j { sigma2 } else { 0.0 };
        identity - sigma2 * sigma2 * g_inv[(i, j)]
    });
    write_f64s(&mut bytes[layout.covariance..layout.checksum], covariance.collect::<Vec<_>>());
    let crc = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC).checksum(&bytes[..layout.checksum]);
    bytes[layout.checksum..layout.checksum + 4].copy_from_slice(&crc.to_le_bytes());
    bytes
}

/// A reference variance above this fraction of k(x,x) is clearly positive.
const CLEARLY_POSITIVE: f64 = 1e-6;

/// One model's figures.
#[derive(Default)]
struct Row {
    /// max |v_f64 − v_ref| / k(x,x) over the answered queries.
    worst_of_prior: f64,
    /// max |v_f64 − v_ref| / v_ref over the answered queries whose v_ref is clearly positive.
    worst_of_value: f64,
    /// f64 queries refused as [`PredictError::PrecisionLoss`].
    refused: usize,
    /// f64 variances of 0 where v_ref is clearly positive.
    zeros: usize,
    /// The largest disagreement of the reference's two routes, over k(x,x).
    reference_spread: f64,
}

fn measure(bytes: &[u8], probes: &[[f64; D]]) -> Row {
    let model = FrozenModel::<f64, D>::parse(bytes).unwrap();
    let stored = Stored::read(bytes);
    let mut scratch = vec![0.0; model.len()];
    let mut row = Row::default();
    for (n, x) in probes.iter().enumerate() {
        let prior = prior_variance(x);
        let exact = stored.variance(x);
        let reference = exact.to_f64();
        if n % 16 == 0 {
            let spread = (stored.variance_other_way(x) - exact).to_f64().abs() / prior;
            row.reference_spread = row.reference_spread.max(spread);
        }
        match model.variance(x, &mut scratch) {
            Ok(v) => {
                let error = (v - reference).abs();
                row.worst_of_prior = row.worst_of_prior.max(error / prior);
                if reference > CLEARLY_POSITIVE * prior {
                    row.worst_of_value = row.worst_of_value.max(error / reference);
                    if v <= 0.0 {
                        row.zeros += 1;
                    }
                }
            }
            Err(PredictError::PrecisionLoss) => row.refused += 1,
            Err(e) => panic!("f64 variance query failed: {e:?}"),
        }
    }
    row
}

/// What every accepted file's variances must be within, as a fraction of k(x,x) (measured:
/// at most 2.0·10⁻¹¹ at r ≈ 1.0–1.5·10⁻⁹, just above the bound; 1.9·10⁻¹³ at r ≈ 3.4·10⁻⁹).
const ACCURATE_TO: f64 = 1e-10;

/// The relative pivot of a file's factor, read without validating the file (which refuses
/// one below the bound).
fn unvalidated_relative_pivot(bytes: &[u8]) -> f64 {
    let header = ModelHeader::parse(bytes).unwrap();
    let layout = header.layout().unwrap();
    let l = read_f64s(&bytes[layout.cholesky..layout.covariance]);
    let pivots: Vec<f64> = (0..header.dictionary_len as usize).map(|i| l[i * (i + 1) / 2 + i]).collect();
    pivots.iter().copied().fold(f64::INFINITY, f64::min) / pivots.iter().copied().fold(0.0, f64::max)
}

/// The f64 variance queries against the double-double reference, on the near-duplicate
/// dictionaries of the f32 sweep pushed further: learned ones down to where f64 learning
/// stops admitting the near-duplicates (its growth floor), then built ones (see
/// [`built_model`]) down to r ≈ 10⁻¹². Prints one row per model (`-- --nocapture`). Files
/// below `min_relative_pivot(F64)` are refused (the figures below the bound in its docs were
/// measured at 3574e5a, before it was raised from 10⁻¹² to 10⁻⁹); every file above it
/// answers every query within [`ACCURATE_TO`] of k(x,x).
#[test]
fn f64_variance_accuracy_against_the_relative_pivot() {
    eprintln!("seed noise            h        m   r_min     max|Δv|/k  max|Δv|/v  refused  zeros  ref-spread");
    let print = |lead: &str, m: usize, ratio: f64, row: &Row, probes: usize| {
        eprintln!(
            "{lead} {m:>3}  {ratio:.2e}  {:.2e}   {:.2e}   {:>3}/{probes}  {:>4}   {:.1e}",
            row.worst_of_prior, row.worst_of_value, row.refused, row.zeros, row.reference_spread
        );
    };
    let bound = min_relative_pivot(ScalarKind::F64);
    let (mut rows, mut refused_files) = (Vec::new(), 0);
    for seed in [7u64, 11] {
        for (noise, sigma2) in [(NoiseModel::MonteCarlo, 1.0), (NoiseModel::Deterministic, 0.1)] {
            let mut template = None;
            for h in [1e-2, 1e-4, 1e-6, 1e-7, 1e-8] {
                let (w, probes) = with_near_duplicates(seed, h);
                let lead = format!("{seed:>4} {:<15} {h:<8.0e}", format!("{noise:?}"));
                let l64 = try_train::<f64>(&w, noise, sigma2, 0.0).unwrap();
                let bytes = freeze(&l64, ScalarKind::F64).unwrap();
                let ratio = relative_pivot(&bytes).unwrap().unwrap();
                // The growth floor (δ > 64·ε·k(x,x)) keeps f64 learning far from the bound.
                assert!(ratio > 1e-8, "seed {seed}, h {h}: learned r = {ratio:e}");
                let row = measure(&bytes, &probes);
                print(&lead, l64.len(), ratio, &row, probes.len());
                rows.push((ratio, row));
                if h == 1e-6 {
                    template = Some(bytes);
                }
            }
            let template = template.unwrap();
            let m = FrozenModel::<f64, D>::parse(&template).unwrap().len();
            // 5e-9 and 3e-9 land just above the bound (r ≈ 1.0–1.7·10⁻⁹), where accepted files
            // are least accurate; 1e-10 to 3e-12, measured at 3574e5a, are refused like 1e-9.
            for h in [1e-7, 1e-8, 5e-9, 3e-9, 1e-9, 1e-12] {
                let (w, probes) = with_near_duplicates(seed, h);
                let lead = format!("{seed:>4} built σ²={sigma2:<6} {h:<8.0e}");
                // The template's dictionary, its 20 near-duplicates (the last 20 points, at
                // h = 1e-6) moved to distance h along the same directions.
                let stored = Stored::read(&template);
                let mut points: Vec<[f64; D]> =
                    stored.dictionary.chunks_exact(D).map(|row| row.try_into().unwrap()).collect();
                for (p, e) in points[m - 20..].iter_mut().zip(&w.episodes[w.episodes.len() - 20..]) {
                    let moved = e.0[0];
                    assert!(p.iter().zip(&moved).all(|(a, b)| (a - b).abs() < 1e-5), "same near-duplicate");
                    *p = moved;
                }
                let bytes = built_model(&template, &points, sigma2);
                match relative_pivot(&bytes) {
                    Ok(r) => {
                        let ratio = r.unwrap();
                        let row = measure(&bytes, &probes);
                        print(&lead, m, ratio, &row, probes.len());
                        rows.push((ratio, row));
                    }
                    Err(e) => {
                        assert_eq!(e, ModelError::OutOfRange(Section::Cholesky));
                        let ratio = unvalidated_relative_pivot(&bytes);
                        assert!(ratio < bound, "r = {ratio:e} refused");
                        eprintln!("{lead} {m:>3}  {ratio:.2e}  below the f64 bound, refused");
                        refused_files += 1;
                    }
                }
            }
        }
    }
    for (ratio, row) in &rows {
        // The reference's two routes agree far closer than the f64 error it measures.
        assert!(
            row.reference_spread <= 1e-3 * row.worst_of_prior.max(f64::EPSILON),
            "r = {ratio:e}: reference routes differ by {:e} of k(x,x)",
            row.reference_spread
        );
        assert!(row.refused == 0 && row.zeros == 0, "r = {ratio:e}: refused or zero variances");
        assert!(
            row.worst_of_prior <= ACCURATE_TO,
            "r = {ratio:e}: f64 variance error {:e} of k(x,x)",
            row.worst_of_prior
        );
        assert!(row.worst_of_value <= 1e-6, "r = {ratio:e}: f64 relative variance error {:e}", row.worst_of_value);
    }
    // The sweep reaches past the bound on both sides: 20 learned and 16 built models load,
    // 6 of the built ones within a factor 2 of it, and the 8 built ones from r ≈ 3·10⁻¹⁰
    // down are refused.
    assert_eq!((rows.len(), refused_files), (36, 8));
    assert_eq!(rows.iter().filter(|(r, _)| *r < 2.0 * bound).count(), 6);
}
