//! Contact geometry: every edge of the arm's outline and both tip nodes take part in the
//! contact tests, and the circle/stop-condition inputs are validated exactly.

use host_sim::arm::contact::{arm_touches, tip_touches};
use host_sim::arm::*;

/// The rl-competition arm with a fixed base.
fn rl_arm() -> ArmModel {
    ArmModel::new(ArmConfig::preset(Preset::RlCompetition, BaseMode::Fixed)).unwrap()
}

/// The rl-competition arm at rest: pair i at x ≈ 0.9·i, dorsal y = +h_i, ventral y = −h_i
/// with h tapering from 0.430 at the base to 0.368 at the tip.
fn rest_nodes() -> Vec<[f64; 4]> {
    rl_arm().initial_state().nodes().to_vec()
}

#[test]
fn tip_goal_on_the_ventral_tip_node_is_touched() {
    let nodes = rest_nodes();
    let (u, l) = (nodes[20], nodes[21]);
    // The tip pair is 0.74 apart, so a small disc around one tip node excludes the other.
    let ventral = Circle::new(l[0], l[1], 0.05);
    let dorsal = Circle::new(u[0], u[1], 0.05);
    assert!(tip_touches(&nodes, &ventral), "disc around l_N");
    assert!(tip_touches(&nodes, &dorsal), "disc around u_N");
    // Just out of reach of l_N, and nowhere near u_N.
    assert!(!tip_touches(&nodes, &Circle::new(l[0] + 0.06, l[1], 0.05)));
}

#[test]
fn tip_contact_on_the_ventral_tip_node_is_reported_by_the_step() {
    let m = rl_arm();
    let s = m.initial_state();
    let l = s.ventral(10).unwrap();
    let r = m.step(&s, &Activations::zero(10), &[Circle::new(l[0], l[1], 0.05)]).unwrap();
    assert_eq!(r.contacts[0].tip.map(|e| e.substep), Some(0));
}

#[test]
fn discs_just_outside_the_dorsal_and_ventral_edges_touch_them() {
    let nodes = rest_nodes();
    // Midway between pairs 4 and 5 the edges lie at y ≈ ±0.402; a disc centred at ±0.5 reaches
    // the edge (gap 0.098) with r = 0.12 but not with r = 0.09, and no node in either case.
    for y in [0.5, -0.5] {
        assert!(arm_touches(&nodes, &Circle::new(4.04, y, 0.12)), "edge near y = {y}");
        assert!(!arm_touches(&nodes, &Circle::new(4.04, y, 0.09)), "gap near y = {y}");
    }
}

#[test]
fn disc_behind_the_base_touches_the_base_edge() {
    let nodes = rest_nodes();
    // The base edge u0–l0 runs along x ≈ 0.002 from y = −0.43 to 0.43; a disc behind it at
    // x = −0.1 reaches it only through that edge (the nearest other edges start at u0, l0).
    assert!(arm_touches(&nodes, &Circle::new(-0.1, 0.0, 0.15)));
    assert!(!arm_touches(&nodes, &Circle::new(-0.1, 0.0, 0.09)));
}

#[test]
fn zero_radius_circle_is_valid_and_touched_at_its_node() {
    let m = rl_arm();
    let s = m.initial_state();
    let t = s.tip();
    let r = m.step(&s, &Activations::zero(10), &[Circle::new(t[0], t[1], 0.0)]).unwrap();
    assert_eq!(r.contacts[0].tip.map(|e| e.substep), Some(0));
}

#[test]
fn stop_condition_one_past_the_last_circle_is_refused() {
    let m = rl_arm();
    let mut ws = m.workspace();
    let circles = [Circle::new(20.0, 0.0, 0.1)];
    let r = m.step_with(
        &m.initial_state(),
        &Activations::zero(10),
        &circles,
        &StepOptions::stop_at(circles.len(), ContactPart::Any),
        &mut ws,
    );
    assert!(matches!(r, Err(SimError::NoSuchCircle { index: 1, count: 1 })), "{r:?}");
    // The last circle itself is a valid stop target.
    let ok = m.step_with(
        &m.initial_state(),
        &Activations::zero(10),
        &circles,
        &StepOptions::stop_at(0, ContactPart::Any),
        &mut ws,
    );
    assert!(ok.is_ok());
}
