//! On-target tests of the frozen controllers: the embedded models and test inputs are
//! valid, the firmware's f32 decisions agree with the host's f64 decisions on ≥ 99 % of the
//! test states (ties within `controller::TIE_RELATIVE` excepted), decisions stay within the
//! instruction budget, and the stack within 8 KiB.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use gptd_core::{Choice, FrozenModel};
use gptd_firmware::bench::{self, Controller};
use gptd_firmware::controller::{self, Tally, Verdict};
use gptd_firmware::data::{DataError, Decisions, HostDecision};
use gptd_firmware::embedded::{DECISION_ACTIONS, DECISION_STATES, DECISIONS, MODEL_OPI, MODEL_SARSA, OPI_M, SARSA_M};
use gptd_firmware::harness::{self, Context, Outcome, Test};
use gptd_firmware::{D, ensure, outln};
use panic_semihosting as _;
use static_cell::ConstStaticCell;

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
    ensure!(
        file.states >= 100,
        "the agreement test needs at least 100 test states (the evaluation protocol's count), decisions.bin has {}: \
         train the runs given to `octo firmware-data` with the task's own test states",
        file.states
    );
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

/// The verdict and tally rules on made-up host decisions: a different action is a tie only
/// within `TIE_RELATIVE` (1e-3) of the score scale, ties leave the denominator, and the
/// score error is the firmware's best score against the host's.
fn tie_and_agreement_rules(_: &mut Context) -> Outcome {
    let host = |best: f32, runner_up: f32| HostDecision { action: 0, best, runner_up };
    let choice = |action: usize, best_score: f32| Choice {
        action,
        greedy: action,
        explored: false,
        best_score,
        runner_up: None,
        score: best_score,
    };
    ensure!(controller::verdict(0, &host(1.0, 0.0)) == Verdict::Agree, "same action");
    ensure!(controller::verdict(1, &host(1.0, 0.9995)) == Verdict::Tie, "margin 5e-4 is a tie");
    ensure!(controller::verdict(1, &host(1.0, 0.998)) == Verdict::Disagree, "margin 2e-3 is not");
    ensure!(controller::verdict(1, &host(-1.0, -1.0005)) == Verdict::Tie, "the scale is the larger magnitude");
    let mut tally = Tally::default();
    ensure!(!tally.passes(), "no states, no pass");
    for _ in 0..99 {
        tally.add(&choice(0, 1.0), &host(1.0, 0.5));
    }
    ensure!(tally.add(&choice(1, 0.6), &host(1.0, 0.5)) == Verdict::Disagree, "a clear disagreement");
    ensure!(tally.passes() && tally.agreement() == 0.99, "99 of 100: agreement {}", tally.agreement());
    for _ in 0..5 {
        tally.add(&choice(1, 1.0), &host(1.0, 0.9999));
    }
    ensure!(tally.ties == 5 && tally.agreement() == 0.99, "ties leave the denominator: {}", tally.agreement());
    tally.add(&choice(1, 0.6), &host(1.0, 0.5));
    ensure!(!tally.passes(), "99 of 101 fails: agreement {}", tally.agreement());
    ensure!(tally.max_rel_score_error == 0.0, "equal scores have no error");
    let mut tally = Tally::default();
    tally.add(&choice(0, 1.1), &host(1.0, -2.0));
    let error = tally.max_rel_score_error;
    ensure!((error - 0.05).abs() < 1e-6, "score error {:e}, expected 0.1 / 2", error);
    Ok(())
}

const SMALL_ACTIONS: usize = 2;
const SMALL_LEN: usize = Decisions::file_len(1, SMALL_ACTIONS);
/// Where the record's parts start in the one-state file.
const SMALL_TERMINAL_0: usize = Decisions::HEADER_LEN + Decisions::outcome_at(0) + 4;
const SMALL_OPI: usize = Decisions::HEADER_LEN + Decisions::outcome_at(SMALL_ACTIONS);
/// `.bss`, not the stack: the file is 1.1 KiB and the stack budget is 8 KiB.
static SMALL: ConstStaticCell<[u8; SMALL_LEN]> = ConstStaticCell::new([0; SMALL_LEN]);
const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

fn reseal(bytes: &mut [u8]) {
    let body = bytes.len() - Decisions::CHECKSUM_LEN;
    let crc = CRC.checksum(&bytes[..body]);
    bytes[body..].copy_from_slice(&crc.to_le_bytes());
}

/// A one-state `decisions.bin` (data/FORMAT.md): action 0 leads with reward 0 to `successor`,
/// action 1 ends the episode with `terminal_reward`; the host expects `expected`.
fn write_small(bytes: &mut [u8], discount: f32, successor: &[f32; D], terminal_reward: f32, expected: u32) {
    let mut at = 0;
    let mut put = |raw: &[u8]| {
        bytes[at..at + raw.len()].copy_from_slice(raw);
        at += raw.len();
    };
    put(b"OCTODECI");
    put(&1u16.to_le_bytes());
    put(&0u16.to_le_bytes());
    for word in [D as u32, 1, SMALL_ACTIONS as u32] {
        put(&word.to_le_bytes());
    }
    put(&discount.to_le_bytes());
    let put_state = |put: &mut dyn FnMut(&[u8]), state: &[f32; D]| state.iter().for_each(|v| put(&v.to_le_bytes()));
    put_state(&mut put, successor);
    put(&0.0f32.to_le_bytes());
    put(&0u32.to_le_bytes());
    put_state(&mut put, successor);
    put(&terminal_reward.to_le_bytes());
    put(&1u32.to_le_bytes());
    put_state(&mut put, &[0.0; D]);
    for (action, best, runner_up) in [(expected, 0.0f32, 0.0f32), (0, 0.0, 0.0)] {
        put(&action.to_le_bytes());
        put(&best.to_le_bytes());
        put(&runner_up.to_le_bytes());
    }
    reseal(bytes);
}

/// The lookahead discounts with the file's γ, and a decisions file that is corrupt or out of
/// range is refused. Action 1's terminal reward is ¾ of V̂ at action 0's successor, so γ = ½
/// and γ = 1 must choose differently whatever the sign of V̂.
fn a_small_decisions_file_is_read_and_checked(cx: &mut Context) -> Outcome {
    let model = FrozenModel::<f32, D>::parse(MODEL_OPI)?;
    let mut successor = [0.0f32; D];
    Decisions::parse(DECISIONS)?.case(0).state(&mut successor);
    let value = model.value(&successor)?;
    ensure!(value.abs() > 0.1, "V̂ = {} is too near 0 to tell the choices apart", value);
    let Some(bytes) = SMALL.try_take() else {
        return Err(harness::Failure::from("the small file's buffer is already taken"));
    };
    let positive = value > 0.0;
    for (discount, expected) in [(0.5f32, if positive { 1 } else { 0 }), (1.0, if positive { 0 } else { 1 })] {
        write_small(bytes, discount, &successor, 0.75 * value, expected);
        let file = Decisions::parse(bytes)?;
        let mut chosen = usize::MAX;
        bench::decisions_on_file(Controller::Lookahead, &model, &file, &cx.clock, |_, c, _| chosen = c.action)?;
        ensure!(chosen == expected as usize, "γ = {}: chose {}, expected {}", discount, chosen, expected);
    }
    bytes[40] ^= 1;
    ensure!(matches!(Decisions::parse(bytes), Err(DataError::BadChecksum { .. })), "a flipped bit");
    bytes[40] ^= 1;
    let mut refused = |at: usize, raw: [u8; 4], what: &str| -> Outcome {
        let old: [u8; 4] = [bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]];
        bytes[at..at + 4].copy_from_slice(&raw);
        reseal(bytes);
        let result = Decisions::parse(bytes).map(|_| ());
        bytes[at..at + 4].copy_from_slice(&old);
        reseal(bytes);
        ensure!(result == Err(DataError::Shape), "{}: {:?}", what, result);
        Ok(())
    };
    refused(SMALL_TERMINAL_0, 2u32.to_le_bytes(), "terminal flag 2")?;
    refused(SMALL_OPI, 2u32.to_le_bytes(), "expected lookahead action 2")?;
    refused(SMALL_OPI + 12, 2u32.to_le_bytes(), "expected GPSARSA action 2")?;
    refused(Decisions::DISCOUNT_AT, 1.5f32.to_le_bytes(), "discount 1.5")?;
    ensure!(Decisions::parse(bytes).is_ok(), "the restored file parses");
    Ok(())
}

#[entry]
fn main() -> ! {
    harness::run(&[
        Test { name: "decisions_file_is_valid", run: decisions_file_is_valid },
        Test { name: "models_parse_with_expected_shape", run: models_parse_with_expected_shape },
        Test { name: "state_value_controller_agrees_with_host_f64", run: state_value_controller_agrees_with_host_f64 },
        Test { name: "gpsarsa_controller_agrees_with_host_f64", run: gpsarsa_controller_agrees_with_host_f64 },
        Test { name: "tie_and_agreement_rules", run: tie_and_agreement_rules },
        Test { name: "a_small_decisions_file_is_read_and_checked", run: a_small_decisions_file_is_read_and_checked },
        harness::STACK_TEST,
    ])
}
