//! Learning-curve pictures in the style of the paper's Figures 4 and 5: success rate (solid,
//! left axis) and mean time to goal (dashed, right axis) against training episodes.

use anyhow::{Result, anyhow};
use plotters::prelude::*;

/// One curve of a chart: (episode, success rate in [0, 1], mean time to goal in s).
pub struct Series<'a> {
    /// Legend label.
    pub label: &'a str,
    /// The points.
    pub points: &'a [(f64, f64, f64)],
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];

/// An SVG chart of one or more learning curves. `max_time` is the episode duration.
pub fn curve_svg(title: &str, series: &[Series<'_>], max_time: f64) -> Result<String> {
    let mut svg = String::new();
    let max_episode = series.iter().flat_map(|s| s.points.iter().map(|p| p.0)).fold(1.0f64, f64::max);
    {
        let root = SVGBackend::with_string(&mut svg, (720, 420)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .right_y_label_area_size(56)
            .build_cartesian_2d(0f64..max_episode, 0f64..100f64)
            .map_err(|e| anyhow!("{e}"))?
            .set_secondary_coord(0f64..max_episode, 0f64..max_time);
        chart
            .configure_mesh()
            .x_desc("training episodes")
            .y_desc("success rate (%), solid")
            // At most one label an episode, so that a short run's whole-number labels do not
            // repeat at fractional ticks.
            .x_labels((max_episode as usize + 1).clamp(2, 11))
            .x_label_formatter(&|episode| format!("{episode:.0}"))
            .y_label_formatter(&|percent| format!("{percent:.0}"))
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        chart.configure_secondary_axes().y_desc("mean time to goal (s), dashed").draw().map_err(|e| anyhow!("{e}"))?;
        for (i, s) in series.iter().enumerate() {
            let colour = COLOURS[i % COLOURS.len()];
            chart
                .draw_series(LineSeries::new(s.points.iter().map(|p| (p.0, 100.0 * p.1)), colour.stroke_width(2)))
                .map_err(|e| anyhow!("{e}"))?
                .label(s.label)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
            chart
                .draw_secondary_series(DashedLineSeries::new(
                    s.points.iter().map(|p| (p.0, p.2)),
                    6,
                    4,
                    colour.stroke_width(1),
                ))
                .map_err(|e| anyhow!("{e}"))?;
        }
        if series.len() > 1 || !series.first().is_some_and(|s| s.label.is_empty()) {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .position(SeriesLabelPosition::LowerRight)
                .draw()
                .map_err(|e| anyhow!("{e}"))?;
        }
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::{Series, curve_svg};

    /// The vertices of every `<polyline>` drawn in `colour` with `width`.
    fn polylines(svg: &str, colour: &str, width: &str) -> Vec<Vec<(f64, f64)>> {
        let attributes = (format!("stroke=\"{colour}\""), format!("stroke-width=\"{width}\""));
        svg.lines()
            .filter(|l| l.starts_with("<polyline") && l.contains(&attributes.0) && l.contains(&attributes.1))
            .map(|l| {
                let points = l.split("points=\"").nth(1).and_then(|rest| rest.split('"').next()).unwrap();
                points
                    .split_whitespace()
                    .map(|p| {
                        let (x, y) = p.split_once(',').unwrap();
                        (x.parse().unwrap(), y.parse().unwrap())
                    })
                    .collect()
            })
            .collect()
    }

    /// Success 0 → 1 spans the left axis from bottom to top (a percentage axis, so the rate is
    /// drawn ×100), and time to goal 4 s → 0 spans the right axis from top to bottom.
    #[test]
    fn each_curve_spans_its_own_axis() {
        let points = [(0.0, 0.0, 4.0), (10.0, 1.0, 0.0)];
        let svg = curve_svg("t", &[Series { label: "", points: &points }], 4.0).unwrap();
        // The left axis: the first black vertical line.
        let axis = polylines(&svg, "#000000", "1").into_iter().find(|p| p.len() == 2 && p[0].0 == p[1].0).unwrap();
        let (top, bottom) = (axis[0].1.min(axis[1].1), axis[0].1.max(axis[1].1));
        assert!(bottom - top > 200.0, "axis {axis:?}");
        let near = |a: f64, b: f64| (a - b).abs() <= 1.5;
        let solid = polylines(&svg, "#1F77B4", "2");
        assert_eq!(solid.len(), 1, "{solid:?}");
        let (first, last) = (solid[0][0], solid[0][solid[0].len() - 1]);
        assert!(near(first.1, bottom) && near(last.1, top), "success {first:?} → {last:?}, axis {top}–{bottom}");
        // Dashed: the line may end in a gap, up to one dash pattern (6 + 4 px) short.
        let dashes: Vec<(f64, f64)> = polylines(&svg, "#1F77B4", "1").concat();
        let lowest = dashes.iter().map(|p| p.1).fold(f64::MIN, f64::max);
        assert!(near(dashes[0].1, top), "time starts at {:?}, axis {top}–{bottom}", dashes[0]);
        assert!(lowest <= bottom + 1.5 && lowest >= bottom - 10.0, "time ends at y = {lowest}, axis {top}–{bottom}");
    }
}
