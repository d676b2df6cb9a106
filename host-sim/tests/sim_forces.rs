//! Force-law invariants: zero net internal force and torque, pressure = −∇(potential).

#![allow(clippy::needless_range_loop)]

mod sim_common;

use host_sim::arm::*;
use sim_common::*;

/// Configurations with only internal forces (no drag, no gravity).
fn internal_only(preset: Preset) -> ArmConfig {
    let mut c = ArmConfig::preset(preset, BaseMode::Fixed).with_gravity(0.0);
    c.drag = DragModel::None;
    c
}

#[test]
fn internal_forces_sum_to_zero_with_zero_torque() {
    for preset in [Preset::RlCompetition, Preset::PaperSi] {
        let m = ArmModel::new(internal_only(preset)).unwrap();
        let mut rng = SplitMix(7);
        let mut out = vec![[0.0; 2]; m.node_count()];
        for _ in 0..50 {
            let s = perturbed_state(&m, &mut rng, 0.3, 0.05);
            let act = random_activations(&mut rng, m.compartments());
            m.forces_raw(s.nodes(), &act, 0.0, &mut out).unwrap();
            let (mut fx, mut fy, mut tau, mut scale) = (0.0, 0.0, 0.0, 0.0);
            for (f, n) in out.iter().zip(s.nodes()) {
                fx += f[0];
                fy += f[1];
                tau += n[0] * f[1] - n[1] * f[0];
                scale += f[0].abs() + f[1].abs();
            }
            assert!(scale > 0.0);
            let len = m.rest_length();
            assert!(fx.abs() < 1e-12 * scale, "{preset}: Σfx = {fx} (scale {scale})");
            assert!(fy.abs() < 1e-12 * scale, "{preset}: Σfy = {fy} (scale {scale})");
            assert!(tau.abs() < 1e-12 * scale * len, "{preset}: Στ = {tau}");
        }
    }
}

/// Pressure-only configuration: every muscle constant zero. The SI arm's default exact area
/// constraint has no force law of its own (its multiplier is computed by the integrator, along
/// ∇A by construction), so the SI check uses the optional linear penalty law.
fn pressure_only(preset: Preset) -> ArmConfig {
    let mut c = internal_only(preset);
    if preset == Preset::PaperSi {
        c.pressure = PressureLaw::LinearPenalty { bulk_modulus: 1e9 };
        c = c.with_integrator(Integrator::Ros2);
    }
    c.muscles.strength = match c.muscles.strength {
        MuscleStrength::JavaGeometric { .. } => {
            MuscleStrength::JavaGeometric { active: 0.0, passive: 0.0, damping: 0.0 }
        }
        MuscleStrength::CrossSection { .. } => {
            MuscleStrength::CrossSection { active_stress: 0.0, passive_stress: 0.0, damping: 0.0 }
        }
    };
    c
}

#[test]
fn pressure_force_is_minus_gradient_of_its_potential() {
    for preset in [Preset::RlCompetition, Preset::PaperSi] {
        let m = ArmModel::new(pressure_only(preset)).unwrap();
        let mut rng = SplitMix(11);
        let mut out = vec![[0.0; 2]; m.node_count()];
        let zero = Activations::zero(m.compartments());
        for _ in 0..10 {
            let s = perturbed_state(&m, &mut rng, 0.05, 0.0);
            m.forces_raw(s.nodes(), &zero, 0.0, &mut out).unwrap();
            let fmax = out.iter().flatten().fold(0.0f64, |a, b| a.max(b.abs()));
            let h = 1e-7 * m.base_radius();
            for k in 0..m.node_count() {
                for c in 0..2 {
                    let mut p = s.clone();
                    p.nodes_mut()[k][c] += h;
                    let mut q = s.clone();
                    q.nodes_mut()[k][c] -= h;
                    let up = m.mechanical_energy(&p, zero.as_slice()).pressure;
                    let uq = m.mechanical_energy(&q, zero.as_slice()).pressure;
                    let fd = -(up - uq) / (2.0 * h);
                    assert!(
                        (fd - out[k][c]).abs() < 1e-5 * fmax,
                        "{preset} node {k} coord {c}: force {} vs −∂U/∂x {fd}",
                        out[k][c]
                    );
                }
            }
        }
    }
}

#[test]
fn java_pressure_is_minus_two_p_area_gradient() {
    // F_k = −2p·∂A/∂x_k with p = sgn(A)·sgn(|A| − |A0|)·√(Pc·||A| − |A0||), on one compartment.
    let m = ArmModel::new(pressure_only(Preset::RlCompetition)).unwrap();
    let mut rng = SplitMix(5);
    let s = perturbed_state(&m, &mut rng, 0.05, 0.0);
    let mut out = vec![[0.0; 2]; m.node_count()];
    m.forces_raw(s.nodes(), &Activations::zero(10), 0.0, &mut out).unwrap();
    // Sum of the two compartments' contributions on pair 5; test the tip pair instead, which
    // belongs to compartment 10 only.
    let n = s.nodes();
    let corners = [18, 20, 21, 19];
    let pos = |k: usize| [n[k][0], n[k][1]];
    let area = signed_area(pos(18), pos(20), pos(21), pos(19));
    let a0 = m.rest_area(10).unwrap();
    let p = area.signum() * (area.abs() - a0).signum() * (10.0 * (area.abs() - a0).abs()).sqrt();
    let h = 1e-7;
    for (j, &k) in corners.iter().enumerate().skip(1).take(2) {
        for c in 0..2 {
            let mut pp: Vec<[f64; 2]> = corners.iter().map(|&i| pos(i)).collect();
            pp[j][c] += h;
            let up = signed_area(pp[0], pp[1], pp[2], pp[3]);
            pp[j][c] -= 2.0 * h;
            let dn = signed_area(pp[0], pp[1], pp[2], pp[3]);
            let grad = (up - dn) / (2.0 * h);
            let expected = -2.0 * p * grad;
            assert!(
                (out[k][c] - expected).abs() < 1e-7 * (1.0 + expected.abs()),
                "node {k} coord {c}: {} vs {expected}",
                out[k][c]
            );
        }
    }
}
