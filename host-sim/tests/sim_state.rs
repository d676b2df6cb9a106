//! States and activations: accessors, mirroring, base-angle wrapping and unwrapping, and the
//! node named when integration blows up.

use std::f64::consts::PI;

use host_sim::arm::*;

fn rl(base: BaseMode) -> ArmModel {
    ArmModel::new(ArmConfig::preset(Preset::RlCompetition, base)).unwrap()
}

/// The initial state turned rigidly by `phi` about the base centre (at rest).
fn rotated(m: &ArmModel, phi: f64) -> ArmState {
    let s = m.initial_state();
    let c = m.base_center();
    let (sin, cos) = phi.sin_cos();
    let nodes = s
        .nodes()
        .iter()
        .map(|n| {
            let (x, y) = (n[0] - c[0], n[1] - c[1]);
            [c[0] + cos * x - sin * y, c[1] + sin * x + cos * y, 0.0, 0.0]
        })
        .collect();
    ArmState::new(nodes, s.base_angle() + phi, 0.0)
}

/// Muscles (0 dorsal, 1 transverse, 2 ventral) and the compartments a named set switches on.
type Active<'a> = &'a [(usize, std::ops::RangeInclusive<usize>)];

#[test]
fn named_activation_sets_cover_their_compartments_and_muscle_only() {
    const D: usize = 0;
    const T: usize = 1;
    const V: usize = 2;
    let all = 1..=10;
    let proximal = 1..=5;
    let distal = 6..=10;
    #[rustfmt::skip]
    let cases: &[(&str, Active<'_>)] = &[
        ("zero", &[]),
        ("all-dorsal", &[(D, all.clone())]),
        ("all-ventral", &[(V, all.clone())]),
        ("all-transverse", &[(T, all.clone())]),
        ("all-longitudinal", &[(D, all.clone()), (V, all.clone())]),
        ("proximal-dorsal", &[(D, proximal.clone())]),
        ("proximal-ventral", &[(V, proximal.clone())]),
        ("proximal-transverse", &[(T, proximal.clone())]),
        ("distal-dorsal", &[(D, distal.clone())]),
        ("distal-ventral", &[(V, distal.clone())]),
        ("distal-transverse", &[(T, distal.clone())]),
    ];
    for (name, on) in cases {
        let a = Activations::named(name, 10).unwrap();
        assert_eq!((a.ccw(), a.cw()), (0.0, 0.0), "{name}");
        for i in 1..=10 {
            let got = [a.dorsal(i), a.transverse(i), a.ventral(i)];
            for (muscle, value) in got.into_iter().enumerate() {
                let expected = if on.iter().any(|(m, r)| *m == muscle && r.contains(&i)) { 1.0 } else { 0.0 };
                assert_eq!(value, Some(expected), "{name}: compartment {i} muscle {muscle}");
            }
        }
    }
    assert_eq!(Activations::named("ccw", 10).unwrap().ccw(), 1.0);
    assert_eq!(Activations::named("cw", 10).unwrap().cw(), 1.0);
}

#[test]
fn per_muscle_accessors_read_their_own_entry() {
    // Entry k holds k/100, so every accessor's index is visible in its value.
    let a = Activations::new((0..32).map(|k| k as f64 / 100.0).collect()).unwrap();
    assert_eq!((a.ccw(), a.cw()), (0.0, 0.01));
    for i in 1..=10 {
        let k = 2 + 3 * (i - 1);
        assert_eq!(a.dorsal(i), Some(k as f64 / 100.0));
        assert_eq!(a.transverse(i), Some((k + 1) as f64 / 100.0));
        assert_eq!(a.ventral(i), Some((k + 2) as f64 / 100.0));
    }
    // Mean of 0, 0.01, …, 0.31.
    assert!((a.mean() - 0.155).abs() < 1e-15, "{}", a.mean());
    assert!((Activations::named("ccw", 10).unwrap().mean() - 1.0 / 32.0).abs() < 1e-15);
}

#[test]
fn tip_accessors_give_the_dorsal_tip_node_and_the_tip_pairs_midpoint() {
    let m = rl(BaseMode::Fixed);
    let s = m.initial_state();
    let n = s.nodes();
    assert_eq!(s.tip(), [n[20][0], n[20][1]]);
    assert!(s.tip()[1] > 0.3, "u_N is the dorsal (upper) tip node");
    // The rest arm is symmetric about the x axis: the midpoint is on it.
    assert_eq!(s.tip_centre(), [0.5 * (n[20][0] + n[21][0]), 0.5 * (n[20][1] + n[21][1])]);
    assert!(s.tip_centre()[1].abs() < 1e-12);
    assert_eq!(s.dorsal(3), Some(n[6]));
    assert_eq!(s.ventral(3), Some(n[7]));
    assert_eq!(s.ventral(10), Some(n[21]));
    assert_eq!(s.ventral(11), None);
}

#[test]
fn mirroring_reverses_the_base_angular_velocity() {
    let m = rl(BaseMode::Rotating);
    let s = m.initial_state();
    let s = ArmState::new(s.nodes().to_vec(), 1.0, 0.7);
    let mirror = s.mirrored();
    assert_eq!(mirror.base_omega(), -0.7);
    assert_eq!(mirror.base_angle(), PI - 1.0);
    assert_eq!(mirror.mirrored(), s);
}

#[test]
fn java_wrapping_brings_the_base_angle_into_minus_pi_pi_at_the_start_of_a_step() {
    let m = rl(BaseMode::Rotating);
    assert!(m.config().base.wrap_angle);
    let s = m.set_state(&rotated(&m, 2.0)).unwrap();
    assert!(s.base_angle() > PI);
    let r = m.step(&s, &Activations::zero(10), &[]).unwrap();
    // One relaxed step turns the arm by far less than a radian.
    let wrapped = s.base_angle() - 2.0 * PI;
    assert!((r.state.base_angle() - wrapped).abs() < 0.5, "{} vs {wrapped}", r.state.base_angle());
    // Without wrapping the angle stays continuous.
    let mut c = ArmConfig::preset(Preset::RlCompetition, BaseMode::Rotating);
    c.base.wrap_angle = false;
    let cont = ArmModel::new(c).unwrap();
    let r = cont.step(&s, &Activations::zero(10), &[]).unwrap();
    assert!((r.state.base_angle() - s.base_angle()).abs() < 0.5, "{}", r.state.base_angle());
}

#[test]
fn state_from_vector_unwraps_the_base_angle_to_the_branch_nearest_the_initial_one() {
    let m = rl(BaseMode::Rotating);
    // π/2 + 2.5 lies beyond π, where atan2 returns π/2 + 2.5 − 2π.
    for phi in [2.5, -2.5, 0.3] {
        let s = rotated(&m, phi);
        let t = m.state_from_vector(&s.to_vector()).unwrap();
        assert!((t.base_angle() - (PI / 2.0 + phi)).abs() < 1e-9, "φ = {phi}: {}", t.base_angle());
    }
}

#[test]
fn blow_up_names_the_first_non_finite_node() {
    let m = rl(BaseMode::Fixed);
    let mut s = m.initial_state();
    // u1, the first node off the base, thrown so hard its first substep overflows.
    s.nodes_mut()[2][3] = 1e200;
    let e = m.step(&s, &Activations::zero(10), &[]).unwrap_err();
    assert!(matches!(e, SimError::NonFinite { node: 2, substep: 1, .. }), "{e:?}");
    // A rotating base is dragged along within the same substep; its angle, reported as node
    // 2N + 2, is checked first.
    let m = rl(BaseMode::Rotating);
    let e = m.step(&s, &Activations::zero(10), &[]).unwrap_err();
    assert!(matches!(e, SimError::NonFinite { node: 22, substep: 1, .. }), "{e:?}");
}
