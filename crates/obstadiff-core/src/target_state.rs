//! The target state `g = (u, v, d)` (App. A.3): the centre of the target box in pixels
//! and a robust depth of the fruit's visible surface.
//!
//! `d` is the `p`-th percentile (numpy's default linear interpolation) of the valid
//! depth pixels inside the central crop of the box — `crop_fraction` of its width and of
//! its height, same centre; a pixel is inside when its centre is (see [`crate::frame`]).
//! A crop too small to contain any pixel centre uses the pixel under the box centre.
//!
//! With `target_pixels_only` (our addition; the paper counts every pixel of the crop),
//! only the crop's pixels that the index map labels target take part: leaves in front of
//! a partly hidden fruit then cannot pull `d` towards the camera. When no target pixel of
//! the crop has a valid depth, the box's target pixels are used; when none has, there is
//! no target state.

use serde::{Deserialize, Serialize};

use crate::frame::{BBox, DepthImage, IndexMap, label};
use crate::{Error, Result};

/// `(u, v)` in pixels of the RGB image, `d` in millimetres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TargetState {
    pub u: f64,
    pub v: f64,
    pub d: f64,
}

impl TargetState {
    pub fn is_finite(&self) -> bool {
        self.u.is_finite() && self.v.is_finite() && self.d.is_finite()
    }
}

/// Crop and percentile of the depth estimate (paper: central 40 %, p = 20).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TargetStateParams {
    /// Fraction of the box's width and height kept around its centre, in `(0, 1]`.
    pub crop_fraction: f64,
    /// Percentile of the valid depths, in `[0, 100]`.
    pub percentile: f64,
    /// Count only the crop's pixels labelled target (see the module docs). Off in the paper.
    pub target_pixels_only: bool,
}

impl Default for TargetStateParams {
    fn default() -> Self {
        Self {
            crop_fraction: 0.4,
            percentile: 20.0,
            target_pixels_only: false,
        }
    }
}

/// The target state of a frame, `None` when there is no box or no valid depth in the crop.
/// Errors on an invalid box (outside the image, inverted, NaN) or invalid parameters.
pub fn target_state(
    depth: &DepthImage,
    target_box: Option<&BBox>,
    params: &TargetStateParams,
) -> Result<Option<TargetState>> {
    labelled_target_state(depth, target_box, None, params)
}

/// [`target_state`] with the frame's index map, which `params.target_pixels_only` uses to
/// keep the target's own pixels; it must have the depth image's size.
pub fn labelled_target_state(
    depth: &DepthImage,
    target_box: Option<&BBox>,
    labels: Option<&IndexMap>,
    params: &TargetStateParams,
) -> Result<Option<TargetState>> {
    if !(params.crop_fraction > 0.0 && params.crop_fraction <= 1.0) {
        return Err(Error::InvalidValue(format!(
            "crop fraction must be in (0, 1], got {}",
            params.crop_fraction
        )));
    }
    if !(0.0..=100.0).contains(&params.percentile) {
        return Err(Error::InvalidValue(format!(
            "percentile must be in [0, 100], got {}",
            params.percentile
        )));
    }
    let Some(bbox) = target_box else {
        return Ok(None);
    };
    let (w, h) = depth.dimensions();
    if w == 0 || h == 0 {
        return Err(Error::Empty("depth image".into()));
    }
    bbox.validate(w, h)?;
    let (u, v) = bbox.center();
    let half_w = f64::from(bbox.width()) * params.crop_fraction / 2.0;
    let half_h = f64::from(bbox.height()) * params.crop_fraction / 2.0;
    let crop = BBox::new(
        (u - half_w) as f32,
        (v - half_h) as f32,
        (u + half_w) as f32,
        (v + half_h) as f32,
    );
    let (mut cols, mut rows) = crop.pixel_ranges();
    if cols.is_empty() {
        let c = (u.floor() as u32).min(w - 1);
        cols = c..c + 1;
    }
    if rows.is_empty() {
        let r = (v.floor() as u32).min(h - 1);
        rows = r..r + 1;
    }
    let valid = |(x, y): (u32, u32)| Some(depth.get_pixel(x, y).0[0]).filter(|&d| d != 0);
    let crop_pixels = rows.flat_map(|y| cols.clone().map(move |x| (x, y)));
    let mut values: Vec<f64> = match labels {
        Some(l) if params.target_pixels_only => {
            if l.dimensions() != (w, h) {
                return Err(Error::InvalidValue(format!(
                    "index map is {}×{}, depth image {w}×{h}",
                    l.width(),
                    l.height()
                )));
            }
            let is_target = |&(x, y): &(u32, u32)| l.get_pixel(x, y).0[0] == label::TARGET;
            let in_crop: Vec<f64> = crop_pixels
                .filter(is_target)
                .filter_map(valid)
                .map(f64::from)
                .collect();
            if in_crop.is_empty() {
                let (bx, by) = bbox.pixel_ranges();
                by.flat_map(|y| bx.clone().map(move |x| (x, y)))
                    .filter(is_target)
                    .filter_map(valid)
                    .map(f64::from)
                    .collect()
            } else {
                in_crop
            }
        }
        _ => crop_pixels.filter_map(valid).map(f64::from).collect(),
    };
    Ok(percentile(&mut values, params.percentile).map(|d| TargetState { u, v, d }))
}

/// numpy's `percentile(values, p)` with the default "linear" method; `None` if empty.
pub fn percentile(values: &mut [f64], p: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    let pos = p / 100.0 * (values.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(values.len() - 1);
    let frac = pos - lo as f64;
    Some(values[lo] + frac * (values[hi] - values[lo]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_pixels_only_ignores_leaves_in_front_of_the_fruit() {
        // 10×10 box over the whole image: the left half of the crop is a leaf at 300 mm,
        // the right half the fruit at 600 mm.
        let depth =
            DepthImage::from_fn(10, 10, |x, _| image::Luma([if x < 5 { 300 } else { 600 }]));
        let labels = IndexMap::from_fn(10, 10, |x, _| {
            image::Luma([if x < 5 {
                label::OBSTACLE
            } else {
                label::TARGET
            }])
        });
        let b = BBox::new(0.0, 0.0, 10.0, 10.0);
        let mut p = TargetStateParams {
            crop_fraction: 1.0,
            ..TargetStateParams::default()
        };
        let d = |p: &TargetStateParams, l| {
            labelled_target_state(&depth, Some(&b), l, p)
                .unwrap()
                .unwrap()
                .d
        };
        assert_eq!(d(&p, Some(&labels)), 300.0, "off: the paper's rule");
        p.target_pixels_only = true;
        assert_eq!(d(&p, Some(&labels)), 600.0);
        assert_eq!(d(&p, None), 300.0, "no index map: the whole crop");
        // The leaf covers the whole crop: the fruit pixels elsewhere in the box count.
        let crop = TargetStateParams {
            crop_fraction: 0.2,
            ..p.clone()
        };
        let leaf_centre = IndexMap::from_fn(10, 10, |x, _| {
            image::Luma([if x == 9 {
                label::TARGET
            } else {
                label::OBSTACLE
            }])
        });
        let on_leaf =
            DepthImage::from_fn(10, 10, |x, _| image::Luma([if x == 9 { 600 } else { 300 }]));
        let state = labelled_target_state(&on_leaf, Some(&b), Some(&leaf_centre), &crop).unwrap();
        assert_eq!(state.unwrap().d, 600.0);
        let no_target = IndexMap::new(10, 10);
        assert_eq!(
            labelled_target_state(&depth, Some(&b), Some(&no_target), &p).unwrap(),
            None,
            "no target pixel: no target state"
        );
        let small = IndexMap::new(5, 5);
        assert!(labelled_target_state(&depth, Some(&b), Some(&small), &p).is_err());
    }

    #[test]
    fn percentile_matches_numpy_linear() {
        // np.percentile([1, 2, 3, 4], 20) == 1.6 ; np.percentile([10], 20) == 10
        assert!((percentile(&mut [4.0, 1.0, 3.0, 2.0], 20.0).unwrap() - 1.6).abs() < 1e-12);
        assert_eq!(percentile(&mut [10.0], 20.0), Some(10.0));
        assert_eq!(percentile(&mut [], 20.0), None);
        assert_eq!(percentile(&mut [5.0, 1.0], 100.0), Some(5.0));
    }

    #[test]
    fn depth_from_central_crop_only() {
        // 10×10 box at (0,0)-(10,10): centre (5,5); 40 % crop = [3,7)×[3,7), 16 pixels.
        let mut depth = DepthImage::from_pixel(20, 20, image::Luma([50]));
        for y in 3..7 {
            for x in 3..7 {
                depth.put_pixel(
                    x,
                    y,
                    image::Luma([(100 + 10 * (y - 3) * 4 + 10 * (x - 3)) as u16]),
                );
            }
        }
        depth.put_pixel(3, 3, image::Luma([0])); // invalid pixel is skipped
        let g = target_state(
            &depth,
            Some(&BBox::new(0.0, 0.0, 10.0, 10.0)),
            &TargetStateParams::default(),
        )
        .unwrap()
        .unwrap();
        assert_eq!((g.u, g.v), (5.0, 5.0));
        // Valid values 110..=250 step 10 (15 values); p20 at position 2.8 → 130 + 0.8·10.
        assert!((g.d - 138.0).abs() < 1e-9, "{}", g.d);
    }

    #[test]
    fn none_without_box_or_valid_depth() {
        let depth = DepthImage::new(8, 8);
        let p = TargetStateParams::default();
        assert_eq!(target_state(&depth, None, &p).unwrap(), None);
        assert_eq!(
            target_state(&depth, Some(&BBox::new(0.0, 0.0, 8.0, 8.0)), &p).unwrap(),
            None
        );
    }

    #[test]
    fn tiny_box_uses_centre_pixel() {
        let mut depth = DepthImage::new(8, 8);
        depth.put_pixel(4, 2, image::Luma([321]));
        let g = target_state(
            &depth,
            Some(&BBox::new(4.0, 2.0, 5.0, 3.0)),
            &TargetStateParams::default(),
        )
        .unwrap()
        .unwrap();
        assert_eq!((g.u, g.v, g.d), (4.5, 2.5, 321.0));
    }

    #[test]
    fn bad_box_or_params_are_errors() {
        let depth = DepthImage::new(8, 8);
        let p = TargetStateParams::default();
        assert!(target_state(&depth, Some(&BBox::new(0.0, 0.0, 9.0, 8.0)), &p).is_err());
        assert!(target_state(&depth, Some(&BBox::new(f32::NAN, 0.0, 1.0, 1.0)), &p).is_err());
        let bad = TargetStateParams {
            crop_fraction: 0.0,
            ..TargetStateParams::default()
        };
        assert!(target_state(&depth, None, &bad).is_err());
    }
}
