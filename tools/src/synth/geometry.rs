//! Ray-primitive intersection (rectangles, oriented boxes) and a BVH over them.
//!
//! Primitives live in the frame of the object they belong to; the scene moves
//! rays into that frame, so a moving object's texture moves with it.

use super::math::{v3, M3, V3};
use super::texture::{Material, Surf};

#[derive(Clone, Copy, Debug)]
pub struct Ray {
    pub o: V3,
    pub d: V3,
}

/// A planar rectangle `corner + a*s + b*t`, `s in [0, la]`, `t in [0, lb]`,
/// two-sided. `b` points "up" for vertical faces so that `t` is a height.
#[derive(Clone, Debug)]
pub struct Rect {
    pub corner: V3,
    pub a: V3,
    pub b: V3,
    pub la: f64,
    pub lb: f64,
    pub vertical: bool,
    pub mat: u32,
    /// Unit normal `a x b`.
    pub n: V3,
}

/// An oriented box: `local = axes * (p - center)`, `|local_k| <= half_k`.
/// Local axis 1 is vertical and points down (the worlds are y-down).
#[derive(Clone, Debug)]
pub struct Cuboid {
    pub center: V3,
    pub axes: M3,
    pub half: V3,
    pub mat_side: u32,
    pub mat_top: u32,
}

#[derive(Clone, Debug)]
pub enum Prim {
    Rect(Rect),
    Cuboid(Cuboid),
}

/// The nearest hit of a ray: distance along the (unnormalised) direction,
/// normal and surface coordinates, all in the primitive's frame.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub t: f64,
    pub normal: V3,
    pub surf: Surf,
    pub mat: u32,
}

const EPS: f64 = 1e-9;

impl Rect {
    pub fn new(corner: V3, a: V3, b: V3, vertical: bool, mat: u32) -> Rect {
        let (la, lb) = (a.norm(), b.norm());
        let (a, b) = (a * (1.0 / la), b * (1.0 / lb));
        Rect { corner, a, b, la, lb, vertical, mat, n: a.cross(b) }
    }
    fn intersect(&self, r: &Ray, t_max: f64, mats: &[Material]) -> Option<Hit> {
        let n = self.n;
        let den = n.dot(r.d);
        if den.abs() < EPS {
            return None;
        }
        let t = n.dot(self.corner - r.o) / den;
        if t <= EPS || t >= t_max {
            return None;
        }
        let p = r.o + r.d * t - self.corner;
        let (s, q) = (p.dot(self.a), p.dot(self.b));
        if s < 0.0 || s > self.la || q < 0.0 || q > self.lb {
            return None;
        }
        let surf = Surf { u: s, v: q, vertical: self.vertical, size_u: self.la, size_v: self.lb };
        let m = mats.get(self.mat as usize)?;
        if m.has_alpha() && !m.opaque(&surf) {
            return None;
        }
        Some(Hit { t, normal: n, surf, mat: self.mat })
    }
    fn bounds(&self) -> (V3, V3) {
        let c = [self.corner, self.corner + self.a * self.la, self.corner + self.b * self.lb];
        let d = self.corner + self.a * self.la + self.b * self.lb;
        let lo = c.iter().fold(d, |m, p| m.min(*p));
        let hi = c.iter().fold(d, |m, p| m.max(*p));
        (lo, hi)
    }
}

impl Cuboid {
    /// A box standing on `base` (its bottom centre; y-down world), rotated by
    /// `yaw` about the vertical axis, with full sizes `size` (x, height, z).
    pub fn standing(base: V3, yaw: f64, size: V3, mat_side: u32, mat_top: u32) -> Cuboid {
        let half = size * 0.5;
        Cuboid { center: base - v3(0.0, half.y, 0.0), axes: M3::rot_y(yaw).transpose(), half, mat_side, mat_top }
    }
    fn intersect(&self, r: &Ray, t_max: f64) -> Option<Hit> {
        let o = self.axes.mul_v(r.o - self.center);
        let d = self.axes.mul_v(r.d);
        let (mut t0, mut t1) = (EPS, t_max);
        let mut axis = 3;
        let mut sign = 0.0;
        for k in 0..3 {
            let (ok, dk, hk) = (o.get(k), d.get(k), self.half.get(k));
            if dk.abs() < EPS {
                if ok.abs() > hk {
                    return None;
                }
                continue;
            }
            let inv = 1.0 / dk;
            let (mut a, mut b) = ((-hk - ok) * inv, (hk - ok) * inv);
            let mut s = -1.0;
            if a > b {
                core::mem::swap(&mut a, &mut b);
                s = 1.0;
            }
            if a > t0 {
                t0 = a;
                axis = k;
                sign = s;
            }
            t1 = t1.min(b);
            if t0 > t1 {
                return None;
            }
        }
        if axis == 3 {
            // The ray starts inside the box: no visible outer face.
            return None;
        }
        let p = o + d * t0;
        let h = self.half;
        let n_local = match axis {
            0 => v3(sign, 0.0, 0.0),
            1 => v3(0.0, sign, 0.0),
            _ => v3(0.0, 0.0, sign),
        };
        let (surf, mat) = match axis {
            0 => (Surf { u: p.z + h.z, v: h.y - p.y, vertical: true, size_u: 2.0 * h.z, size_v: 2.0 * h.y }, self.mat_side),
            2 => (Surf { u: p.x + h.x, v: h.y - p.y, vertical: true, size_u: 2.0 * h.x, size_v: 2.0 * h.y }, self.mat_side),
            _ => (Surf { u: p.x + h.x, v: p.z + h.z, vertical: false, size_u: 2.0 * h.x, size_v: 2.0 * h.z }, self.mat_top),
        };
        Some(Hit { t: t0, normal: self.axes.transpose().mul_v(n_local), surf, mat })
    }
    fn bounds(&self) -> (V3, V3) {
        let rt = self.axes.transpose();
        let mut lo = v3(f64::INFINITY, f64::INFINITY, f64::INFINITY);
        let mut hi = -lo;
        for i in 0..8 {
            let c = v3(
                if i & 1 == 0 { -self.half.x } else { self.half.x },
                if i & 2 == 0 { -self.half.y } else { self.half.y },
                if i & 4 == 0 { -self.half.z } else { self.half.z },
            );
            let p = rt.mul_v(c) + self.center;
            lo = lo.min(p);
            hi = hi.max(p);
        }
        (lo, hi)
    }
}

impl Prim {
    pub fn intersect(&self, r: &Ray, t_max: f64, mats: &[Material]) -> Option<Hit> {
        match self {
            Prim::Rect(q) => q.intersect(r, t_max, mats),
            Prim::Cuboid(b) => b.intersect(r, t_max),
        }
    }
    pub fn bounds(&self) -> (V3, V3) {
        match self {
            Prim::Rect(q) => q.bounds(),
            Prim::Cuboid(b) => b.bounds(),
        }
    }
}

struct Node {
    lo: V3,
    hi: V3,
    /// Leaf: first primitive index and count; inner: left child (right = left + 1).
    first: u32,
    count: u32,
    /// Split axis of an inner node (the left child has the lower centroids).
    axis: u8,
}

/// Bounding-volume hierarchy (median split on the longest centroid axis).
pub struct Bvh {
    prims: Vec<Prim>,
    nodes: Vec<Node>,
}

fn slab(lo: V3, hi: V3, o: V3, inv: V3, t_max: f64) -> bool {
    let (ax, bx) = ((lo.x - o.x) * inv.x, (hi.x - o.x) * inv.x);
    let (ay, by) = ((lo.y - o.y) * inv.y, (hi.y - o.y) * inv.y);
    let (az, bz) = ((lo.z - o.z) * inv.z, (hi.z - o.z) * inv.z);
    let t0 = ax.min(bx).max(ay.min(by)).max(az.min(bz)).max(0.0);
    let t1 = ax.max(bx).min(ay.max(by)).min(az.max(bz)).min(t_max);
    t0 <= t1
}

impl Bvh {
    pub fn new(prims: Vec<Prim>) -> Bvh {
        let boxes: Vec<(V3, V3)> = prims.iter().map(|p| p.bounds()).collect();
        let mut order: Vec<usize> = (0..prims.len()).collect();
        let mut nodes = vec![Node { lo: V3::default(), hi: V3::default(), first: 0, count: 0, axis: 0 }];
        if !prims.is_empty() {
            build(&boxes, &mut order, 0, 0, &mut nodes);
        }
        let mut slots: Vec<Option<Prim>> = prims.into_iter().map(Some).collect();
        let prims = order.iter().filter_map(|&i| slots[i].take()).collect();
        Bvh { prims, nodes }
    }

    /// Nearest hit closer than `t_max`, with the index of the primitive.
    pub fn intersect(&self, r: &Ray, t_max: f64, mats: &[Material]) -> Option<Hit> {
        if self.prims.is_empty() {
            return None;
        }
        let inv = v3(1.0 / r.d.x, 1.0 / r.d.y, 1.0 / r.d.z);
        let mut best: Option<Hit> = None;
        let mut t_best = t_max;
        let mut stack = [0u32; 64];
        let mut sp = 1;
        while sp > 0 {
            sp -= 1;
            let node = &self.nodes[stack[sp] as usize];
            if !slab(node.lo, node.hi, r.o, inv, t_best) {
                continue;
            }
            if node.count > 0 {
                let (f, c) = (node.first as usize, node.count as usize);
                for p in &self.prims[f..f + c] {
                    if let Some(h) = p.intersect(r, t_best, mats) {
                        t_best = h.t;
                        best = Some(h);
                    }
                }
            } else if sp + 2 <= stack.len() {
                // Visit the child nearer along the ray first (pushed last).
                let (near, far) = if r.d.get(node.axis as usize) >= 0.0 {
                    (node.first, node.first + 1)
                } else {
                    (node.first + 1, node.first)
                };
                stack[sp] = far;
                stack[sp + 1] = near;
                sp += 2;
            }
        }
        best
    }
}

fn build(boxes: &[(V3, V3)], order: &mut [usize], offset: usize, node: usize, nodes: &mut Vec<Node>) {
    let mut lo = v3(f64::INFINITY, f64::INFINITY, f64::INFINITY);
    let mut hi = -lo;
    let (mut clo, mut chi) = (lo, hi);
    for &i in order.iter() {
        lo = lo.min(boxes[i].0);
        hi = hi.max(boxes[i].1);
        let c = (boxes[i].0 + boxes[i].1) * 0.5;
        clo = clo.min(c);
        chi = chi.max(c);
    }
    nodes[node].lo = lo;
    nodes[node].hi = hi;
    let ext = chi - clo;
    if order.len() <= 1 || ext.norm() < 1e-9 {
        nodes[node].first = offset as u32;
        nodes[node].count = order.len() as u32;
        return;
    }
    // Binned surface-area heuristic: the split with the least expected cost.
    const BINS: usize = 16;
    let area = |lo: V3, hi: V3| {
        let e = hi - lo;
        e.x * e.y + e.y * e.z + e.z * e.x
    };
    let bin_of = |i: usize, axis: usize| {
        let c = 0.5 * (boxes[i].0.get(axis) + boxes[i].1.get(axis));
        let span = ext.get(axis);
        if span <= 0.0 {
            0
        } else {
            (((c - clo.get(axis)) / span * BINS as f64) as usize).min(BINS - 1)
        }
    };
    let mut best: Option<(f64, usize, usize)> = None;
    for axis in 0..3 {
        if ext.get(axis) <= 0.0 {
            continue;
        }
        let inf = v3(f64::INFINITY, f64::INFINITY, f64::INFINITY);
        let mut bins = [(0usize, inf, -inf); BINS];
        for &i in order.iter() {
            let b = &mut bins[bin_of(i, axis)];
            b.0 += 1;
            b.1 = b.1.min(boxes[i].0);
            b.2 = b.2.max(boxes[i].1);
        }
        for split in 1..BINS {
            let (mut nl, mut ll, mut hl) = (0, inf, -inf);
            let (mut nr, mut lr, mut hr) = (0, inf, -inf);
            for (k, b) in bins.iter().enumerate() {
                if b.0 == 0 {
                    continue;
                }
                if k < split {
                    nl += b.0;
                    ll = ll.min(b.1);
                    hl = hl.max(b.2);
                } else {
                    nr += b.0;
                    lr = lr.min(b.1);
                    hr = hr.max(b.2);
                }
            }
            if nl == 0 || nr == 0 {
                continue;
            }
            let cost = nl as f64 * area(ll, hl) + nr as f64 * area(lr, hr);
            if best.is_none_or(|(c, _, _)| cost < c) {
                best = Some((cost, axis, split));
            }
        }
    }
    let (axis, mid) = match best {
        Some((cost, axis, split)) if cost < order.len() as f64 * area(lo, hi) || order.len() > 8 => {
            // Stable partition by bin, ties kept in index order.
            order.sort_by(|&a, &b| (bin_of(a, axis) >= split).cmp(&(bin_of(b, axis) >= split)).then(a.cmp(&b)));
            (axis, order.iter().filter(|&&i| bin_of(i, axis) < split).count())
        }
        _ => {
            nodes[node].first = offset as u32;
            nodes[node].count = order.len() as u32;
            return;
        }
    };
    let left = nodes.len();
    nodes.push(Node { lo, hi, first: 0, count: 0, axis: 0 });
    nodes.push(Node { lo, hi, first: 0, count: 0, axis: 0 });
    nodes[node].first = left as u32;
    nodes[node].count = 0;
    nodes[node].axis = axis as u8;
    let (a, b) = order.split_at_mut(mid);
    build(boxes, a, offset, left, nodes);
    build(boxes, b, offset + mid, left + 1, nodes);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::noise::LayoutRng;
    use crate::synth::texture::Material;

    #[test]
    fn bvh_finds_the_same_nearest_hit_as_a_linear_scan() {
        let mut rng = LayoutRng::new(3, 0);
        let mats = vec![Material::Rubber];
        let mut prims = Vec::new();
        for _ in 0..300 {
            let c = v3(rng.range(-20.0, 20.0), rng.range(-5.0, 5.0), rng.range(-20.0, 20.0));
            let size = v3(rng.range(0.1, 4.0), rng.range(0.1, 4.0), rng.range(0.1, 4.0));
            if rng.chance(0.5) {
                prims.push(Prim::Cuboid(Cuboid::standing(c, rng.range(-3.0, 3.0), size, 0, 0)));
            } else {
                let a = M3::rot_y(rng.range(-3.0, 3.0)).mul_v(v3(size.x, 0.0, 0.0));
                prims.push(Prim::Rect(Rect::new(c, a, v3(0.0, -size.y, 0.0), true, 0)));
            }
        }
        let bvh = Bvh::new(prims.clone());
        let mut hits = 0;
        for _ in 0..3000 {
            let o = v3(rng.range(-25.0, 25.0), rng.range(-6.0, 6.0), rng.range(-25.0, 25.0));
            let d = v3(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
            let r = Ray { o, d };
            let linear = prims.iter().filter_map(|p| p.intersect(&r, f64::INFINITY, &mats)).map(|h| h.t).fold(f64::INFINITY, f64::min);
            let fast = bvh.intersect(&r, f64::INFINITY, &mats).map(|h| h.t).unwrap_or(f64::INFINITY);
            assert_eq!(linear, fast, "ray {r:?}");
            hits += linear.is_finite() as usize;
        }
        assert!(hits > 500, "only {hits} rays hit something");
    }
}
