//! `paper-si` time-step convergence: halving dt must move the tip by < 1 % of the arm length.

use host_sim::arm::*;

/// Tip-centre positions after each decision, and the largest area error seen.
fn tips(m: &ArmModel, sequence: &[&str]) -> (Vec<[f64; 2]>, f64) {
    let mut s = m.initial_state();
    let mut ws = m.workspace();
    let mut out = Vec::new();
    let mut area: f64 = 0.0;
    for name in sequence {
        let act = Activations::named(name, m.compartments()).unwrap();
        let r = m.step_with(&s, &act, &[], &StepOptions::default(), &mut ws).unwrap();
        area = area.max(r.max_area_error);
        s = r.state;
        out.push(s.tip_centre());
    }
    (out, area)
}

fn worst_gap(base: BaseMode, sequence: &[&str]) -> (f64, f64) {
    let cfg = ArmConfig::preset(Preset::PaperSi, base).with_gravity(9.8);
    let coarse = ArmModel::new(cfg.clone()).unwrap();
    let fine = ArmModel::new(cfg.with_substeps(2 * coarse.substeps_per_decision())).unwrap();
    let ((a, ea), (b, eb)) = (tips(&coarse, sequence), tips(&fine, sequence));
    eprintln!("paper-si {base:?}: max area error {ea:.2e} (dt) / {eb:.2e} (dt/2)");
    let worst =
        a.iter().zip(&b).map(|(p, q)| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()).fold(0.0, f64::max);
    let len = coarse.rest_length();
    eprintln!("paper-si {base:?}: max tip gap {worst:.3e} m = {:.3} % of L", 100.0 * worst / len);
    assert!(ea.max(eb) < 1e-3, "area error {ea} / {eb}");
    (worst, len)
}

/// Elongation from rest, then a proximal bend: full activations, both bases.
#[test]
fn halving_dt_moves_the_tip_less_than_one_percent() {
    for base in [BaseMode::Fixed, BaseMode::Rotating] {
        let (worst, len) = worst_gap(base, &["all-transverse", "proximal-dorsal"]);
        assert!(worst < 0.01 * len, "tip gap {worst} m ≥ 1 % of {len} m");
    }
}
