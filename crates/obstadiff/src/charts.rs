//! Charts as PNG: the TSR/OCR bar chart and loss curves. Text uses DejaVu Sans, built into the binary (`assets/`, Bitstream Vera
//! licence), so every machine draws the same labelled pictures.

use std::path::Path;
use std::sync::Once;

use anyhow::{Result, anyhow};
use obstadiff_core::env::Setting;
use obstadiff_core::metrics::Summary;
use plotters::prelude::*;

use crate::files::save_png;

const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bundled font is known to parse; a failure would only lose the labels.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// Colours of successive series.
const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// Renders into an RGB buffer with plotters and saves it as PNG.
fn draw_png(
    path: &Path,
    (w, h): (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<()>,
) -> Result<()> {
    register_font();
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
        draw(&root)?;
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    let img = image::RgbImage::from_raw(w, h, buf).ok_or_else(|| anyhow!("chart buffer size"))?;
    save_png(&img, path)
}

/// Grouped bars of TSR (left) and OCR (right) per setting and pooled, one colour per method.
pub fn rate_bars(path: &Path, summaries: &[Summary]) -> Result<()> {
    let groups: Vec<&str> = Setting::EVAL
        .iter()
        .map(|s| s.name())
        .chain(["mean"])
        .collect();
    let value = |s: &Summary, g: &str, tsr: bool| {
        let gs = if g == "mean" {
            Some(&s.pooled)
        } else {
            s.settings.get(g)
        };
        gs.map(|g| if tsr { g.tsr } else { g.ocr })
    };
    draw_png(path, (1200, 480), |root| {
        let halves = root.split_evenly((1, 2));
        for (half, (tsr, title)) in halves
            .iter()
            .zip([(true, "TSR (%) ↑"), (false, "OCR (%) ↓")])
        {
            let n = summaries.len().max(1) as f64;
            let mut chart = ChartBuilder::on(half)
                .caption(title, ("sans-serif", 22))
                .margin(14)
                .x_label_area_size(36)
                .y_label_area_size(44)
                .build_cartesian_2d(0f64..groups.len() as f64, 0f64..100f64)
                .map_err(|e| anyhow!("{e}"))?;
            chart
                .configure_mesh()
                .disable_x_mesh()
                .x_labels(groups.len() * 2 + 1)
                .x_label_formatter(&|x| {
                    let i = (x - 0.5).round();
                    if (x - 0.5 - i).abs() < 1e-6 && i >= 0.0 {
                        groups
                            .get(i as usize)
                            .map(|g| g.to_uppercase())
                            .unwrap_or_default()
                    } else {
                        String::new()
                    }
                })
                .label_style(("sans-serif", 14))
                .draw()
                .map_err(|e| anyhow!("{e}"))?;
            for (m, s) in summaries.iter().enumerate() {
                let color = PALETTE[m % PALETTE.len()];
                let bars = groups.iter().enumerate().filter_map(|(gi, g)| {
                    let v = value(s, g, tsr)?;
                    let x0 = gi as f64 + 0.1 + 0.8 * m as f64 / n;
                    Some(Rectangle::new(
                        [(x0, 0.0), (x0 + 0.8 / n, v)],
                        color.filled(),
                    ))
                });
                let series = chart.draw_series(bars).map_err(|e| anyhow!("{e}"))?;
                if tsr {
                    series.label(s.method.clone()).legend(move |(x, y)| {
                        Rectangle::new([(x, y - 5), (x + 12, y + 5)], color.filled())
                    });
                }
            }
            if tsr {
                chart
                    .configure_series_labels()
                    .label_font(("sans-serif", 13))
                    .position(SeriesLabelPosition::UpperRight)
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .draw()
                    .map_err(|e| anyhow!("{e}"))?;
            }
        }
        Ok(())
    })
}

/// One line of a [`line_chart`].
pub struct Curve {
    pub label: String,
    /// (x, y) points; y must be positive (the y axis is logarithmic).
    pub points: Vec<(f64, f64)>,
}

/// Curves against a shared x axis on a logarithmic y axis (loss per epoch), one colour
/// per curve in the order given. Points with a non-positive or non-finite y are skipped.
pub fn line_chart(path: &Path, title: &str, x_label: &str, curves: &[Curve]) -> Result<()> {
    let valid = |&(x, y): &(f64, f64)| x.is_finite() && y.is_finite() && y > 0.0;
    let pts = || {
        curves
            .iter()
            .flat_map(|c| c.points.iter().copied().filter(valid))
    };
    let x_max = pts().map(|p| p.0).fold(1.0f64, f64::max);
    let x_min = pts().map(|p| p.0).fold(x_max, f64::min).min(x_max - 1e-9);
    let y_max = pts().map(|p| p.1).fold(f64::MIN_POSITIVE, f64::max) * 1.5;
    let y_min = pts().map(|p| p.1).fold(y_max, f64::min) / 1.5;
    draw_png(path, (900, 540), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 22))
            .margin(16)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(x_min..x_max, (y_min..y_max).log_scale())
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc("loss (log)")
            .y_label_formatter(&|y| format!("{y:.3e}"))
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        for (i, c) in curves.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let points: Vec<(f64, f64)> = c.points.iter().copied().filter(valid).collect();
            chart
                .draw_series(LineSeries::new(points, color.stroke_width(2)))
                .map_err(|e| anyhow!("{e}"))?
                .label(c.label.clone())
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 16, y)], color.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .label_font(("sans-serif", 14))
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use obstadiff_core::metrics::{TrialOutcome, summarize};

    #[test]
    fn rate_bars_draw_one_colour_per_method() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        let t = |setting: &str, success| TrialOutcome {
            setting: setting.into(),
            trial: 0,
            success,
            collision: !success,
            violation: None,
            completion_time_s: None,
            smoothness_1e4: None,
            switch_step: None,
            replay_entry: None,
            min_clearance_m: None,
            mean_inference_ms: None,
            bottleneck_offset_mm: None,
            bottleneck_angle_deg: None,
            redraws: 0,
        };
        let s = vec![
            summarize("obstadiff", &[t("tpg", true), t("olg", false)]),
            summarize("dp-rgb", &[t("tpg", false), t("tag", true)]),
        ];
        let p = dir.join("bars.png");
        rate_bars(&p, &s).unwrap();
        let img = image::open(&p).unwrap().to_rgb8();
        let blue = img.pixels().filter(|p| p.0 == [31, 119, 180]).count();
        let orange = img.pixels().filter(|p| p.0 == [255, 127, 14]).count();
        assert!(blue > 1000 && orange > 1000, "{blue} {orange}");
    }

    #[test]
    fn line_chart_draws_each_curve() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        let p = dir.join("loss.png");
        let curve = |label: &str, k: f64| Curve {
            label: label.into(),
            points: (1..=20).map(|e| (e as f64, k / e as f64)).collect(),
        };
        let mut with_gap = curve("validation", 0.5);
        with_gap.points.push((21.0, f64::NAN));
        line_chart(&p, "loss", "epoch", &[curve("train", 1.0), with_gap]).unwrap();
        let img = image::open(&p).unwrap().to_rgb8();
        let blue = img.pixels().filter(|p| p.0 == [31, 119, 180]).count();
        let orange = img.pixels().filter(|p| p.0 == [255, 127, 14]).count();
        assert!(blue > 300 && orange > 300, "{blue} {orange}");
    }
}
