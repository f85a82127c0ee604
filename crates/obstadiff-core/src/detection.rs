//! Detector output and the semantic index map built from it (App. A.1).
//!
//! Rule: every pixel starts as background (0); each obstacle paints label 1 on its mask
//! pixels (non-zero), or on its whole box when it has no mask; the target is painted
//! last with label 2 on its mask or box, so **the target wins where it overlaps an
//! obstacle** — the fruit is what the policy must reach, and a leaf box that covers
//! it must not hide it.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::frame::{BBox, IndexMap, check_same_size, label, read_gray};
use crate::{Error, Result};

/// One detected region: a box and optionally a full-frame mask refining it.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    pub bbox: BBox,
    /// Full-frame 8-bit mask, non-zero = inside.
    pub mask: Option<image::GrayImage>,
    /// Detector confidence in `[0, 1]`, 1 for ground truth.
    pub score: f32,
}

impl Detection {
    pub fn from_box(bbox: BBox) -> Self {
        Self {
            bbox,
            mask: None,
            score: 1.0,
        }
    }
}

/// Everything a detector reports for one frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Detections {
    /// The manipulation target (the pepper fruit), if seen.
    pub target: Option<Detection>,
    pub obstacles: Vec<Detection>,
}

impl Detections {
    /// The semantic index map of a `width × height` frame, by the rule in the module docs.
    pub fn index_map(&self, width: u32, height: u32) -> Result<IndexMap> {
        if width == 0 || height == 0 {
            return Err(Error::Empty("frame".into()));
        }
        let mut map = IndexMap::new(width, height);
        for det in &self.obstacles {
            paint(&mut map, det, label::OBSTACLE)?;
        }
        if let Some(t) = &self.target {
            paint(&mut map, t, label::TARGET)?;
        }
        Ok(map)
    }

    /// Reads `det.json`: `{"target": {"box": [x1, y1, x2, y2], "mask": "opt.png"},
    /// "obstacles": [{"box": [...], "mask": "opt.png"}]}`. Mask paths are relative to
    /// the JSON file. Boxes are checked against a `width × height` frame.
    pub fn load_json(path: &Path, width: u32, height: u32) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let file: DetectionsFile =
            serde_json::from_str(&text).map_err(|e| Error::parse(path, e))?;
        let dir = path.parent().unwrap_or(Path::new("."));
        let load = |d: &DetectionEntry, what: String| -> Result<Detection> {
            d.bbox
                .validate(width, height)
                .map_err(|e| Error::parse(path, format!("{what}: {e}")))?;
            let mask = match &d.mask {
                None => None,
                Some(m) => {
                    let mpath = dir.join(m);
                    let mask = read_gray(&mpath)?;
                    check_same_size(
                        &format!("mask {} of {what}", mpath.display()),
                        mask.dimensions(),
                        (width, height),
                    )?;
                    Some(mask)
                }
            };
            Ok(Detection {
                bbox: d.bbox,
                mask,
                score: d.score.unwrap_or(1.0),
            })
        };
        Ok(Detections {
            target: file
                .target
                .as_ref()
                .map(|t| load(t, "target".into()))
                .transpose()?,
            obstacles: file
                .obstacles
                .iter()
                .enumerate()
                .map(|(i, o)| load(o, format!("obstacle {i}")))
                .collect::<Result<_>>()?,
        })
    }
}

fn paint(map: &mut IndexMap, det: &Detection, value: u8) -> Result<()> {
    let (w, h) = map.dimensions();
    match &det.mask {
        Some(mask) => {
            check_same_size("detection mask", mask.dimensions(), (w, h))?;
            for (dst, src) in map.iter_mut().zip(mask.iter()) {
                if *src != 0 {
                    *dst = value;
                }
            }
        }
        None => {
            det.bbox.validate(w, h)?;
            let (cols, rows) = det.bbox.pixel_ranges();
            for y in rows {
                for x in cols.clone() {
                    map.put_pixel(x, y, image::Luma([value]));
                }
            }
        }
    }
    Ok(())
}

/// The JSON form of [`Detections`] (`det.json`).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectionsFile {
    #[serde(default)]
    pub target: Option<DetectionEntry>,
    #[serde(default)]
    pub obstacles: Vec<DetectionEntry>,
}

/// One region in `det.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectionEntry {
    #[serde(rename = "box")]
    pub bbox: BBox,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mask: Option<PathBuf>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score: Option<f32>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_wins_over_obstacles_and_masks_refine_boxes() {
        let mut mask = image::GrayImage::new(6, 4);
        mask.put_pixel(0, 0, image::Luma([255]));
        mask.put_pixel(3, 1, image::Luma([1]));
        let dets = Detections {
            target: Some(Detection::from_box(BBox::new(2.0, 1.0, 4.0, 2.0))),
            obstacles: vec![
                Detection::from_box(BBox::new(1.0, 0.0, 3.0, 3.0)),
                Detection {
                    bbox: BBox::new(0.0, 0.0, 6.0, 4.0),
                    mask: Some(mask),
                    score: 0.9,
                },
            ],
        };
        let map = dets.index_map(6, 4).unwrap();
        let rows: Vec<&[u8]> = map.as_raw().chunks(6).collect();
        assert_eq!(rows[0], &[1, 1, 1, 0, 0, 0]);
        assert_eq!(rows[1], &[0, 1, 2, 2, 0, 0]);
        assert_eq!(rows[2], &[0, 1, 1, 0, 0, 0]);
        assert_eq!(rows[3], &[0, 0, 0, 0, 0, 0]);
    }

    #[test]
    fn no_detections_is_all_background() {
        let map = Detections::default().index_map(3, 2).unwrap();
        assert!(map.iter().all(|&l| l == label::BACKGROUND));
    }

    #[test]
    fn json_errors_name_the_file_and_the_entry() {
        let dir = std::env::temp_dir().join("obstadiff-det-test");
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("det.json");
        std::fs::write(&p, r#"{"target": {"box": [0, 0, 700, 10]}}"#).unwrap();
        let e = Detections::load_json(&p, 640, 480).unwrap_err().to_string();
        assert!(e.contains("det.json") && e.contains("target"), "{e}");
        std::fs::write(
            &p,
            r#"{"obstacles": [{"box": [0, 0, 5, 5], "mask": "missing.png"}]}"#,
        )
        .unwrap();
        let e = Detections::load_json(&p, 640, 480).unwrap_err().to_string();
        assert!(e.contains("missing.png"), "{e}");
        std::fs::write(&p, r#"{"target": {"box": [0, 0, 5]}}"#).unwrap();
        assert!(Detections::load_json(&p, 640, 480).is_err());
        std::fs::write(&p, r#"{"target": {"box": [1, 2, 5, 6]}, "obstacles": []}"#).unwrap();
        let d = Detections::load_json(&p, 640, 480).unwrap();
        assert_eq!(d.target.unwrap().bbox, BBox::new(1.0, 2.0, 5.0, 6.0));
    }
}
