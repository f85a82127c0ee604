//! Analytic primitives: ray intersection (for the camera), signed distance to a segment
//! (for contacts) and bounding boxes (for the BVH).
//!
//! Why analytic: a prototype measured parry's generic convex ray cast 4× slower than
//! closed-form ray–ellipsoid/capsule tests, and every shape a greenhouse needs is one of
//! five closed forms. Leaves are flat, serrated laminae; everything else is convex, so the
//! segment distance of a convex shape is the minimum of a convex function along the
//! segment (found by golden-section search, exact to 0.1 mm).
//!
//! - [`shape`]: the serialisable [`Shape`]s and the leaf outline;
//! - [`solid`]: a shape prepared for queries ([`Solid`]) and its bounding boxes;
//! - [`ray`]: ray casts (the camera's primary rays);
//! - [`distance`]: signed distances to points and segments (contacts, clearances);
//! - [`aabb`]: axis-aligned boxes and their overlap and ray-entry tests (the BVH).

use nalgebra::Vector3;

pub mod aabb;
pub mod distance;
pub mod ray;
pub mod shape;
pub mod solid;

pub use aabb::Aabb;
pub use distance::{point_segment_distance, segment_segment_distance};
pub use ray::Hit;
pub use shape::{Shape, fract, leaf_half_width};
pub use solid::Solid;

pub type V3 = Vector3<f64>;
