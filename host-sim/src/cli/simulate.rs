//! `octo simulate`: advance the arm from a preset's initial state and print the final state.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use clap::Args;
use serde_json::json;

use crate::arm::{ACTION_NAMES, Activations, ArmConfig, ArmModel, ArmState, BaseMode, Circle, Preset};
use crate::render::{RenderOptions, trajectory_svg};

/// Arguments of `octo simulate`.
/// How far out (centre coordinates and radius, in rest lengths of the arm) `--circle` may go.
const MAX_CIRCLE_REST_LENGTHS: f64 = 1e6;

#[derive(Debug, Args)]
// A negative value is a value (`--gravity -1`), not an unknown flag.
#[command(allow_negative_numbers = true)]
#[command(group(clap::ArgGroup::new("pattern").required(true).args(["action", "activations"])))]
pub struct SimulateArgs {
    /// Model preset: `rl-competition` (Java simulator) or `paper-si` (SI, Yekutieli et al.).
    #[arg(long, value_parser = clap::value_parser!(Preset))]
    pub preset: Preset,
    /// Integrator time step (default: the preset's own, 0.2 for rl-competition, 0.0025 s for
    /// paper-si, which is also its longest: there it is the interval of the contact checks);
    /// must divide the interval of `--steps` (5 time units on rl-competition, 0.4 s on
    /// paper-si).
    #[arg(long)]
    pub dt: Option<f64>,
    /// Base: `fixed` or `rotating` (rotating as in the Java simulator).
    #[arg(long, default_value = "rotating", value_parser = clap::value_parser!(BaseMode))]
    pub base: BaseMode,
    /// Gravity constant g, 0 to 1000 (default: 0.01 for rl-competition, 0 for paper-si). On
    /// rl-competition buoyancy cancels it on every node below the water surface (y = 5
    /// unless `--surface-level`), so it acts only above it.
    #[arg(long)]
    pub gravity: Option<f64>,
    /// rl-competition only: the water surface height (Java `surfaceLevel`, default 5; the
    /// task files' `surface_level`). Below the arm (e.g. -100) it turns gravity on.
    #[arg(long)]
    pub surface_level: Option<f64>,
    /// Number of intervals to advance, each the preset's own decision interval: 5 time units on
    /// rl-competition (one step of the Java environment; the tasks decide every 25), 0.4 s on
    /// paper-si.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    pub steps: u64,
    /// Named activation pattern held for every step: the simulator's own patterns (full
    /// activation of one muscle row, or both longitudinal rows, on the whole arm or one
    /// half; a base torque; nothing; proximal = compartments 1 to N/2). Some of a task's
    /// actions are not among them (`dorsal-proximal` also stiffens the distal half,
    /// `longitudinal-all` is at 0.5): write those out as numbers with --activations.
    #[arg(long, value_parser = clap::builder::PossibleValuesParser::new(ACTION_NAMES))]
    pub action: Option<String>,
    /// Explicit activations "a_ccw,a_cw,d1,t1,v1,…,dN,tN,vN" (3N + 2 values in [0, 1]).
    #[arg(long, allow_hyphen_values = true)]
    pub activations: Option<String>,
    /// Print the final state as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Write the whole trajectory to FILE (one row per frame, the initial state first):
    /// `.csv` gives CSV, `.jsonl` JSON lines (one object per frame), `.json` one JSON array
    /// of those objects. At most 200 000 frames (`--steps` × `--frames` + 1), which are held
    /// in memory until written.
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Draw the trajectory as an SVG picture into FILE, whose name must end in `.svg` (at
    /// most 200 000 frames, as `--record`).
    #[arg(long, value_name = "FILE")]
    pub svg: Option<PathBuf>,
    /// Record (and draw) K evenly spaced frames per decision interval instead of one; the
    /// physics is unchanged (activations are held for the whole interval either way).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=1000))]
    pub frames: u64,
    /// Circle "x,y,r" drawn in the SVG and checked for contact (repeatable; first = goal).
    #[arg(long, value_name = "X,Y,R", allow_hyphen_values = true)]
    pub circle: Vec<String>,
}

fn parse_floats(s: &str, what: &str) -> Result<Vec<f64>> {
    s.split(',')
        .map(|t| t.trim().parse::<f64>().with_context(|| format!("{what}: `{}` is not a number", t.trim())))
        .collect()
}

/// One row of a recorded trajectory.
struct Row {
    step: u64,
    time: f64,
    energy: f64,
    area_error: f64,
    state: ArmState,
}

fn record(path: &Path, rows: &[Row]) -> Result<()> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let mut out = String::new();
    match ext.as_str() {
        "csv" => {
            let n = rows.first().map_or(0, |r| r.state.nodes().len());
            out.push_str("step,time,energy,max_area_error,base_angle,base_omega");
            for k in 0..n {
                let tag = if k % 2 == 0 { 'u' } else { 'l' };
                let i = k / 2;
                for c in ["x", "y", "vx", "vy"] {
                    out.push_str(&format!(",{tag}{i}_{c}"));
                }
            }
            out.push('\n');
            for r in rows {
                out.push_str(&format!(
                    "{},{:e},{:e},{:e},{:e},{:e}",
                    r.step,
                    r.time,
                    r.energy,
                    r.area_error,
                    r.state.base_angle(),
                    r.state.base_omega()
                ));
                for v in r.state.to_vector() {
                    out.push_str(&format!(",{v:e}"));
                }
                out.push('\n');
            }
        }
        "jsonl" | "json" => {
            let frame = |r: &Row| {
                json!({
                    "step": r.step,
                    "time": r.time,
                    "energy": r.energy,
                    "max_area_error": r.area_error,
                    "base_angle": r.state.base_angle(),
                    "base_omega": r.state.base_omega(),
                    "nodes": r.state.nodes(),
                })
            };
            // One frame's value at a time: a tree of them all would take 3× the text's memory.
            let (open, between, close) = if ext == "jsonl" { ("", "\n", "\n") } else { ("[", ",", "]\n") };
            out.push_str(open);
            for (i, r) in rows.iter().enumerate() {
                if i > 0 {
                    out.push_str(between);
                }
                out.push_str(&frame(r).to_string());
            }
            out.push_str(close);
        }
        other => bail!("--record: unknown file extension `{other}` (use .csv, .jsonl or .json)"),
    }
    crate::run::write_file(path, out.as_bytes())
}

/// The most frames `--record` or `--svg` may ask for. Every frame is held until the files
/// are written, about 2.7 KB of memory each with its CSV text on the rl-competition arm
/// (500 001 frames took 1.37 GB), so this is about 0.55 GB; the flags' own ranges allow 10⁹.
pub const MAX_RECORDED_FRAMES: u64 = 200_000;

/// Refuses a record of more than [`MAX_RECORDED_FRAMES`] frames: `steps` intervals of
/// `frames` frames, and the initial state.
fn check_recorded_frames(steps: u64, frames: u64) -> Result<()> {
    let total = steps.saturating_mul(frames).saturating_add(1);
    ensure!(
        total <= MAX_RECORDED_FRAMES,
        "--record and --svg keep every frame in memory: {steps} steps of {frames} frames (and the initial state) are \
         {total} frames, at most {MAX_RECORDED_FRAMES}; record fewer --steps or --frames"
    );
    Ok(())
}

/// Runs `octo simulate`.
pub fn run(args: &SimulateArgs) -> Result<()> {
    if args.record.is_some() || args.svg.is_some() {
        check_recorded_frames(args.steps, args.frames)?;
    }
    let mut config = ArmConfig::preset(args.preset, args.base);
    if let Some(dt) = args.dt {
        config = config.with_dt(dt);
    }
    if let Some(g) = args.gravity {
        config = config.with_gravity(g);
    }
    if let Some(level) = args.surface_level {
        ensure!(config.set_surface_level(level), "--surface-level applies to the rl-competition preset only");
    }
    for (flag, path) in [("--record", &args.record), ("--svg", &args.svg)] {
        if let Some(path) = path {
            // A mistyped directory is an error, not a new directory.
            let dir = crate::run::parent_of(path);
            ensure!(dir.is_dir(), "{flag} {}: the directory {} does not exist", path.display(), dir.display());
        }
    }
    if let Some(svg) = &args.svg {
        let ext = svg.extension().and_then(|e| e.to_str()).unwrap_or("");
        ensure!(ext.eq_ignore_ascii_case("svg"), "--svg {}: the picture is SVG, so name it `.svg`", svg.display());
    }
    if let (Some(record), Some(svg)) = (&args.record, &args.svg) {
        // Both are written whole to a temporary name and renamed: the second would replace the first.
        ensure!(!crate::run::same_file(record, svg), "--record and --svg name the same file {}", record.display());
    }
    let model = ArmModel::new(config.clone()).context("invalid simulator configuration")?;
    // Frames split each interval into equal parts integrated back to back: the same substeps.
    let framed = if args.frames > 1 {
        let sub = model.substeps_per_decision() as u64;
        if !sub.is_multiple_of(args.frames) {
            bail!("--frames {} does not divide the {} substeps of a decision interval", args.frames, sub);
        }
        let part = config.decision_interval / args.frames as f64;
        ArmModel::new(config.with_decision_interval(part)).context("invalid frame split")?
    } else {
        model.clone()
    };
    let n = model.compartments();
    let act = match (&args.action, &args.activations) {
        (Some(name), _) => Activations::named(name, n)?,
        (None, Some(list)) => Activations::for_compartments(n, parse_floats(list, "--activations")?)?,
        (None, None) => bail!("give --action NAME or --activations LIST"),
    };
    // A fixed base ignores the torque: the run would silently do less than was asked (task
    // files refuse such actions for the same reason).
    ensure!(
        args.base == BaseMode::Rotating || (act.ccw() == 0.0 && act.cw() == 0.0),
        "the activations drive the base torque (ccw {}, cw {}), but the base is fixed; use --base rotating",
        act.ccw(),
        act.cw()
    );
    let mut circles = Vec::new();
    for c in &args.circle {
        let v = parse_floats(c, "--circle")?;
        if v.len() != 3 || !v.iter().all(|x| x.is_finite()) || v[2] < 0.0 {
            bail!("--circle expects `x,y,r`, finite, with r ≥ 0, got `{c}`");
        }
        // The picture's coordinates are scaled from these; far beyond any reach they overflow.
        let bound = MAX_CIRCLE_REST_LENGTHS * model.rest_length();
        ensure!(
            v.iter().all(|x| x.abs() <= bound),
            "--circle `{c}` lies beyond {MAX_CIRCLE_REST_LENGTHS} rest lengths of the arm ({bound} in the preset's units)"
        );
        circles.push(Circle::new(v[0], v[1], v[2]));
    }
    let mut state = model.initial_state();
    let (mut energy, mut area_error, mut substeps) = (0.0, 0.0f64, 0usize);
    // Frames are kept only for a file that needs them: a long run without one stays small.
    let keep_rows = args.record.is_some() || args.svg.is_some();
    let mut rows = vec![Row { step: 0, time: 0.0, energy: 0.0, area_error: 0.0, state: state.clone() }];
    let mut first_contacts: Vec<Option<(u64, f64)>> = vec![None; circles.len()];
    let mut ws = framed.workspace();
    let frame_len = framed.decision_interval();
    for k in 1..=args.steps {
        for f in 0..args.frames {
            let r = framed
                .step_with(&state, &act, &circles, &Default::default(), &mut ws)
                .with_context(|| format!("simulation failed in decision interval {k}"))?;
            energy += r.energy;
            area_error = area_error.max(r.max_area_error);
            substeps += r.substeps;
            let start = (k - 1) as f64 * model.decision_interval() + f as f64 * frame_len;
            for (slot, c) in first_contacts.iter_mut().zip(&r.contacts) {
                if slot.is_none()
                    && let Some(e) = c.any
                {
                    *slot = Some((k, start + e.time));
                }
            }
            state = r.state;
            if !keep_rows {
                continue;
            }
            rows.push(Row {
                step: k,
                time: start + frame_len,
                energy: r.energy,
                area_error: r.max_area_error,
                state: state.clone(),
            });
        }
    }
    if let Some(path) = &args.record {
        record(path, &rows)?;
    }
    if let Some(path) = &args.svg {
        let states: Vec<ArmState> = rows.iter().map(|r| r.state.clone()).collect();
        let opts = RenderOptions {
            title: Some(format!(
                "{} · {} · {} × {} {}",
                args.preset,
                args.action.as_deref().unwrap_or("custom activations"),
                args.steps,
                model.decision_interval(),
                if args.preset == Preset::PaperSi { "s" } else { "time units" }
            )),
            ..RenderOptions::default()
        };
        crate::run::write_file(path, trajectory_svg(&model, &states, &circles, &opts).as_bytes())?;
    }
    let tip = state.tip();
    if args.json {
        let out = json!({
            "preset": args.preset.name(),
            "nodes": state.nodes(),
            "base_angle": state.base_angle(),
            "base_omega": state.base_omega(),
            "tip": tip,
            "max_area_error": area_error,
            "energy": energy,
            "substeps": substeps,
            "contacts": first_contacts.iter().map(|c| c.map(|(k, t)| json!({"step": k, "time": t}))).collect::<Vec<_>>(),
        });
        println!("{out}");
    } else {
        let unit = if args.preset == Preset::PaperSi { " s" } else { " time units" };
        let intervals = if args.steps == 1 { "interval" } else { "intervals" };
        println!(
            "{} after {} {intervals} of {}{unit} ({} substeps of dt = {}):",
            args.preset,
            args.steps,
            model.decision_interval(),
            substeps,
            model.dt()
        );
        println!("  base angle {:.6} rad, base omega {:.6e}", state.base_angle(), state.base_omega());
        println!("  dorsal tip ({:.6}, {:.6})", tip[0], tip[1]);
        println!("  max area error {area_error:.3e}, muscle energy {energy:.6e}");
        println!("  node   x            y            vx           vy");
        for (k, nd) in state.nodes().iter().enumerate() {
            let tag = if k % 2 == 0 { 'u' } else { 'l' };
            println!("  {tag}{:<4} {:>12.6} {:>12.6} {:>12.4e} {:>12.4e}", k / 2, nd[0], nd[1], nd[2], nd[3]);
        }
        for (i, c) in first_contacts.iter().enumerate() {
            match c {
                Some((k, t)) => println!("  circle {i}: first contact in step {k} at t = {t}"),
                None => println!("  circle {i}: no contact"),
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The cap counts the initial state: 199 999 intervals of one frame are exactly the
    /// most, and saturating products of the flags' largest values are refused, not wrapped.
    #[test]
    fn the_frame_cap_admits_its_own_value() {
        check_recorded_frames(MAX_RECORDED_FRAMES - 1, 1).unwrap();
        check_recorded_frames(1, MAX_RECORDED_FRAMES - 1).unwrap();
        let over = check_recorded_frames(MAX_RECORDED_FRAMES, 1).unwrap_err().to_string();
        assert!(over.contains("200001 frames, at most 200000"), "{over}");
        assert!(check_recorded_frames(99_999, 2).is_ok() && check_recorded_frames(100_000, 2).is_err());
        let saturated = check_recorded_frames(u64::MAX, 2).unwrap_err().to_string();
        assert!(saturated.contains(&format!("{} frames, at most", u64::MAX)), "{saturated}");
    }
}
