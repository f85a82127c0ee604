//! A bounding-volume hierarchy over the scene's primitives (median split on the widest
//! centroid axis), used for nearest-hit ray casts and box-overlap contact queries.

use crate::geometry::{Aabb, V3};

#[derive(Clone, Debug)]
struct Node {
    aabb: Aabb,
    /// Leaf: first index into `order`; inner: index of the left child (right = left + 1).
    start: u32,
    /// Number of primitives in a leaf, 0 for inner nodes.
    count: u32,
}

/// The hierarchy; primitive ids are indices into the slice it was built from.
#[derive(Clone, Debug)]
pub struct Bvh {
    nodes: Vec<Node>,
    order: Vec<u32>,
}

const LEAF_SIZE: usize = 2;

impl Bvh {
    pub fn build(boxes: &[Aabb]) -> Self {
        let mut bvh = Bvh {
            nodes: Vec::with_capacity(2 * boxes.len().max(1)),
            order: (0..boxes.len() as u32).collect(),
        };
        bvh.nodes.push(Node {
            aabb: Aabb::empty(),
            start: 0,
            count: 0,
        });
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
        self.nodes[node].aabb = aabb;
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
        let mid = (hi - lo) / 2;
        items.select_nth_unstable_by(mid, |&a, &b| {
            let ca = boxes[a as usize].center()[axis];
            let cb = boxes[b as usize].center()[axis];
            ca.total_cmp(&cb)
        });
        let left = self.nodes.len();
        for _ in 0..2 {
            self.nodes.push(Node {
                aabb: Aabb::empty(),
                start: 0,
                count: 0,
            });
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
        let inv = d.map(|c| 1.0 / c);
        let mut best: Option<(usize, f64)> = None;
        let mut t_best = t_max;
        let mut stack = [0u32; 64];
        let mut sp = 0usize;
        self.nodes[0].aabb.ray_entry(o, &inv, t_best)?;
        stack[sp] = 0;
        sp += 1;
        while sp > 0 {
            sp -= 1;
            let node = &self.nodes[stack[sp] as usize];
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
            let tl = self.nodes[l].aabb.ray_entry(o, &inv, t_best);
            let tr = self.nodes[l + 1].aabb.ray_entry(o, &inv, t_best);
            // Push the farther child first so the nearer one is visited first.
            match (tl, tr) {
                (Some(a), Some(b)) => {
                    let (near, far) = if a <= b { (l, l + 1) } else { (l + 1, l) };
                    if sp + 2 <= stack.len() {
                        stack[sp] = far as u32;
                        stack[sp + 1] = near as u32;
                        sp += 2;
                    }
                }
                (Some(_), None) => {
                    stack[sp] = l as u32;
                    sp += 1;
                }
                (None, Some(_)) => {
                    stack[sp] = (l + 1) as u32;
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
            if !node.aabb.intersects(query) {
                continue;
            }
            if node.count > 0 {
                let s = node.start as usize;
                for &id in &self.order[s..s + node.count as usize] {
                    f(id as usize);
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
