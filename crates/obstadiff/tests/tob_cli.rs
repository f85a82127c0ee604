//! The `obstadiff tob` command end to end, on a frame made here and on bad input.

use std::path::Path;
use std::process::Command;

fn obstadiff() -> Command {
    Command::new(env!("CARGO_BIN_EXE_obstadiff"))
}

/// A 64×48 frame: a far wall at 900 mm, an obstacle block at 400 mm (left), the target
/// at 500 mm (right) with one invalid pixel, and a mask PNG for the obstacle.
fn write_frame(dir: &Path) {
    let (w, h) = (64u32, 48u32);
    let rgb = image::RgbImage::from_fn(w, h, |x, _| image::Rgb([x as u8 * 3, 120, 60]));
    rgb.save(dir.join("rgb.png")).unwrap();
    let depth = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(w, h, |x, y| {
        let d = match (x, y) {
            (40..=55, 10..=29) if (x, y) == (47, 19) => 0,
            (40..=55, 10..=29) => 500,
            (5..=20, 5..=40) => 400,
            _ => 900,
        };
        image::Luma([d])
    });
    depth.save(dir.join("depth.png")).unwrap();
    let mask = image::GrayImage::from_fn(w, h, |x, y| {
        image::Luma([if (5..=20).contains(&x) && (5..=40).contains(&y) {
            255
        } else {
            0
        }])
    });
    mask.save(dir.join("leaf.png")).unwrap();
    std::fs::write(
        dir.join("det.json"),
        r#"{"target": {"box": [40, 10, 56, 30]},
            "obstacles": [{"box": [5, 5, 21, 41], "mask": "leaf.png"}]}"#,
    )
    .unwrap();
}

fn run_tob(dir: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    obstadiff()
        .args(["tob", "--rgb"])
        .arg(dir.join("rgb.png"))
        .arg("--depth")
        .arg(dir.join("depth.png"))
        .arg("--detections")
        .arg(dir.join("det.json"))
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

fn read_npy_f32(path: &Path) -> (String, Vec<f32>) {
    let b = std::fs::read(path).unwrap();
    let hlen = u16::from_le_bytes([b[8], b[9]]) as usize;
    let header = String::from_utf8(b[10..10 + hlen].to_vec()).unwrap();
    let data = b[10 + hlen..]
        .chunks(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    (header, data)
}

#[test]
fn tob_command_writes_tensor_state_and_panel() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_path_buf();
    write_frame(&dir);
    let out = dir.join("out");
    let res = run_tob(
        &dir,
        &out,
        &["--set", "tob.height=24", "--set", "tob.width=32"],
    );
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );

    let (header, data) = read_npy_f32(&out.join("tob.npy"));
    assert!(header.contains("'shape': (4, 24, 32)"), "{header}");
    let n = 24 * 32;
    for i in 0..n {
        assert_eq!(data[i] + data[n + i] + data[2 * n + i], 1.0);
    }
    // Output pixel (row 10, col 24) samples source (20, 48): inside the target.
    let px = 10 * 32 + 24;
    assert_eq!(data[2 * n + px], 1.0);
    assert!((data[3 * n + px] - 0.5).abs() < 1e-6);
    // Output (row 10, col 5) samples source (20, 10): the obstacle mask.
    assert_eq!(data[n + 10 * 32 + 5], 1.0);

    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("target_state.json")).unwrap())
            .unwrap();
    assert_eq!(state["target_state"]["u"], 48.0);
    assert_eq!(state["target_state"]["v"], 20.0);
    assert_eq!(state["target_state"]["d"], 500.0);

    let panel = image::open(out.join("tob.png")).unwrap();
    assert_eq!((panel.width(), panel.height()), (3 * 32 + 16, 2 * 24 + 12));
    let seg = image::open(out.join("seg.png")).unwrap().to_luma8();
    assert_eq!(seg.get_pixel(48, 20).0[0], 2);
    assert_eq!(seg.get_pixel(10, 10).0[0], 1);
    assert_eq!(seg.get_pixel(30, 40).0[0], 0);
}

#[test]
fn bad_input_gives_one_line_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().to_path_buf();
    write_frame(&dir);
    let out = dir.join("out");

    std::fs::write(
        dir.join("det.json"),
        r#"{"target": {"box": [40, 10, 90, 30]}}"#,
    )
    .unwrap();
    let res = run_tob(&dir, &out, &[]);
    assert!(!res.status.success());
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(err.contains("det.json") && err.contains("outside"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");

    std::fs::write(dir.join("depth.png"), b"garbage").unwrap();
    let res = run_tob(&dir, &out, &[]);
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(!res.status.success() && err.contains("depth.png"), "{err}");

    image::RgbImage::new(8, 8)
        .save(dir.join("depth.png"))
        .unwrap();
    let err = String::from_utf8_lossy(&run_tob(&dir, &out, &[]).stderr).to_string();
    assert!(err.contains("16-bit"), "{err}");
    assert!(!out.join("tob.npy").exists());
}

#[test]
fn tob_command_on_the_bundled_example_frame() {
    let example = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples/frame");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().to_path_buf();
    let res = run_tob(&example, &out, &[]);
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    let (header, data) = read_npy_f32(&out.join("tob.npy"));
    assert!(header.contains("'shape': (4, 240, 320)"), "{header}");
    let n = 240 * 320;
    let target_pixels = data[2 * n..3 * n].iter().filter(|&&v| v == 1.0).count();
    let obstacle_pixels = data[n..2 * n].iter().filter(|&&v| v == 1.0).count();
    assert!(
        target_pixels > 0 && obstacle_pixels > n / 20,
        "{target_pixels} {obstacle_pixels}"
    );
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("target_state.json")).unwrap())
            .unwrap();
    let d = state["target_state"]["d"].as_f64().unwrap();
    // Within the D455's range: the depth PNG holds millimetres, not swapped bytes.
    assert!((260.0..=6000.0).contains(&d), "{d}");
}

#[test]
fn sim_render_output_is_a_tob_input() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().to_path_buf();
    let res = obstadiff()
        .args([
            "sim", "render", "--trial", "olg:4", "--width", "96", "--height", "72", "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    let depth = image::open(out.join("depth.png")).unwrap().into_luma16();
    assert!(depth.iter().all(|&d| d == 0 || (260..=6000).contains(&d)));
    let res = run_tob(
        &out,
        &out.join("tob"),
        &["--set", "tob.height=36", "--set", "tob.width=48"],
    );
    assert!(
        res.status.success(),
        "{}",
        String::from_utf8_lossy(&res.stderr)
    );
    assert!(out.join("tob/tob.npy").exists());
}
