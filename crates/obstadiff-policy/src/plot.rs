//! `loss.png`: training and validation loss per epoch (log scale).
//!
//! plotters renders text with `ab_glyph`, which needs a TrueType file at run time; the first
//! of a few common system fonts (DejaVu, Liberation, Noto) is used. Without one the chart is
//! drawn without text (blue = train, orange = validation). Pixels are encoded by `image`.

use std::path::Path;
use std::sync::OnceLock;

use plotters::prelude::*;

use crate::{Error, Result};

const FONTS: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/truetype/noto/NotoSans-Regular.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

/// Registers a system font once; false when none is available.
fn font_available() -> bool {
    static FONT: OnceLock<bool> = OnceLock::new();
    *FONT.get_or_init(|| {
        FONTS.iter().any(|p| {
            std::fs::read(p).ok().is_some_and(|bytes| {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok()
            })
        })
    })
}

/// Draws train (and, where present, validation) loss against the epoch number.
pub fn plot_losses(path: &Path, train: &[f64], val: &[Option<f64>]) -> Result<()> {
    let (w, h) = (800u32, 500u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let err = |e: String| Error::Plot {
        path: path.to_path_buf(),
        message: e,
    };
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let values: Vec<f64> = train
            .iter()
            .copied()
            .chain(val.iter().flatten().copied())
            .filter(|v| v.is_finite() && *v > 0.0)
            .collect();
        let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = values.iter().copied().fold(0.0, f64::max);
        let (lo, hi) = if values.is_empty() {
            (1e-3, 1.0)
        } else {
            (lo * 0.9, hi * 1.1)
        };
        let n = train.len().max(2) as f64;
        let text = font_available();
        let mut builder = ChartBuilder::on(&root);
        builder.margin(20);
        if text {
            builder
                .caption("diffusion loss", ("sans-serif", 24))
                .x_label_area_size(40)
                .y_label_area_size(60);
        }
        let mut chart = builder
            .build_cartesian_2d(1f64..n, (lo..hi).log_scale())
            .map_err(|e| err(e.to_string()))?;
        let mut mesh = chart.configure_mesh();
        if text {
            mesh.x_desc("epoch").y_desc("MSE");
        } else {
            mesh.x_labels(0).y_labels(0);
        }
        mesh.draw().map_err(|e| err(e.to_string()))?;
        let train_pts = train.iter().enumerate().map(|(i, &v)| ((i + 1) as f64, v));
        let s = chart
            .draw_series(LineSeries::new(train_pts, BLUE.stroke_width(2)))
            .map_err(|e| err(e.to_string()))?;
        if text {
            s.label("train")
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE));
        }
        let orange = RGBColor(230, 120, 20);
        let val_pts: Vec<(f64, f64)> = val
            .iter()
            .enumerate()
            .filter_map(|(i, v)| v.map(|v| ((i + 1) as f64, v)))
            .collect();
        if !val_pts.is_empty() {
            let s = chart
                .draw_series(LineSeries::new(val_pts, orange.stroke_width(2)))
                .map_err(|e| err(e.to_string()))?;
            if text {
                s.label("validation (EMA)")
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], orange));
            }
        }
        if text {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| err(e.to_string()))?;
        }
        root.present().map_err(|e| err(e.to_string()))?;
    }
    let img =
        image::RgbImage::from_raw(w, h, buf).ok_or_else(|| err("pixel buffer size".into()))?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| err(e.to_string()))?;
    obstadiff_core::config::write_atomic(path, &png)?;
    Ok(())
}
