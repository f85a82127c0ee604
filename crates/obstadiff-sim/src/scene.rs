//! The greenhouse scene: every primitive with its label, contact role and appearance,
//! built deterministically from a [`SceneSpec`] and serialisable to JSON.
//!
//! World frame = the Sawyer base frame: x forward (towards the bench), y left, z up,
//! metres. A bench stands in front of the robot; on it, from the robot outwards: a row of
//! three obstacle plants (x ≈ 0.66), the target pepper plant whose fruit lies in the
//! [`TARGET_REGION`] (x ≈ 0.85), background plants (x ≈ 1.05–1.35), then greenhouse
//! supports, trellis wires and the walls.

use std::f64::consts::PI;

use nalgebra::UnitQuaternion;
use obstadiff_core::Pose;
use obstadiff_core::frame::label;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::geometry::{Shape, Solid, V3};
use crate::plants::{POT_HEIGHT, Part, Species, pepper_plant, species_plant};

/// What a primitive does on contact with the robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Leaves and petioles: contact is a collision event; deep penetration fails.
    Foliage,
    /// Stems and stalks: striking one fails the trial.
    Stem,
    /// Pots, bench, supports, walls, wires: contact is a collision event; any real
    /// penetration fails.
    Rigid,
    /// The target fruit: touching it with the tip completes the task.
    Target,
}

/// Procedural surface texture, multiplied into the base colour.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Texture {
    Plain,
    /// Value noise of `scale` cycles per metre, brightness varying by ±`amount`.
    Mottled {
        scale: f32,
        amount: f32,
    },
    /// Leaf venation: a lighter midrib and lateral veins, ±`amount`.
    Veined {
        amount: f32,
    },
}

/// Base colour (linear RGB in `[0, 1]`) and texture.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Appearance {
    pub color: [f32; 3],
    pub texture: Texture,
}

/// One primitive of the scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Primitive {
    pub shape: Shape,
    /// [`obstadiff_core::frame::label`]: background 0, obstacle 1, target 2.
    pub label: u8,
    pub role: Role,
    pub appearance: Appearance,
    /// Index into [`Scene::objects`].
    pub object: usize,
}

/// What an object is (for descriptions and the layout plot).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "species")]
pub enum ObjectKind {
    TargetPlant,
    Obstacle(Species),
    BackgroundPlant(Species),
    Bench,
    Support,
    Wire,
    Wall,
}

/// A named group of primitives with its footprint on the bench.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneObject {
    pub kind: ObjectKind,
    /// Centre of the footprint (x, y).
    pub position: [f64; 2],
    /// Radius of the footprint (pot or crown).
    pub radius: f64,
}

/// The target fruit varieties: the training purple pepper and two unseen green ones.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variety {
    /// Training target: dark purple bell, 7 × 7 × 8 cm.
    Purple,
    /// Unseen: dark green blocky bell, 8.4 × 8 × 9 cm.
    GreenBell,
    /// Unseen: light lime-green elongated pepper, 6 × 6 × 9 cm.
    GreenLong,
}

impl Variety {
    pub fn name(&self) -> &'static str {
        match self {
            Variety::Purple => "purple",
            Variety::GreenBell => "green-bell",
            Variety::GreenLong => "green-long",
        }
    }

    /// Semi-axes (m) and colour.
    fn look(&self) -> (V3, [f32; 3]) {
        match self {
            Variety::Purple => (V3::new(0.035, 0.035, 0.04), [0.16, 0.025, 0.12]),
            Variety::GreenBell => (V3::new(0.042, 0.040, 0.045), [0.05, 0.22, 0.03]),
            Variety::GreenLong => (V3::new(0.030, 0.030, 0.045), [0.22, 0.40, 0.05]),
        }
    }
}

/// Where the target fruit hangs and how.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TargetPlacement {
    /// Fruit centre, inside [`TARGET_REGION`].
    pub position: [f64; 3],
    /// 0: hanging upright; 1: tilted sideways by 35° with the stalk from the side.
    pub orientation: u8,
    pub variety: Variety,
}

/// An obstacle layout: which species stands in which of the three slots, where the row
/// stands and how each plant is turned.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObstacleLayout {
    /// Species from the robot's right (−y) to its left (+y).
    pub order: [Species; 3],
    /// Shift of the whole row (x, y), metres.
    pub shift: [f64; 2],
    /// Rotation of each plant about its stem, radians.
    pub yaw: [f64; 3],
}

/// Everything that determines a scene.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneSpec {
    /// Seed of the greenhouse's plants: the same three obstacle plants and the same
    /// background are used in every scene of a benchmark, as in the real testbed.
    pub greenhouse_seed: u64,
    /// Seed of this scene's own details: the target plant's leaves and the light.
    pub scene_seed: u64,
    pub target: TargetPlacement,
    pub layout: ObstacleLayout,
}

/// Light of the scene; changes RGB only, never depth or labels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Illumination {
    /// Unit vector pointing towards the sun / main light.
    pub direction: [f64; 3],
    /// Direct light intensity (1 = bright overcast noon).
    pub intensity: f64,
    /// Diffuse sky light relative to direct.
    pub ambient: f64,
    /// Colour temperature of the light, kelvin.
    pub color_temperature_k: f64,
    /// Camera exposure gain.
    pub exposure: f64,
    /// Hour of the day the light was drawn for (diurnal variation).
    pub hour: f64,
}

impl Illumination {
    /// A diurnal light: sun position, intensity and colour follow the hour of the day.
    pub fn diurnal(rng: &mut ChaCha8Rng) -> Self {
        let hour: f64 = rng.random_range(7.0..19.0);
        let day = ((hour - 6.0) / 12.0 * PI).sin().max(0.05); // 0 at 6 h and 18 h, 1 at noon
        let elevation = (day * 65f64.to_radians()).max(8f64.to_radians());
        let azimuth = PI * (0.5 - (hour - 12.0) / 12.0) + rng.random_range(-0.3..0.3);
        let dir = V3::new(
            elevation.cos() * azimuth.cos(),
            elevation.cos() * azimuth.sin(),
            elevation.sin(),
        );
        Illumination {
            direction: [dir.x, dir.y, dir.z],
            intensity: 0.55 + 0.6 * day * rng.random_range(0.8..1.1),
            ambient: rng.random_range(0.35..0.55),
            color_temperature_k: 3200.0 + 3300.0 * day + rng.random_range(-300.0..300.0),
            exposure: rng.random_range(0.8..1.25),
            hour,
        }
    }
}

/// The target fruit as the task sees it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Fruit {
    /// Centre and orientation (local z = the fruit's long axis, towards the stalk).
    pub pose: Pose,
    pub radii: [f64; 3],
    pub variety: Variety,
}

/// A whole scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    pub spec: SceneSpec,
    pub primitives: Vec<Primitive>,
    pub objects: Vec<SceneObject>,
    pub illumination: Illumination,
    pub fruit: Fruit,
}

/// Where target fruit centres may lie: `[x, y, z]` min and max, metres.
pub const TARGET_REGION: ([f64; 3], [f64; 3]) = ([0.80, -0.10, 0.02], [0.90, 0.10, 0.14]);
/// Top of the bench (world z).
pub const BENCH_TOP_Z: f64 = -0.30;
/// Soil surface of every pot (world z).
pub const SOIL_Z: f64 = BENCH_TOP_Z + POT_HEIGHT;
/// Pot centres of the obstacle row before the layout's shift: x, and y per slot.
pub const OBSTACLE_ROW_X: f64 = 0.66;
/// The aisle in front of the bench is kept clear: no foliage reaches nearer the robot
/// than this (world x), so the arm at home touches nothing.
pub const AISLE_X: f64 = 0.48;
pub const OBSTACLE_SLOTS_Y: [f64; 3] = [-0.14, 0.0, 0.14];
/// Floor (world z).
const FLOOR_Z: f64 = -0.95;

struct Builder {
    primitives: Vec<Primitive>,
    objects: Vec<SceneObject>,
}

impl Builder {
    fn object(&mut self, kind: ObjectKind, position: [f64; 2], radius: f64) -> usize {
        self.objects.push(SceneObject {
            kind,
            position,
            radius,
        });
        self.objects.len() - 1
    }

    fn add(&mut self, object: usize, label: u8, part: Part, pose: &Pose) {
        let shape = part.shape.transformed(pose);
        if part.role == Role::Foliage && Solid::new(&shape).aabb().min.x < AISLE_X {
            return; // Trimmed: the aisle stays clear.
        }
        self.primitives.push(Primitive {
            shape,
            label,
            role: part.role,
            appearance: part.appearance,
            object,
        });
    }

    fn rigid(&mut self, object: usize, shape: Shape, color: [f32; 3], texture: Texture) {
        self.primitives.push(Primitive {
            shape,
            label: label::BACKGROUND,
            role: Role::Rigid,
            appearance: Appearance { color, texture },
            object,
        });
    }

    fn pot(&mut self, object: usize, at: V3, radius: f64, color: [f32; 3]) {
        self.rigid(
            object,
            Shape::Cylinder {
                a: V3::new(at.x, at.y, BENCH_TOP_Z),
                b: V3::new(at.x, at.y, SOIL_Z),
                radius,
            },
            color,
            Texture::Mottled {
                scale: 40.0,
                amount: 0.1,
            },
        );
    }

    /// A plant whose parts are in the frame `pose` (soil at its origin), with its pot.
    fn plant(&mut self, kind: ObjectKind, label: u8, parts: Vec<Part>, pose: &Pose, pot: f64) {
        let at = pose.position;
        let obj = self.object(kind, [at.x, at.y], pot);
        let pot_color = match kind {
            ObjectKind::TargetPlant => [0.42, 0.17, 0.08],
            _ => [0.04, 0.04, 0.045],
        };
        self.pot(obj, at, pot, pot_color);
        for p in parts {
            self.add(obj, label, p, pose);
        }
    }
}

fn mottled(scale: f32, amount: f32) -> Texture {
    Texture::Mottled { scale, amount }
}

impl Scene {
    /// Builds the scene of `spec`; the same spec always gives the same scene.
    pub fn build(spec: &SceneSpec) -> Scene {
        let mut b = Builder {
            primitives: Vec::new(),
            objects: Vec::new(),
        };
        let mut green = ChaCha8Rng::seed_from_u64(spec.greenhouse_seed);
        let mut own = ChaCha8Rng::seed_from_u64(spec.scene_seed ^ 0x05ee_d0f5_ce0e);

        // Greenhouse structure.
        let bench = b.object(ObjectKind::Bench, [1.025, 0.0], 0.9);
        b.rigid(
            bench,
            Shape::Cuboid {
                center: V3::new(1.025, 0.0, BENCH_TOP_Z - 0.025),
                rotation: UnitQuaternion::identity(),
                half: V3::new(0.475, 0.9, 0.025),
            },
            [0.36, 0.36, 0.37],
            mottled(25.0, 0.12),
        );
        let wall = b.object(ObjectKind::Wall, [2.6, 0.0], 0.0);
        for (center, half, color) in [
            (
                V3::new(1.5, 0.0, FLOOR_Z - 0.02),
                V3::new(3.0, 3.0, 0.02),
                [0.30, 0.29, 0.27],
            ),
            (
                V3::new(2.62, 0.0, 0.5),
                V3::new(0.02, 3.0, 1.6),
                [0.62, 0.64, 0.62],
            ),
            (
                V3::new(1.0, 2.2, 0.5),
                V3::new(2.0, 0.02, 1.6),
                [0.58, 0.60, 0.58],
            ),
            (
                V3::new(1.0, -2.2, 0.5),
                V3::new(2.0, 0.02, 1.6),
                [0.58, 0.60, 0.58],
            ),
        ] {
            b.rigid(
                wall,
                Shape::Cuboid {
                    center,
                    rotation: UnitQuaternion::identity(),
                    half,
                },
                color,
                mottled(6.0, 0.15),
            );
        }
        let support = b.object(ObjectKind::Support, [1.55, 0.0], 0.03);
        for y in [-0.85, 0.0, 0.85] {
            b.rigid(
                support,
                Shape::Cylinder {
                    a: V3::new(1.55, y, FLOOR_Z),
                    b: V3::new(1.55, y, 1.1),
                    radius: 0.025,
                },
                [0.42, 0.42, 0.44],
                mottled(30.0, 0.08),
            );
        }
        let wire = b.object(ObjectKind::Wire, [1.2, 0.0], 0.0);
        let wire_look = [0.55, 0.55, 0.52];
        for z in [0.2, 0.5, 0.8] {
            b.rigid(
                wire,
                Shape::Capsule {
                    a: V3::new(1.55, -0.85, z),
                    b: V3::new(1.55, 0.85, z),
                    radius: 0.0015,
                },
                wire_look,
                Texture::Plain,
            );
        }
        // An overhead trellis wire above the target plants.
        b.rigid(
            wire,
            Shape::Capsule {
                a: V3::new(0.95, -0.9, 0.48),
                b: V3::new(0.95, 0.9, 0.48),
                radius: 0.0015,
            },
            wire_look,
            Texture::Plain,
        );

        // Obstacle plants: the greenhouse's three plants, one per species, placed by the layout.
        let mut species_parts: Vec<(Species, Vec<Part>)> = Species::ALL
            .iter()
            .map(|&s| (s, species_plant(s, 1.0, &mut green)))
            .collect();
        for (slot, &species) in spec.layout.order.iter().enumerate() {
            let Some(idx) = species_parts.iter().position(|(s, _)| *s == species) else {
                continue; // A species listed twice gets one plant; layouts never do that.
            };
            let (_, parts) = species_parts.swap_remove(idx);
            let pose = Pose::new(
                V3::new(
                    OBSTACLE_ROW_X + spec.layout.shift[0],
                    OBSTACLE_SLOTS_Y[slot] + spec.layout.shift[1],
                    SOIL_Z,
                ),
                UnitQuaternion::from_euler_angles(0.0, 0.0, spec.layout.yaw[slot]),
            );
            b.plant(
                ObjectKind::Obstacle(species),
                label::OBSTACLE,
                parts,
                &pose,
                0.07,
            );
        }

        // Background plants along the back of the bench.
        for k in 0..6 {
            // Mostly broad-leaf and bushy: a wall of foliage behind the target.
            let species = [
                Species::BroadLeaf,
                Species::BushySmallLeaf,
                Species::TallThin,
            ][k % 3];
            let y = -0.7 + 0.28 * k as f64 + green.random_range(-0.05..0.05);
            let x = green.random_range(1.08..1.35);
            let parts = species_plant(species, green.random_range(0.9..1.3), &mut green);
            let pose = Pose::new(
                V3::new(x, y, SOIL_Z),
                UnitQuaternion::from_euler_angles(0.0, 0.0, green.random_range(0.0..6.3)),
            );
            b.plant(
                ObjectKind::BackgroundPlant(species),
                label::BACKGROUND,
                parts,
                &pose,
                0.08,
            );
        }

        // The target plant and its fruit.
        let t = spec.target;
        let (radii, color) = t.variety.look();
        let fruit_center = V3::from(t.position);
        let tilt = if t.orientation == 0 {
            0.0
        } else {
            35f64.to_radians()
        };
        let fruit_rot = UnitQuaternion::from_euler_angles(tilt, 0.0, 0.0);
        let fruit_top = fruit_center + fruit_rot * V3::new(0.0, 0.0, radii.z);
        let plant_at = V3::new(fruit_center.x + 0.07, fruit_center.y, SOIL_Z);
        let plant_pose = Pose::new(plant_at, UnitQuaternion::identity());
        let local = |p: V3| p - plant_at;
        let (parts, peduncle) = pepper_plant(local(fruit_center), local(fruit_top), &mut own);
        let target_obj = b.object(ObjectKind::TargetPlant, [plant_at.x, plant_at.y], 0.08);
        b.pot(target_obj, plant_at, 0.08, [0.42, 0.17, 0.08]);
        for p in parts {
            b.add(target_obj, label::OBSTACLE, p, &plant_pose);
        }
        b.add(target_obj, label::OBSTACLE, peduncle, &plant_pose);
        b.primitives.push(Primitive {
            shape: Shape::Ellipsoid {
                center: fruit_center,
                rotation: fruit_rot,
                radii,
            },
            label: label::TARGET,
            role: Role::Target,
            appearance: Appearance {
                color,
                texture: mottled(45.0, 0.12),
            },
            object: target_obj,
        });
        b.primitives.push(Primitive {
            shape: Shape::Ellipsoid {
                center: fruit_top,
                rotation: fruit_rot,
                radii: V3::new(radii.x * 0.45, radii.y * 0.45, 0.008),
            },
            label: label::TARGET,
            role: Role::Target,
            appearance: Appearance {
                color: [0.10, 0.22, 0.04],
                texture: Texture::Plain,
            },
            object: target_obj,
        });
        // A trellis string from the pot to the overhead wire.
        b.rigid(
            wire,
            Shape::Capsule {
                a: plant_at + V3::new(0.03, 0.0, 0.0),
                b: V3::new(0.95, plant_at.y, 0.48),
                radius: 0.001,
            },
            [0.75, 0.72, 0.62],
            Texture::Plain,
        );

        Scene {
            spec: *spec,
            primitives: b.primitives,
            objects: b.objects,
            illumination: Illumination::diurnal(&mut own),
            fruit: Fruit {
                pose: Pose::new(fruit_center, fruit_rot),
                radii: [radii.x, radii.y, radii.z],
                variety: t.variety,
            },
        }
    }

    /// Pretty JSON of the whole scene (rebuilds exactly with [`Scene::from_json`]).
    pub fn to_json(&self) -> Result<String, serde_json::Error> {
        serde_json::to_string_pretty(self)
    }

    pub fn from_json(text: &str) -> Result<Scene, serde_json::Error> {
        serde_json::from_str(text)
    }
}
