//! The detector of the simulated robot: ground truth through an error model, standing
//! in for the paper's fine-tuned YOLOv8s-Worldv2 + MobileSAM (App. A.1).
//!
//! Per frame, from the ground-truth index map:
//! - the target box is the bounding box of the *visible* fruit pixels (so leaves that
//!   occlude the fruit shrink or split it, as they would for a real detector); with
//!   probability `miss_rate` — `novel_miss_rate` for the unseen green varieties — or when
//!   no fruit pixel is visible, the target is missed;
//! - each box edge moves by Gaussian jitter of `box_jitter_px` (`novel_box_jitter_px`);
//! - the target mask is the visible fruit pixels inside the jittered box (MobileSAM
//!   prompted with the box segments the fruit, not the leaves in front of it);
//! - the obstacle mask is the obstacle pixels, eroded or dilated by a radius drawn
//!   uniformly from `−mask_morph_px ..= mask_morph_px` (MobileSAM's ragged borders);
//! - with probability `spurious_rate` a spurious obstacle blob of radius
//!   `spurious_radius_px` appears at a random place.
//!
//! Pixel sizes are given for a 640-pixel-wide frame and scale with the frame width.
//! Randomness comes from a seed; [`Detector::reset`] restarts it, so an episode's
//! detections are reproducible.

use obstadiff_core::BBox;
use obstadiff_core::detection::{Detection, Detections};
use obstadiff_core::env::{Detector, Observation};
use obstadiff_core::frame::{IndexMap, label};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::SimError;
use crate::render::label_box;

/// Error rates of the simulated detector: the `[detector]` section of a preset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorConfig {
    /// Probability of missing the (purple, trained-on) target in a frame. 0.02.
    pub miss_rate: f64,
    /// The same for the unseen green varieties. 0.08.
    pub novel_miss_rate: f64,
    /// σ of each target-box edge, pixels at 640 px width. 2.
    pub box_jitter_px: f64,
    /// The same for the unseen varieties. 4.
    pub novel_box_jitter_px: f64,
    /// Largest erosion/dilation radius of the obstacle mask, pixels at 640 px. 2.
    pub mask_morph_px: f64,
    /// Probability of one spurious obstacle blob per frame. 0.05.
    pub spurious_rate: f64,
    /// Radius of a spurious blob, pixels at 640 px. 12.
    pub spurious_radius_px: f64,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            miss_rate: 0.02,
            novel_miss_rate: 0.08,
            box_jitter_px: 2.0,
            novel_box_jitter_px: 4.0,
            mask_morph_px: 2.0,
            spurious_rate: 0.05,
            spurious_radius_px: 12.0,
        }
    }
}

impl DetectorConfig {
    /// A detector that reports the ground truth exactly.
    pub fn perfect() -> Self {
        Self {
            miss_rate: 0.0,
            novel_miss_rate: 0.0,
            box_jitter_px: 0.0,
            novel_box_jitter_px: 0.0,
            mask_morph_px: 0.0,
            spurious_rate: 0.0,
            spurious_radius_px: 0.0,
        }
    }

    pub fn validate(&self) -> Result<(), SimError> {
        let rates = [self.miss_rate, self.novel_miss_rate, self.spurious_rate];
        if !rates.iter().all(|r| (0.0..=1.0).contains(r)) {
            return Err(SimError::Config(
                "detector miss and spurious rates must lie in [0, 1]".into(),
            ));
        }
        let sizes = [
            self.box_jitter_px,
            self.novel_box_jitter_px,
            self.mask_morph_px,
            self.spurious_radius_px,
        ];
        if !sizes.iter().all(|s| s.is_finite() && *s >= 0.0) {
            return Err(SimError::Config(
                "detector pixel sizes must be finite and non-negative".into(),
            ));
        }
        Ok(())
    }
}

/// Ground truth through [`DetectorConfig`]'s error model.
#[derive(Clone, Debug)]
pub struct SimDetector {
    config: DetectorConfig,
    novel_target: bool,
    seed: u64,
    rng: ChaCha8Rng,
}

impl SimDetector {
    /// `novel_target`: the trial's fruit is a variety the detector was not tuned on.
    pub fn new(config: DetectorConfig, novel_target: bool, seed: u64) -> Result<Self, SimError> {
        config.validate()?;
        Ok(Self {
            config,
            novel_target,
            seed,
            rng: ChaCha8Rng::seed_from_u64(seed),
        })
    }

    fn target(&mut self, seg: &IndexMap, scale: f64) -> Option<Detection> {
        let c = &self.config;
        let (miss, jitter) = if self.novel_target {
            (c.novel_miss_rate, c.novel_box_jitter_px)
        } else {
            (c.miss_rate, c.box_jitter_px)
        };
        let visible = label_box(seg, label::TARGET)?;
        if self.rng.random_bool(miss) {
            return None;
        }
        let mut edges = visible.to_array();
        if jitter > 0.0 {
            let normal = Normal::new(0.0, jitter * scale).ok()?;
            for e in &mut edges {
                *e += normal.sample(&mut self.rng) as f32;
            }
        }
        let [x1, y1, x2, y2] = edges;
        let bbox = BBox::new(x1.min(x2), y1.min(y2), x1.max(x2), y1.max(y2));
        let bbox = bbox.clipped(seg.width(), seg.height())?;
        let (cols, rows) = bbox.pixel_ranges();
        let mask = IndexMap::from_fn(seg.width(), seg.height(), |x, y| {
            let inside = cols.contains(&x) && rows.contains(&y);
            image::Luma([u8::from(inside && seg.get_pixel(x, y).0[0] == label::TARGET) * 255])
        });
        Some(Detection {
            bbox,
            mask: Some(mask),
            score: 1.0,
        })
    }

    fn obstacles(&mut self, seg: &IndexMap, scale: f64) -> Option<Detection> {
        let (w, h) = seg.dimensions();
        let mut mask = IndexMap::from_fn(w, h, |x, y| {
            image::Luma([u8::from(seg.get_pixel(x, y).0[0] == label::OBSTACLE) * 255])
        });
        let max_r = (self.config.mask_morph_px * scale).round() as i64;
        if max_r > 0 {
            let r = self.rng.random_range(-max_r..=max_r);
            morph(&mut mask, r);
        }
        if self.rng.random_bool(self.config.spurious_rate) {
            let r = (self.config.spurious_radius_px * scale).max(1.0);
            let cx = self.rng.random_range(0.0..f64::from(w));
            let cy = self.rng.random_range(0.0..f64::from(h));
            for (x, y, p) in mask.enumerate_pixels_mut() {
                if (f64::from(x) + 0.5 - cx).hypot(f64::from(y) + 0.5 - cy) <= r {
                    p.0[0] = 255;
                }
            }
        }
        let bbox = label_box(&mask, 255)?;
        Some(Detection {
            bbox,
            mask: Some(mask),
            score: 1.0,
        })
    }
}

impl Detector for SimDetector {
    type Error = SimError;

    fn detect(&mut self, obs: &Observation) -> Result<Detections, SimError> {
        let seg = obs.seg.as_ref().ok_or_else(|| {
            SimError::Config("the simulated detector needs the ground-truth index map".into())
        })?;
        let scale = f64::from(seg.width()) / 640.0;
        let target = self.target(seg, scale);
        let obstacles = self.obstacles(seg, scale).into_iter().collect();
        Ok(Detections { target, obstacles })
    }

    fn reset(&mut self) {
        self.rng = ChaCha8Rng::seed_from_u64(self.seed);
    }
}

/// Dilates (`r > 0`) or erodes (`r < 0`) a binary mask with a `(2|r|+1)²` square.
fn morph(mask: &mut IndexMap, r: i64) {
    let (w, h) = (i64::from(mask.width()), i64::from(mask.height()));
    let dilate = r > 0;
    let r = r.abs();
    let pass = |src: &IndexMap, horizontal: bool| {
        IndexMap::from_fn(src.width(), src.height(), |x, y| {
            let (x, y) = (i64::from(x), i64::from(y));
            let mut any = false;
            let mut all = true;
            for d in -r..=r {
                let (sx, sy) = if horizontal { (x + d, y) } else { (x, y + d) };
                // Outside the frame counts as background for dilation and foreground for
                // erosion, so borders neither grow nor shrink masks spuriously.
                let set = if (0..w).contains(&sx) && (0..h).contains(&sy) {
                    src.get_pixel(sx as u32, sy as u32).0[0] != 0
                } else {
                    !dilate
                };
                any |= set;
                all &= set;
            }
            image::Luma([u8::from(if dilate { any } else { all }) * 255])
        })
    };
    let horizontal = pass(mask, true);
    *mask = pass(&horizontal, false);
}

#[cfg(test)]
mod tests {
    use super::*;
    use obstadiff_core::{DepthImage, Pose, RgbImage};

    fn observation(seg: IndexMap) -> Observation {
        let (w, h) = seg.dimensions();
        Observation {
            rgb: RgbImage::new(w, h),
            depth: DepthImage::new(w, h),
            seg: Some(seg),
            target_box: None,
            ee_pose: Pose::IDENTITY,
            joints: Vec::new(),
            time: 0.0,
        }
    }

    /// Target at columns 10..20, rows 5..15; obstacle at columns 30..40, rows 0..20.
    fn scene() -> IndexMap {
        IndexMap::from_fn(64, 48, |x, y| {
            image::Luma([if (10..20).contains(&x) && (5..15).contains(&y) {
                label::TARGET
            } else if (30..40).contains(&x) && y < 20 {
                label::OBSTACLE
            } else {
                label::BACKGROUND
            }])
        })
    }

    #[test]
    fn perfect_detector_reproduces_ground_truth() {
        let mut d = SimDetector::new(DetectorConfig::perfect(), false, 1).unwrap();
        let seg = scene();
        let dets = d.detect(&observation(seg.clone())).unwrap();
        assert_eq!(
            dets.target.as_ref().unwrap().bbox,
            BBox::new(10.0, 5.0, 20.0, 15.0)
        );
        assert_eq!(dets.index_map(64, 48).unwrap(), seg);
    }

    #[test]
    fn target_mask_leaves_out_the_leaf_in_front_of_the_fruit() {
        let mut d = SimDetector::new(DetectorConfig::perfect(), false, 1).unwrap();
        // A leaf over columns 13..16 splits the fruit: the box spans both halves.
        let mut seg = scene();
        for y in 0..20 {
            for x in 13..16 {
                seg.put_pixel(x, y, image::Luma([label::OBSTACLE]));
            }
        }
        let dets = d.detect(&observation(seg.clone())).unwrap();
        let target = dets.target.unwrap();
        assert_eq!(target.bbox, BBox::new(10.0, 5.0, 20.0, 15.0));
        let mask = target.mask.unwrap();
        let masked = |x, y| mask.get_pixel(x, y).0[0] != 0;
        assert!(masked(11, 6) && masked(18, 14));
        assert!(!masked(14, 10), "the leaf is not the fruit");
        assert_eq!(mask.pixels().filter(|p| p.0[0] != 0).count(), 70);
    }

    #[test]
    fn missing_fruit_or_certain_miss_gives_no_target() {
        let mut d = SimDetector::new(DetectorConfig::perfect(), false, 1).unwrap();
        let empty = IndexMap::new(16, 16);
        assert!(d.detect(&observation(empty)).unwrap().target.is_none());
        let always_miss = DetectorConfig {
            novel_miss_rate: 1.0,
            ..DetectorConfig::perfect()
        };
        let mut novel = SimDetector::new(always_miss.clone(), true, 1).unwrap();
        assert!(
            novel
                .detect(&observation(scene()))
                .unwrap()
                .target
                .is_none()
        );
        // The purple target is unaffected by the novel-variety rate.
        let mut trained = SimDetector::new(always_miss, false, 1).unwrap();
        assert!(
            trained
                .detect(&observation(scene()))
                .unwrap()
                .target
                .is_some()
        );
    }

    #[test]
    fn novel_varieties_are_missed_more_often() {
        let cfg = DetectorConfig::default();
        let count = |novel| {
            let mut d = SimDetector::new(cfg.clone(), novel, 7).unwrap();
            let obs = observation(scene());
            (0..2000)
                .filter(|_| d.detect(&obs).unwrap().target.is_none())
                .count()
        };
        let (trained, novel) = (count(false), count(true));
        // Expected 40 and 160 misses of 2000.
        assert!((20..70).contains(&trained), "{trained}");
        assert!((120..210).contains(&novel), "{novel}");
    }

    #[test]
    fn morphology_grows_and_shrinks_masks() {
        let mut m = IndexMap::new(9, 9);
        m.put_pixel(4, 4, image::Luma([255]));
        morph(&mut m, 1);
        assert_eq!(m.iter().filter(|&&v| v != 0).count(), 9);
        morph(&mut m, -1);
        assert_eq!(m.iter().filter(|&&v| v != 0).count(), 1);
        // A full mask stays full under erosion (borders count as foreground).
        let mut full = IndexMap::from_pixel(5, 5, image::Luma([255]));
        morph(&mut full, -2);
        assert!(full.iter().all(|&v| v != 0));
    }

    #[test]
    fn reset_makes_detections_reproducible_and_bad_config_is_rejected() {
        let mut d = SimDetector::new(DetectorConfig::default(), true, 3).unwrap();
        let obs = observation(scene());
        let a: Vec<_> = (0..5).map(|_| d.detect(&obs).unwrap()).collect();
        d.reset();
        let b: Vec<_> = (0..5).map(|_| d.detect(&obs).unwrap()).collect();
        assert_eq!(a, b);
        let bad = DetectorConfig {
            miss_rate: 1.5,
            ..DetectorConfig::default()
        };
        assert!(SimDetector::new(bad, false, 0).is_err());
        let mut no_seg = observation(scene());
        no_seg.seg = None;
        assert!(d.detect(&no_seg).is_err());
    }
}
