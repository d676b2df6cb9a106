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

/// The SI arm with only its internal forces and the given tissue shear damping ratio.
fn shear_damped(ratio: f64) -> ArmConfig {
    let mut c = internal_only(Preset::PaperSi);
    c.muscles.shear_damping_ratio = ratio;
    c
}

/// Σ ΔF·v of the forces `with` adds to those of `without` at `s`.
fn extra_power(with: &ArmModel, without: &ArmModel, s: &ArmState, act: &Activations) -> f64 {
    let nn = with.node_count();
    let (mut f1, mut f0) = (vec![[0.0; 2]; nn], vec![[0.0; 2]; nn]);
    with.forces_raw(s.nodes(), act, 0.0, &mut f1).unwrap();
    without.forces_raw(s.nodes(), act, 0.0, &mut f0).unwrap();
    s.nodes().iter().zip(f1.iter().zip(&f0)).map(|(n, (a, b))| (a[0] - b[0]) * n[2] + (a[1] - b[1]) * n[3]).sum()
}

#[test]
fn shear_dashpots_dissipate_in_proportion_to_their_ratio() {
    let none = ArmModel::new(shear_damped(0.0)).unwrap();
    let one = ArmModel::new(shear_damped(1.0)).unwrap();
    let two = ArmModel::new(shear_damped(2.0)).unwrap();
    let mut rng = SplitMix(3);
    for _ in 0..10 {
        let s = perturbed_state(&none, &mut rng, 0.05, 0.1);
        let act = random_activations(&mut rng, none.compartments());
        let p1 = extra_power(&one, &none, &s, &act);
        let p2 = extra_power(&two, &none, &s, &act);
        assert!(p1 < 0.0, "shear dashpots must take energy out: Σ ΔF·v = {p1}");
        // Linear dashpots: twice the ratio, twice the force.
        assert!((p2 - 2.0 * p1).abs() < 1e-9 * p1.abs(), "{p2} vs 2·{p1}");
    }
}

#[test]
fn linear_penalty_energy_is_half_bulk_modulus_depth_area_change_squared_over_rest_area() {
    let bulk = 1e9;
    let mut c = internal_only(Preset::PaperSi).with_integrator(Integrator::Ros2);
    c.pressure = PressureLaw::LinearPenalty { bulk_modulus: bulk };
    let m = ArmModel::new(c.clone()).unwrap();
    let mut s = m.initial_state();
    // u_N belongs to the last compartment only, so only its area changes.
    s.nodes_mut()[20][1] += 1e-4;
    let n = s.nodes();
    let p = |k: usize| [n[k][0], n[k][1]];
    let area = signed_area(p(18), p(20), p(21), p(19));
    let a0 = m.rest_area(10).unwrap();
    let depth = 0.5 * (c.geometry.depths[9] + c.geometry.depths[10]);
    let expected = 0.5 * bulk * depth * (area - a0).powi(2) / a0;
    let got = m.mechanical_energy(&s, Activations::zero(10).as_slice()).pressure;
    assert!(expected > 0.0);
    assert!((got - expected).abs() < 1e-9 * expected, "{got} vs {expected}");
}

#[test]
fn raising_a_node_stores_its_net_weight_times_the_height() {
    let c = ArmConfig::preset(Preset::PaperSi, BaseMode::Fixed).with_gravity(9.8);
    let GravityModel::NetWeight { g, arm_density, fluid_density } = c.gravity else {
        panic!("paper-si uses the net-weight gravity model");
    };
    assert!(arm_density > fluid_density, "the arm is denser than sea water: net weight points down");
    let m = ArmModel::new(c).unwrap();
    let zero = Activations::zero(10);
    let s = m.initial_state();
    let dy = 0.01;
    let mut up = s.clone();
    up.nodes_mut()[20][1] += dy;
    let gain = m.mechanical_energy(&up, zero.as_slice()).gravity - m.mechanical_energy(&s, zero.as_slice()).gravity;
    let expected = m.masses()[20] * g * (1.0 - fluid_density / arm_density) * dy;
    assert!((gain - expected).abs() < 1e-9 * expected, "{gain} vs {expected}");
}

#[test]
fn stability_estimate_covers_the_base_rods_angular_damping() {
    // Alone, the rod's damping b gives J·ω̇ = −b·ω with J = r²(m0 + m1): rate b/J.
    let b = 100.0;
    let c = ArmConfig::preset(Preset::RlCompetition, BaseMode::Rotating).with_base_torque(0.025, b).with_dt(0.005);
    let m = ArmModel::new(c).unwrap();
    let r = m.base_radius();
    let inertia = r * r * (m.masses()[0] + m.masses()[1]);
    assert!(m.stiffness_estimate() >= b / inertia, "{} < b/J = {}", m.stiffness_estimate(), b / inertia);
}

#[test]
fn absolute_active_work_counts_lengthening_muscles_too() {
    let positive = ArmModel::new(internal_only(Preset::RlCompetition)).unwrap();
    let absolute =
        ArmModel::new(internal_only(Preset::RlCompetition).with_energy_model(EnergyModel::AbsoluteActiveWork)).unwrap();
    let mut rng = SplitMix(13);
    let mut out = vec![[0.0; 2]; positive.node_count()];
    // Random velocities shorten some active muscles and lengthen others; only the absolute
    // model charges for the lengthening ones, and it charges the same for the time-reversed
    // motion.
    let s = perturbed_state(&positive, &mut rng, 0.1, 0.2);
    let act = random_activations(&mut rng, positive.compartments());
    let p = positive.forces_raw(s.nodes(), &act, 0.0, &mut out).unwrap().muscle_power;
    let a = absolute.forces_raw(s.nodes(), &act, 0.0, &mut out).unwrap().muscle_power;
    let mut reversed = s.clone();
    for n in reversed.nodes_mut() {
        n[2] = -n[2];
        n[3] = -n[3];
    }
    let p_rev = positive.forces_raw(reversed.nodes(), &act, 0.0, &mut out).unwrap().muscle_power;
    let a_rev = absolute.forces_raw(reversed.nodes(), &act, 0.0, &mut out).unwrap().muscle_power;
    assert!(p > 0.0 && p_rev > 0.0);
    assert!((a - (p + p_rev)).abs() < 1e-12 * a, "Σ|w| = Σw₊ + Σ(−w)₊: {a} vs {p} + {p_rev}");
    assert!((a_rev - a).abs() < 1e-12 * a);
}

#[test]
fn absolute_active_work_is_charged_by_the_implicit_integrator() {
    let cfg = ArmConfig::preset(Preset::PaperSi, BaseMode::Fixed);
    let positive = ArmModel::new(cfg.clone()).unwrap();
    let absolute = ArmModel::new(cfg.with_energy_model(EnergyModel::AbsoluteActiveWork)).unwrap();
    let mut rng = SplitMix(9);
    let act = random_activations(&mut rng, positive.compartments());
    let s = positive.initial_state();
    let p = positive.step(&s, &act, &[]).unwrap().energy;
    let a = absolute.step(&s, &act, &[]).unwrap().energy;
    // Under random activation some active muscles are stretched by their neighbours.
    assert!(p > 0.0 && a > p * (1.0 + 1e-6), "{a} vs {p}");
}
