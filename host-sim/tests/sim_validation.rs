//! Input validation: each bad configuration, state or vector is refused with the error that
//! names it, and the error messages carry their numbers.

use host_sim::arm::*;

fn rl(base: BaseMode) -> ArmConfig {
    ArmConfig::preset(Preset::RlCompetition, base)
}

fn si(base: BaseMode) -> ArmConfig {
    ArmConfig::preset(Preset::PaperSi, base)
}

/// The table or parameter an error names, or the error itself when it names neither.
fn named(e: &ConfigError) -> String {
    match e {
        ConfigError::BadParameter { name, .. } => name.to_string(),
        ConfigError::WrongLength { what, .. } => what.to_string(),
        other => format!("{other:?}"),
    }
}

type Edit = fn(&mut ArmConfig);

/// One refused configuration: what is wrong, the preset and base mode it starts from, the
/// edit that breaks it, and the name the error must give.
type Case = (&'static str, fn(BaseMode) -> ArmConfig, BaseMode, Edit, &'static str);

#[test]
fn each_bad_configuration_is_refused_by_name() {
    use BaseMode::{Fixed, Rotating};
    #[rustfmt::skip]
    let cases: &[Case] = &[
        ("odd number of nodes", rl, Fixed, |c| c.geometry.positions.push([9.5, 0.0]), "geometry.positions"),
        ("one depth too many", rl, Fixed, |c| c.geometry.depths.push(0.1), "geometry.depths"),
        ("NaN node y", rl, Fixed, |c| c.geometry.positions[5][1] = f64::NAN, "geometry.positions"),
        ("infinite node x", rl, Fixed, |c| c.geometry.positions[20][0] = f64::INFINITY, "geometry.positions"),
        ("negative depth", si, Fixed, |c| c.geometry.depths[3] = -0.01, "geometry.depths"),
        ("NaN area tolerance", rl, Fixed, |c| c.area_tolerance = f64::NAN, "area_tolerance"),
        ("negative area tolerance", rl, Fixed, |c| c.area_tolerance = -1.0, "area_tolerance"),
        ("zero area tolerance", rl, Fixed, |c| c.area_tolerance = 0.0, "area_tolerance"),
        ("λmin = 1 leaves no slack", rl, Fixed, |c| c.muscles.lambda_min = 1.0, "muscles.lambda_min"),
        ("negative shear damping", si, Fixed, |c| c.muscles.shear_damping_ratio = -1.0, "muscles.shear_damping_ratio"),
        ("negative Java tangential drag", rl, Fixed,
            |c| c.drag = DragModel::JavaAxial { tangential: -0.4, perpendicular: 1.0 }, "drag.tangential"),
        ("negative fluid density", si, Fixed,
            |c| c.drag = DragModel::Segment { fluid_density: -1.0, tangential: 0.1, perpendicular: 1.0 },
            "drag.fluid_density"),
        ("zero arm density", si, Fixed,
            |c| c.gravity = GravityModel::NetWeight { g: 9.8, arm_density: 0.0, fluid_density: 1022.0 },
            "gravity.arm_density"),
        ("negative arm density", si, Fixed,
            |c| c.gravity = GravityModel::NetWeight { g: 9.8, arm_density: -1.0, fluid_density: 1022.0 },
            "gravity.arm_density"),
        ("NaN surface level", rl, Fixed,
            |c| c.gravity = GravityModel::JavaSurface { g: 0.01, surface_level: f64::NAN }, "gravity.surface_level"),
        ("NaN torque coefficient", rl, Rotating, |c| c.base.torque_coefficient = f64::NAN, "base.torque_coefficient"),
        ("negative base damping", rl, Rotating, |c| c.base.angular_damping = -1.0, "base.angular_damping"),
    ];
    let mut failures = Vec::new();
    for &(what, preset, mode, edit, expected) in cases {
        let mut c = preset(mode);
        // Each case starts from a valid configuration, so the edit alone is refused.
        assert!(ArmModel::new(c.clone()).is_ok(), "{what}: the unedited configuration is valid");
        edit(&mut c);
        match ArmModel::new(c) {
            Err(e) if named(&e) == expected => {}
            Err(e) => failures.push(format!("{what}: expected `{expected}`, got {e}")),
            Ok(_) => failures.push(format!("{what}: accepted")),
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn wrong_length_message_says_what_was_given_and_expected() {
    let mut c = rl(BaseMode::Fixed);
    c.geometry.masses.pop();
    let message = ArmModel::new(c).unwrap_err().to_string();
    assert_eq!(message, "geometry.masses has 21 entries, expected 22");
}

#[test]
fn crossed_transverse_edges_are_twisted_even_with_positive_area() {
    let m = ArmModel::new(rl(BaseMode::Fixed)).unwrap();
    let mut s = m.initial_state();
    // Tip pair laid flat across x = 8.08: the tip's transverse edge u_N–l_N crosses the
    // compartment's other transverse edge u_9–l_9 (not its dorsal and ventral edges).
    s.nodes_mut()[20] = [7.8, 0.1, 0.0, 0.0];
    s.nodes_mut()[21] = [8.6, 0.1, 0.0, 0.0];
    let n = s.nodes();
    let p = |k: usize| [n[k][0], n[k][1]];
    assert!(signed_area(p(18), p(20), p(21), p(19)) > 0.0, "the sign test alone would pass it");
    assert!(
        matches!(m.check_state(&s), Err(StateError::TwistedCompartment { compartment: 10 })),
        "{:?}",
        m.check_state(&s)
    );
}

#[test]
fn ventral_base_node_off_the_base_is_inconsistent() {
    for mode in [BaseMode::Fixed, BaseMode::Rotating] {
        let m = ArmModel::new(rl(mode)).unwrap();
        let mut s = m.initial_state();
        s.nodes_mut()[1][0] += 0.01;
        let r = m.check_state(&s);
        assert!(matches!(r, Err(StateError::InconsistentBase { node: 1, .. })), "{mode:?}: {r:?}");
    }
}

#[test]
fn activation_vector_needs_at_least_one_compartment() {
    // 3N + 2 with N = 0: only the two torque entries.
    assert!(matches!(Activations::new(vec![0.0; 2]), Err(ActivationError::WrongLength { expected: 5, got: 2 })));
    assert!(Activations::new(vec![0.0; 5]).is_ok());
}

#[test]
fn state_vector_needs_at_least_two_pairs() {
    // One pair (8 numbers) is a base without an arm.
    assert!(matches!(ArmState::from_vector(&[1.0; 8]), Err(StateError::WrongLength { got: 8, .. })));
    assert!(ArmState::from_vector(&[1.0; 16]).is_ok());
}
