//! On-target tests of the frozen controllers: the embedded models and test inputs are
//! valid, the firmware's f32 decisions agree with the host's f64 decisions on ≥ 99 % of the
//! test states (ties within `controller::TIE_RELATIVE` excepted), decisions stay within the
//! instruction budget, and the stack within 8 KiB.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use gptd_core::FrozenModel;
use gptd_firmware::bench::{self, Controller};
use gptd_firmware::controller::{self, Tally, Verdict};
use gptd_firmware::data::Decisions;
use gptd_firmware::embedded::{DECISION_ACTIONS, DECISION_STATES, DECISIONS, MODEL_OPI, MODEL_SARSA, OPI_M, SARSA_M};
use gptd_firmware::harness::{self, Context, Outcome, Test};
use gptd_firmware::{D, ensure, outln};
use panic_semihosting as _;

/// Issue 5's budget: one state-value decision with m = 200, d = 88, 6 actions in at most
/// 10⁶ instructions. A shipped model of another size gets the same budget per dictionary
/// point (the cost is linear in m); tests/budget.rs checks m = 200 itself.
const INSTRUCTIONS_PER_DECISION_AT_M200: u64 = 1_000_000;

fn budget_for(m: usize) -> u64 {
    INSTRUCTIONS_PER_DECISION_AT_M200 * (m.max(200) as u64) / 200
}

fn decisions_file_is_valid(_: &mut Context) -> Outcome {
    let file = Decisions::parse(DECISIONS)?;
    ensure!(file.states == DECISION_STATES && file.actions == DECISION_ACTIONS, "shape differs from build.rs");
    ensure!(file.states >= 100, "issue 5 asks for 100 test states, file has {}", file.states);
    Ok(())
}

fn models_parse_with_expected_shape(_: &mut Context) -> Outcome {
    let opi = FrozenModel::<f32, D>::parse(MODEL_OPI)?;
    ensure!(!opi.header().state_action && opi.len() == OPI_M, "state-value model: m = {}", opi.len());
    let sarsa = FrozenModel::<f32, D>::parse(MODEL_SARSA)?;
    ensure!(sarsa.header().state_action && sarsa.len() == SARSA_M, "GPSARSA model: m = {}", sarsa.len());
    ensure!(
        sarsa.header().action_count as usize == DECISION_ACTIONS,
        "GPSARSA model has {} actions, decisions.bin {}",
        sarsa.header().action_count,
        DECISION_ACTIONS
    );
    Ok(())
}

fn agreement(cx: &mut Context, name: &str, bytes: &[u8], kind: Controller) -> Outcome {
    let file = Decisions::parse(DECISIONS)?;
    let model = FrozenModel::<f32, D>::parse(bytes)?;
    let mut tally = Tally::default();
    let costs = bench::decisions_on_file(kind, &model, &file, &cx.clock, |i, choice, _| {
        let (opi, sarsa) = file.case(i).expectations();
        let host = if kind == Controller::Lookahead { opi } else { sarsa };
        if tally.add(choice, &host) != Verdict::Agree {
            outln!(
                "  {} state {}: firmware {} (best {}), host {} (best {} runner-up {}, margin {:e})",
                name,
                i,
                choice.action,
                choice.best_score,
                host.action,
                host.best,
                host.runner_up,
                host.margin()
            );
        }
    })?;
    outln!(
        "  {}: states={} agree={} ties={} disagree={} agreement={} max_rel_score_error={:e} (tie tolerance {:e}) instructions_max={}",
        name,
        tally.states,
        tally.agree,
        tally.ties,
        tally.disagree,
        tally.agreement(),
        tally.max_rel_score_error,
        controller::TIE_RELATIVE,
        costs.max
    );
    ensure!(tally.passes(), "{}: agreement {} below {}", name, tally.agreement(), controller::REQUIRED_AGREEMENT);
    ensure!(
        tally.max_rel_score_error < controller::TIE_RELATIVE,
        "{}: f32 score error {:e} not below tie tolerance {:e}",
        name,
        tally.max_rel_score_error,
        controller::TIE_RELATIVE
    );
    ensure!(costs.max <= budget_for(model.len()), "{}: {} instructions per decision", name, costs.max);
    Ok(())
}

fn state_value_controller_agrees_with_host_f64(cx: &mut Context) -> Outcome {
    agreement(cx, "opi", MODEL_OPI, Controller::Lookahead)
}

fn gpsarsa_controller_agrees_with_host_f64(cx: &mut Context) -> Outcome {
    agreement(cx, "sarsa", MODEL_SARSA, Controller::QValues)
}

#[entry]
fn main() -> ! {
    harness::run(&[
        Test { name: "decisions_file_is_valid", run: decisions_file_is_valid },
        Test { name: "models_parse_with_expected_shape", run: models_parse_with_expected_shape },
        Test { name: "state_value_controller_agrees_with_host_f64", run: state_value_controller_agrees_with_host_f64 },
        Test { name: "gpsarsa_controller_agrees_with_host_f64", run: gpsarsa_controller_agrees_with_host_f64 },
        harness::STACK_TEST,
    ])
}
