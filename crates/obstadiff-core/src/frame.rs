//! Image types of an aligned RGB-D frame, the semantic index map and bounding boxes.
//!
//! Pixel coordinates are continuous: pixel `(i, j)` covers `[i, i+1) × [j, j+1)`, so its
//! centre is `(i + 0.5, j + 0.5)` and a box `[x1, y1, x2, y2]` contains the pixels whose
//! centres lie in `[x1, x2) × [y1, y2)`.

use std::path::Path;

use image::{ImageBuffer, Luma};
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Colour image, `u8` RGB, row-major H×W×3.
pub type RgbImage = image::RgbImage;
/// Depth aligned to colour, `u16` millimetres, `0` = invalid.
pub type DepthImage = ImageBuffer<Luma<u16>, Vec<u16>>;
/// Semantic index map, one [`label`] per pixel.
pub type IndexMap = image::GrayImage;

/// The three classes of the TOB representation (App. A.1).
pub mod label {
    pub const BACKGROUND: u8 = 0;
    pub const OBSTACLE: u8 = 1;
    pub const TARGET: u8 = 2;
}

/// An axis-aligned box `[x1, y1, x2, y2]` in pixel coordinates of its image.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "[f32; 4]", into = "[f32; 4]")]
pub struct BBox {
    pub x1: f32,
    pub y1: f32,
    pub x2: f32,
    pub y2: f32,
}

impl From<[f32; 4]> for BBox {
    fn from(b: [f32; 4]) -> Self {
        BBox::new(b[0], b[1], b[2], b[3])
    }
}

impl From<BBox> for [f32; 4] {
    fn from(b: BBox) -> Self {
        b.to_array()
    }
}

impl BBox {
    pub fn new(x1: f32, y1: f32, x2: f32, y2: f32) -> Self {
        Self { x1, y1, x2, y2 }
    }

    pub fn to_array(&self) -> [f32; 4] {
        [self.x1, self.y1, self.x2, self.y2]
    }

    /// Centre `(u, v)` in pixels.
    pub fn center(&self) -> (f64, f64) {
        (
            (f64::from(self.x1) + f64::from(self.x2)) / 2.0,
            (f64::from(self.y1) + f64::from(self.y2)) / 2.0,
        )
    }

    pub fn width(&self) -> f32 {
        self.x2 - self.x1
    }

    pub fn height(&self) -> f32 {
        self.y2 - self.y1
    }

    /// Checks that the box is finite, not inverted, and inside a `width × height` image.
    pub fn validate(&self, width: u32, height: u32) -> Result<()> {
        let err = |reason| Error::InvalidBox {
            bbox: self.to_array(),
            width,
            height,
            reason,
        };
        if !self.to_array().iter().all(|v| v.is_finite()) {
            return Err(err("a coordinate is not finite"));
        }
        if self.x2 <= self.x1 || self.y2 <= self.y1 {
            return Err(err("x2 must exceed x1 and y2 must exceed y1"));
        }
        if self.x1 < 0.0 || self.y1 < 0.0 || self.x2 > width as f32 || self.y2 > height as f32 {
            return Err(err("the box reaches outside the image"));
        }
        Ok(())
    }

    /// The box cut to a `width × height` image; `None` if nothing of it is inside.
    pub fn clipped(&self, width: u32, height: u32) -> Option<BBox> {
        let b = BBox::new(
            self.x1.max(0.0),
            self.y1.max(0.0),
            self.x2.min(width as f32),
            self.y2.min(height as f32),
        );
        (b.x2 > b.x1 && b.y2 > b.y1).then_some(b)
    }

    /// Pixel columns and rows whose centres lie inside the box: `(i0..i1, j0..j1)`.
    pub fn pixel_ranges(&self) -> (std::ops::Range<u32>, std::ops::Range<u32>) {
        (
            centre_range(self.x1, self.x2),
            centre_range(self.y1, self.y2),
        )
    }
}

/// Integers `i ≥ 0` with `a ≤ i + 0.5 < b`.
fn centre_range(a: f32, b: f32) -> std::ops::Range<u32> {
    let lo = (a - 0.5).ceil().max(0.0) as u32;
    let hi = (b - 0.5).ceil().max(0.0) as u32;
    lo..hi.max(lo)
}

/// Fails unless two images have the same size.
pub fn check_same_size(what: &str, (w, h): (u32, u32), (ew, eh): (u32, u32)) -> Result<()> {
    if (w, h) != (ew, eh) {
        return Err(Error::shape(what, format!("{ew}×{eh}"), format!("{w}×{h}")));
    }
    Ok(())
}

/// Reads a colour PNG (any colour type is converted to RGB).
pub fn read_rgb(path: &Path) -> Result<RgbImage> {
    let img = open(path)?;
    Ok(img.to_rgb8())
}

/// Reads a 16-bit single-channel depth PNG in millimetres.
pub fn read_depth(path: &Path) -> Result<DepthImage> {
    match open(path)? {
        image::DynamicImage::ImageLuma16(d) => Ok(d),
        other => Err(Error::parse(
            path,
            format!(
                "depth must be a 16-bit single-channel PNG in millimetres, got {:?}",
                other.color()
            ),
        )),
    }
}

/// Reads an 8-bit single-channel mask or index map (other colour types are converted).
pub fn read_gray(path: &Path) -> Result<image::GrayImage> {
    Ok(open(path)?.to_luma8())
}

fn open(path: &Path) -> Result<image::DynamicImage> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    image::load_from_memory(&bytes).map_err(|e| Error::parse(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixel_ranges_follow_centres() {
        let b = BBox::new(10.0, 20.0, 20.0, 24.0);
        assert_eq!(b.pixel_ranges(), (10..20, 20..24));
        // A box covering only part of pixel 3's footprint but not its centre.
        let b = BBox::new(3.6, 0.0, 5.4, 1.0);
        assert_eq!(b.pixel_ranges().0, 4..5);
        assert_eq!(b.center(), (4.5, 0.5));
    }

    #[test]
    fn validation_rejects_bad_boxes() {
        assert!(BBox::new(0.0, 0.0, 640.0, 480.0).validate(640, 480).is_ok());
        for b in [
            BBox::new(5.0, 0.0, 4.0, 10.0),
            BBox::new(-1.0, 0.0, 4.0, 10.0),
            BBox::new(0.0, 0.0, 641.0, 10.0),
            BBox::new(f32::NAN, 0.0, 4.0, 10.0),
        ] {
            assert!(matches!(
                b.validate(640, 480),
                Err(Error::InvalidBox { .. })
            ));
        }
        assert_eq!(
            BBox::new(-5.0, 2.0, 10.0, 500.0).clipped(640, 480),
            Some(BBox::new(0.0, 2.0, 10.0, 480.0))
        );
        assert_eq!(BBox::new(700.0, 2.0, 710.0, 5.0).clipped(640, 480), None);
    }

    #[test]
    fn unreadable_files_name_the_file() {
        let e = read_rgb(Path::new("/nonexistent/rgb.png")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/rgb.png"));
        let dir = std::env::temp_dir().join("obstadiff-frame-test");
        std::fs::create_dir_all(&dir).unwrap();
        let bad = dir.join("bad.png");
        std::fs::write(&bad, b"not a png").unwrap();
        let e = read_depth(&bad).unwrap_err();
        assert!(matches!(e, Error::Parse { .. }) && e.to_string().contains("bad.png"));
        let rgb = dir.join("rgb.png");
        RgbImage::new(4, 4).save(&rgb).unwrap();
        assert!(read_depth(&rgb).unwrap_err().to_string().contains("16-bit"));
    }
}
