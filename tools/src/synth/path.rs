//! Car paths on a street grid: straight runs joined by quarter-circle turns,
//! evaluated by arc length (and extended straight beyond both ends).

use super::math::{v3, V3};

/// A 2D point or direction in the ground plane (world x, z).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct P2 {
    pub x: f64,
    pub z: f64,
}

// Plain methods rather than operator traits keep the path code short.
#[allow(clippy::should_implement_trait)]
impl P2 {
    pub fn add(self, o: P2) -> P2 {
        P2 { x: self.x + o.x, z: self.z + o.z }
    }
    pub fn sub(self, o: P2) -> P2 {
        P2 { x: self.x - o.x, z: self.z - o.z }
    }
    pub fn mul(self, s: f64) -> P2 {
        P2 { x: self.x * s, z: self.z * s }
    }
    pub fn dot(self, o: P2) -> f64 {
        self.x * o.x + self.z * o.z
    }
    /// The right-hand direction of a heading in a y-down world.
    pub fn right(self) -> P2 {
        P2 { x: self.z, z: -self.x }
    }
    pub fn to3(self, y: f64) -> V3 {
        v3(self.x, y, self.z)
    }
}

#[derive(Clone, Copy, Debug)]
enum Seg {
    Straight { a: P2, d: P2, len: f64 },
    /// Points `c + r0 cos(phi) + r1 sin(phi)` for phi in [0, pi/2].
    Arc { c: P2, r0: P2, r1: P2, len: f64 },
}

impl Seg {
    fn len(&self) -> f64 {
        match self {
            Seg::Straight { len, .. } | Seg::Arc { len, .. } => *len,
        }
    }
    /// Position and unit heading at arc length `s` within the segment.
    fn at(&self, s: f64) -> (P2, P2) {
        match *self {
            Seg::Straight { a, d, .. } => (a.add(d.mul(s)), d),
            Seg::Arc { c, r0, r1, len } => {
                let phi = s / len * core::f64::consts::FRAC_PI_2;
                let (sn, cs) = (libm::sin(phi), libm::cos(phi));
                let p = c.add(r0.mul(cs)).add(r1.mul(sn));
                let r = (r0.dot(r0)).sqrt();
                let d = r0.mul(-sn / r).add(r1.mul(cs / r));
                (p, d)
            }
        }
    }
}

pub struct Path {
    segs: Vec<Seg>,
    /// Arc-length intervals of the turns (for slowing down).
    pub turns: Vec<(f64, f64)>,
    pub length: f64,
}

#[derive(Clone, Copy, PartialEq, Debug)]
pub enum Turn {
    Straight,
    Left,
    Right,
}

impl Path {
    /// A path starting at `start` heading `dir` (axis-aligned), driving in
    /// the lane `lane` metres right of the road centre, through grid
    /// intersections `pitch` apart, taking the `turns` in order with turn
    /// radius `radius`, until at least `min_len` metres.
    pub fn on_grid(start: P2, dir: P2, lane: f64, pitch: f64, radius: f64, mut turns: impl FnMut() -> Turn, min_len: f64) -> Path {
        let mut segs = Vec::new();
        let mut turn_iv = Vec::new();
        let (mut p, mut d) = (start, dir);
        let mut total = 0.0;
        // Centre of the next intersection ahead on the current road.
        let centre_line = p.sub(d.right().mul(lane));
        let along = centre_line.dot(d);
        let next_k = (along / pitch).floor() + 1.0;
        let mut c = centre_line.sub(d.mul(along)).add(d.mul(next_k * pitch));
        while total < min_len {
            let t = turns();
            if t == Turn::Straight {
                c = c.add(d.mul(pitch));
                continue;
            }
            let d2 = if t == Turn::Right { d.right() } else { d.right().mul(-1.0) };
            let a = c.add(d.right().mul(lane));
            let b = c.add(d2.right().mul(lane));
            let q = a.add(d.mul(b.sub(a).dot(d)));
            let s = q.sub(d.mul(radius));
            let e = q.add(d2.mul(radius));
            let run = s.sub(p).dot(d);
            if run > 0.0 {
                segs.push(Seg::Straight { a: p, d, len: run });
                total += run;
            }
            let centre = s.add(d2.mul(radius));
            let len = radius * core::f64::consts::FRAC_PI_2;
            segs.push(Seg::Arc { c: centre, r0: s.sub(centre), r1: e.sub(centre), len });
            turn_iv.push((total, total + len));
            total += len;
            p = e;
            d = d2;
            c = c.add(d2.mul(pitch));
        }
        Path { segs, turns: turn_iv, length: total }
    }

    /// Position and heading at arc length `s` (straight beyond both ends).
    pub fn at(&self, s: f64) -> (P2, P2) {
        let Some(first) = self.segs.first() else {
            return (P2 { x: 0.0, z: s }, P2 { x: 0.0, z: 1.0 });
        };
        if s < 0.0 {
            let (p, d) = first.at(0.0);
            return (p.add(d.mul(s)), d);
        }
        let mut acc = 0.0;
        for seg in &self.segs {
            if s <= acc + seg.len() {
                return seg.at(s - acc);
            }
            acc += seg.len();
        }
        let last = self.segs[self.segs.len() - 1];
        let (p, d) = last.at(last.len());
        (p.add(d.mul(s - acc)), d)
    }

    /// Distance in arc length from `s` to the nearest turn (0 inside one).
    pub fn distance_to_turn(&self, s: f64) -> f64 {
        self.turns.iter().map(|&(a, b)| if s < a { a - s } else if s > b { s - b } else { 0.0 }).fold(f64::INFINITY, f64::min)
    }
}
