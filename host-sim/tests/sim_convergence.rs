//! `paper-si` time-step convergence: over a demanding 4 s episode (full activations, a new
//! pattern every 0.4 s, torque actions mixed in, gravity on), with both bases, refining the
//! default adaptive integrator (half the substep, a quarter of the local error tolerance:
//! the steps of a second-order method halve) must move the tip by less than 1 % of the arm
//! length at every decision, and so must replacing it by the fixed-step implicit Euler with
//! 6,400 substeps a decision (62.5 µs), an independent first-order reference.

use host_sim::arm::*;

fn act(name: &str, ccw: f64, cw: f64) -> Activations {
    let mut v = Activations::named(name, 10).unwrap().as_slice().to_vec();
    v[0] = ccw;
    v[1] = cw;
    Activations::new(v).unwrap()
}

/// Dorsal/ventral reversals at full activation are the model's fastest phases (tip speeds of
/// several m/s); elongation and torque switches in between.
fn demanding_sequence() -> Vec<Activations> {
    vec![
        act("all-transverse", 0.0, 0.0),
        act("proximal-dorsal", 1.0, 0.0),
        act("all-dorsal", 0.0, 0.0),
        act("all-ventral", 0.0, 1.0),
        act("ccw", 1.0, 0.0),
        act("all-transverse", 0.0, 0.0),
        act("distal-dorsal", 0.0, 1.0),
        act("all-ventral", 0.0, 0.0),
        act("proximal-ventral", 1.0, 0.0),
        act("all-dorsal", 0.0, 0.0),
    ]
}

/// Tip-centre positions after each decision, and the largest area error seen.
fn tips(m: &ArmModel, sequence: &[Activations]) -> (Vec<[f64; 2]>, f64) {
    let mut s = m.initial_state();
    let mut ws = m.workspace();
    let mut out = Vec::new();
    let mut area: f64 = 0.0;
    for a in sequence {
        let r = m.step_with(&s, a, &[], &StepOptions::default(), &mut ws).unwrap();
        area = area.max(r.max_area_error);
        s = r.state;
        out.push(s.tip_centre());
    }
    (out, area)
}

fn tip_gap(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
    a.iter().zip(b).map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1])).fold(0.0, f64::max)
}

#[test]
fn refining_the_steps_moves_the_tip_less_than_one_percent_over_a_demanding_episode() {
    let sequence = demanding_sequence();
    for base in [BaseMode::Fixed, BaseMode::Rotating] {
        let cfg = ArmConfig::preset(Preset::PaperSi, base).with_gravity(9.8);
        assert_eq!(cfg.integrator, Integrator::AdaptiveEuler);
        let coarse = ArmModel::new(cfg.clone()).unwrap();
        let len = coarse.rest_length();
        let refined = ArmModel::new(
            cfg.clone()
                .with_substeps(2 * coarse.substeps_per_decision())
                .with_step_tolerance(0.25 * cfg.step_tolerance),
        )
        .unwrap();
        let fixed = ArmModel::new(cfg.with_integrator(Integrator::ImplicitEuler).with_substeps(6400)).unwrap();
        let (a, ea) = tips(&coarse, &sequence);
        for (what, other) in [("refined adaptive", &refined), ("fixed-step implicit Euler", &fixed)] {
            let (b, eb) = tips(other, &sequence);
            let gap = tip_gap(&a, &b);
            eprintln!(
                "paper-si {base:?} against the {what}: max tip gap {:.3} % of L, max area error {ea:.1e} / {eb:.1e}",
                100.0 * gap / len
            );
            assert!(ea.max(eb) < 1e-9, "the exact constraint keeps areas: {ea} / {eb}");
            assert!(gap < 0.01 * len, "{base:?}, {what}: tip gap {gap} m ≥ 1 % of {len} m");
        }
    }
}

/// The optional ROS2 integrator with the linear penalty law (`PressureLaw::LinearPenalty`,
/// B = 10⁹ N/m²), used by no preset, on the same demanding episode: too stiff for the
/// default 160 substeps a decision (a compartment twists within the first decision at up to
/// 1,280, measured), it converges at fine steps: refining 5,120 → 10,240 substeps brings the
/// tip nearer the default adaptive integrator, to within 1 % of the arm length (measured
/// 0.97 → 0.55 % on the fixed base, 1.17 → 0.62 % on the rotating one; 0.39 % at 20,480,
/// about the default's own error), with the penalty's area error near 10⁻⁴.
#[test]
fn ros2_with_the_penalty_law_converges_to_the_constrained_integrator() {
    let sequence = demanding_sequence();
    for base in [BaseMode::Fixed, BaseMode::Rotating] {
        let cfg = ArmConfig::preset(Preset::PaperSi, base).with_gravity(9.8);
        let reference = ArmModel::new(cfg.clone()).unwrap();
        let len = reference.rest_length();
        let (a, _) = tips(&reference, &sequence);
        let mut ros2 = cfg.with_integrator(Integrator::Ros2);
        ros2.pressure = PressureLaw::LinearPenalty { bulk_modulus: 1e9 };
        let gaps: Vec<f64> = [5120, 10240]
            .into_iter()
            .map(|substeps| {
                let (b, area) = tips(&ArmModel::new(ros2.clone().with_substeps(substeps)).unwrap(), &sequence);
                let gap = tip_gap(&a, &b) / len;
                eprintln!(
                    "paper-si {base:?}, ROS2 at {substeps} substeps: tip gap {:.3} % of L, area error {area:.1e}",
                    100.0 * gap
                );
                assert!(area < 1e-3, "{base:?}: the penalty keeps areas within 0.1 %: {area}");
                gap
            })
            .collect();
        assert!(gaps[1] < gaps[0], "{base:?}: refining ROS2 brings it nearer: {gaps:?}");
        assert!(gaps[1] < 0.01, "{base:?}: {gaps:?}");
    }
}
