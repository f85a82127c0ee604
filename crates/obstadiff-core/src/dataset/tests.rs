use std::path::{Path, PathBuf};

use image::{Luma, Rgb};
use nalgebra::{UnitQuaternion, Vector3};
use serde_json::json;

use super::*;
use crate::sampler::{SequenceSpec, split_episodes};
use crate::switching::{ReplayEntry, ReplayLibrary};
use crate::target_state::TargetState;
use crate::{BBox, DepthImage, IndexMap, Pose, RgbImage};

const RES: Resolution = Resolution {
    width: 12,
    height: 8,
};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("obstadiff-dataset-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Joint positions per step of the sample datasets.
const JOINTS: usize = 3;

fn header() -> DatasetHeader {
    DatasetHeader {
        seed: 7,
        preset: "test".into(),
        resolution: RES,
        joint_dim: JOINTS as u32,
    }
}

fn pose(i: usize, salt: u8) -> Pose {
    Pose::new(
        Vector3::new(0.4 + 0.01 * i as f64, -0.1 + 0.002 * f64::from(salt), 0.3),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.05 * i as f64),
    )
}

/// `n` steps whose pixels and poses depend on the step and `salt`; every fourth step has
/// no target box.
fn frames(n: usize, salt: u8) -> Frames {
    let (w, h) = (RES.width, RES.height);
    let mut f = Frames::with_joints(w, h, JOINTS);
    for i in 0..n {
        let k = i as u8;
        let joints: Vec<f64> = (0..JOINTS)
            .map(|j| 0.1 * i as f64 - 0.3 * j as f64 + f64::from(salt))
            .collect();
        let rgb = RgbImage::from_fn(w, h, |x, y| {
            Rgb([
                x as u8 ^ salt,
                (y as u8).wrapping_add(k),
                salt.wrapping_mul(k),
            ])
        });
        let depth = DepthImage::from_fn(w, h, |x, y| {
            Luma([if (x + y) % 7 == 0 {
                0
            } else {
                300 + 10 * i as u16 + x as u16 + u16::from(salt)
            }])
        });
        let seg = IndexMap::from_fn(w, h, |x, y| Luma([((x + y + u32::from(k)) % 3) as u8]));
        let target_box = (i % 4 != 3).then(|| BBox::new(1.0 + i as f32, 2.0, 5.5, 6.0));
        f.push(&Step {
            rgb: &rgb,
            depth: &depth,
            seg: &seg,
            target_box,
            ee_pose: pose(i, salt),
            joints: &joints,
            action: pose(i + 1, salt),
        })
        .unwrap();
    }
    f
}

fn concat(parts: &[&Frames]) -> Frames {
    let mut all = Frames::with_joints(RES.width, RES.height, JOINTS);
    for p in parts {
        all.extend(p).unwrap();
    }
    all
}

/// Equality that treats NaN target boxes as equal.
fn assert_frames_eq(a: &Frames, b: &Frames) {
    assert_eq!((a.width, a.height, a.len()), (b.width, b.height, b.len()));
    assert_eq!(a.rgb, b.rgb);
    assert_eq!(a.depth, b.depth);
    assert_eq!(a.seg, b.seg);
    let bits =
        |f: &Frames| -> Vec<u32> { f.target_box.iter().flatten().map(|x| x.to_bits()).collect() };
    assert_eq!(bits(a), bits(b));
    assert_eq!(a.ee_pose, b.ee_pose);
    assert_eq!((a.joint_dim, &a.joints), (b.joint_dim, &b.joints));
    assert_eq!(a.action, b.action);
}

fn g0(i: usize) -> TargetState {
    TargetState {
        u: 100.0 + i as f64,
        v: 80.5,
        d: 412.0,
    }
}

/// Two alignment episodes (20 and 13 steps: the image chunk of 32 frames is shared and
/// rewritten) and two replay trajectories.
fn write_sample(dir: &Path) -> (Vec<Frames>, Vec<Frames>) {
    let eps = vec![frames(20, 1), frames(13, 2)];
    let replay = vec![frames(7, 3), frames(5, 4)];
    let mut w = DatasetWriter::create_or_resume(dir, header()).unwrap();
    for (i, e) in eps.iter().enumerate() {
        let planner = PlannerCounts {
            failures: i as u64,
            retries: 2,
        };
        w.append_episode(e, json!({"episode": i}), planner).unwrap();
    }
    for (i, r) in replay.iter().enumerate() {
        w.append_replay(r, g0(i), json!({"replay": i}), PlannerCounts::default())
            .unwrap();
    }
    (eps, replay)
}

#[test]
fn key_order_is_declaration_order() {
    // `Part::column` indexes its columns by `key as usize`.
    for (i, k) in Key::ALL.iter().enumerate() {
        assert_eq!(*k as usize, i);
    }
}

#[test]
fn every_key_round_trips() {
    let dir = temp_dir("round-trip");
    let (eps, replay) = write_sample(&dir);
    let ds = Dataset::open(&dir).unwrap();
    assert_eq!((ds.n_episodes(), ds.n_steps()), (2, 33));
    assert_eq!(ds.episode_ends(), &[20, 33]);
    assert_eq!(ds.replay_episode_ends(), &[7, 12]);

    let buf = ds.load().unwrap();
    assert_eq!(buf.episode_ends, vec![20, 33]);
    assert_frames_eq(&buf.frames, &concat(&[&eps[0], &eps[1]]));
    assert_frames_eq(&ds.read_episodes(1..2).unwrap(), &eps[1]);
    assert_eq!(
        ds.read_key(Key::Depth, 1..2).unwrap(),
        KeyData::U16(eps[1].depth.clone())
    );
    assert!(ds.read_key(Key::Rgb, 1..3).is_err());

    // Typed accessors give back what was pushed.
    assert_eq!(buf.frames.target_bbox(3).unwrap(), None);
    assert_eq!(
        buf.frames.target_bbox(21).unwrap(),
        Some(BBox::new(2.0, 2.0, 5.5, 6.0))
    );
    assert!(buf.frames.ee_pose(20).unwrap().distance(&pose(0, 2)) < 1e-12);
    assert_eq!(buf.frames.seg_map(25).unwrap(), eps[1].seg_map(5).unwrap());
    assert_eq!(
        buf.frames.rgb_image(5).unwrap(),
        eps[0].rgb_image(5).unwrap()
    );
    assert_eq!(
        buf.frames.depth_image(32).unwrap(),
        eps[1].depth_image(12).unwrap()
    );
    assert!(buf.frames.rgb_image(33).is_err());

    // Replay group and its library.
    let rd = ds.load_replay().unwrap();
    assert_frames_eq(&rd.buffer.frames, &concat(&[&replay[0], &replay[1]]));
    assert_eq!(rd.g0, vec![g0(0), g0(1)]);
    let starts = vec![pose(0, 3), pose(0, 4)];
    assert_eq!(rd.start_poses, starts);
    let expected = ReplayLibrary::new(
        replay
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let actions: Vec<Pose> = (0..r.len()).map(|s| r.action(s).unwrap()).collect();
                ReplayEntry::from_absolute(g0(i), &starts[i], &actions)
            })
            .collect(),
    )
    .with_start_poses(starts)
    .unwrap();
    assert_eq!(rd.library().unwrap(), expected);
    assert_eq!(ds.replay_library().unwrap(), expected);

    // Manifest.
    let m = ds.manifest();
    assert_eq!((m.seed, m.preset.as_str(), m.resolution), (7, "test", RES));
    assert_eq!(
        m.counts,
        Counts {
            episodes: 2,
            steps: 33,
            replay_entries: 2,
            replay_steps: 12,
            planner_failures: 1,
            planner_retries: 4,
        }
    );
    assert_eq!(m.scenes, vec![json!({"episode": 0}), json!({"episode": 1})]);
    assert_eq!(m.replay_scenes[1], json!({"replay": 1}));

    // Layout.
    let arrays = ds.arrays();
    let rgb = arrays.iter().find(|a| a.path == "data/rgb").unwrap();
    assert_eq!(rgb.shape, vec![33, 8, 12, 3]);
    assert_eq!(rgb.chunks, vec![32, 8, 12, 3]);
    assert_eq!(rgb.dtype, "uint8");
    let g0a = arrays.iter().find(|a| a.path == "replay/g0").unwrap();
    assert_eq!(g0a.shape, vec![2, 3]);
    let joints = arrays
        .iter()
        .find(|a| a.path == "replay/data/joints")
        .unwrap();
    assert_eq!(
        (joints.shape.clone(), joints.dtype),
        (vec![12, 3], "float64")
    );
    assert_eq!(arrays.len(), 2 * 8 + 2);
    assert_eq!(buf.frames.joints(21).unwrap(), eps[1].joints(1).unwrap());
    assert!(buf.frames.joints(33).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_dataset_without_joint_positions_has_no_joints_array() {
    let dir = temp_dir("no-joints");
    let bare = DatasetHeader {
        joint_dim: 0,
        ..header()
    };
    let mut w = DatasetWriter::create_or_resume(&dir, bare).unwrap();
    let with = frames(4, 1);
    let mut f = Frames::new(RES.width, RES.height);
    assert!(f.extend(&with).is_err());
    for i in 0..with.len() {
        let (rgb, depth, seg) = (
            with.rgb_image(i).unwrap(),
            with.depth_image(i).unwrap(),
            with.seg_map(i).unwrap(),
        );
        let step = |joints| Step {
            rgb: &rgb,
            depth: &depth,
            seg: &seg,
            target_box: None,
            ee_pose: with.ee_pose(i).unwrap(),
            joints,
            action: with.action(i).unwrap(),
        };
        assert!(f.push(&step(&[0.0])).is_err());
        f.push(&step(&[])).unwrap();
    }
    // An episode with joints does not go into a dataset without them.
    assert!(
        w.append_episode(&with, json!(0), PlannerCounts::default())
            .is_err()
    );
    w.append_episode(&f, json!(0), PlannerCounts::default())
        .unwrap();
    drop(w);
    let manifest = std::fs::read_to_string(dir.join("manifest.json")).unwrap();
    assert!(!manifest.contains("joint_dim"), "{manifest}");
    assert!(!dir.join("data/joints").exists());
    let ds = Dataset::open(&dir).unwrap();
    assert_eq!(ds.manifest().joint_dim, 0);
    let back = ds.load().unwrap().frames;
    assert_eq!((back.joint_dim, back.joints.len()), (0, 0));
    assert_eq!(back.joints(2).unwrap(), &[] as &[f64]);
    // Nor can it be continued as one that records them.
    assert!(DatasetWriter::create_or_resume(&dir, header()).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

fn err_of<T>(r: crate::Result<T>) -> String {
    match r {
        Ok(_) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn truncated_or_missing_chunks_name_the_array() {
    let dir = temp_dir("truncated");
    write_sample(&dir);
    let chunk = dir.join("data/rgb/c/0/0/0/0");
    let bytes = std::fs::read(&chunk).unwrap();
    std::fs::write(&chunk, &bytes[..bytes.len() / 2]).unwrap();
    let ds = Dataset::open(&dir).unwrap();
    let e = err_of(ds.load());
    assert!(
        e.contains("data/rgb") && e.contains("c/0/0/0/0 is truncated"),
        "{e}"
    );
    // The other keys are still readable.
    assert!(ds.read_key(Key::Seg, 0..2).is_ok());

    std::fs::remove_file(dir.join("data/depth/c/1/0/0")).unwrap();
    let e = err_of(ds.read_key(Key::Depth, 1..2));
    assert!(e.contains("data/depth") && e.contains("missing"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn corrupt_episode_ends_is_named() {
    let dir = temp_dir("ends");
    write_sample(&dir);
    let chunk = dir.join("meta/episode_ends/c/0");
    let good = std::fs::read(&chunk).unwrap();

    // Garbage bytes: the chunk does not decode.
    std::fs::write(&chunk, b"not zstd at all").unwrap();
    let e = err_of(Dataset::open(&dir));
    assert!(e.contains("meta/episode_ends"), "{e}");

    // Valid chunk, wrong values: not increasing.
    std::fs::write(&chunk, &good).unwrap();
    let store = super::store::open_store(&dir).unwrap();
    let array = zarrs::array::Array::open(store.clone(), "/meta/episode_ends").unwrap();
    array
        .store_array_subset(
            &zarrs::array::ArraySubset::new_with_shape(vec![2]),
            &[25i64, 20][..],
        )
        .unwrap();
    let e = err_of(Dataset::open(&dir));
    assert!(
        e.contains("meta/episode_ends") && e.contains("increasing"),
        "{e}"
    );

    // Increasing but not matching the data: the last end is not the step count.
    array
        .store_array_subset(
            &zarrs::array::ArraySubset::new_with_shape(vec![2]),
            &[20i64, 30][..],
        )
        .unwrap();
    let e = err_of(Dataset::open(&dir));
    assert!(e.contains("meta/episode_ends") && e.contains("33"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn missing_dataset_key_and_wrong_dtype_are_clear() {
    let dir = temp_dir("missing");
    let e = err_of(Dataset::open(&dir));
    assert!(e.contains("no dataset"), "{e}");
    std::fs::create_dir_all(&dir).unwrap();
    let e = err_of(Dataset::open(&dir));
    assert!(e.contains("manifest.json is missing"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();

    write_sample(&dir);
    let meta = dir.join("data/seg/zarr.json");
    let text = std::fs::read_to_string(&meta).unwrap();
    std::fs::write(&meta, text.replace("\"uint8\"", "\"uint16\"")).unwrap();
    let e = err_of(Dataset::open(&dir));
    assert!(e.contains("data/seg") && e.contains("uint16"), "{e}");
    std::fs::write(&meta, &text).unwrap();

    let meta = dir.join("data/action/zarr.json");
    let text = std::fs::read_to_string(&meta).unwrap();
    std::fs::write(&meta, text.replace("\n    7\n", "\n    6\n")).unwrap();
    let e = err_of(Dataset::open(&dir));
    assert!(e.contains("data/action") && e.contains("shape"), "{e}");
    std::fs::remove_file(&meta).unwrap();
    let e = err_of(Dataset::open(&dir));
    assert!(e.contains("data/action") && e.contains("missing"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

fn copy_file(from: &Path, to: &Path) {
    std::fs::copy(from, to).unwrap();
}

#[test]
fn interrupted_append_keeps_finished_episodes_and_resumes() {
    let dir = temp_dir("resume");
    let (eps, _) = write_sample(&dir);
    let manifest = dir.join(MANIFEST_FILE);
    let saved = temp_dir("resume-manifest");
    std::fs::create_dir_all(&saved).unwrap();
    copy_file(&manifest, &saved.join(MANIFEST_FILE));

    // A third episode is written in full, then the "crash" loses its manifest rename and
    // leaves a temporary file behind.
    let mut w = DatasetWriter::create_or_resume(&dir, header()).unwrap();
    w.append_episode(&frames(30, 9), json!(2), PlannerCounts::default())
        .unwrap();
    drop(w);
    copy_file(&saved.join(MANIFEST_FILE), &manifest);
    std::fs::write(dir.join("data/rgb/c/1/0/0/0.tmp"), b"half").unwrap();

    // Readers see only the finished episodes.
    let ds = Dataset::open(&dir).unwrap();
    assert_eq!(ds.episode_ends(), &[20, 33]);
    assert_frames_eq(&ds.load().unwrap().frames, &concat(&[&eps[0], &eps[1]]));

    // A mismatched collection refuses to continue it.
    let other = DatasetHeader {
        seed: 8,
        ..header()
    };
    assert!(DatasetWriter::create_or_resume(&dir, other).is_err());

    // Resuming starts after episode 2 and overwrites the unfinished one.
    let mut w = DatasetWriter::create_or_resume(&dir, header()).unwrap();
    assert_eq!(w.manifest().counts.episodes, 2);
    let third = frames(5, 5);
    w.append_episode(&third, json!(2), PlannerCounts::default())
        .unwrap();
    let ds = Dataset::open(&dir).unwrap();
    assert_eq!(ds.episode_ends(), &[20, 33, 38]);
    assert_frames_eq(
        &ds.load().unwrap().frames,
        &concat(&[&eps[0], &eps[1], &third]),
    );
    assert_eq!(ds.n_replay_entries(), 2);
    assert!(!dir.join("data/rgb/c/1/0/0/0.tmp").exists());

    // A non-empty folder that is not a dataset is not overwritten.
    std::fs::remove_file(saved.join(MANIFEST_FILE)).unwrap();
    std::fs::write(saved.join("notes.txt"), b"mine").unwrap();
    let e = err_of(DatasetWriter::create_or_resume(&saved, header()));
    assert!(e.contains("not empty"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_dir_all(&saved).unwrap();
}

#[test]
fn appends_are_checked() {
    let dir = temp_dir("checks");
    let mut w = DatasetWriter::create_or_resume(&dir, header()).unwrap();
    let empty = Frames::new(RES.width, RES.height);
    assert!(
        w.append_episode(&empty, json!(0), PlannerCounts::default())
            .is_err()
    );
    let mut wrong = frames(3, 0);
    wrong.width = 6;
    assert!(
        w.append_episode(&wrong, json!(0), PlannerCounts::default())
            .is_err()
    );
    let mut short = frames(3, 0);
    short.seg.pop();
    assert!(
        w.append_episode(&short, json!(0), PlannerCounts::default())
            .is_err()
    );
    let bad_g0 = TargetState {
        u: f64::NAN,
        v: 0.0,
        d: 0.0,
    };
    assert!(
        w.append_replay(&frames(3, 0), bad_g0, json!(0), PlannerCounts::default())
            .is_err()
    );
    // Nothing was committed.
    assert_eq!(w.manifest().counts, Counts::default());
    let ds = Dataset::open(&dir).unwrap();
    assert_eq!((ds.n_episodes(), ds.n_replay_entries()), (0, 0));
    assert_eq!(ds.load().unwrap().n_steps(), 0);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn sampler_works_on_a_loaded_buffer() {
    let dir = temp_dir("sampler");
    write_sample(&dir);
    let buf = Dataset::open(&dir).unwrap().load().unwrap();
    let spec = SequenceSpec::diffusion_policy(16, 2, 8);
    let s = buf.sampler(&[0, 1], spec).unwrap();
    // 20 − 16 + 9 = 13 and 13 − 16 + 9 = 6 windows.
    assert_eq!(s.len(), 19);
    for i in 0..s.len() {
        let idx = s.frames(i).unwrap();
        let ep = if idx[0] < 20 { 0 } else { 1 };
        let range = buf.episode_range(ep).unwrap();
        assert!(idx.iter().all(|f| range.contains(f)), "{idx:?}");
        // Frames resolve to real rows of the loaded buffer.
        assert!(buf.frames.action(idx[15]).is_ok());
    }
    let (train, val) = split_episodes(buf.n_episodes(), 0.1, 42);
    assert_eq!(train.len() + val.len(), 2);
    assert!(buf.sampler(&val, spec).is_ok());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn statistics_match_the_frames() {
    let dir = temp_dir("stats");
    let (eps, _) = write_sample(&dir);
    let ds = Dataset::open(&dir).unwrap();
    let stats = Stats::of_dataset(&ds, false).unwrap();
    assert_eq!(stats.steps(), 33);
    // Steps 3, 7, 11, 15, 19 of the first and 3, 7, 11 of the second have no box.
    match stats.key(Key::TargetBox) {
        KeyStats::LowDim { dims, nan_rows } => {
            assert_eq!(nan_rows, 8);
            let x1 = dims[0].unwrap();
            assert_eq!((x1.min, x1.max), (1.0, 19.0));
        }
        other => panic!("{other:?}"),
    }
    match stats.key(Key::Seg) {
        KeyStats::Seg { label_fractions } => {
            let labels: Vec<u8> = label_fractions.iter().map(|l| l.0).collect();
            assert_eq!(labels, vec![0, 1, 2]);
            let total: f64 = label_fractions.iter().map(|l| l.1).sum();
            assert!((total - 1.0).abs() < 1e-12);
        }
        other => panic!("{other:?}"),
    }
    match stats.key(Key::Depth) {
        KeyStats::Depth {
            valid,
            invalid_fraction,
        } => {
            let zeros = eps
                .iter()
                .flat_map(|e| &e.depth)
                .filter(|&&d| d == 0)
                .count();
            assert!((invalid_fraction - zeros as f64 / (33.0 * 96.0)).abs() < 1e-12);
            assert_eq!(valid.unwrap().min, 301.0);
        }
        other => panic!("{other:?}"),
    }
    match stats.key(Key::Rgb) {
        KeyStats::Rgb { channels } => {
            // Channel 0 is x ^ salt for x < 12 and salts 1, 2.
            let c = channels[0].unwrap();
            assert_eq!((c.min, c.max), (0.0, 11.0));
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(Stats::of_dataset(&ds, true).unwrap().steps(), 12);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Writes the sample dataset and `expected.json` for `scripts/check_zarr.py`, into
/// `$OBSTADIFF_ZARR_CHECK_DIR` when set (CI keeps it for the Python check), else a
/// temporary folder.
#[test]
fn python_check_fixture() {
    let keep = std::env::var_os("OBSTADIFF_ZARR_CHECK_DIR").map(PathBuf::from);
    let base = keep.clone().unwrap_or_else(|| temp_dir("python"));
    let dir = base.join("dataset");
    let _ = std::fs::remove_dir_all(&dir);
    let (eps, replay) = write_sample(&dir);
    let ds = Dataset::open(&dir).unwrap();
    let all = concat(&[&eps[0], &eps[1]]);
    let rep = concat(&[&replay[0], &replay[1]]);
    let (w, h) = (RES.width as usize, RES.height as usize);
    let mut samples = Vec::new();
    for (prefix, f) in [("", &all), ("replay/", &rep)] {
        let last = f.len() - 1;
        for (t, y, x) in [(0, 0, 0), (last, h - 1, w - 1), (f.len() / 2, 3, 5)] {
            for c in 0..3 {
                samples.push(
                    json!({"array": format!("{prefix}data/rgb"), "index": [t, y, x, c],
                    "value": f.rgb[((t * h + y) * w + x) * 3 + c]}),
                );
            }
            samples.push(
                json!({"array": format!("{prefix}data/depth"), "index": [t, y, x],
                "value": f.depth[(t * h + y) * w + x]}),
            );
            samples.push(
                json!({"array": format!("{prefix}data/seg"), "index": [t, y, x],
                "value": f.seg[(t * h + y) * w + x]}),
            );
        }
        for t in [0, 3, last] {
            for d in 0..4 {
                // NaN becomes null in JSON.
                samples.push(
                    json!({"array": format!("{prefix}data/target_box"), "index": [t, d],
                    "value": f.target_box[t][d]}),
                );
            }
            for d in 0..JOINTS {
                samples.push(
                    json!({"array": format!("{prefix}data/joints"), "index": [t, d],
                    "value": f.joints[t * JOINTS + d]}),
                );
            }
            for d in 0..7 {
                samples.push(
                    json!({"array": format!("{prefix}data/ee_pose"), "index": [t, d],
                    "value": f.ee_pose[t][d]}),
                );
                samples.push(
                    json!({"array": format!("{prefix}data/action"), "index": [t, d],
                    "value": f.action[t][d]}),
                );
            }
        }
    }
    for (i, r) in replay.iter().enumerate() {
        let g = g0(i);
        for (d, v) in [g.u, g.v, g.d].into_iter().enumerate() {
            samples.push(json!({"array": "replay/g0", "index": [i, d], "value": v}));
        }
        for d in 0..7 {
            samples.push(json!({"array": "replay/start_pose", "index": [i, d],
                "value": r.ee_pose[0][d]}));
        }
    }
    let expected = json!({
        "arrays": ds.arrays(),
        "episode_ends": ds.episode_ends(),
        "replay_episode_ends": ds.replay_episode_ends(),
        "counts": ds.manifest().counts,
        "samples": samples,
    });
    std::fs::write(
        base.join("expected.json"),
        serde_json::to_string_pretty(&expected).unwrap(),
    )
    .unwrap();
    assert!(base.join("expected.json").is_file());
    if keep.is_none() {
        std::fs::remove_dir_all(&base).unwrap();
    }
}
