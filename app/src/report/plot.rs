//! Run time against error as a PNG scatter plot (plotters, drawing into
//! memory with an embedded font, so no system font library is needed).

use std::sync::Once;

use anyhow::{Result, anyhow};
use image::RgbImage;
use plotters::prelude::*;
use plotters::style::FontStyle;

/// One labelled point.
#[derive(Debug, Clone, PartialEq)]
pub struct Point {
    /// Label drawn beside it.
    pub label: String,
    /// x value (e.g. ms/frame).
    pub x: f64,
    /// y value (e.g. mIoU).
    pub y: f64,
}

/// A horizontal reference line (a baseline's score).
#[derive(Debug, Clone, PartialEq)]
pub struct Baseline {
    /// Label drawn at its right end.
    pub label: String,
    /// Its y value.
    pub y: f64,
}

/// What to draw.
#[derive(Debug, Clone, PartialEq)]
pub struct Scatter {
    /// Title above the plot.
    pub title: String,
    /// x axis label.
    pub x_label: String,
    /// y axis label.
    pub y_label: String,
    /// The points.
    pub points: Vec<Point>,
    /// Reference lines.
    pub baselines: Vec<Baseline>,
    /// Pareto fronts (indices into `points`), each joined by a line: one
    /// per series of comparable settings.
    pub fronts: Vec<Vec<usize>>,
    /// Index of the default setting, ringed.
    pub default: Option<usize>,
}

/// Colour of the points.
pub const POINT: RGBColor = RGBColor(200, 40, 40);

/// Colour of the line through the Pareto front.
pub const FRONT: RGBColor = RGBColor(40, 110, 200);

const FONT: &str = "sans-serif";

fn register_font() -> Result<()> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        result = plotters::style::register_font(
            FONT,
            FontStyle::Normal,
            epaint_default_fonts::UBUNTU_LIGHT,
        )
        .map_err(|_| anyhow!("the embedded plot font could not be read"));
    });
    result
}

/// A range that holds every value with a margin of 5% on each side, and
/// `lo_at_zero` starting at zero; never empty.
#[must_use]
pub fn axis_range(values: &[f64], lo_at_zero: bool) -> (f64, f64) {
    let finite = values.iter().copied().filter(|v| v.is_finite());
    let (lo, hi) = finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let span = (hi - lo).max(hi.abs() * 1e-3).max(1e-9);
    let lo = if lo_at_zero && lo >= 0.0 {
        0.0
    } else {
        lo - 0.05 * span
    };
    (lo, hi + 0.05 * span)
}

/// Indices of the points on the Pareto front of cost (x, lower is better)
/// against error (y; `higher_is_better` says which way): those no other
/// point beats on one axis while at least matching it on the other. Points
/// with a non-finite coordinate are never on it; of exact duplicates, the
/// first is.
#[must_use]
pub fn pareto_front(points: &[Point], higher_is_better: bool) -> Vec<usize> {
    let good = |p: &Point| if higher_is_better { p.y } else { -p.y };
    let finite = |p: &Point| p.x.is_finite() && p.y.is_finite();
    (0..points.len())
        .filter(|&i| {
            let p = &points[i];
            finite(p)
                && !points.iter().enumerate().any(|(j, q)| {
                    j != i
                        && finite(q)
                        && q.x <= p.x
                        && good(q) >= good(p)
                        && (q.x < p.x || good(q) > good(p) || j < i)
                })
        })
        .collect()
}

/// Draws `spec` into a `width` × `height` RGB image.
pub fn scatter(spec: &Scatter, width: u32, height: u32) -> Result<RgbImage> {
    register_font()?;
    let mut buf = vec![255u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        let xs: Vec<f64> = spec.points.iter().map(|p| p.x).collect();
        let ys: Vec<f64> = spec
            .points
            .iter()
            .map(|p| p.y)
            .chain(spec.baselines.iter().map(|b| b.y))
            .collect();
        let (x0, x1) = axis_range(&xs, true);
        // Room on the right for the last point's label.
        let x1 = x1 + 0.12 * (x1 - x0);
        let (y0, y1) = axis_range(&ys, false);
        let err = |e: &dyn std::fmt::Display| anyhow!("drawing the plot: {e}");
        let mut chart = ChartBuilder::on(&root)
            .caption(&spec.title, (FONT, 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc(&spec.x_label)
            .y_desc(&spec.y_label)
            .label_style((FONT, 14))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(|e| err(&e))?;
        for b in &spec.baselines {
            chart
                .draw_series(LineSeries::new(
                    [(x0, b.y), (x1, b.y)],
                    ShapeStyle::from(RGBColor(120, 120, 120)).stroke_width(1),
                ))
                .map_err(|e| err(&e))?;
            chart
                .draw_series(std::iter::once(Text::new(
                    b.label.clone(),
                    (x0 + 0.02 * (x1 - x0), b.y),
                    (FONT, 14).into_font().color(&RGBColor(90, 90, 90)),
                )))
                .map_err(|e| err(&e))?;
        }
        for front in &spec.fronts {
            let mut line: Vec<(f64, f64)> = front
                .iter()
                .filter_map(|&i| spec.points.get(i).map(|p| (p.x, p.y)))
                .collect();
            line.sort_by(|a, b| a.0.total_cmp(&b.0));
            if line.len() > 1 {
                chart
                    .draw_series(LineSeries::new(
                        line,
                        ShapeStyle::from(FRONT).stroke_width(2),
                    ))
                    .map_err(|e| err(&e))?;
            }
        }
        if let Some(p) = spec.default.and_then(|i| spec.points.get(i)) {
            chart
                .draw_series(std::iter::once(Circle::new(
                    (p.x, p.y),
                    9,
                    ShapeStyle::from(BLACK).stroke_width(2),
                )))
                .map_err(|e| err(&e))?;
        }
        // Each point with its label beside it, a few pixels off; labels of
        // neighbouring points alternate above and below, so close points
        // stay legible.
        chart
            .draw_series(spec.points.iter().enumerate().map(|(i, p)| {
                let dy = if i % 2 == 0 { -18 } else { 6 };
                EmptyElement::at((p.x, p.y))
                    + Circle::new((0, 0), 5, POINT.filled())
                    + Text::new(
                        p.label.clone(),
                        (8, dy),
                        (FONT, 14).into_font().color(&RGBColor(150, 20, 20)),
                    )
            }))
            .map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))?;
    }
    RgbImage::from_raw(width, height, buf).ok_or_else(|| anyhow!("plot buffer size"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_hold_every_value_and_start_at_zero_for_times() {
        let (lo, hi) = axis_range(&[26.0, 264.0], true);
        assert_eq!(lo, 0.0);
        assert!(hi > 264.0 && hi < 280.0, "{hi}");
        let (lo, hi) = axis_range(&[0.98, 0.9974, f64::NAN], false);
        assert!(
            lo < 0.98 && lo > 0.97 && hi > 0.9974 && hi < 1.0,
            "{lo}..{hi}"
        );
        assert_eq!(axis_range(&[], false), (0.0, 1.0));
        let (lo, hi) = axis_range(&[0.5, 0.5], false);
        assert!(lo < 0.5 && hi > 0.5);
    }

    fn at(x: f64, y: f64) -> Point {
        Point {
            label: String::new(),
            x,
            y,
        }
    }

    #[test]
    fn pareto_front_keeps_the_undominated() {
        // (cost, score): 1 is beaten by 0 (cheaper and better), 3 is a
        // duplicate of 2, 4 is not finite.
        let pts = [
            at(1.0, 0.9),
            at(2.0, 0.8),
            at(3.0, 0.95),
            at(3.0, 0.95),
            at(f64::NAN, 1.0),
            at(5.0, 0.99),
        ];
        assert_eq!(pareto_front(&pts, true), vec![0, 2, 5]);
        // Lower is better: 0 is the cheapest, 1 the lowest; 0 beats the rest.
        assert_eq!(pareto_front(&pts, false), vec![0, 1]);
        assert!(pareto_front(&[], true).is_empty());
    }

    #[test]
    fn plot_draws_points_and_text() {
        let spec = Scatter {
            title: "propagation".into(),
            x_label: "ms/frame".into(),
            y_label: "mIoU".into(),
            points: vec![
                Point {
                    label: "fast".into(),
                    x: 25.0,
                    y: 0.997,
                },
                Point {
                    label: "accurate".into(),
                    x: 250.0,
                    y: 0.999,
                },
            ],
            baselines: vec![Baseline {
                label: "copy".into(),
                y: 0.984,
            }],
            fronts: vec![vec![0, 1]],
            default: Some(0),
        };
        let img = scatter(&spec, 640, 400).expect("drawn");
        assert_eq!(img.dimensions(), (640, 400));
        let red = img.pixels().filter(|p| p.0 == [200, 40, 40]).count();
        // Two filled circles of radius 5: about 2 × 80 texels.
        assert!((100..400).contains(&red), "{red} point pixels");
        // Text and axes: dark pixels beyond the points.
        let dark = img
            .pixels()
            .filter(|p| p.0.iter().all(|&c| c < 100))
            .count();
        assert!(dark > 500, "{dark} dark pixels");
        // The front's line joins the two points.
        let blue = img.pixels().filter(|p| p.0 == [40, 110, 200]).count();
        assert!(blue > 200, "{blue} front pixels");
    }
}
