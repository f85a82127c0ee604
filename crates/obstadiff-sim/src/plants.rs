//! Procedural plants, built in the plant's own frame (origin at the soil surface in the
//! middle of the pot, z up) and placed by the scene.
//!
//! Three obstacle species differ in the way they block an approach: a broad-leaf plant
//! (few large blades), a tall thin-stemmed clump (long strap leaves, several stems that
//! must not be struck) and a bushy small-leaf plant (many small blades on a dense crown).

use std::f64::consts::{PI, TAU};

use nalgebra::UnitQuaternion;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::geometry::{Shape, V3};
use crate::scene::{Appearance, Role, Texture};

/// The three obstacle species of §4.1.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Species {
    BroadLeaf,
    TallThin,
    BushySmallLeaf,
}

impl Species {
    pub const ALL: [Species; 3] = [
        Species::BroadLeaf,
        Species::TallThin,
        Species::BushySmallLeaf,
    ];

    pub fn name(&self) -> &'static str {
        match self {
            Species::BroadLeaf => "broad-leaf",
            Species::TallThin => "tall-thin",
            Species::BushySmallLeaf => "bushy",
        }
    }
}

/// One part of a plant before it is placed in the scene.
#[derive(Clone, Debug)]
pub struct Part {
    pub shape: Shape,
    pub role: Role,
    pub appearance: Appearance,
}

/// Height of every pot (m); plants stand on its soil surface at local z = 0.
pub const POT_HEIGHT: f64 = 0.13;

const STEM_GREEN: [f32; 3] = [0.16, 0.26, 0.07];

fn leaf_look(color: [f32; 3]) -> Appearance {
    Appearance {
        color,
        texture: Texture::Veined { amount: 0.25 },
    }
}

fn stem_look() -> Appearance {
    Appearance {
        color: STEM_GREEN,
        texture: Texture::Mottled {
            scale: 60.0,
            amount: 0.15,
        },
    }
}

/// Rotation of a blade: midrib at azimuth `az`, elevation `el` above horizontal, rolled
/// by `roll` about the midrib.
fn blade_rotation(az: f64, el: f64, roll: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(roll, -el, az)
}

fn direction(az: f64, el: f64) -> V3 {
    V3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin())
}

/// A blade on a petiole leaving the point `at` (azimuth `az`, elevation `el`).
struct Blade {
    at: V3,
    az: f64,
    el: f64,
    petiole: f64,
    length: f64,
    width: f64,
    teeth: u32,
    color: [f32; 3],
}

fn leaf_with_petiole(parts: &mut Vec<Part>, rng: &mut ChaCha8Rng, blade: Blade) {
    let Blade {
        at,
        az,
        el,
        petiole,
        length,
        width,
        teeth,
        color,
    } = blade;
    let tip = at + direction(az, el + 0.35) * petiole;
    if petiole > 0.0 {
        parts.push(Part {
            shape: Shape::Capsule {
                a: at,
                b: tip,
                radius: 0.0018,
            },
            role: Role::Foliage,
            appearance: stem_look(),
        });
    }
    let jitter = |rng: &mut ChaCha8Rng, c: f32| (c * rng.random_range(0.85f32..1.15)).min(1.0);
    let color = [
        jitter(rng, color[0]),
        jitter(rng, color[1]),
        jitter(rng, color[2]),
    ];
    parts.push(Part {
        shape: Shape::Leaf {
            base: tip,
            rotation: blade_rotation(az, el, rng.random_range(-0.5..0.5)),
            length,
            width,
            teeth,
            tooth_depth: if teeth > 0 {
                rng.random_range(0.05..0.25)
            } else {
                0.0
            },
            asymmetry: rng.random_range(-0.15..0.15),
        },
        role: Role::Foliage,
        appearance: leaf_look(color),
    });
}

fn stem(parts: &mut Vec<Part>, a: V3, b: V3, radius: f64) {
    parts.push(Part {
        shape: Shape::Capsule { a, b, radius },
        role: Role::Stem,
        appearance: stem_look(),
    });
}

/// An obstacle (or background) plant of `species`, scaled by `scale`.
pub fn species_plant(species: Species, scale: f64, rng: &mut ChaCha8Rng) -> Vec<Part> {
    let mut parts = Vec::new();
    match species {
        Species::BroadLeaf => {
            let h = rng.random_range(0.46..0.54) * scale;
            let top = V3::new(0.0, 0.0, h);
            stem(&mut parts, V3::zeros(), top, 0.006);
            let n = rng.random_range(9..=11);
            let az0 = rng.random_range(0.0..TAU);
            for i in 0..n {
                let f = (i as f64 + 0.5) / n as f64;
                let at = top * (0.3 + 0.7 * f);
                let az = az0 + i as f64 * 2.4 + rng.random_range(-0.3..0.3);
                let el = rng.random_range(-0.3..0.35);
                let blade = Blade {
                    at,
                    az,
                    el,
                    petiole: rng.random_range(0.03..0.06) * scale,
                    length: rng.random_range(0.13..0.17) * scale,
                    width: rng.random_range(0.08..0.11) * scale,
                    teeth: 8,
                    color: [0.10, 0.30, 0.06],
                };
                leaf_with_petiole(&mut parts, rng, blade);
            }
        }
        Species::TallThin => {
            let stems = rng.random_range(2..=3);
            for _ in 0..stems {
                let h = rng.random_range(0.60..0.72) * scale;
                let lean_az = rng.random_range(0.0..TAU);
                let lean = rng.random_range(0.03..0.12);
                let foot = V3::new(
                    rng.random_range(-0.02..0.02),
                    rng.random_range(-0.02..0.02),
                    0.0,
                );
                let top = foot + V3::new(lean_az.cos() * lean, lean_az.sin() * lean, h);
                stem(&mut parts, foot, top, 0.004);
                let n = rng.random_range(4..=6);
                for _ in 0..n {
                    let at = foot + (top - foot) * rng.random_range(0.3..0.95);
                    let blade = Blade {
                        at,
                        az: rng.random_range(0.0..TAU),
                        el: rng.random_range(0.15..0.9),
                        petiole: 0.0,
                        length: rng.random_range(0.16..0.22) * scale,
                        width: rng.random_range(0.022..0.032) * scale,
                        teeth: 0,
                        color: [0.18, 0.34, 0.09],
                    };
                    leaf_with_petiole(&mut parts, rng, blade);
                }
            }
        }
        Species::BushySmallLeaf => {
            let branches = rng.random_range(7..=9);
            for b in 0..branches {
                let az = b as f64 * TAU / branches as f64 + rng.random_range(-0.3..0.3);
                let el = rng.random_range(0.7..1.25);
                let len = rng.random_range(0.38..0.48) * scale;
                let foot = V3::new(0.0, 0.0, 0.01);
                let end = foot + direction(az, el) * len;
                stem(&mut parts, foot, end, 0.003);
                let n = rng.random_range(8..=10);
                for k in 0..n {
                    let at = foot + (end - foot) * (0.25 + 0.75 * (k as f64 + 0.5) / n as f64);
                    let blade = Blade {
                        at,
                        az: az + rng.random_range(-1.6..1.6),
                        el: rng.random_range(-0.4..0.6),
                        petiole: 0.006 * scale,
                        length: rng.random_range(0.04..0.055) * scale,
                        width: rng.random_range(0.02..0.03) * scale,
                        teeth: 5,
                        color: [0.06, 0.21, 0.05],
                    };
                    leaf_with_petiole(&mut parts, rng, blade);
                }
            }
        }
    }
    parts
}

/// The target pepper plant, built around its fruit: the plant's own frame has the fruit
/// at `fruit` (relative to the soil surface); leaves grow mostly away from the robot
/// (local −x faces the robot).
pub fn pepper_plant(fruit: V3, fruit_top: V3, rng: &mut ChaCha8Rng) -> (Vec<Part>, Part) {
    let mut parts = Vec::new();
    let h = fruit.z + rng.random_range(0.10..0.14);
    let top = V3::new(0.0, 0.0, h);
    stem(&mut parts, V3::zeros(), top, 0.007);
    // The peduncle: from a node on the stem to the calyx on top of the fruit.
    let node = V3::new(0.0, 0.0, (fruit_top.z + 0.05).min(h - 0.01));
    let peduncle = Part {
        shape: Shape::Capsule {
            a: node,
            b: fruit_top,
            radius: 0.004,
        },
        role: Role::Stem,
        appearance: stem_look(),
    };
    let n = rng.random_range(5..=7);
    for i in 0..n {
        let at = top * rng.random_range(0.3..1.0);
        // Azimuth around +x (away from the robot), a few to the sides.
        let az = rng.random_range(-0.6 * PI..0.6 * PI) + if i == 0 { PI * 0.45 } else { 0.0 };
        let blade = Blade {
            at,
            az,
            el: rng.random_range(-0.3..0.4),
            petiole: rng.random_range(0.02..0.04),
            length: rng.random_range(0.08..0.11),
            width: rng.random_range(0.04..0.05),
            teeth: 0,
            color: [0.09, 0.26, 0.05],
        };
        leaf_with_petiole(&mut parts, rng, blade);
    }
    (parts, peduncle)
}
