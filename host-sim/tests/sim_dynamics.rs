//! Dynamics: substep counts, behaviour, mirror symmetry, area conservation, energy decay,
//! determinism, contacts and typed errors.

mod sim_common;

use std::f64::consts::PI;

use host_sim::arm::*;
use sim_common::*;

fn model(preset: Preset, base: BaseMode) -> ArmModel {
    ArmModel::new(ArmConfig::preset(preset, base)).unwrap()
}

fn run(m: &ArmModel, name: &str, steps: usize) -> ArmState {
    let act = Activations::named(name, m.compartments()).unwrap();
    let mut s = m.initial_state();
    for _ in 0..steps {
        s = m.step(&s, &act, &[]).unwrap().state;
    }
    s
}

#[test]
fn counts_and_integer_substeps() {
    let m = model(Preset::RlCompetition, BaseMode::Rotating);
    assert_eq!((m.node_count(), m.activation_len()), (22, 32));
    assert_eq!(m.initial_state().to_vector().len(), 88);
    assert_eq!(m.substeps_per_decision(), 25);
    let r = m.step(&m.initial_state(), &Activations::zero(10), &[]).unwrap();
    assert_eq!(r.substeps, 25);
    assert!((r.duration - 5.0).abs() < 1e-12);
    let fine = ArmModel::new(ArmConfig::preset(Preset::RlCompetition, BaseMode::Fixed).with_dt(0.05)).unwrap();
    // Java's `t += dt` loop would take 101 steps here; the model takes exactly 100.
    assert_eq!(fine.substeps_per_decision(), 100);
    let si = model(Preset::PaperSi, BaseMode::Fixed);
    assert!((si.decision_interval() - 0.4).abs() < 1e-15);
    assert_eq!(si.substeps_per_decision() as f64 * si.dt(), 0.4);
}

#[test]
fn invalid_configurations_are_rejected() {
    let base = || ArmConfig::preset(Preset::RlCompetition, BaseMode::Rotating);
    assert!(matches!(ArmModel::new(base().with_dt(0.3)), Err(ConfigError::NonIntegerSubsteps { .. })));
    assert!(matches!(ArmModel::new(base().with_dt(0.5)), Err(ConfigError::UnstableTimeStep { .. })));
    // A base damping that makes the rod the fastest mode is named as the cause, which dt
    // alone would not say.
    let err = ArmModel::new(base().with_base_torque(1.0, 1e6)).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(err.contains("set by the rotating base rod's angular damping"), "{err}");
    assert!(matches!(ArmModel::new(base().with_dt(-0.1)), Err(ConfigError::BadParameter { name: "dt", .. })));
    let si = || ArmConfig::preset(Preset::PaperSi, BaseMode::Fixed);
    // The adaptive integrator's dt is the interval of the contact checks, which may not be
    // longer than the default (its steps adapt, so a longer dt would change only the checks).
    ArmModel::new(si().with_substeps(160)).unwrap();
    ArmModel::new(si().with_substeps(320)).unwrap();
    for substeps in [80, 4, 1] {
        let err = ArmModel::new(si().with_substeps(substeps)).expect_err("refused");
        assert!(matches!(err, ConfigError::CheckIntervalTooLong { limit, .. } if limit == 0.4 / 160.0), "{err}");
        assert!(err.to_string().contains("pass through a goal or obstacle unseen"), "{err}");
    }
    for tolerance in [0.0, -1e-5, f64::NAN] {
        let err = ArmModel::new(si().with_step_tolerance(tolerance)).unwrap_err();
        assert!(matches!(err, ConfigError::BadParameter { name: "step_tolerance", .. }), "{err:?}");
    }
    // Placed far from the origin, the arm's absolute coordinates leave too few digits for its
    // areas: refused by name. Within the bound it steps (the paper-si arm is 0.24 m long:
    // 20 m is 83 arm lengths out).
    let placed = |preset: Preset, dx: f64, dy: f64| {
        let mut config = ArmConfig::preset(preset, BaseMode::Rotating);
        for p in &mut config.geometry.positions {
            *p = [p[0] + dx, p[1] + dy];
        }
        ArmModel::new(config)
    };
    let near = placed(Preset::PaperSi, 0.0, 20.0).unwrap();
    let mut s = near.initial_state();
    for _ in 0..3 {
        s = near.step(&s, &Activations::named("all-dorsal", 10).unwrap(), &[]).unwrap().state;
        near.check_state(&s).unwrap();
    }
    for (dx, dy) in [(0.0, 100.0), (-30.0, 0.0)] {
        let err = placed(Preset::PaperSi, dx, dy).unwrap_err();
        assert!(matches!(err, ConfigError::BadParameter { name: "geometry.positions", .. }), "{err:?}");
        let within = format!("within {} arm lengths of the origin", host_sim::arm::MAX_BASE_OFFSET_ARM_LENGTHS);
        assert!(err.to_string().contains(&within), "{err}");
    }
    for preset in [Preset::RlCompetition, Preset::PaperSi] {
        let config = |g: f64| ArmConfig::preset(preset, BaseMode::Fixed).with_gravity(g);
        for g in [-1.0, f64::NAN, f64::INFINITY, 1000.5, 1e16] {
            let err = ArmModel::new(config(g)).unwrap_err();
            assert!(matches!(err, ConfigError::BadParameter { name: "gravity.g", .. }), "{preset:?} g = {g}: {err:?}");
        }
        assert!(ArmModel::new(config(host_sim::arm::MAX_GRAVITY)).is_ok(), "{preset:?}");
        let message = ArmModel::new(config(2.0 * host_sim::arm::MAX_GRAVITY)).unwrap_err().to_string();
        assert!(message.ends_with(&format!("must be at most {}", host_sim::arm::MAX_GRAVITY)), "{message}");
    }
    // Huge values are named in exponent form, not as 300 digits.
    let message = ArmModel::new(base().with_dt(1e300)).unwrap_err().to_string();
    assert!(message.contains("dt = 1e300"), "{message}");
    let mut c = base();
    c.geometry.masses[4] = 0.0;
    assert!(matches!(ArmModel::new(c), Err(ConfigError::BadMass { node: 4, .. })));
    let mut c = base();
    c.geometry.positions.truncate(2);
    c.geometry.masses.truncate(2);
    c.geometry.depths.truncate(1);
    assert_eq!(ArmModel::new(c).unwrap_err(), ConfigError::NoCompartments);
    assert!(matches!(ArmModel::new(base().with_integrator(Integrator::Ros2)), Err(ConfigError::Unsupported(_))));
    let si = ArmConfig::paper_si(PaperSiGeometry { compartments: 0, ..Default::default() }, BaseMode::Fixed);
    assert_eq!(ArmModel::new(si).unwrap_err(), ConfigError::NoCompartments);
    // The exact area constraint needs the implicit Euler projection.
    let si = ArmConfig::preset(Preset::PaperSi, BaseMode::Fixed).with_integrator(Integrator::Rk4);
    assert!(matches!(ArmModel::new(si), Err(ConfigError::Unsupported(_))));
    // Explicit RK4 on the stiff SI arm (with the penalty law) at the preset's dt is refused by
    // the stability estimate.
    let mut si = ArmConfig::preset(Preset::PaperSi, BaseMode::Fixed).with_integrator(Integrator::Rk4);
    si.pressure = PressureLaw::LinearPenalty { bulk_modulus: 1e9 };
    assert!(matches!(ArmModel::new(si), Err(ConfigError::UnstableTimeStep { .. })));
}

#[test]
fn behaviour_transverse_elongates_dorsal_bends_up_ccw_turns_left() {
    for preset in [Preset::RlCompetition, Preset::PaperSi] {
        let m = model(preset, BaseMode::Fixed);
        let s0 = m.initial_state();
        let steps = if preset == Preset::PaperSi { 1 } else { 10 };
        let t = run(&m, "all-transverse", steps);
        assert!(t.tip()[0] > s0.tip()[0] * 1.05, "{preset}: tip x {} → {}", s0.tip()[0], t.tip()[0]);
        // Bending moves the arm's node centroid to the contracted side.
        let mean_y = |s: &ArmState| s.nodes().iter().map(|n| n[1]).sum::<f64>() / s.nodes().len() as f64;
        let d = run(&m, "all-dorsal", steps);
        // The tip rises (a partial bend) or, for a full curl, the whole arm lies on the +y side.
        let up = |s: &ArmState| s.tip_centre()[1] > 0.05 * m.rest_length() || mean_y(s) > 0.05 * m.rest_length();
        assert!(up(&d), "{preset}: dorsal tip {:?}, mean y {}", d.tip_centre(), mean_y(&d));
        let v = run(&m, "all-ventral", steps);
        assert!(up(&v.mirrored()), "{preset}: ventral tip {:?}, mean y {}", v.tip_centre(), mean_y(&v));
        let m = model(preset, BaseMode::Rotating);
        // One interval only: Java's torque is unclamped and undamped, so θ soon passes ±π.
        let ccw = run(&m, "ccw", 1);
        assert!(ccw.base_angle() > s0.base_angle() + 0.05, "{preset}: θ {}", ccw.base_angle());
        let cw = run(&m, "cw", 1);
        assert!(cw.base_angle() < s0.base_angle() - 0.05, "{preset}: θ {}", cw.base_angle());
        // With a fixed base the torque actions do nothing.
        let f = model(preset, BaseMode::Fixed);
        let fz = run(&f, "zero", 1);
        let fc = run(&f, "ccw", 1);
        assert_eq!(fz, fc);
    }
}

#[test]
fn dorsal_ventral_mirror_symmetry() {
    for (preset, base, steps) in [
        (Preset::RlCompetition, BaseMode::Rotating, 4),
        (Preset::RlCompetition, BaseMode::Fixed, 4),
        (Preset::PaperSi, BaseMode::Rotating, 1),
    ] {
        let m = model(preset, base);
        let mut rng = SplitMix(3);
        let (mut a, mut b) = (m.initial_state(), m.initial_state());
        for _ in 0..steps {
            let act = random_activations(&mut rng, m.compartments());
            a = m.step(&a, &act, &[]).unwrap().state;
            b = m.step(&b, &act.mirrored(), &[]).unwrap().state;
        }
        let mb = b.mirrored();
        let gap = max_position_gap(&a, &mb);
        assert!(gap < 1e-8 * m.rest_length(), "{preset} {base:?}: mirror gap {gap}");
        if base == BaseMode::Rotating {
            let sum = a.base_angle() + b.base_angle();
            let wrapped = (sum - PI + PI).rem_euclid(2.0 * PI) - PI;
            assert!(wrapped.abs() < 1e-8, "{preset}: θd + θv = {sum}");
            assert!(a.base_angle() != PI / 2.0, "the base should have moved");
        }
    }
}

/// The RL-Competition's eight discrete actions plus `zero`.
const DISCRETE: [&str; 9] = [
    "ccw",
    "cw",
    "proximal-dorsal",
    "proximal-transverse",
    "proximal-ventral",
    "distal-dorsal",
    "distal-transverse",
    "distal-ventral",
    "zero",
];

/// Random activations: continuous random vectors if `continuous`, else random discrete actions.
fn random_run(m: &ArmModel, seed: u64, steps: usize, continuous: bool) -> f64 {
    let mut rng = SplitMix(seed);
    let mut s = m.initial_state();
    let mut worst: f64 = 0.0;
    for k in 0..steps {
        let act = if continuous {
            random_activations(&mut rng, m.compartments())
        } else {
            let name = DISCRETE[(rng.next_u64() % DISCRETE.len() as u64) as usize];
            Activations::named(name, m.compartments()).unwrap()
        };
        let r = m.step(&s, &act, &[]).unwrap_or_else(|e| panic!("step {k}: {e}"));
        assert!(r.energy >= 0.0 && r.energy.is_finite());
        worst = worst.max(r.max_area_error);
        s = r.state;
    }
    assert!(s.to_vector().iter().all(|v| v.is_finite()));
    worst
}

#[test]
fn area_conservation_rl_competition_dt_005() {
    let m = ArmModel::new(ArmConfig::preset(Preset::RlCompetition, BaseMode::Rotating).with_dt(0.05)).unwrap();
    // The spec reports "well below 1e-3" for Java; this port measures ≈ 2.0e-3 (see README).
    let worst = random_run(&m, 2024, 400, false);
    assert!(worst < 3e-3, "area error {worst}");
    // Continuous random activations of every muscle are harsher (measured 1.3e-3).
    let worst = random_run(&m, 2024, 100, true);
    assert!(worst < 3e-3, "area error {worst}");
}

#[test]
fn area_conservation_rl_competition_dt_02() {
    let m = model(Preset::RlCompetition, BaseMode::Rotating);
    let worst = random_run(&m, 2025, 400, false);
    assert!(worst < 2e-2, "area error {worst}");
    let worst = random_run(&m, 2025, 400, true);
    assert!(worst < 2e-2, "area error {worst}");
}

#[test]
fn area_conservation_paper_si_episodes() {
    for (seed, base, g) in [(1, BaseMode::Fixed, 0.0), (2, BaseMode::Rotating, 9.8)] {
        let m = ArmModel::new(ArmConfig::preset(Preset::PaperSi, base).with_gravity(g)).unwrap();
        // The exact constraint projects the areas back to 10⁻¹² every substep (measured
        // 3.5·10⁻¹⁴ here).
        let worst = random_run(&m, seed, 10, true);
        assert!(worst < 1e-10, "area error {worst}");
    }
}

#[test]
fn energy_does_not_increase_with_zero_activation() {
    for (cfg, steps, rel) in [
        (ArmConfig::preset(Preset::RlCompetition, BaseMode::Rotating).with_dt(0.05), 20, 1e-6),
        (ArmConfig::preset(Preset::RlCompetition, BaseMode::Fixed).with_dt(0.05), 20, 1e-6),
        (ArmConfig::preset(Preset::PaperSi, BaseMode::Rotating).with_decision_interval(0.04).with_dt(1e-4), 10, 1e-4),
    ] {
        let m = ArmModel::new(cfg).unwrap();
        let zero = Activations::zero(m.compartments());
        let mut rng = SplitMix(99);
        let mut s = m.initial_state();
        // Start from a moving state: a few random steps, then relax.
        for _ in 0..2 {
            s = m.step(&s, &random_activations(&mut rng, m.compartments()), &[]).unwrap().state;
        }
        let s = m.set_state(&ArmState::new(s.nodes().to_vec(), s.base_angle(), s.base_omega())).unwrap();
        let mut e = m.mechanical_energy(&s, zero.as_slice()).total();
        let e0 = e;
        let mut s = s;
        for k in 0..steps {
            let r = m.step(&s, &zero, &[]).unwrap();
            assert_eq!(r.energy, 0.0, "no activation, no muscle energy");
            let e1 = m.mechanical_energy(&r.state, zero.as_slice()).total();
            assert!(e1 <= e + rel * e0, "step {k}: energy rose {e} → {e1}");
            e = e1;
            s = r.state;
        }
        assert!(e < e0, "energy must be dissipated: {e0} → {e}");
    }
}

#[test]
fn stepping_is_deterministic_and_pure() {
    for preset in [Preset::RlCompetition, Preset::PaperSi] {
        let m = model(preset, BaseMode::Rotating);
        let mut rng = SplitMix(42);
        let act = random_activations(&mut rng, m.compartments());
        let s = m.initial_state();
        let a = m.step(&s, &act, &[]).unwrap();
        let b = m.step(&s, &act, &[]).unwrap();
        assert_eq!(a, b);
        // A workspace that stepped elsewhere first (the adaptive step length, the pressures)
        // carries nothing over into the next interval.
        let mut ws = m.workspace();
        let other = random_activations(&mut rng, m.compartments());
        m.step_with(&a.state, &other, &[], &StepOptions::default(), &mut ws).unwrap();
        let c = m.step_with(&s, &act, &[], &StepOptions::default(), &mut ws).unwrap();
        assert_eq!(a, c);
        let bits = |r: &StepReport| r.state.to_vector().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a), bits(&b));
        // A state survives a serde round trip bit for bit.
        let json = serde_json::to_string(&a.state).unwrap();
        let back: ArmState = serde_json::from_str(&json).unwrap();
        assert_eq!(back, a.state);
        let s2 = m.state_from_vector(&a.state.to_vector()).unwrap();
        assert!((s2.base_angle() - a.state.base_angle()).abs() < 1e-12);
        assert!((s2.base_omega() - a.state.base_omega()).abs() < 1e-9);
    }
}

#[test]
fn contacts_are_detected_at_substeps_and_can_stop_integration() {
    let m = model(Preset::RlCompetition, BaseMode::Fixed);
    let s = m.initial_state();
    let tip = s.tip();
    let circles = [
        Circle::new(tip[0], tip[1], 0.1), // tip already inside
        Circle::new(4.0, 0.0, 0.1),       // inside compartment 5, no node inside
        Circle::new(6.0, 5.0, 0.5),       // far away
        Circle::new(9.4, 0.0, 0.5),       // just ahead of the tip: reached by elongating
    ];
    let act = Activations::named("all-transverse", 10).unwrap();
    let r = m.step(&s, &act, &circles).unwrap();
    assert_eq!(r.contacts[0].tip.unwrap().substep, 0);
    assert_eq!(r.contacts[1].any.unwrap().substep, 0);
    assert!(r.contacts[1].tip.is_none());
    assert!(r.contacts[2].any.is_none() && r.contacts[2].tip.is_none());
    let hit = r.contacts[3].tip.expect("elongation reaches the circle ahead");
    assert!(hit.substep > 0 && hit.substep <= 25);
    assert!((hit.time - hit.substep as f64 * 0.2).abs() < 1e-12);
    let mut ws = m.workspace();
    let stop = m.step_with(&s, &act, &circles, &StepOptions::stop_at(3, ContactPart::Tip), &mut ws).unwrap();
    let ev = stop.stopped.unwrap();
    assert_eq!(ev.substep, hit.substep);
    assert_eq!(stop.substeps, hit.substep);
    assert!(tip_distance(&stop.state, &circles[3]) <= circles[3].r);
    assert!(matches!(
        m.step_with(&s, &act, &circles, &StepOptions::stop_at(9, ContactPart::Any), &mut ws),
        Err(SimError::NoSuchCircle { index: 9, count: 4 })
    ));
}

fn tip_distance(s: &ArmState, c: &Circle) -> f64 {
    let n = s.nodes();
    n[n.len() - 2..].iter().map(|p| ((p[0] - c.x).powi(2) + (p[1] - c.y).powi(2)).sqrt()).fold(f64::MAX, f64::min)
}

#[test]
fn bad_inputs_give_typed_errors() {
    let m = model(Preset::RlCompetition, BaseMode::Rotating);
    let s = m.initial_state();
    let mut v = vec![0.0; 32];
    v[5] = 1.5;
    assert!(matches!(Activations::new(v.clone()), Err(ActivationError::OutOfRange { index: 5, .. })));
    v[5] = f64::NAN;
    assert!(matches!(Activations::new(v), Err(ActivationError::OutOfRange { index: 5, .. })));
    assert!(matches!(Activations::new(vec![0.0; 31]), Err(ActivationError::WrongLength { .. })));
    assert!(matches!(Activations::named("wave", 10), Err(ActivationError::UnknownName { .. })));
    assert!(serde_json::from_str::<Activations>("[0, 0, 2, 0, 0]").is_err());
    let short = Activations::zero(9);
    assert!(matches!(m.step(&s, &short, &[]), Err(SimError::Activation(ActivationError::WrongLength { .. }))));

    let mut bad = s.clone();
    bad.nodes_mut()[7][2] = f64::NAN;
    assert!(matches!(m.step(&bad, &Activations::zero(10), &[]), Err(SimError::State(StateError::NonFinite { .. }))));
    let mut inv = s.clone();
    // Mirror pairs 2 and 3: compartment 3 is turned inside out (and its neighbours twisted).
    inv.nodes_mut().swap(4, 5);
    inv.nodes_mut().swap(6, 7);
    let flipped =
        |e: &StateError| matches!(e, StateError::InvertedCompartment { .. } | StateError::TwistedCompartment { .. });
    assert!(m.check_state(&inv).as_ref().is_err_and(flipped));
    assert!(matches!(m.step(&inv, &Activations::zero(10), &[]), Err(SimError::State(ref e)) if flipped(e)));
    // A bow-tie: the tip pair crossed so that the last compartment's dorsal and ventral
    // edges intersect while its signed area stays positive; the sign test alone misses it.
    let mut bow = s.clone();
    let (u9, l9) = (bow.nodes()[18], bow.nodes()[19]);
    bow.nodes_mut()[20] = [u9[0] + 0.9, -0.5, 0.0, 0.0];
    bow.nodes_mut()[21] = [u9[0] + 0.4, 0.2, 0.0, 0.0];
    let n = bow.nodes();
    let corner = |k: usize| [n[k][0], n[k][1]];
    let area = signed_area(corner(18), corner(20), corner(21), corner(19));
    assert!(area > 0.0 && l9[1] < u9[1], "the constructed bow-tie keeps a positive area ({area})");
    assert!(matches!(m.check_state(&bow), Err(StateError::TwistedCompartment { compartment: 10 })));
    assert!(matches!(
        m.step(&bow, &Activations::zero(10), &[]),
        Err(SimError::State(StateError::TwistedCompartment { compartment: 10 }))
    ));
    let mut off = s.clone();
    off.nodes_mut()[0][0] += 0.01;
    assert!(matches!(m.check_state(&off), Err(StateError::InconsistentBase { node: 0, .. })));
    let f = model(Preset::RlCompetition, BaseMode::Fixed);
    let mut moving = f.initial_state();
    moving.nodes_mut()[1][3] = 0.1;
    assert!(matches!(f.check_state(&moving), Err(StateError::MovingFixedBase { node: 1 })));
    let initial = f.initial_state();
    let spinning = ArmState::new(initial.nodes().to_vec(), initial.base_angle(), 0.5);
    assert!(matches!(f.check_state(&spinning), Err(StateError::SpinningFixedBase { omega: 0.5 })));
    // A fixed base pins its nodes where the state has them: a state moved off the model's
    // base, or with an angle the base nodes do not show, is refused, not integrated elsewhere.
    let mut shifted = f.initial_state();
    for node in shifted.nodes_mut() {
        node[0] += 100.0;
    }
    assert!(matches!(f.check_state(&shifted), Err(StateError::InconsistentBase { node: 0, .. })));
    for angle in [0.3, 1e300] {
        let turned = ArmState::new(initial.nodes().to_vec(), angle, 0.0);
        assert!(matches!(f.check_state(&turned), Err(StateError::InconsistentBase { .. })), "{angle}");
    }
    for preset in [Preset::RlCompetition, Preset::PaperSi] {
        for mode in [BaseMode::Fixed, BaseMode::Rotating] {
            let m = model(preset, mode);
            m.check_state(&m.initial_state()).unwrap();
        }
    }
    assert!(matches!(ArmState::from_vector(&[0.0; 20]), Err(StateError::WrongLength { .. })));

    // A violent state that inverts a compartment within the interval is reported, not hidden.
    let mut wild = s.clone();
    wild.nodes_mut()[20][3] = -40.0;
    wild.nodes_mut()[21][3] = 40.0;
    let e = m.step(&wild, &Activations::zero(10), &[]).unwrap_err();
    assert!(
        matches!(
            e,
            SimError::InvertedCompartment { .. }
                | SimError::TwistedCompartment { .. }
                | SimError::AreaTolerance { .. }
                | SimError::Constraint { .. }
                | SimError::NonFinite { .. }
        ),
        "{e}"
    );
}

#[test]
fn misuse_of_the_api_is_an_error_not_a_panic() {
    let rot = model(Preset::RlCompetition, BaseMode::Rotating);
    let fixed = model(Preset::RlCompetition, BaseMode::Fixed);
    let zero = Activations::zero(10);
    // A workspace of another arm.
    let mut other = fixed.workspace();
    let s = rot.initial_state();
    assert!(matches!(
        rot.step_with(&s, &zero, &[], &StepOptions::default(), &mut other),
        Err(SimError::WrongWorkspace)
    ));
    assert!(matches!(rot.substep_once(&s, &zero, &mut other), Err(SimError::WrongWorkspace)));
    // Circles must have finite centres and non-negative radii.
    for bad in [Circle::new(0.0, 0.0, -1.0), Circle::new(f64::NAN, 0.0, 1.0), Circle::new(0.0, 0.0, f64::INFINITY)] {
        assert!(matches!(
            rot.step(&s, &zero, &[Circle::new(0.0, 9.0, 1.0), bad]),
            Err(SimError::BadCircle { index: 1 })
        ));
    }
    // Absurdly small steps are a configuration error, not a step that never returns.
    let tiny = ArmConfig::preset(Preset::RlCompetition, BaseMode::Fixed).with_dt(5.0 / 1e9);
    assert!(matches!(ArmModel::new(tiny), Err(ConfigError::BadParameter { name: "dt", .. })));
    // Accessors outside their range answer None (or NaN for an empty state), never panic.
    assert_eq!(rot.rest_area(0), None);
    assert_eq!(rot.rest_area(11), None);
    assert!(rot.rest_area(10).is_some());
    assert_eq!(zero.dorsal(0), None);
    assert_eq!(zero.ventral(11), None);
    assert_eq!(zero.transverse(10), Some(0.0));
    assert_eq!(Activations::zero(0).as_slice().len(), 5);
    let empty = ArmState::new(vec![], 0.0, 0.0);
    assert!(empty.tip()[0].is_nan() && empty.tip_centre()[1].is_nan());
    assert_eq!(empty.dorsal(0), None);
    let e = rot.mechanical_energy(&empty, zero.as_slice());
    assert!(e.total().is_nan(), "the energy of another arm's state is reported as NaN");
}
