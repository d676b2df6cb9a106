//! f32 against f64 on a scaled 88-dimensional synthetic workload (the arm's state size):
//! states near a 5-dimensional latent manifold plus 1e-3 noise, a stand-in for the arm's
//! highly correlated coordinates, with the paper's kernel (xᵀy + 1)³ (the workload is in
//! `common/workload88.rs`, shared with `f64_accuracy.rs`).

mod common;

use common::workload88::{D, freeze, prior_variance, train, with_near_duplicates, workload};
use gptd_core::error::{ModelError, Section};
use gptd_core::frozen::min_relative_pivot;
use gptd_core::{FreezeError, FrozenModel, NoiseModel, ScalarKind};

fn compare(noise: NoiseModel, sigma2: f64, nu_rel: f64) {
    let w = workload(7, 60);
    let transitions: usize = w.episodes.iter().map(|e| e.1.len()).sum();
    assert!(transitions >= 200, "a few hundred transitions, got {transitions}");
    let k_mean = w.probes.iter().map(prior_variance).sum::<f64>() / w.probes.len() as f64;
    assert!((5.0..40.0).contains(&k_mean), "scaled inputs give k(x,x) in the paper's well-posed range, got {k_mean}");
    let nu = nu_rel * k_mean;
    let mut l64 = train::<f64>(&w, noise, sigma2, nu);
    let mut l32 = train::<f32>(&w, noise, sigma2, nu);
    assert_eq!(l32.stats().guard_activations, 0, "no numerical guard may fire in f32");
    let (mut max_err, mut max_mean, mut max_var_err, mut max_var) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for x in &w.probes {
        let p64 = l64.posterior(x).unwrap();
        let p32 = l32.posterior(&x.map(|v| v as f32)).unwrap();
        assert!(p32.variance >= 0.0, "negative f32 variance");
        max_err = max_err.max((f64::from(p32.mean) - p64.mean).abs());
        max_mean = max_mean.max(p64.mean.abs());
        max_var_err = max_var_err.max((f64::from(p32.variance) - p64.variance).abs());
        max_var = max_var.max(p64.variance);
    }
    let mean_rel = max_err / max_mean;
    let var_rel = max_var_err / max_var;
    eprintln!(
        "{noise:?} σ²={sigma2} ν/k={nu_rel}: m64={} m32={} mean rel err {mean_rel:.2e}, var rel err {var_rel:.2e}",
        l64.len(),
        l32.len()
    );
    assert!(mean_rel <= 1e-3, "f32 relative mean error {mean_rel:e}");
    assert!(var_rel <= 1e-2, "f32 relative variance error {var_rel:e}");
    for i in 0..l32.len() {
        assert!(l32.dictionary_variance(i).unwrap() >= 0.0);
    }

    // A model frozen from the f32 learner (weights solved in f64) evaluated in f32.
    let bytes = freeze(&l32, ScalarKind::F32).unwrap();
    let model = FrozenModel::<f32, D>::parse(&bytes).unwrap();
    let mut work = vec![0.0f32; model.len()];
    let mut frozen_err = 0.0f64;
    for x in &w.probes {
        let x32 = x.map(|v| v as f32);
        frozen_err = frozen_err.max((f64::from(model.value(&x32).unwrap()) - l64.posterior(x).unwrap().mean).abs());
        assert!(model.variance(&x32, &mut work).unwrap() >= 0.0);
    }
    assert!(frozen_err / max_mean <= 1e-3, "frozen f32 mean error {:e}", frozen_err / max_mean);
}

#[test]
fn f32_value_form_tracks_f64_deterministic() {
    compare(NoiseModel::Deterministic, 0.1, 1e-3);
    compare(NoiseModel::Deterministic, 1.0, 1e-2);
}

#[test]
fn f32_value_form_tracks_f64_monte_carlo() {
    compare(NoiseModel::MonteCarlo, 0.1, 1e-3);
    compare(NoiseModel::MonteCarlo, 1.0, 1e-2);
}

/// How accurate an f64 learner's model is when narrowed to f32, against the smallest
/// relative Cholesky pivot r: the variance queries of the f32 model against those of the same
/// model in f64, on dictionaries made ill-conditioned on purpose by near-duplicate states.
/// Prints one row per model (`-- --nocapture`). Models with r below
/// `min_relative_pivot(F32)` freeze in f64 only (the measurement behind that bound, made
/// before it existed, is in its docs); those above it answer every query within 10⁻⁴ of k(x,x).
#[test]
fn f32_variance_accuracy_against_the_relative_pivot() {
    eprintln!("seed noise          h        m   r_min    max|Δv|/k  max|Δv|/v  refused");
    let (mut above, mut below) = (0, 0);
    for seed in [7u64, 11] {
        for h in [1e-2, 1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 3e-6, 1e-6] {
            let (w, probes) = with_near_duplicates(seed, h);
            for (noise, sigma2) in [(NoiseModel::MonteCarlo, 1.0), (NoiseModel::Deterministic, 0.1)] {
                let l64 = train::<f64>(&w, noise, sigma2, 0.0);
                let m = l64.len();
                let pivots = (0..m).map(|i| l64.cholesky_entry(i, i).unwrap());
                let (smallest, largest) = pivots.fold((f64::MAX, 0.0f64), |(a, b), p| (a.min(p), b.max(p)));
                let ratio = smallest / largest;
                let b64 = freeze(&l64, ScalarKind::F64).unwrap();
                let b32 = match freeze(&l64, ScalarKind::F32) {
                    Ok(bytes) => bytes,
                    Err(e) => {
                        // Below the f32 bound the same learner freezes in f64 only.
                        assert!(
                            ratio < min_relative_pivot(ScalarKind::F32),
                            "seed {seed}, h {h}: {e:?} at r = {ratio:e}"
                        );
                        assert_eq!(e, FreezeError::Invalid(ModelError::OutOfRange(Section::Cholesky)));
                        eprintln!(
                            "{seed:>4} {:<13} {h:<8.0e} {m:>3}  {ratio:.2e}  refused in f32",
                            format!("{noise:?}")
                        );
                        below += 1;
                        continue;
                    }
                };
                assert!(
                    ratio >= min_relative_pivot(ScalarKind::F32),
                    "seed {seed}, h {h}: f32 freeze at r = {ratio:e}"
                );
                let (m32, m64) =
                    (FrozenModel::<f32, D>::parse(&b32).unwrap(), FrozenModel::<f64, D>::parse(&b64).unwrap());
                let (mut s32, mut s64) = (vec![0.0f32; m], vec![0.0f64; m]);
                let (mut worst_of_prior, mut worst_of_value, mut refused) = (0.0f64, 0.0f64, 0);
                for x in &probes {
                    let prior = prior_variance(x);
                    let v64 = m64.variance(x, &mut s64).unwrap();
                    match m32.variance(&x.map(|v| v as f32), &mut s32) {
                        Ok(v32) => {
                            let error = (f64::from(v32) - v64).abs();
                            worst_of_prior = worst_of_prior.max(error / prior);
                            worst_of_value = worst_of_value.max(error / v64.max(f64::MIN_POSITIVE));
                        }
                        Err(_) => refused += 1,
                    }
                }
                eprintln!(
                    "{seed:>4} {:<13} {h:<8.0e} {m:>3}  {ratio:.2e}  {worst_of_prior:.2e}   {worst_of_value:.2e}   {refused}/{}",
                    format!("{noise:?}"),
                    probes.len()
                );
                assert_eq!(refused, 0, "seed {seed}, h {h}: f32 refused variance queries at r = {ratio:e}");
                assert!(worst_of_prior <= 1e-4, "seed {seed}, h {h}: f32 variance error {worst_of_prior:e} of k(x,x)");
                above += 1;
            }
        }
    }
    assert!(above >= 8 && below >= 8, "the sweep spans the bound: {above} models above it, {below} below");
}
