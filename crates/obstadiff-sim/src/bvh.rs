//! A bounding-volume hierarchy over the scene's primitives (binned surface-area
//! heuristic on the widest centroid axis), used for nearest-hit ray casts and box-overlap
//! contact queries.

use crate::geometry::{Aabb, V3};

/// A node's box is stored in `f32` (rounded outwards): half the memory traffic and
/// cheaper slab tests than `f64`; the primitives themselves are tested in `f64`.
#[derive(Clone, Debug)]
struct Node {
    lo: [f32; 3],
    hi: [f32; 3],
    /// Leaf: first index into `order`; inner: index of the left child (right = left + 1).
    start: u32,
    /// Number of primitives in a leaf, 0 for inner nodes.
    count: u32,
}

impl Node {
    fn empty() -> Self {
        Node {
            lo: [f32::INFINITY; 3],
            hi: [f32::NEG_INFINITY; 3],
            start: 0,
            count: 0,
        }
    }

    fn set_box(&mut self, b: &Aabb) {
        for i in 0..3 {
            let (lo, hi) = (b.min[i] as f32, b.max[i] as f32);
            self.lo[i] = lo - 1e-6 * (1.0 + lo.abs());
            self.hi[i] = hi + 1e-6 * (1.0 + hi.abs());
        }
    }

    fn overlaps(&self, q: &Aabb) -> bool {
        (0..3).all(|i| f64::from(self.lo[i]) <= q.max[i] && q.min[i] <= f64::from(self.hi[i]))
    }

    /// Entry distance of a ray (origin `o`, reciprocal direction `inv`) before `t_max`.
    #[inline(always)]
    fn entry(&self, o: &[f32; 3], inv: &[f32; 3], t_max: f32) -> Option<f32> {
        let ax = (self.lo[0] - o[0]) * inv[0];
        let bx = (self.hi[0] - o[0]) * inv[0];
        let ay = (self.lo[1] - o[1]) * inv[1];
        let by = (self.hi[1] - o[1]) * inv[1];
        let az = (self.lo[2] - o[2]) * inv[2];
        let bz = (self.hi[2] - o[2]) * inv[2];
        let t0 = ax.min(bx).max(ay.min(by)).max(az.min(bz)).max(0.0);
        let t1 = ax.max(bx).min(ay.max(by)).min(az.max(bz)).min(t_max);
        (t0 <= t1).then_some(t0)
    }
}

/// The hierarchy; primitive ids are indices into the slice it was built from.
#[derive(Clone, Debug)]
pub struct Bvh {
    nodes: Vec<Node>,
    order: Vec<u32>,
    /// The primitives' own boxes, for exact overlap queries.
    boxes: Vec<Aabb>,
}

const LEAF_SIZE: usize = 2;

impl Bvh {
    pub fn build(boxes: &[Aabb]) -> Self {
        let mut bvh = Bvh {
            nodes: Vec::with_capacity(2 * boxes.len().max(1)),
            order: (0..boxes.len() as u32).collect(),
            boxes: boxes.to_vec(),
        };
        bvh.nodes.push(Node::empty());
        if !boxes.is_empty() {
            bvh.split(0, 0, boxes.len(), boxes);
        }
        bvh
    }

    fn split(&mut self, node: usize, lo: usize, hi: usize, boxes: &[Aabb]) {
        let items = &mut self.order[lo..hi];
        let aabb = items
            .iter()
            .fold(Aabb::empty(), |a, &i| a.union(&boxes[i as usize]));
        self.nodes[node].set_box(&aabb);
        if hi - lo <= LEAF_SIZE {
            self.nodes[node].start = lo as u32;
            self.nodes[node].count = (hi - lo) as u32;
            return;
        }
        let centres = items.iter().fold(Aabb::empty(), |a, &i| {
            let c = boxes[i as usize].center();
            Aabb {
                min: a.min.inf(&c),
                max: a.max.sup(&c),
            }
        });
        let ext = centres.max - centres.min;
        let axis = ext.imax();
        items.sort_unstable_by(|&a, &b| {
            let ca = boxes[a as usize].center()[axis];
            let cb = boxes[b as usize].center()[axis];
            ca.total_cmp(&cb)
        });
        // Surface-area heuristic over the sorted order: the split minimising
        // `area(left)·n_left + area(right)·n_right`.
        let n = items.len();
        let mut right_area = vec![0.0; n];
        let mut acc = Aabb::empty();
        for k in (1..n).rev() {
            acc = acc.union(&boxes[items[k] as usize]);
            right_area[k] = acc.area();
        }
        let mut acc = Aabb::empty();
        let mut best = (f64::INFINITY, n / 2);
        for k in 1..n {
            acc = acc.union(&boxes[items[k - 1] as usize]);
            let cost = acc.area() * k as f64 + right_area[k] * (n - k) as f64;
            if cost < best.0 {
                best = (cost, k);
            }
        }
        let mid = best.1;
        let left = self.nodes.len();
        for _ in 0..2 {
            self.nodes.push(Node::empty());
        }
        self.nodes[node].start = left as u32;
        self.split(left, lo, lo + mid, boxes);
        self.split(left + 1, lo + mid, hi, boxes);
    }

    /// Nearest hit: `hit(id, t_max)` returns the hit distance of primitive `id` below
    /// `t_max`, if any. Returns `(id, t)` of the nearest.
    #[inline]
    pub fn cast<F: FnMut(usize, f64) -> Option<f64>>(
        &self,
        o: &V3,
        d: &V3,
        t_max: f64,
        mut hit: F,
    ) -> Option<(usize, f64)> {
        let inv = [1.0 / d.x as f32, 1.0 / d.y as f32, 1.0 / d.z as f32];
        let o = &[o.x as f32, o.y as f32, o.z as f32];
        let far = |t: f64| (t * (1.0 + 1e-6) + 1e-6) as f32;
        let mut best: Option<(usize, f64)> = None;
        let mut t_best = t_max;
        let mut stack = [(0u32, 0.0f32); 64];
        let mut sp = 0usize;
        stack[sp] = (0, self.nodes[0].entry(o, &inv, far(t_best))?);
        sp += 1;
        while sp > 0 {
            sp -= 1;
            let (index, entry) = stack[sp];
            if entry > far(t_best) {
                continue; // Something nearer was hit after this node was pushed.
            }
            let node = &self.nodes[index as usize];
            if node.count > 0 {
                let s = node.start as usize;
                for &id in &self.order[s..s + node.count as usize] {
                    if let Some(t) = hit(id as usize, t_best)
                        && t < t_best
                    {
                        t_best = t;
                        best = Some((id as usize, t));
                    }
                }
                continue;
            }
            let l = node.start as usize;
            let tl = self.nodes[l].entry(o, &inv, far(t_best));
            let tr = self.nodes[l + 1].entry(o, &inv, far(t_best));
            // Push the farther child first so the nearer one is visited first.
            match (tl, tr) {
                (Some(a), Some(b)) => {
                    let (near, far) = if a <= b {
                        ((l, a), (l + 1, b))
                    } else {
                        ((l + 1, b), (l, a))
                    };
                    if sp + 2 <= stack.len() {
                        stack[sp] = (far.0 as u32, far.1);
                        stack[sp + 1] = (near.0 as u32, near.1);
                        sp += 2;
                    }
                }
                (Some(a), None) => {
                    stack[sp] = (l as u32, a);
                    sp += 1;
                }
                (None, Some(b)) => {
                    stack[sp] = ((l + 1) as u32, b);
                    sp += 1;
                }
                (None, None) => {}
            }
        }
        best
    }

    /// Calls `f(id)` for every primitive whose box overlaps `query`.
    pub fn overlapping(&self, query: &Aabb, mut f: impl FnMut(usize)) {
        if self.order.is_empty() {
            return;
        }
        let mut stack = [0u32; 64];
        let mut sp = 1usize;
        while sp > 0 {
            sp -= 1;
            let node = &self.nodes[stack[sp] as usize];
            if !node.overlaps(query) {
                continue;
            }
            if node.count > 0 {
                let s = node.start as usize;
                for &id in &self.order[s..s + node.count as usize] {
                    if self.boxes[id as usize].intersects(query) {
                        f(id as usize);
                    }
                }
            } else if sp + 2 <= stack.len() {
                stack[sp] = node.start;
                stack[sp + 1] = node.start + 1;
                sp += 2;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overlap_query_finds_exactly_the_overlapping_boxes() {
        let boxes: Vec<Aabb> = (0..50)
            .map(|i| {
                let c = V3::new(i as f64 * 0.1, (i % 7) as f64 * 0.1, 0.0);
                Aabb {
                    min: c,
                    max: c + V3::repeat(0.05),
                }
            })
            .collect();
        let bvh = Bvh::build(&boxes);
        let q = Aabb {
            min: V3::new(1.0, 0.0, -1.0),
            max: V3::new(2.0, 0.3, 1.0),
        };
        let mut found = vec![];
        bvh.overlapping(&q, |i| found.push(i));
        found.sort();
        let expect: Vec<usize> = (0..50).filter(|&i| boxes[i].intersects(&q)).collect();
        assert_eq!(found, expect);
    }
}
