//! SVG pictures of arm states and trajectories, with optional circles (goal, obstacle).
//!
//! ```
//! use host_sim::arm::{ArmConfig, ArmModel, BaseMode, Circle, Preset};
//! use host_sim::render::{RenderOptions, trajectory_svg};
//! let model = ArmModel::new(ArmConfig::preset(Preset::RlCompetition, BaseMode::Fixed))?;
//! let svg = trajectory_svg(&model, &[model.initial_state()], &[Circle::new(6.0, 5.0, 1.0)],
//!                          &RenderOptions::default());
//! assert!(svg.starts_with("<svg"));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![deny(missing_docs)]

use std::fmt::Write;

use crate::arm::{ArmModel, ArmState, Circle};

/// Drawing options.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderOptions {
    /// Picture width in pixels (the height follows the aspect ratio of the scene).
    pub width_px: f64,
    /// Draw every `stride`-th state of a trajectory (the last one is always drawn).
    pub stride: usize,
    /// Optional caption drawn at the top left.
    pub title: Option<String>,
    /// Draw the node masses as dots on the last state.
    pub show_nodes: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions { width_px: 640.0, stride: 1, title: None, show_nodes: true }
    }
}

/// Fill colours of circles by index: the first is drawn as a goal (green), the others as
/// obstacles (red).
const CIRCLE_COLOURS: [&str; 2] = ["#2e9e44", "#c8323c"];

fn outline(state: &ArmState) -> Vec<[f64; 2]> {
    let n = state.nodes();
    let pairs = n.len() / 2;
    let mut pts: Vec<[f64; 2]> = (0..pairs).map(|i| [n[2 * i][0], n[2 * i][1]]).collect();
    pts.extend((0..pairs).rev().map(|i| [n[2 * i + 1][0], n[2 * i + 1][1]]));
    pts
}

/// SVG of a whole trajectory: earlier states as faint outlines, the last one filled with its
/// transverse edges; the base centre is marked with a cross. An empty trajectory gives an
/// empty picture with only the circles.
pub fn trajectory_svg(model: &ArmModel, states: &[ArmState], circles: &[Circle], opts: &RenderOptions) -> String {
    // Scene bounds over every drawn point and circle.
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    let mut grow = |x: f64, y: f64| {
        if x.is_finite() && y.is_finite() {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    };
    let c = model.base_center();
    grow(c[0], c[1]);
    for s in states {
        for n in s.nodes() {
            grow(n[0], n[1]);
        }
    }
    for k in circles {
        grow(k.x - k.r, k.y - k.r);
        grow(k.x + k.r, k.y + k.r);
    }
    let span = (x1 - x0).max(y1 - y0).max(1e-9);
    let pad = 0.06 * span;
    let (x0, y0, x1, y1) = (x0 - pad, y0 - pad, x1 + pad, y1 + pad);
    let w = opts.width_px.max(16.0);
    let scale = w / (x1 - x0);
    let h = (y1 - y0) * scale;
    let px = |x: f64| (x - x0) * scale;
    let py = |y: f64| (y1 - y) * scale;
    let stroke = (w / 320.0).max(0.5);

    let mut svg = String::new();
    let _ = writeln!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w:.0}" height="{h:.0}" viewBox="0 0 {w:.2} {h:.2}">"#
    );
    let _ = writeln!(svg, r##"<rect width="100%" height="100%" fill="#fbfbf8"/>"##);
    for (i, k) in circles.iter().enumerate() {
        let col = CIRCLE_COLOURS[i.min(1)];
        let _ = writeln!(
            svg,
            r#"<circle cx="{:.2}" cy="{:.2}" r="{:.2}" fill="{col}" fill-opacity="0.25" stroke="{col}" stroke-width="{stroke:.2}"/>"#,
            px(k.x),
            py(k.y),
            k.r * scale
        );
    }
    let stride = opts.stride.max(1);
    let last = states.len().saturating_sub(1);
    for (i, s) in states.iter().enumerate() {
        if i != last && i % stride != 0 {
            continue;
        }
        let pts: Vec<String> = outline(s).iter().map(|p| format!("{:.2},{:.2}", px(p[0]), py(p[1]))).collect();
        if i == last {
            let _ = writeln!(
                svg,
                r##"<polygon points="{}" fill="#e07b39" fill-opacity="0.55" stroke="#7a3a12" stroke-width="{:.2}"/>"##,
                pts.join(" "),
                stroke
            );
            let n = s.nodes();
            for k in 0..n.len() / 2 {
                let (u, l) = (n[2 * k], n[2 * k + 1]);
                let _ = writeln!(
                    svg,
                    r##"<line x1="{:.2}" y1="{:.2}" x2="{:.2}" y2="{:.2}" stroke="#7a3a12" stroke-width="{:.2}"/>"##,
                    px(u[0]),
                    py(u[1]),
                    px(l[0]),
                    py(l[1]),
                    0.6 * stroke
                );
            }
            if opts.show_nodes {
                for p in n {
                    let _ = writeln!(
                        svg,
                        r##"<circle cx="{:.2}" cy="{:.2}" r="{:.2}" fill="#3b1a08"/>"##,
                        px(p[0]),
                        py(p[1]),
                        1.2 * stroke
                    );
                }
            }
        } else {
            let age = if last == 0 { 1.0 } else { i as f64 / last as f64 };
            let _ = writeln!(
                svg,
                r##"<polygon points="{}" fill="none" stroke="#4a6fa5" stroke-opacity="{:.2}" stroke-width="{:.2}"/>"##,
                pts.join(" "),
                0.15 + 0.45 * age,
                0.7 * stroke
            );
        }
    }
    let (cx, cy, d) = (px(c[0]), py(c[1]), 4.0 * stroke);
    let _ = writeln!(
        svg,
        r##"<path d="M{:.2} {:.2}H{:.2}M{:.2} {:.2}V{:.2}" stroke="#222" stroke-width="{:.2}"/>"##,
        cx - d,
        cy,
        cx + d,
        cx,
        cy - d,
        cy + d,
        stroke
    );
    if let Some(t) = &opts.title {
        let t = t.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;");
        let _ = writeln!(svg, r##"<text x="8" y="18" font-family="sans-serif" font-size="13" fill="#222">{t}</text>"##);
    }
    svg.push_str("</svg>\n");
    svg
}

/// SVG of a single state.
pub fn state_svg(model: &ArmModel, state: &ArmState, circles: &[Circle], opts: &RenderOptions) -> String {
    trajectory_svg(model, std::slice::from_ref(state), circles, opts)
}

#[cfg(test)]
mod tests {
    use super::{CIRCLE_COLOURS, RenderOptions, trajectory_svg};
    use crate::arm::{ArmConfig, ArmModel, BaseMode, Circle, Preset};

    /// A numeric attribute of an SVG element line.
    fn attribute(line: &str, name: &str) -> f64 {
        let value = line.split(&format!(" {name}=\"")).nth(1).and_then(|rest| rest.split('"').next());
        value.unwrap_or_else(|| panic!("no {name} in {line}")).parse().unwrap()
    }

    /// The goal is drawn in the first colour (green) and the obstacle in the second (red), where they are: y grows upwards in the
    /// scene and downwards in the picture, and one scale serves both axes.
    #[test]
    fn the_circles_are_drawn_where_they_are_in_their_colours() {
        let model = ArmModel::new(ArmConfig::preset(Preset::RlCompetition, BaseMode::Fixed)).unwrap();
        let base = model.base_center();
        let (goal, obstacle) =
            (Circle::new(base[0] + 6.0, base[1] + 5.0, 1.0), Circle::new(base[0] + 3.0, base[1] - 2.0, 0.5));
        let title = Some("a < b & c".to_string());
        let svg = trajectory_svg(
            &model,
            &[model.initial_state()],
            &[goal, obstacle],
            &RenderOptions { title, ..RenderOptions::default() },
        );
        let filled = |colour: &str| -> Vec<&str> {
            svg.lines()
                .filter(|l| l.starts_with("<circle") && l.contains(&format!("fill=\"{colour}\" fill-opacity")))
                .collect()
        };
        let (green, red) = (filled(CIRCLE_COLOURS[0]), filled(CIRCLE_COLOURS[1]));
        assert_eq!((green.len(), red.len()), (1, 1), "{svg}");
        // The base cross: `M{x − d} {y}H… M{x} {y − d}V…`.
        let cross = svg.lines().find(|l| l.starts_with("<path d=\"M")).unwrap();
        let path = cross["<path d=\"M".len()..].split('"').next().unwrap();
        let numbers: Vec<f64> = path
            .split(|c: char| !(c.is_ascii_digit() || c == '.' || c == '-'))
            .filter(|t| !t.is_empty())
            .map(|t| t.parse().unwrap())
            .collect();
        let (cross_x, cross_y) = (numbers[3], numbers[1]);
        let at = |line: &str| (attribute(line, "cx") - cross_x, attribute(line, "cy") - cross_y, attribute(line, "r"));
        let ((gx, gy, gr), (ox, oy, or)) = (at(green[0]), at(red[0]));
        let scale = gr / goal.r;
        let near = |a: f64, b: f64| (a - b).abs() <= 0.02 * scale;
        assert!(near(or, obstacle.r * scale), "one scale for every circle: {gr} and {or}");
        assert!(near(gx, 6.0 * scale) && near(gy, -5.0 * scale), "goal at ({gx}, {gy}) from the base");
        assert!(near(ox, 3.0 * scale) && near(oy, 2.0 * scale), "obstacle at ({ox}, {oy}) from the base");
        assert!(svg.contains(">a &lt; b &amp; c</text>"));
        assert_eq!(attribute(svg.lines().next().unwrap(), "width"), RenderOptions::default().width_px);
    }
}
