//! The indoor domain (unseen, TUM-like): a furnished room with low-texture
//! walls, warm lamp light and white balance, auto-exposure drift, and a
//! hand-held camera (small 6-DoF motion with pure-rotation stretches, 30 Hz).

use super::geometry::{Bvh, Cuboid, Prim, Rect};
use super::math::{smoothstep, v3, Pose, M3, V3};
use super::noise::LayoutRng;
use super::scene::{Intrinsics, Lighting, Mover, Scene};
use super::texture::{Material, Rgb};

const HALF_X: f64 = 3.0;
const HALF_Z: f64 = 3.5;
const HEIGHT: f64 = 2.7;

fn push_mat(mats: &mut Vec<Material>, m: Material) -> u32 {
    mats.push(m);
    (mats.len() - 1) as u32
}

fn boxed(base: V3, yaw: f64, size: V3, mat: u32) -> Prim {
    Prim::Cuboid(Cuboid::standing(base, yaw, size, mat, mat))
}

/// A vertical rectangle on the wall plane `x = wx` or `z = wz`, `along` from
/// the wall's low end, `bottom` above the floor, pushed `off` into the room.
fn on_wall(wall: usize, along: f64, bottom: f64, w: f64, h: f64, off: f64, mat: u32) -> Prim {
    let up = v3(0.0, -h, 0.0);
    let (corner, a) = match wall {
        0 => (v3(-HALF_X + along, -bottom, HALF_Z - off), v3(w, 0.0, 0.0)),
        1 => (v3(-HALF_X + along, -bottom, -HALF_Z + off), v3(w, 0.0, 0.0)),
        2 => (v3(HALF_X - off, -bottom, -HALF_Z + along), v3(0.0, 0.0, w)),
        _ => (v3(-HALF_X + off, -bottom, -HALF_Z + along), v3(0.0, 0.0, w)),
    };
    Prim::Rect(Rect::new(corner, a, up, true, mat))
}

fn table(prims: &mut Vec<Prim>, at: V3, yaw: f64, size: V3, wood: u32) {
    let r = M3::rot_y(yaw);
    prims.push(boxed(at - v3(0.0, size.y - 0.04, 0.0), yaw, v3(size.x, 0.04, size.z), wood));
    for (sx, sz) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
        let off = r.mul_v(v3(sx * (size.x * 0.5 - 0.06), 0.0, sz * (size.z * 0.5 - 0.06)));
        prims.push(boxed(at + off, yaw, v3(0.05, size.y - 0.04, 0.05), wood));
    }
}

fn chair(prims: &mut Vec<Prim>, at: V3, yaw: f64, wood: u32, seat: u32) {
    table(prims, at, yaw, v3(0.44, 0.46, 0.44), wood);
    prims.push(boxed(at - v3(0.0, 0.46, 0.0), yaw, v3(0.42, 0.05, 0.42), seat));
    let back = M3::rot_y(yaw).mul_v(v3(0.0, 0.0, -0.2));
    prims.push(boxed(at + back - v3(0.0, 0.5, 0.0), yaw, v3(0.42, 0.45, 0.04), wood));
}

fn bookshelf(mats: &mut Vec<Material>, rng: &mut LayoutRng, prims: &mut Vec<Prim>, x: f64, wood: u32) {
    let z = HALF_Z - 0.2;
    prims.push(boxed(v3(x, 0.0, z + 0.02), 0.0, v3(1.2, 1.9, 0.36), wood));
    let colours: [Rgb; 6] =
        [[0.6, 0.1, 0.1], [0.1, 0.2, 0.5], [0.15, 0.4, 0.2], [0.75, 0.65, 0.3], [0.85, 0.85, 0.8], [0.3, 0.15, 0.3]];
    for shelf in 0..4 {
        let y = 0.1 + shelf as f64 * 0.45;
        let mut s = -0.55;
        while s < 0.5 {
            let w = rng.range(0.03, 0.08).min(0.55 - s);
            let h = rng.range(0.22, 0.38);
            let m = push_mat(mats, Material::Paint { base: colours[rng.below(6) as usize], seed: rng.u64() });
            prims.push(boxed(v3(x + s + w * 0.5, -y, z - 0.17), 0.0, v3(w * 0.95, h, 0.22), m));
            s += w;
        }
    }
}

fn sofa(prims: &mut Vec<Prim>, at: V3, yaw: f64, fabric: u32) {
    let r = M3::rot_y(yaw);
    prims.push(boxed(at, yaw, v3(2.0, 0.42, 0.9), fabric));
    prims.push(boxed(at + r.mul_v(v3(0.0, 0.0, -0.35)), yaw, v3(2.0, 0.85, 0.2), fabric));
    for sx in [-1.0, 1.0] {
        prims.push(boxed(at + r.mul_v(v3(sx * 0.92, 0.0, 0.0)), yaw, v3(0.18, 0.62, 0.9), fabric));
    }
}

/// The room: (shell of floor, ceiling and walls; furniture and wall decor).
fn room(mats: &mut Vec<Material>, rng: &mut LayoutRng) -> (Vec<Prim>, Vec<Prim>) {
    let wall_colours: [Rgb; 5] = [[0.78, 0.76, 0.7], [0.7, 0.74, 0.72], [0.8, 0.72, 0.62], [0.62, 0.68, 0.74], [0.75, 0.7, 0.72]];
    let wall = push_mat(mats, Material::Paint { base: wall_colours[rng.below(5) as usize], seed: rng.u64() });
    let accent = push_mat(mats, Material::Paint { base: wall_colours[rng.below(5) as usize], seed: rng.u64() });
    let ceiling = push_mat(mats, Material::Paint { base: [0.85, 0.85, 0.83], seed: rng.u64() });
    let floor_wood = push_mat(mats, Material::Wood { base: [0.55, 0.36, 0.2], plank: 0.18, seed: rng.u64() });
    let furniture = push_mat(mats, Material::Wood { base: [0.42, 0.26, 0.14], plank: 0.3, seed: rng.u64() });
    let pale = push_mat(mats, Material::Wood { base: [0.7, 0.55, 0.38], plank: 0.25, seed: rng.u64() });
    let fabrics: [Rgb; 4] = [[0.25, 0.3, 0.45], [0.5, 0.2, 0.15], [0.3, 0.4, 0.3], [0.45, 0.42, 0.4]];
    let fabric = push_mat(mats, Material::Fabric { base: fabrics[rng.below(4) as usize], seed: rng.u64() });
    let seat = push_mat(mats, Material::Fabric { base: fabrics[rng.below(4) as usize], seed: rng.u64() });
    let rug = push_mat(mats, Material::Rug { a: [0.55, 0.15, 0.1], b: [0.8, 0.7, 0.5], seed: rng.u64() });
    let skirting = push_mat(mats, Material::Paint { base: [0.9, 0.9, 0.88], seed: 1 });
    let dark = push_mat(mats, Material::Paint { base: [0.05, 0.05, 0.06], seed: 2 });
    let tiles = push_mat(mats, Material::Tiles { a: [0.8, 0.8, 0.78], grout: [0.5, 0.5, 0.5], size: 0.3 });

    let (w, d, h) = (2.0 * HALF_X, 2.0 * HALF_Z, HEIGHT);
    let mut prims = vec![
        Prim::Rect(Rect::new(v3(-HALF_X, 0.0, -HALF_Z), v3(w, 0.0, 0.0), v3(0.0, 0.0, d), false, floor_wood)),
        Prim::Rect(Rect::new(v3(-HALF_X, -h, -HALF_Z), v3(w, 0.0, 0.0), v3(0.0, 0.0, d), false, ceiling)),
    ];
    let accent_wall = rng.below(4) as usize;
    for k in 0..4 {
        let len = if k < 2 { w } else { d };
        let m = if k == accent_wall { accent } else { wall };
        prims.push(on_wall(k, 0.0, 0.0, len, h, 0.0, m));
        prims.push(on_wall(k, 0.0, 0.0, len, 0.1, 0.01, skirting));
    }
    let shell = core::mem::take(&mut prims);
    // Door, pictures, a tiled strip and a window-like bright panel.
    prims.push(on_wall(1, rng.range(0.5, 4.0), 0.0, 0.9, 2.05, 0.015, pale));
    for k in 0..4 {
        let pic = push_mat(mats, Material::Picture { seed: rng.u64() });
        let (pw, ph) = (rng.range(0.4, 1.0), rng.range(0.35, 0.8));
        let len = if k < 2 { w } else { d };
        prims.push(on_wall(k, rng.range(0.3, len - pw - 0.3), rng.range(1.2, 1.6), pw, ph, 0.02, pic));
    }
    prims.push(on_wall(2, rng.range(0.5, 3.0), 0.9, 2.0, 0.6, 0.01, tiles));
    // Furniture.
    let tx = rng.range(-1.2, 1.2);
    let tz = rng.range(0.6, 1.6);
    let tyaw = rng.range(-0.3, 0.3);
    table(&mut prims, v3(tx, 0.0, tz), tyaw, v3(1.4, 0.75, 0.8), furniture);
    for (k, dz) in [(0, -0.65), (1, 0.65)] {
        let at = v3(tx + rng.range(-0.3, 0.3), 0.0, tz + dz);
        chair(&mut prims, at, tyaw + if k == 0 { 0.0 } else { core::f64::consts::PI }, pale, seat);
    }
    let shelf_x = rng.range(-2.0, 0.0);
    bookshelf(mats, rng, &mut prims, shelf_x, furniture);
    sofa(&mut prims, v3(rng.range(-1.5, 0.4), 0.0, -HALF_Z + 0.5), 0.0, fabric);
    let cab_z = rng.range(-2.0, 0.5);
    prims.push(boxed(v3(HALF_X - 0.35, 0.0, cab_z), 0.0, v3(0.6, 0.8, 1.2), pale));
    prims.push(boxed(v3(HALF_X - 0.4, -0.8, cab_z), 0.0, v3(0.1, 0.4, 0.6), dark));
    // A desk with a screen, a lamp shade and papers against the opposite wall.
    let desk_z = rng.range(-2.0, 1.5);
    let desk = v3(-HALF_X + 0.4, 0.0, desk_z);
    table(&mut prims, desk, 0.0, v3(0.7, 0.74, 1.4), furniture);
    prims.push(boxed(desk + v3(-0.15, -0.74, 0.1), 0.0, v3(0.05, 0.35, 0.55), dark));
    prims.push(boxed(desk + v3(0.05, -0.74, -0.45), 0.0, v3(0.22, 0.04, 0.3), skirting));
    prims.push(boxed(desk + v3(-0.1, -0.74, 0.55), 0.0, v3(0.08, 0.4, 0.08), dark));
    prims.push(boxed(desk + v3(-0.1, -1.14, 0.55), 0.0, v3(0.26, 0.18, 0.26), seat));
    chair(&mut prims, desk + v3(0.7, 0.0, rng.range(-0.3, 0.3)), -core::f64::consts::FRAC_PI_2, pale, seat);
    // A wardrobe and a stack of cardboard boxes in the corners.
    prims.push(boxed(v3(HALF_X - 0.75, 0.0, -HALF_Z + 0.32), 0.0, v3(1.3, 2.1, 0.6), pale));
    let cardboard = push_mat(mats, Material::Paint { base: [0.55, 0.4, 0.25], seed: rng.u64() });
    let (bx, bz) = (HALF_X - 0.5, HALF_Z - 0.5);
    let mut y = 0.0;
    for k in 0..3 {
        let sz = 0.55 - 0.1 * k as f64;
        prims.push(boxed(v3(bx + rng.range(-0.05, 0.05), -y, bz), rng.range(-0.3, 0.3), v3(sz, sz * 0.8, sz), cardboard));
        y += sz * 0.8;
    }
    prims.push(Prim::Rect(Rect::new(
        v3(rng.range(-1.5, 0.0), -0.004, rng.range(-2.5, -1.5)),
        v3(2.2, 0.0, 0.0),
        v3(0.0, 0.0, 1.5),
        false,
        rug,
    )));
    (shell, prims)
}

/// Rate at which translation advances: 0 during pure-rotation stretches.
fn translation_rate(i: f64, stretches: &[(f64, f64)]) -> f64 {
    let mut r = 1.0f64;
    for &(a, b) in stretches {
        let ramp = smoothstep((i - a) / 6.0) * (1.0 - smoothstep((i - b) / 6.0));
        r = r.min(1.0 - ramp);
    }
    r
}

pub fn build(frames: usize, seed: u64, height: usize, width: usize, moving: bool) -> Scene {
    let mut rng = LayoutRng::new(seed, 11);
    let mut mats = Vec::new();
    let (shell, prims) = room(&mut mats, &mut rng);
    // Hand-held motion: sums of slow sinusoids with seeded phases.
    let mut m = LayoutRng::new(seed, 12);
    let ph: Vec<f64> = (0..12).map(|_| m.range(0.0, core::f64::consts::TAU)).collect();
    let yaw0 = m.range(-core::f64::consts::PI, core::f64::consts::PI);
    let e_ph = m.range(0.0, core::f64::consts::TAU);
    // Pure-rotation stretches from their own stream, so that a shorter
    // sequence is a prefix of a longer one with the same seed.
    let mut sr = LayoutRng::new(seed, 14);
    let mut stretches = Vec::new();
    let mut a = sr.range(10.0, 40.0);
    while a < frames as f64 {
        let len = sr.range(18.0, 30.0);
        stretches.push((a, a + len));
        a += len + sr.range(40.0, 80.0);
    }
    let mut tau = 0.0;
    let mut camera = Vec::with_capacity(frames);
    for i in 0..frames {
        let t = i as f64;
        let s = |k: usize, w: f64, x: f64| libm::sin(w * x + ph[k]);
        let pos = v3(
            0.45 * s(0, 0.013, tau) + 0.15 * s(1, 0.037, tau),
            -1.4 + 0.08 * s(2, 0.021, tau) + 0.03 * s(3, 0.09, tau),
            -0.3 + 0.45 * s(4, 0.011, tau) + 0.12 * s(5, 0.043, tau),
        );
        let yaw = yaw0 + 1.1 * s(6, 0.012, t) + 0.25 * s(7, 0.045, t);
        let pitch = -0.3 + 0.12 * s(8, 0.019, t) + 0.03 * s(9, 0.07, t);
        let roll = 0.05 * s(10, 0.023, t) + 0.02 * s(11, 0.08, t);
        let r = M3::rot_y(yaw).mul_m(&M3::rot_x(pitch)).mul_m(&M3::rot_z(roll));
        camera.push(Pose::new(r, pos));
        tau += translation_rate(t, &stretches);
    }
    let exposure = (0..frames)
        .map(|i| {
            let t = i as f64;
            libm::exp(0.2 * libm::sin(t * core::f64::consts::TAU / 97.0 + e_ph) + 0.05 * libm::sin(t * core::f64::consts::TAU / 37.0 + 2.0 * e_ph))
        })
        .collect();
    let mut movers = Vec::new();
    if moving {
        let mut mr = LayoutRng::new(seed, 13);
        let toy = push_mat(&mut mats, Material::Rug { a: [0.8, 0.6, 0.1], b: [0.1, 0.3, 0.7], seed: mr.u64() });
        let cart = vec![boxed(V3::default(), 0.0, v3(0.5, 0.35, 0.6), toy)];
        // Both movers stay where the camera mostly looks: in front of its
        // mean position along its mean heading, inside the room.
        let forward = v3(libm::sin(yaw0), 0.0, libm::cos(yaw0));
        let side = v3(libm::cos(yaw0), 0.0, -libm::sin(yaw0));
        let inside = |p: V3| v3(p.x.clamp(-HALF_X + 0.8, HALF_X - 0.8), 0.0, p.z.clamp(-HALF_Z + 0.8, HALF_Z - 0.8));
        let origin = v3(0.0, 0.0, -0.3);
        let c_cart = inside(origin + forward * 1.7);
        let ph0 = mr.range(0.0, core::f64::consts::TAU);
        let poses = (0..frames)
            .map(|i| {
                let a = ph0 + i as f64 * 0.03;
                let p = c_cart + v3(0.6 * libm::cos(a), 0.0, 0.6 * libm::sin(a));
                Pose::new(M3::rot_y(-a), p)
            })
            .collect();
        movers.push(Mover { bvh: Bvh::new(cart), poses });
        let shirt = push_mat(&mut mats, Material::Fabric { base: [0.6, 0.15, 0.2], seed: mr.u64() });
        let person = vec![
            boxed(V3::default(), 0.0, v3(0.4, 0.85, 0.25), seat_like(&mut mats)),
            boxed(v3(0.0, -0.85, 0.0), 0.0, v3(0.48, 0.65, 0.28), shirt),
            boxed(v3(0.0, -1.5, 0.0), 0.0, v3(0.2, 0.24, 0.22), push_mat(&mut mats, Material::Paint { base: [0.8, 0.6, 0.5], seed: 3 })),
        ];
        let c_walk = origin + forward * 2.4;
        let ph1 = mr.range(0.0, core::f64::consts::TAU);
        let poses = (0..frames)
            .map(|i| {
                let a = i as f64 * 0.015 + ph1;
                let p = inside(c_walk + side * (1.4 * libm::sin(a)));
                // Facing the walking direction: local +z (the chest) along
                // `side`, turned around at each end of the walk.
                let yaw = yaw0 + core::f64::consts::FRAC_PI_2 + if libm::cos(a) >= 0.0 { 0.0 } else { core::f64::consts::PI };
                Pose::new(M3::rot_y(yaw), p)
            })
            .collect();
        movers.push(Mover { bvh: Bvh::new(person), poses });
    }
    let lamps = vec![
        (v3(-1.2, -2.55, -1.0), [2.2, 1.9, 1.5]),
        (v3(1.3, -2.55, 1.5), [1.9, 1.7, 1.4]),
    ];
    Scene {
        materials: mats,
        statics: Bvh::new(prims),
        shell,
        ground: None,
        movers,
        light: Lighting::Lamps { lamps, ambient: [0.22, 0.2, 0.18] },
        sky: None,
        camera,
        intrinsics: Intrinsics { fx: 517.3, fy: 516.5, cx: 318.6, cy: 255.3, width: 640, height: 480 }.scaled_to(height, width),
        exposure,
        white_balance: [1.0, 0.86, 0.66],
        dt: 1.0 / 30.0,
    }
}

fn seat_like(mats: &mut Vec<Material>) -> u32 {
    push_mat(mats, Material::Fabric { base: [0.15, 0.18, 0.3], seed: 17 })
}
