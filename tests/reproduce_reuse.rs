//! `octo reproduce --reuse` on a finished run of a tiny task: a reused `curve.csv` that the
//! pipeline could not have written, or that disagrees with the run's `summary.json`, is
//! refused by file and line before any work; the report names the tasks' real number of test
//! states; `--force` with `--reuse` and an `--out` that is a file are refused; leftovers of
//! interrupted runs are noted.
//!
//! The task is the end-to-end tests' shared one (`common::TASK`, on the `rl-competition` arm,
//! where an episode costs a few milliseconds), with 5 test states and 2 training episodes.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use common::{TASK, assert_fails, octo};

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// A temporary directory with `tasks/fixed-zero-g.toml` (the test task, `count` test states,
/// 2 episodes evaluated after each) and the output directory `report/`.
struct Scratch {
    dir: tempfile::TempDir,
    tasks: PathBuf,
    out: PathBuf,
}

impl Scratch {
    fn new(count: usize) -> Scratch {
        let dir = tempfile::tempdir().unwrap();
        let tasks = dir.path().join("tasks");
        std::fs::create_dir_all(&tasks).unwrap();
        let tiny = TASK
            .replace("count = 20", &format!("count = {count}"))
            .replace("episodes = 12", "episodes = 2")
            .replace("eval_every = 4", "eval_every = 1");
        assert_ne!(tiny, TASK);
        std::fs::write(tasks.join("fixed-zero-g.toml"), tiny).unwrap();
        let out = dir.path().join("report");
        Scratch { dir, tasks, out }
    }

    fn reproduce(&self, extra: &[&str]) -> Output {
        let (tasks, out) = (self.tasks.to_str().unwrap(), self.out.to_str().unwrap());
        let mut args = vec!["reproduce", "--seeds", "1", "--task-dir", tasks, "--out", out, "--quiet"];
        args.extend_from_slice(extra);
        octo(&args)
    }

    fn run_dir(&self) -> PathBuf {
        self.out.join("runs/fixed-zero-g-opi-seed1")
    }
}

fn succeeds(out: &Output) {
    assert!(out.status.success(), "{}", stderr(out));
}

fn write(path: &Path, text: &str) {
    std::fs::write(path, text).unwrap();
}

/// A reused run's curve is checked line by line and against the run's summary; the old
/// report of the runs left as they were stays when it is refused.
#[test]
fn a_reused_curve_must_be_one_the_run_wrote() {
    let s = Scratch::new(5);
    succeeds(&s.reproduce(&[]));
    let curve_path = s.run_dir().join("curve.csv");
    let curve = std::fs::read_to_string(&curve_path).unwrap();
    let rows: Vec<&str> = curve.lines().collect();
    assert_eq!(rows.len(), 4, "header and episodes 0, 1, 2: {curve}");
    assert!(rows[3].starts_with("2,"), "{curve}");
    succeeds(&s.reproduce(&["--reuse"]));
    let report = std::fs::read_to_string(s.out.join("report.md")).unwrap();
    assert!(report.contains("greedy-policy rates on each task's 5 fixed test start states;"), "{report}");
    assert!(!report.contains("100 fixed"), "{report}");

    let head = rows[0..3].join("\n");
    let with_last = |last: &str| format!("{head}\n{last}\n");
    let cases: Vec<(String, &str)> = vec![
        (with_last("2,7.0,-5,0,0.2,0.0"), "curve.csv line 4: success rate 7 is outside [0, 1]"),
        (with_last("2,0.4,-5,0,0.2,0.0"), "curve.csv line 4: mean time to goal -5 s is outside [0, 4]"),
        (format!("{head}\n2,0.4,3.28"), "curve.csv line 4: expected 6 fields like the header"),
        (format!("{head}\n999,0.4,1,0,0.2,0.0\n{}\n", rows[3]), "curve.csv line 5: episode 2 follows episode 999"),
        // A well-formed curve whose last evaluation is missing is not the summary's.
        (format!("{head}\n"), "curve.csv disagrees with"),
    ];
    for (text, needle) in &cases {
        write(&curve_path, text);
        refused(&s, needle);
    }
    write(&curve_path, &curve);

    // The summary's final evaluation and best rate are the curve's.
    let summary_path = s.run_dir().join("summary.json");
    let summary = std::fs::read_to_string(&summary_path).unwrap();
    let json: serde_json::Value = serde_json::from_str(&summary).unwrap();
    let edits: [(&str, f64, &str); 4] = [
        ("episodes", 3.0, "its last evaluation is episode 2"),
        ("final_success_rate", 7.0, "the summary's final one episode 2, success rate 7,"),
        ("final_mean_time_to_goal_s", 0.125, "time to goal 0.125;"),
        ("best_success_rate", 7.0, "its best success rate is"),
    ];
    for (key, value, needle) in edits {
        let mut edited = json.clone();
        edited[key] = if key == "episodes" { serde_json::json!(value as u64) } else { serde_json::json!(value) };
        write(&summary_path, &serde_json::to_string_pretty(&edited).unwrap());
        refused(&s, "summary.json: ");
        refused(&s, needle);
    }
    write(&summary_path, &summary);
    succeeds(&s.reproduce(&["--reuse"]));
}

/// `reproduce --reuse` in `s` fails on seed 1's run with `needle`, before any work.
fn refused(s: &Scratch, needle: &str) {
    let out = s.reproduce(&["--reuse"]);
    assert_fails(&out, needle);
    assert_fails(&out, "run fixed-zero-g-opi-seed1: ");
    assert_fails(&out, "retrain this seed alone");
    assert!(s.out.join("report.md").exists(), "refused before any work: the old report stays");
}

/// The report names each task's number of test states where the tasks differ.
#[test]
fn the_report_names_each_tasks_test_states() {
    let s = Scratch::new(3);
    // Task 2 needs a net weight: gravity above the water surface.
    let other = std::fs::read_to_string(s.tasks.join("fixed-zero-g.toml"))
        .unwrap()
        .replace("count = 3", "count = 4")
        .replace("gravity = 0.01", "gravity = 0.001\nsurface_level = -1000.0");
    write(&s.tasks.join("fixed-gravity.toml"), &other);
    succeeds(&s.reproduce(&["--tasks", "fixed-zero-g,fixed-gravity"]));
    let report = std::fs::read_to_string(s.out.join("report.md")).unwrap();
    assert!(
        report.contains(
            "greedy-policy rates on each task's fixed test start states, which differ in number between the \
             tasks (fixed-zero-g: 3, fixed-gravity: 4);"
        ),
        "{report}"
    );
}

/// `--force --reuse` and an `--out` that is a file are refused before any work; a leftover
/// of an interrupted run is noted, as `octo train` notes it.
#[test]
fn contradicting_flags_and_a_file_for_out_are_refused() {
    let s = Scratch::new(3);
    let out = s.reproduce(&["--force", "--reuse"]);
    assert_eq!(out.status.code(), Some(2), "a usage error: {}", stderr(&out));
    assert!(stderr(&out).contains("cannot be used with"), "{}", stderr(&out));
    assert!(!s.out.exists(), "nothing was done");

    let file = s.dir.path().join("afile");
    write(&file, "not a directory");
    let out = octo(&["reproduce", "--task-dir", s.tasks.to_str().unwrap(), "--out", file.to_str().unwrap()]);
    assert_fails(&out, &format!("--out {} exists and is not a directory", file.display()));
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "not a directory");

    let partial = s.out.join("runs/.fixed-zero-g-opi-seed7.partial-4194305");
    std::fs::create_dir_all(&partial).unwrap();
    write(&partial.join("INCOMPLETE"), "interrupted");
    let out = s.reproduce(&[]);
    succeeds(&out);
    assert!(
        stderr(&out).contains(&format!("note: {} looks like the leftover of an interrupted run", partial.display())),
        "{}",
        stderr(&out)
    );
}

/// `--freeze-variance` reaches every run (its settings say so, its f64 model carries the
/// factors, its summary the check) and the report's line counts the seeds whose f32 model
/// carries them; the runs' other settings are unchanged, so mean-only runs are not taken by
/// `--reuse` with the flag (nor runs trained with it without the flag), and runs trained
/// with it are.
#[test]
fn freeze_variance_reaches_every_run_and_the_report() {
    let s = Scratch::new(3);
    succeeds(&s.reproduce(&[]));
    let mean_only_report = std::fs::read_to_string(s.out.join("report.md")).unwrap();
    assert!(!mean_only_report.contains("Variance factors"), "{mean_only_report}");
    let out = s.reproduce(&["--freeze-variance", "--reuse"]);
    assert_fails(&out, "settings.freeze_variance");

    succeeds(&s.reproduce(&["--freeze-variance", "--force"]));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(s.run_dir().join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["settings"]["freeze_variance"], true);
    let check = &summary["shipped_model"]["variance"];
    assert!(check["queries"].as_u64().unwrap() > 0, "{check}");
    let shipped = check["shipped_in_f32"].as_bool().unwrap();
    let shown = octo(&["inspect", s.run_dir().join("model-f64.gptd").to_str().unwrap()]);
    succeeds(&shown);
    assert!(String::from_utf8_lossy(&shown.stdout).contains("relative pivot"), "{}", stderr(&shown));
    let report = std::fs::read_to_string(s.out.join("report.md")).unwrap();
    let carried = format!("`model.gptd` carries them on {} of 1 seed", usize::from(shipped));
    assert!(report.contains(&format!("Variance factors (`--freeze-variance`): {carried}")), "{report}");
    if shipped {
        assert!(report.contains("f32 variances within"), "{report}");
    } else {
        assert!(report.contains("Mean only: seed 1: "), "{report}");
    }

    let out = s.reproduce(&["--freeze-variance", "--reuse"]);
    succeeds(&out);
    assert!(std::fs::read_to_string(s.out.join("report.md")).unwrap().contains(&carried));
    let out = s.reproduce(&["--reuse"]);
    assert_fails(&out, "settings.freeze_variance");
}
