//! The target–obstacle–background observation (§3.2, App. A.1):
//! `x = [m_bg; m_obs; m_tar; d̄] ∈ [0,1]^{4×Ho×Wo}`.
//!
//! Resizing rules (the paper does not state them; these follow OpenCV, which the ROS
//! pipeline of the paper uses):
//! - masks: nearest neighbour, output pixel `i` samples source pixel `⌊i · S/O⌋`
//!   (`cv2.INTER_NEAREST`), so every output pixel has exactly one label and the three
//!   masks sum to 1;
//! - depth: each output pixel is the mean of the *valid* source pixels in its footprint
//!   (an area average that ignores zeros), and 0 when none is valid — invalid pixels
//!   never pull a valid depth towards 0, and a hole stays a hole only where the whole
//!   footprint is invalid. Upscaling falls back to the covering pixel.
//! - normalised depth `d̄ = min(d / D, 1)`, `D = 1000 mm` by default, invalid → 0.

use serde::{Deserialize, Serialize};

use crate::frame::{DepthImage, IndexMap, check_same_size, label};
use crate::{Error, Result};

/// Policy input resolution and depth scale.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TobParams {
    /// Output height `Ho` (paper: 240).
    pub height: u32,
    /// Output width `Wo` (paper: 320).
    pub width: u32,
    /// Depth normalisation scale `D` in millimetres (paper: 1000).
    pub depth_scale_mm: f32,
}

impl Default for TobParams {
    fn default() -> Self {
        Self {
            height: 240,
            width: 320,
            depth_scale_mm: 1000.0,
        }
    }
}

impl TobParams {
    fn validate(&self) -> Result<()> {
        if self.height == 0 || self.width == 0 {
            return Err(Error::InvalidValue(format!(
                "TOB resolution must be positive, got {}×{}",
                self.width, self.height
            )));
        }
        if !(self.depth_scale_mm.is_finite() && self.depth_scale_mm > 0.0) {
            return Err(Error::InvalidValue(format!(
                "depth scale must be a positive number of millimetres, got {}",
                self.depth_scale_mm
            )));
        }
        Ok(())
    }
}

/// A TOB observation: 4 channels × `height` × `width`, channel-major, all in `[0, 1]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Tob {
    pub height: u32,
    pub width: u32,
    /// `[bg, obstacle, target, depth]`, each `height × width`, row-major.
    pub data: Vec<f32>,
}

impl Tob {
    /// Number of channels.
    pub const CHANNELS: usize = 4;
    /// Channel names in order, as `cam4` in the paper.
    pub const CHANNEL_NAMES: [&'static str; 4] =
        ["bg_mask", "obst_mask", "plant_mask", "depth_norm"];

    /// One channel as a `height × width` row-major slice.
    pub fn channel(&self, c: usize) -> &[f32] {
        let n = (self.height * self.width) as usize;
        &self.data[c * n..(c + 1) * n]
    }

    /// Shape `[4, height, width]`.
    pub fn shape(&self) -> [usize; 3] {
        [Self::CHANNELS, self.height as usize, self.width as usize]
    }
}

/// Builds the TOB tensor from an index map and the depth aligned to it.
pub fn build_tob(seg: &IndexMap, depth: &DepthImage, params: &TobParams) -> Result<Tob> {
    params.validate()?;
    if seg.width() == 0 || seg.height() == 0 {
        return Err(Error::Empty("index map".into()));
    }
    check_same_size("depth image", depth.dimensions(), seg.dimensions())?;
    let (ow, oh) = (params.width as usize, params.height as usize);
    let n = ow * oh;
    let mut data = vec![0.0f32; 4 * n];
    let seg_small = resize_nearest(seg, params.width, params.height);
    for (i, &l) in seg_small.as_raw().iter().enumerate() {
        let c = match l {
            label::BACKGROUND => 0,
            label::OBSTACLE => 1,
            label::TARGET => 2,
            other => {
                return Err(Error::InvalidValue(format!(
                    "index map holds label {other}; only 0 (background), 1 (obstacle), 2 (target) exist"
                )));
            }
        };
        data[c * n + i] = 1.0;
    }
    let depth_small = resize_depth(depth, params.width, params.height);
    let scale = params.depth_scale_mm;
    for (dst, &d) in data[3 * n..].iter_mut().zip(depth_small.as_raw()) {
        *dst = if d == 0 {
            0.0
        } else {
            (f32::from(d) / scale).min(1.0)
        };
    }
    Ok(Tob {
        height: params.height,
        width: params.width,
        data,
    })
}

/// `⌊i · src / dst⌋`, the source index of output index `i` (OpenCV nearest).
fn nearest_src(i: u32, src: u32, dst: u32) -> u32 {
    ((u64::from(i) * u64::from(src)) / u64::from(dst)) as u32
}

/// Nearest-neighbour resize of a label or mask image.
pub fn resize_nearest(img: &IndexMap, width: u32, height: u32) -> IndexMap {
    if img.dimensions() == (width, height) {
        return img.clone();
    }
    let (sw, sh) = img.dimensions();
    let cols: Vec<u32> = (0..width).map(|x| nearest_src(x, sw, width)).collect();
    IndexMap::from_fn(width, height, |x, y| {
        let sy = nearest_src(y, sh, height);
        *img.get_pixel(cols[x as usize], sy)
    })
}

/// Resize of a depth image that averages only valid (non-zero) pixels of each footprint.
pub fn resize_depth(depth: &DepthImage, width: u32, height: u32) -> DepthImage {
    if depth.dimensions() == (width, height) {
        return depth.clone();
    }
    let (sw, sh) = depth.dimensions();
    let footprint = |i: u32, src: u32, dst: u32| {
        let lo = nearest_src(i, src, dst);
        let hi = ((u64::from(i + 1) * u64::from(src)).div_ceil(u64::from(dst)) as u32).max(lo + 1);
        lo..hi.min(src)
    };
    let cols: Vec<_> = (0..width).map(|x| footprint(x, sw, width)).collect();
    DepthImage::from_fn(width, height, |x, y| {
        let (mut sum, mut count) = (0u64, 0u64);
        for sy in footprint(y, sh, height) {
            for sx in cols[x as usize].clone() {
                let d = depth.get_pixel(sx, sy).0[0];
                if d != 0 {
                    sum += u64::from(d);
                    count += 1;
                }
            }
        }
        let mean = (sum + count / 2).checked_div(count).unwrap_or(0);
        image::Luma([mean as u16])
    })
}

/// Temporal hole filling of invalid depth (App. A.1, "temporally hole-filled in the depth
/// callback"): an invalid pixel takes the last valid value seen at that pixel, for at
/// most `max_age` consecutive frames; older holes stay invalid.
#[derive(Clone, Debug)]
pub struct DepthHoleFiller {
    max_age: u32,
    size: Option<(u32, u32)>,
    last: Vec<u16>,
    age: Vec<u32>,
}

impl DepthHoleFiller {
    pub fn new(max_age: u32) -> Self {
        Self {
            max_age,
            size: None,
            last: Vec::new(),
            age: Vec::new(),
        }
    }

    /// Forgets all remembered depth (call at the start of an episode).
    pub fn reset(&mut self) {
        self.size = None;
        self.last.clear();
        self.age.clear();
    }

    /// Fills the holes of `depth` in place and remembers its valid pixels.
    /// A frame of another size than the previous ones is an error.
    pub fn fill(&mut self, depth: &mut DepthImage) -> Result<()> {
        let dims = depth.dimensions();
        match self.size {
            None => {
                let n = (dims.0 * dims.1) as usize;
                self.size = Some(dims);
                self.last = vec![0; n];
                self.age = vec![u32::MAX; n];
            }
            Some(s) => check_same_size("depth frame for hole filling", dims, s)?,
        }
        for ((d, last), age) in depth
            .iter_mut()
            .zip(self.last.iter_mut())
            .zip(self.age.iter_mut())
        {
            if *d != 0 {
                *last = *d;
                *age = 0;
            } else if *age < self.max_age {
                *age += 1;
                *d = *last;
            } else {
                *age = u32::MAX;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn params(w: u32, h: u32) -> TobParams {
        TobParams {
            height: h,
            width: w,
            depth_scale_mm: 1000.0,
        }
    }

    #[test]
    fn channels_and_depth_normalisation() {
        let seg = IndexMap::from_raw(4, 1, vec![0, 1, 2, 1]).unwrap();
        let depth = DepthImage::from_raw(4, 1, vec![0, 500, 1000, 2500]).unwrap();
        let tob = build_tob(&seg, &depth, &params(4, 1)).unwrap();
        assert_eq!(tob.shape(), [4, 1, 4]);
        assert_eq!(tob.channel(0), &[1.0, 0.0, 0.0, 0.0]);
        assert_eq!(tob.channel(1), &[0.0, 1.0, 0.0, 1.0]);
        assert_eq!(tob.channel(2), &[0.0, 0.0, 1.0, 0.0]);
        assert_eq!(tob.channel(3), &[0.0, 0.5, 1.0, 1.0]);
    }

    #[test]
    fn masks_resize_nearest_like_opencv() {
        // 4 → 2: output i samples source 2i.
        let seg = IndexMap::from_raw(4, 1, vec![2, 0, 1, 0]).unwrap();
        let depth = DepthImage::from_raw(4, 1, vec![100; 4]).unwrap();
        let tob = build_tob(&seg, &depth, &params(2, 1)).unwrap();
        assert_eq!(tob.channel(2), &[1.0, 0.0]);
        assert_eq!(tob.channel(1), &[0.0, 1.0]);
    }

    #[test]
    fn invalid_depth_never_bleeds_into_valid() {
        // 4×2 → 2×1: the left footprint has two valid pixels (400, 600) and two holes.
        let depth = DepthImage::from_raw(4, 2, vec![400, 0, 0, 0, 0, 600, 0, 0]).unwrap();
        let small = resize_depth(&depth, 2, 1);
        assert_eq!(small.as_raw(), &vec![500, 0]);
        // Upscaling takes the covering pixel.
        let up = resize_depth(&DepthImage::from_raw(2, 1, vec![0, 700]).unwrap(), 4, 1);
        assert_eq!(up.as_raw(), &vec![0, 0, 700, 700]);
    }

    #[test]
    fn bad_inputs_are_errors() {
        let seg = IndexMap::from_raw(2, 1, vec![0, 3]).unwrap();
        let depth = DepthImage::from_raw(2, 1, vec![1, 1]).unwrap();
        assert!(matches!(
            build_tob(&seg, &depth, &params(2, 1)),
            Err(Error::InvalidValue(_))
        ));
        let small_depth = DepthImage::from_raw(1, 1, vec![1]).unwrap();
        assert!(matches!(
            build_tob(&seg, &small_depth, &params(2, 1)),
            Err(Error::Shape { .. })
        ));
        assert!(build_tob(&IndexMap::new(0, 0), &DepthImage::new(0, 0), &params(2, 1)).is_err());
        assert!(build_tob(&seg, &depth, &params(0, 1)).is_err());
    }

    #[test]
    fn hole_filling_respects_max_age() {
        let mut f = DepthHoleFiller::new(2);
        let frame = |v: u16| DepthImage::from_raw(1, 1, vec![v]).unwrap();
        let mut d = frame(800);
        f.fill(&mut d).unwrap();
        let mut seen = vec![];
        for _ in 0..4 {
            let mut d = frame(0);
            f.fill(&mut d).unwrap();
            seen.push(d.as_raw()[0]);
        }
        assert_eq!(seen, vec![800, 800, 0, 0]);
        // A new valid value restarts the count.
        let mut d = frame(900);
        f.fill(&mut d).unwrap();
        let mut d = frame(0);
        f.fill(&mut d).unwrap();
        assert_eq!(d.as_raw()[0], 900);
        let mut wrong = DepthImage::new(2, 1);
        assert!(f.fill(&mut wrong).is_err());
        // A pixel never seen valid stays invalid.
        let mut g = DepthHoleFiller::new(5);
        let mut d = frame(0);
        g.fill(&mut d).unwrap();
        assert_eq!(d.as_raw()[0], 0);
    }

    proptest! {
        #[test]
        fn masks_sum_to_one_and_values_in_unit_range(
            w in 1u32..24, h in 1u32..24, ow in 1u32..16, oh in 1u32..16,
            seed in any::<u64>(),
        ) {
            let mut s = seed;
            let mut next = || { s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407); (s >> 33) as u32 };
            let seg = IndexMap::from_fn(w, h, |_, _| image::Luma([(next() % 3) as u8]));
            let depth = DepthImage::from_fn(w, h, |_, _| image::Luma([(next() % 3000) as u16]));
            let tob = build_tob(&seg, &depth, &params(ow, oh)).unwrap();
            let n = (ow * oh) as usize;
            for i in 0..n {
                let sum = tob.channel(0)[i] + tob.channel(1)[i] + tob.channel(2)[i];
                prop_assert_eq!(sum, 1.0);
            }
            prop_assert!(tob.data.iter().all(|v| (0.0..=1.0).contains(v)));
        }
    }
}
