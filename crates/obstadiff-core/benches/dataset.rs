//! Dataset speed: appending one 100-step episode at the quick preset's policy resolution
//! (128×96) and loading a 10-episode buffer back, through the Zarr store on disk. The
//! quick preset writes 90 + 26 such episodes, so the append time × 116 is the dataset's
//! share of `collect --preset quick`.

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, criterion_group, criterion_main};
use image::{Luma, Rgb};
use obstadiff_core::dataset::{
    Dataset, DatasetHeader, DatasetWriter, Frames, PlannerCounts, Resolution, Step,
};
use obstadiff_core::{BBox, DepthImage, IndexMap, Pose, RgbImage};

const RES: Resolution = Resolution {
    width: 128,
    height: 96,
};
const STEPS: usize = 100;

/// An episode with smooth, image-like content (gradients and a moving box), so that the
/// compression ratio is not that of noise or of constants.
fn episode(salt: u32) -> Frames {
    let (w, h) = (RES.width, RES.height);
    let mut f = Frames::new(w, h);
    for i in 0..STEPS as u32 {
        let cx = 20 + i % 80;
        let inside = |x: u32, y: u32| x.abs_diff(cx) < 10 && y.abs_diff(48) < 10;
        let rgb = RgbImage::from_fn(w, h, |x, y| {
            if inside(x, y) {
                Rgb([200, 30, 20])
            } else {
                Rgb([(x + salt) as u8, (y * 2) as u8, ((x + y + i) / 2) as u8])
            }
        });
        let depth = DepthImage::from_fn(w, h, |x, y| {
            Luma([if inside(x, y) {
                400
            } else {
                900 + (y * 3 + x) as u16
            }])
        });
        let seg = IndexMap::from_fn(w, h, |x, y| {
            Luma([if inside(x, y) { 2 } else { (x / 40 == 1) as u8 }])
        });
        let bbox = BBox::new(cx as f32 - 10.0, 38.0, cx as f32 + 10.0, 58.0);
        f.push(&Step {
            rgb: &rgb,
            depth: &depth,
            seg: &seg,
            target_box: Some(bbox),
            ee_pose: Pose::from_position(0.4 + 0.001 * f64::from(i), 0.0, 0.3),
            joints: &[],
            action: Pose::from_position(0.401 + 0.001 * f64::from(i), 0.0, 0.3),
        })
        .expect("frames of the bench resolution");
    }
    f
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("obstadiff-bench-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn header() -> DatasetHeader {
    DatasetHeader {
        seed: 0,
        preset: "bench".into(),
        resolution: RES,
        joint_dim: 0,
    }
}

fn append(c: &mut Criterion) {
    let ep = episode(0);
    let d = dir("append");
    let mut w = DatasetWriter::create_or_resume(&d, header()).expect("bench dataset");
    c.bench_function("append_episode_100x128x96", |b| {
        b.iter(|| {
            w.append_episode(
                black_box(&ep),
                serde_json::Value::Null,
                PlannerCounts::default(),
            )
            .expect("append")
        })
    });
    let bytes = dir_size(&d);
    let steps = w.manifest().counts.steps;
    eprintln!(
        "on disk: {:.1} KiB per step ({steps} steps, raw {:.1} KiB per step)",
        bytes as f64 / 1024.0 / steps as f64,
        (RES.width * RES.height * 6) as f64 / 1024.0
    );
    let _ = std::fs::remove_dir_all(&d);
}

fn dir_size(d: &std::path::Path) -> u64 {
    std::fs::read_dir(d)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| {
            let p = e.path();
            if p.is_dir() {
                dir_size(&p)
            } else {
                e.metadata().map_or(0, |m| m.len())
            }
        })
        .sum()
}

fn load(c: &mut Criterion) {
    let d = dir("load");
    let mut w = DatasetWriter::create_or_resume(&d, header()).expect("bench dataset");
    for i in 0..10 {
        w.append_episode(
            &episode(i),
            serde_json::Value::Null,
            PlannerCounts::default(),
        )
        .expect("append");
    }
    c.bench_function("load_10_episodes_100x128x96", |b| {
        b.iter(|| black_box(Dataset::open(&d).and_then(|ds| ds.load()).expect("load")))
    });
    let _ = std::fs::remove_dir_all(&d);
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = append, load
}
criterion_main!(benches);
