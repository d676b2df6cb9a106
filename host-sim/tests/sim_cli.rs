//! `octo simulate` argument handling and trajectory recording.

use clap::Parser;
use host_sim::cli::simulate::{SimulateArgs, run};

#[derive(Debug, Parser)]
struct Wrapper {
    #[command(flatten)]
    args: SimulateArgs,
}

fn parse(args: &[&str]) -> Result<SimulateArgs, clap::Error> {
    Wrapper::try_parse_from(std::iter::once("simulate").chain(args.iter().copied())).map(|w| w.args)
}

#[test]
fn flags_are_validated() {
    assert!(parse(&["--preset", "rl-competition", "--steps", "2", "--action", "all-dorsal"]).is_ok());
    assert!(parse(&["--preset", "java", "--steps", "2", "--action", "zero"]).is_err());
    assert!(parse(&["--preset", "paper-si", "--steps", "0", "--action", "zero"]).is_err());
    assert!(parse(&["--preset", "paper-si", "--steps", "1000001", "--action", "zero"]).is_err());
    assert!(parse(&["--preset", "paper-si", "--steps", "1000000", "--action", "zero"]).is_ok());
    let missing = parse(&["--preset", "paper-si", "--steps", "1"]).unwrap_err().to_string();
    assert!(missing.contains("--action") && missing.contains("--activations"), "either is required: {missing}");
    assert!(parse(&["--preset", "paper-si", "--steps", "1", "--action", "wave"]).is_err());
    assert!(parse(&["--preset", "paper-si", "--steps", "1", "--action", "zero", "--activations", "0"]).is_err());
    assert!(parse(&["--preset", "paper-si", "--steps", "1", "--action", "zero", "--base", "spinning"]).is_err());
    // Values that parse but are wrong for the model are run-time errors, not panics.
    let a = parse(&["--preset", "rl-competition", "--steps", "1", "--activations", "0,0,0.5"]).unwrap();
    assert!(run(&a).unwrap_err().to_string().contains("expected 32"));
    let mut v = vec!["0"; 32];
    v[3] = "1.5";
    let list = v.join(",");
    let a = parse(&["--preset", "rl-competition", "--steps", "1", "--activations", &list]).unwrap();
    assert!(run(&a).unwrap_err().to_string().contains("outside [0, 1]"));
    let a = parse(&["--preset", "rl-competition", "--steps", "1", "--dt", "0.3", "--action", "zero"]).unwrap();
    assert!(format!("{:#}", run(&a).unwrap_err()).contains("integer number"));
    // Base torque on a fixed base would be ignored: refused, as in task files.
    let mut torque = vec!["0"; 32];
    torque[0] = "1";
    let list = torque.join(",");
    let a = parse(&["--preset", "rl-competition", "--base", "fixed", "--steps", "1", "--activations", &list]).unwrap();
    assert!(run(&a).unwrap_err().to_string().contains("but the base is fixed"));
    let a = parse(&["--preset", "paper-si", "--steps", "1", "--action", "zero", "--circle", "NaN,0,1"]).unwrap();
    assert!(run(&a).unwrap_err().to_string().contains("--circle expects"));
    // Finite but so far out that the picture's coordinates would overflow to inf.
    let a = parse(&["--preset", "paper-si", "--steps", "1", "--action", "zero", "--circle", "1e308,0,1"]).unwrap();
    assert!(run(&a).unwrap_err().to_string().contains("lies beyond 1000000 rest lengths"));
    let a = parse(&["--preset", "paper-si", "--steps", "1", "--action", "zero", "--gravity", "1e16"]).unwrap();
    assert!(format!("{:#}", run(&a).unwrap_err()).contains("gravity.g` = 1e16"));
    // An output in a directory that does not exist is refused, and the directory not made.
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no-such-dir");
    for flag in ["--record", "--svg"] {
        let file = missing.join("a.csv");
        let a =
            parse(&["--preset", "rl-competition", "--steps", "1", "--action", "zero", flag, file.to_str().unwrap()])
                .unwrap();
        let err = run(&a).unwrap_err().to_string();
        assert!(err.contains(flag) && err.contains("does not exist"), "{err}");
        assert!(!missing.exists());
    }
}

#[test]
fn records_csv_json_lines_and_a_json_array_atomically() {
    let dir = tempfile::tempdir().unwrap();
    // The last frame as each format gives it: the same numbers in the same order.
    let mut last_rows: Vec<Vec<f64>> = Vec::new();
    for ext in ["csv", "jsonl", "json"] {
        let file = dir.path().join(format!("traj.{ext}"));
        let svg = dir.path().join("traj.svg");
        let f = file.to_str().unwrap();
        let s = svg.to_str().unwrap();
        let a = parse(&[
            "--preset",
            "rl-competition",
            "--steps",
            "3",
            "--action",
            "all-transverse",
            "--json",
            "--record",
            f,
            "--svg",
            s,
            "--circle",
            "9.4,0,0.5",
        ])
        .unwrap();
        run(&a).unwrap();
        let text = std::fs::read_to_string(&file).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        if ext == "csv" {
            assert_eq!(lines.len(), 1 + 4, "header + initial state + 3 steps");
            assert!(
                lines[0].starts_with(
                    "step,time,energy,max_area_error,base_angle,base_omega,u0_x,u0_y,u0_vx,u0_vy,l0_x,l0_y,l0_vx,l0_vy,u1_x,"
                ),
                "{}",
                lines[0]
            );
            assert!(lines[0].ends_with(",l10_vy"), "{}", lines[0]);
            assert_eq!(lines[0].split(',').count(), 6 + 88);
            assert_eq!(lines[4].split(',').count(), 6 + 88);
            last_rows.push(lines[4].split(',').map(|v| v.parse::<f64>().unwrap()).collect::<Vec<_>>());
        } else {
            let frames: Vec<serde_json::Value> = if ext == "jsonl" {
                assert_eq!(lines.len(), 4);
                lines.iter().map(|l| serde_json::from_str(l).unwrap()).collect()
            } else {
                // One document: an array of the same frames.
                serde_json::from_str::<serde_json::Value>(&text).unwrap().as_array().unwrap().clone()
            };
            assert_eq!(frames.len(), 4, "initial state + 3 steps");
            let v = &frames[3];
            assert_eq!(v["step"], 3);
            assert_eq!(v["nodes"].as_array().unwrap().len(), 22);
            let number = |v: &serde_json::Value| v.as_f64().unwrap();
            let nodes = v["nodes"].as_array().unwrap().iter().flat_map(|n| n.as_array().unwrap().iter().map(number));
            let row = [&v["step"], &v["time"], &v["energy"], &v["max_area_error"], &v["base_angle"], &v["base_omega"]];
            last_rows.push(row.into_iter().map(number).chain(nodes).collect());
        }
        let pic = std::fs::read_to_string(&svg).unwrap();
        assert!(pic.starts_with("<svg") && pic.trim_end().ends_with("</svg>"));
        // No temporary file is left behind.
        let names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(names.iter().all(|n| !n.contains(".tmp-")), "{names:?}");
    }
    assert_eq!(last_rows[0], last_rows[1]);
    assert_eq!(last_rows[1], last_rows[2]);
    assert!(last_rows[0][4] != last_rows[0][5], "base angle and angular velocity tell apart");
    let bad = dir.path().join("traj.txt");
    let a =
        parse(&["--preset", "rl-competition", "--steps", "1", "--action", "zero", "--record", bad.to_str().unwrap()])
            .unwrap();
    assert!(run(&a).unwrap_err().to_string().contains("extension"));
    let png = dir.path().join("traj.png");
    let a = parse(&["--preset", "rl-competition", "--steps", "1", "--action", "zero", "--svg", png.to_str().unwrap()])
        .unwrap();
    assert!(run(&a).unwrap_err().to_string().contains("name it `.svg`"));
    assert!(!png.exists());
    // Every frame is held in memory until written: a record of more frames than the cap is
    // refused before the run (the flags alone would allow 10⁹).
    let long = dir.path().join("long.csv");
    let too_many = ["--preset", "rl-competition", "--steps", "100000", "--frames", "2", "--action", "zero"];
    let a = parse(&[&too_many[..], &["--record", long.to_str().unwrap()]].concat()).unwrap();
    let err = run(&a).unwrap_err().to_string();
    assert!(err.contains("200001 frames, at most 200000"), "{err}");
    assert!(!long.exists());
    let picture = dir.path().join("long.svg");
    let a = parse(&[&too_many[..], &["--svg", picture.to_str().unwrap()]].concat()).unwrap();
    assert!(run(&a).unwrap_err().to_string().contains("at most 200000"));
    assert!(!picture.exists());
    // The SVG would silently replace the record written a moment before, however the two
    // paths spell the file.
    let both = dir.path().join("both.svg");
    let b = both.to_str().unwrap();
    let dotted = dir.path().join(".").join("both.svg");
    let d = dotted.to_str().unwrap();
    // A link is written through, so one to the record's file is that file before it exists.
    let link = dir.path().join("link.svg");
    std::os::unix::fs::symlink(&both, &link).unwrap();
    let l = link.to_str().unwrap();
    for (record, svg) in [(b, b), (b, d), (b, l), (l, b)] {
        let a = parse(&[
            "--preset",
            "rl-competition",
            "--steps",
            "1",
            "--action",
            "zero",
            "--record",
            record,
            "--svg",
            svg,
        ])
        .unwrap();
        assert!(run(&a).unwrap_err().to_string().contains("name the same file"), "{record} {svg}");
        assert!(!both.exists());
    }
}

/// On rl-competition buoyancy cancels gravity below the water surface, so `--gravity` moves
/// the arm only with `--surface-level` below it; the level is refused on paper-si and when
/// not finite.
#[test]
fn gravity_acts_on_the_rl_competition_arm_above_the_surface_only() {
    let dir = tempfile::tempdir().unwrap();
    let last_row = |extra: &[&str]| {
        let file = dir.path().join("g.csv");
        let f = file.to_str().unwrap();
        let base = ["--preset", "rl-competition", "--base", "fixed", "--steps", "4", "--action", "zero", "--record", f];
        run(&parse(&[&base[..], extra].concat()).unwrap()).unwrap();
        let text = std::fs::read_to_string(&file).unwrap();
        text.lines().last().unwrap().split(',').map(|v| v.parse::<f64>().unwrap()).collect::<Vec<_>>()
    };
    // The largest difference between two frames (gravity and buoyancy cancel up to rounding).
    let apart = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
    let still = last_row(&["--gravity", "0"]);
    assert!(apart(&last_row(&["--gravity", "1000"]), &still) < 1e-9, "below the surface gravity is cancelled");
    let dry = last_row(&["--gravity", "0.01", "--surface-level", "-100"]);
    assert!(apart(&dry, &still) > 1e-3, "above the surface the arm falls");
    assert!(apart(&last_row(&["--gravity", "0", "--surface-level", "-100"]), &still) < 1e-9);
    let refused = |args: &[&str]| format!("{:#}", run(&parse(args).unwrap()).unwrap_err());
    let err = refused(&["--preset", "paper-si", "--steps", "1", "--action", "zero", "--surface-level", "0"]);
    assert!(err.contains("rl-competition preset only"), "{err}");
    let err = refused(&["--preset", "rl-competition", "--steps", "1", "--action", "zero", "--surface-level", "nan"]);
    assert!(err.contains("surface_level"), "{err}");
}
