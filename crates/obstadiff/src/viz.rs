//! Pictures people look at: the TOB panel of the paper's Fig. 6, label and depth
//! colourings, boxes. Plain RGB images; callers save them as PNG.
//!
//! Panel layout (3 × 2 tiles at the TOB resolution, 4 px gaps):
//! `RGB + target box | index map | background mask`
//! `obstacle mask    | target mask | normalised depth`.

use image::{Rgb, RgbImage, imageops};
use obstadiff_core::frame::{DepthImage, IndexMap, label};
use obstadiff_core::{BBox, Tob};

/// Colours of the three labels: background grey, obstacle green, target magenta.
pub fn label_color(l: u8) -> Rgb<u8> {
    match l {
        label::BACKGROUND => Rgb([70, 70, 80]),
        label::OBSTACLE => Rgb([40, 190, 70]),
        label::TARGET => Rgb([235, 40, 190]),
        _ => Rgb([255, 255, 0]),
    }
}

/// The index map in label colours.
pub fn index_map_image(seg: &IndexMap) -> RgbImage {
    RgbImage::from_fn(seg.width(), seg.height(), |x, y| {
        label_color(seg.get_pixel(x, y).0[0])
    })
}

/// Turbo-like colour of `t ∈ [0, 1]` (Google's polynomial fit of the turbo map).
pub fn turbo(t: f32) -> Rgb<u8> {
    let t = t.clamp(0.0, 1.0);
    let poly = |c: [f32; 6]| {
        let v = c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))));
        (v.clamp(0.0, 1.0) * 255.0).round() as u8
    };
    Rgb([
        poly([
            0.135_721_2,
            4.615_392_6,
            -42.660_324,
            132.131_08,
            -152.942_4,
            59.286_38,
        ]),
        poly([
            0.091_402_61,
            2.194_188_4,
            4.842_966_6,
            -14.185_033,
            4.277_298_6,
            2.829_566,
        ]),
        poly([
            0.106_673_3,
            12.641_946,
            -60.582_05,
            110.362_76,
            -89.903_11,
            27.348_25,
        ]),
    ])
}

/// A normalised depth channel (`0` = invalid, drawn black) in turbo colours.
pub fn depth_norm_image(channel: &[f32], width: u32, height: u32) -> RgbImage {
    RgbImage::from_fn(width, height, |x, y| {
        let d = channel[(y * width + x) as usize];
        if d <= 0.0 { Rgb([0, 0, 0]) } else { turbo(d) }
    })
}

/// A millimetre depth image in turbo colours over `[0, max_mm]`, invalid black.
pub fn depth_color(depth: &DepthImage, max_mm: f32) -> RgbImage {
    RgbImage::from_fn(depth.width(), depth.height(), |x, y| {
        let d = depth.get_pixel(x, y).0[0];
        if d == 0 {
            Rgb([0, 0, 0])
        } else {
            turbo(f32::from(d) / max_mm)
        }
    })
}

/// A binary mask channel, white where set.
pub fn mask_image(channel: &[f32], width: u32, height: u32) -> RgbImage {
    RgbImage::from_fn(width, height, |x, y| {
        let v = (channel[(y * width + x) as usize].clamp(0.0, 1.0) * 255.0) as u8;
        Rgb([v, v, v])
    })
}

/// Draws the outline of `bbox` (in the image's pixel coordinates).
pub fn draw_box(img: &mut RgbImage, bbox: &BBox, color: Rgb<u8>, thickness: u32) {
    let Some(b) = bbox.clipped(img.width(), img.height()) else {
        return;
    };
    let (cols, rows) = b.pixel_ranges();
    if cols.is_empty() || rows.is_empty() {
        return;
    }
    let (x0, x1, y0, y1) = (cols.start, cols.end - 1, rows.start, rows.end - 1);
    for t in 0..thickness {
        for x in x0..=x1 {
            for y in [y0.saturating_add(t).min(y1), y1.saturating_sub(t).max(y0)] {
                img.put_pixel(x, y, color);
            }
        }
        for y in y0..=y1 {
            for x in [x0.saturating_add(t).min(x1), x1.saturating_sub(t).max(x0)] {
                img.put_pixel(x, y, color);
            }
        }
    }
}

/// The Fig. 6 panel: RGB with the target box, index map, the three masks, depth.
pub fn tob_panel(rgb: &RgbImage, seg: &IndexMap, tob: &Tob, target_box: Option<&BBox>) -> RgbImage {
    let (w, h) = (tob.width, tob.height);
    let mut rgb_boxed = rgb.clone();
    if let Some(b) = target_box {
        let t = (rgb.width() / 160).max(1);
        draw_box(&mut rgb_boxed, b, Rgb([255, 230, 0]), t);
    }
    let tiles = [
        imageops::resize(&rgb_boxed, w, h, imageops::FilterType::Triangle),
        imageops::resize(&index_map_image(seg), w, h, imageops::FilterType::Nearest),
        mask_image(tob.channel(0), w, h),
        mask_image(tob.channel(1), w, h),
        mask_image(tob.channel(2), w, h),
        depth_norm_image(tob.channel(3), w, h),
    ];
    let gap = 4;
    let mut panel = RgbImage::from_pixel(3 * w + 4 * gap, 2 * h + 3 * gap, Rgb([255, 255, 255]));
    for (i, tile) in tiles.iter().enumerate() {
        let (col, row) = (i as u32 % 3, i as u32 / 3);
        imageops::replace(
            &mut panel,
            tile,
            i64::from(gap + col * (w + gap)),
            i64::from(gap + row * (h + gap)),
        );
    }
    panel
}

#[cfg(test)]
mod tests {
    use super::*;
    use obstadiff_core::{TobParams, build_tob};

    #[test]
    fn panel_has_six_tiles_and_box_is_drawn() {
        let seg = IndexMap::from_fn(8, 6, |x, _| image::Luma([(x % 3) as u8]));
        let depth = DepthImage::from_pixel(8, 6, image::Luma([500]));
        let params = TobParams {
            height: 6,
            width: 8,
            depth_scale_mm: 1000.0,
        };
        let tob = build_tob(&seg, &depth, &params).unwrap();
        let rgb = RgbImage::new(8, 6);
        let panel = tob_panel(&rgb, &seg, &tob, Some(&BBox::new(1.0, 1.0, 5.0, 4.0)));
        assert_eq!(panel.dimensions(), (3 * 8 + 16, 2 * 6 + 12));
        // Target-mask tile (row 1, col 1): column 2 of the map is label 2 → white.
        let (x0, y0) = (4 + 8 + 4, 4 + 6 + 4);
        assert_eq!(panel.get_pixel(x0 + 2, y0 + 1), &Rgb([255, 255, 255]));
        assert_eq!(panel.get_pixel(x0, y0 + 1), &Rgb([0, 0, 0]));
        let mut boxed = RgbImage::new(8, 6);
        draw_box(
            &mut boxed,
            &BBox::new(1.0, 1.0, 5.0, 4.0),
            Rgb([9, 9, 9]),
            1,
        );
        assert_eq!(boxed.get_pixel(1, 1), &Rgb([9, 9, 9]));
        assert_eq!(boxed.get_pixel(2, 2), &Rgb([0, 0, 0]));
        assert_eq!(boxed.get_pixel(4, 3), &Rgb([9, 9, 9]));
    }

    #[test]
    fn turbo_spans_blue_to_red() {
        let lo = turbo(0.15);
        let hi = turbo(0.85);
        assert!(lo.0[2] > lo.0[0]);
        assert!(hi.0[0] > hi.0[2]);
    }
}
