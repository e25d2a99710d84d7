//! The street domain (pretraining, KITTI-like): a city grid of roads with
//! facades, parked cars and billboard trees, seen from a car that drives
//! forward and turns at intersections (10 Hz).

use super::geometry::{Bvh, Cuboid, Prim, Rect};
use super::math::{smoothstep, v3, Pose, M3, V3};
use super::noise::LayoutRng;
use super::path::{Path, Turn, P2};
use super::scene::{Intrinsics, Lighting, Mover, Scene};
use super::texture::{Material, Rgb};

const PITCH: f64 = 60.0;
const ROAD_HALF: f64 = 7.0;
const WALK: f64 = 4.0;
const LANE: f64 = 2.5;
const TURN_RADIUS: f64 = 10.0;
const CAMERA_HEIGHT: f64 = 1.65;

fn transform(p: Prim, pose: &Pose) -> Prim {
    match p {
        Prim::Rect(mut r) => {
            r.corner = pose.apply(r.corner);
            r.a = pose.rotate(r.a);
            r.b = pose.rotate(r.b);
            r.n = pose.rotate(r.n);
            Prim::Rect(r)
        }
        Prim::Cuboid(mut b) => {
            b.center = pose.apply(b.center);
            b.axes = b.axes.mul_m(&pose.r.transpose());
            Prim::Cuboid(b)
        }
    }
}

fn push_mat(mats: &mut Vec<Material>, m: Material) -> u32 {
    mats.push(m);
    (mats.len() - 1) as u32
}

/// A car in its own frame: origin on the ground under its centre, +z forward.
pub fn car(mats: &mut Vec<Material>, rng: &mut LayoutRng) -> Vec<Prim> {
    let palette: [Rgb; 6] =
        [[0.6, 0.05, 0.04], [0.05, 0.12, 0.4], [0.75, 0.75, 0.72], [0.08, 0.08, 0.09], [0.4, 0.42, 0.45], [0.7, 0.55, 0.1]];
    let paint = palette[rng.below(6) as usize];
    let body = push_mat(mats, Material::CarBody { paint, seed: rng.u64() });
    let cabin = push_mat(mats, Material::CarCabin { paint });
    let tyre = push_mat(mats, Material::Rubber);
    let len = rng.range(3.8, 4.6);
    let mut prims = vec![
        Prim::Cuboid(Cuboid::standing(v3(0.0, -0.3, 0.0), 0.0, v3(1.8, 0.75, len), body, body)),
        Prim::Cuboid(Cuboid::standing(v3(0.0, -1.05, -0.25), 0.0, v3(1.6, 0.55, len * 0.5), cabin, body)),
    ];
    for (sx, sz) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
        let base = v3(sx * 0.78, 0.0, sz * len * 0.32);
        prims.push(Prim::Cuboid(Cuboid::standing(base, 0.0, v3(0.26, 0.62, 0.62), tyre, tyre)));
    }
    prims
}

fn tree(mats: &mut Vec<Material>, rng: &mut LayoutRng, at: V3) -> Vec<Prim> {
    let m = push_mat(mats, Material::Tree { seed: rng.u64() });
    let (w, h) = (rng.range(3.5, 5.0), rng.range(6.0, 9.0));
    let yaw = rng.range(0.0, core::f64::consts::PI);
    (0..2)
        .map(|k| {
            let a = M3::rot_y(yaw + k as f64 * core::f64::consts::FRAC_PI_2).mul_v(v3(w, 0.0, 0.0));
            Prim::Rect(Rect::new(at - a * 0.5, a, v3(0.0, -h, 0.0), true, m))
        })
        .collect()
}

fn building(mats: &mut Vec<Material>, rng: &mut LayoutRng, lo: P2, hi: P2) -> Prim {
    let walls: [Rgb; 6] =
        [[0.55, 0.3, 0.2], [0.7, 0.65, 0.55], [0.5, 0.5, 0.52], [0.75, 0.7, 0.6], [0.45, 0.25, 0.2], [0.6, 0.55, 0.45]];
    let trims: [Rgb; 3] = [[0.85, 0.85, 0.82], [0.2, 0.2, 0.2], [0.45, 0.35, 0.25]];
    let wall = walls[rng.below(6) as usize];
    let brick = rng.chance(0.45);
    let m = push_mat(
        mats,
        Material::Facade {
            wall,
            trim: trims[rng.below(3) as usize],
            floor_h: rng.range(2.9, 3.6),
            win_pitch: rng.range(2.2, 3.4),
            brick,
            seed: rng.u64(),
        },
    );
    let height = rng.range(7.0, 24.0);
    let centre = P2 { x: 0.5 * (lo.x + hi.x), z: 0.5 * (lo.z + hi.z) };
    Prim::Cuboid(Cuboid::standing(centre.to3(0.0), 0.0, v3(hi.x - lo.x, height, hi.z - lo.z), m, m))
}

/// Buildings, trees and parked cars of the block whose low corner is grid
/// point (i, j).
fn block(mats: &mut Vec<Material>, rng: &mut LayoutRng, i: i64, j: i64, prims: &mut Vec<Prim>) {
    let edge = ROAD_HALF + WALK;
    let (x0, z0) = (i as f64 * PITCH + edge, j as f64 * PITCH + edge);
    let size = PITCH - 2.0 * edge;
    let (x1, z1) = (x0 + size, z0 + size);
    // Four sides: fronts along -z, +z (run in x) and -x, +x (run in z).
    for side in 0..4 {
        let mut s = 0.0;
        while s < size - 4.0 {
            let w = rng.range(8.0, 18.0).min(size - s);
            let depth = rng.range(10.0, 15.0);
            let set = rng.range(0.0, 1.5);
            if !rng.chance(0.12) {
                let (lo, hi) = match side {
                    0 => (P2 { x: x0 + s, z: z0 + set }, P2 { x: x0 + s + w, z: z0 + set + depth }),
                    1 => (P2 { x: x0 + s, z: z1 - set - depth }, P2 { x: x0 + s + w, z: z1 - set }),
                    2 => (P2 { x: x0 + set, z: z0 + s }, P2 { x: x0 + set + depth, z: z0 + s + w }),
                    _ => (P2 { x: x1 - set - depth, z: z0 + s }, P2 { x: x1 - set, z: z0 + s + w }),
                };
                prims.push(building(mats, rng, lo, hi));
            }
            s += w;
        }
        // Trees on the sidewalk and cars parked at the kerb along this side.
        let mut s = rng.range(2.0, 8.0);
        while s < size - 2.0 {
            let (tree_at, car_at, yaw) = match side {
                0 => (P2 { x: x0 + s, z: z0 - 1.3 }, P2 { x: x0 + s, z: z0 - WALK - 1.2 }, core::f64::consts::FRAC_PI_2),
                1 => (P2 { x: x0 + s, z: z1 + 1.3 }, P2 { x: x0 + s, z: z1 + WALK + 1.2 }, -core::f64::consts::FRAC_PI_2),
                2 => (P2 { x: x0 - 1.3, z: z0 + s }, P2 { x: x0 - WALK - 1.2, z: z0 + s }, 0.0),
                _ => (P2 { x: x1 + 1.3, z: z0 + s }, P2 { x: x1 + WALK + 1.2, z: z0 + s }, core::f64::consts::PI),
            };
            if rng.chance(0.55) {
                prims.extend(tree(mats, rng, tree_at.to3(0.0)));
            }
            if s > 4.0 && s < size - 4.0 && rng.chance(0.45) {
                let pose = Pose::new(M3::rot_y(yaw + rng.range(-0.05, 0.05)), car_at.to3(0.0));
                let parts = car(mats, rng);
                prims.extend(parts.into_iter().map(|p| transform(p, &pose)));
            }
            s += rng.range(6.0, 12.0);
        }
    }
}

/// Pose of a vehicle at arc length `s` of `path`, shifted `lateral` metres
/// to the right, facing along the path (or against it with `reverse`).
fn vehicle_pose(path: &Path, s: f64, lateral: f64, reverse: bool) -> Pose {
    let (p, d) = path.at(s);
    let p = p.add(d.right().mul(lateral));
    let yaw = libm::atan2(d.x, d.z) + if reverse { core::f64::consts::PI } else { 0.0 };
    Pose::new(M3::rot_y(yaw), p.to3(0.0))
}

pub fn build(frames: usize, seed: u64, height: usize, width: usize, moving: bool) -> Scene {
    let mut rng = LayoutRng::new(seed, 1);
    let mut mats = vec![Material::StreetGround { pitch: PITCH, road_half: ROAD_HALF, walk: WALK }];
    // The route: turns drawn per intersection, never more than two straight.
    let mut straight_run = 0;
    let mut turn_rng = LayoutRng::new(seed, 2);
    let start = P2 { x: LANE, z: turn_rng.range(5.0, 25.0) };
    let need = frames as f64 * 1.0 + 60.0;
    let path = Path::on_grid(
        start,
        P2 { x: 0.0, z: 1.0 },
        LANE,
        PITCH,
        TURN_RADIUS,
        || {
            let r = turn_rng.range(0.0, 1.0);
            let t = if straight_run >= 1 || r < 0.7 {
                if turn_rng.chance(0.5) {
                    Turn::Left
                } else {
                    Turn::Right
                }
            } else {
                Turn::Straight
            };
            straight_run = if t == Turn::Straight { straight_run + 1 } else { 0 };
            t
        },
        need,
    );
    // Speed: about 1 m per frame on straights, slower through turns.
    let mut s_cam = Vec::with_capacity(frames);
    let mut s = 0.0;
    let phase = rng.range(0.0, core::f64::consts::TAU);
    for i in 0..frames {
        s_cam.push(s);
        let slow = 1.0 - smoothstep(path.distance_to_turn(s) / 12.0);
        s += 0.95 + 0.1 * libm::sin(i as f64 * 0.05 + phase) - 0.4 * slow;
    }
    let camera: Vec<Pose> = s_cam
        .iter()
        .enumerate()
        .map(|(i, &s)| {
            let (p, d) = path.at(s);
            let yaw = libm::atan2(d.x, d.z);
            let pitch = 0.006 * libm::sin(i as f64 * 0.7 + phase) + 0.01;
            let roll = 0.004 * libm::sin(i as f64 * 0.45 + 2.0 * phase);
            let r = M3::rot_y(yaw).mul_m(&M3::rot_x(pitch)).mul_m(&M3::rot_z(roll));
            Pose::new(r, p.to3(-CAMERA_HEIGHT - 0.02 * libm::sin(i as f64 * 0.9 + phase)))
        })
        .collect();
    // Blocks near the route.
    let mut blocks: Vec<(i64, i64)> = Vec::new();
    let reach = 120.0;
    let mut q = -20.0;
    while q < path.length + 40.0 {
        let (p, _) = path.at(q);
        let (i0, i1) = (((p.x - reach) / PITCH).floor() as i64, ((p.x + reach) / PITCH).floor() as i64);
        let (j0, j1) = (((p.z - reach) / PITCH).floor() as i64, ((p.z + reach) / PITCH).floor() as i64);
        for i in i0..=i1 {
            for j in j0..=j1 {
                let c = P2 { x: (i as f64 + 0.5) * PITCH, z: (j as f64 + 0.5) * PITCH };
                if c.sub(p).dot(c.sub(p)).sqrt() < reach && !blocks.contains(&(i, j)) {
                    blocks.push((i, j));
                }
            }
        }
        q += 10.0;
    }
    let mut prims = Vec::new();
    for &(i, j) in &blocks {
        let mut brng = LayoutRng::new(seed ^ super::noise::mix64(((i as u64) << 32) ^ (j as u64 & 0xffff_ffff)), 3);
        block(&mut mats, &mut brng, i, j, &mut prims);
    }
    let mut movers = Vec::new();
    if moving {
        let mut mrng = LayoutRng::new(seed, 4);
        let gap0 = mrng.range(12.0, 18.0);
        let lead: Vec<Pose> = s_cam
            .iter()
            .enumerate()
            .map(|(i, &s)| vehicle_pose(&path, s + gap0 + 4.0 * libm::sin(i as f64 * 0.04), 0.0, false))
            .collect();
        movers.push(Mover { bvh: Bvh::new(car(&mut mats, &mut mrng)), poses: lead });
        for k in 0..3 {
            let s0 = 40.0 + 55.0 * k as f64 + mrng.range(0.0, 20.0);
            let speed = mrng.range(0.8, 1.2);
            let poses = (0..frames).map(|i| vehicle_pose(&path, s0 - speed * i as f64, -2.0 * LANE, true)).collect();
            movers.push(Mover { bvh: Bvh::new(car(&mut mats, &mut mrng)), poses });
        }
    }
    let el = rng.range(0.6, 1.0);
    let az = rng.range(0.0, core::f64::consts::TAU);
    let to_sun = v3(libm::cos(el) * libm::sin(az), -libm::sin(el), libm::cos(el) * libm::cos(az));
    Scene {
        materials: mats,
        statics: Bvh::new(prims),
        shell: Vec::new(),
        ground: Some((0.0, 0)),
        movers,
        light: Lighting::Sun { to_sun, sun: [0.78, 0.75, 0.68], ambient: [0.36, 0.39, 0.45] },
        sky: Some(([0.78, 0.82, 0.86], [0.32, 0.48, 0.78])),
        camera,
        intrinsics: Intrinsics { fx: 718.856, fy: 718.856, cx: 607.1928, cy: 185.2157, width: 1226, height: 370 }.scaled_to(height, width),
        exposure: vec![1.0; frames],
        white_balance: [1.0, 1.0, 1.0],
        dt: 0.1,
    }
}
