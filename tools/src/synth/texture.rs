//! Procedural materials: albedo (and alpha for billboards) as a function of
//! surface coordinates in metres, so a texture moves rigidly with its surface
//! and optical flow is well defined on it.

use super::noise::{cell, fbm2, hash3, unit, value2};

pub type Rgb = [f64; 3];

/// Where on a surface a ray hit, in metres along the surface.
#[derive(Clone, Copy, Debug)]
pub struct Surf {
    /// Horizontal coordinate along the face (or world x on a ground plane).
    pub u: f64,
    /// Height above the bottom of a vertical face (or world z on the ground).
    pub v: f64,
    /// Whether the face is vertical (a wall) or horizontal (a roof, a seat).
    pub vertical: bool,
    /// Size of the face along u and v (for borders and frames).
    pub size_u: f64,
    pub size_v: f64,
}

#[derive(Clone, Debug)]
pub enum Material {
    /// Street grid ground: asphalt roads with markings, curbs, sidewalks.
    StreetGround { pitch: f64, road_half: f64, walk: f64 },
    /// Building facade: brick or plaster with a grid of framed windows.
    Facade { wall: Rgb, trim: Rgb, floor_h: f64, win_pitch: f64, brick: bool, seed: u64 },
    CarBody { paint: Rgb, seed: u64 },
    CarCabin { paint: Rgb },
    Rubber,
    /// Tree billboard: trunk and a noisy crown; transparent elsewhere.
    Tree { seed: u64 },
    Wood { base: Rgb, plank: f64, seed: u64 },
    /// Low-texture paint (indoor walls, ceilings).
    Paint { base: Rgb, seed: u64 },
    Fabric { base: Rgb, seed: u64 },
    Rug { a: Rgb, b: Rgb, seed: u64 },
    Picture { seed: u64 },
    Tiles { a: Rgb, grout: Rgb, size: f64 },
}

fn lerp(a: Rgb, b: Rgb, t: f64) -> Rgb {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

fn scale(a: Rgb, s: f64) -> Rgb {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// 1 inside a band of half-width `w` around 0 in a periodic coordinate, with
/// a soft edge of `soft` (keeps textures band-limited).
fn band(frac: f64, w: f64, soft: f64) -> f64 {
    let d = frac.min(1.0 - frac);
    1.0 - super::math::smoothstep((d - w) / soft)
}

impl Material {
    /// Whether the material is cut out by an alpha mask.
    pub fn has_alpha(&self) -> bool {
        matches!(self, Material::Tree { .. })
    }

    /// Opaque at this point? (always true without an alpha mask)
    pub fn opaque(&self, s: &Surf) -> bool {
        match self {
            Material::Tree { seed } => tree_alpha(*seed, s),
            _ => true,
        }
    }

    /// Linear albedo in `[0, 1]`.
    pub fn albedo(&self, s: &Surf) -> Rgb {
        match self {
            Material::StreetGround { pitch, road_half, walk } => street_ground(*pitch, *road_half, *walk, s),
            Material::Facade { wall, trim, floor_h, win_pitch, brick, seed } => {
                facade(*wall, *trim, *floor_h, *win_pitch, *brick, *seed, s)
            }
            Material::CarBody { paint, seed } => {
                let n = fbm2(s.u * 3.0, s.v * 3.0, *seed, 2);
                if s.vertical && s.v < 0.25 {
                    [0.05, 0.05, 0.055]
                } else if s.vertical && (s.v - 0.55).abs() < 0.03 {
                    scale(*paint, 0.6)
                } else {
                    scale(*paint, 0.9 + 0.2 * n)
                }
            }
            Material::CarCabin { paint } => {
                let glass = s.vertical && s.v > 0.08 && s.v < s.size_v - 0.06 && s.u > 0.1 && s.u < s.size_u - 0.1;
                if glass {
                    let r = 0.5 + 0.5 * value2(s.u * 1.5, s.v * 4.0, 7);
                    [0.05 + 0.08 * r, 0.07 + 0.09 * r, 0.10 + 0.1 * r]
                } else {
                    *paint
                }
            }
            Material::Rubber => [0.04, 0.04, 0.04],
            Material::Tree { seed } => tree_color(*seed, s),
            Material::Wood { base, plank, seed } => wood(*base, *plank, *seed, s),
            Material::Paint { base, seed } => {
                let n = fbm2(s.u * 1.3, s.v * 1.3, *seed, 3);
                scale(*base, 0.97 + 0.06 * n)
            }
            Material::Fabric { base, seed } => {
                let weave = 0.5 + 0.25 * (libm::sin(s.u * 50.0) + libm::sin(s.v * 50.0));
                let n = fbm2(s.u * 4.0, s.v * 4.0, *seed, 3);
                scale(*base, 0.75 + 0.15 * weave + 0.25 * n)
            }
            Material::Rug { a, b, seed } => rug(*a, *b, *seed, s),
            Material::Picture { seed } => picture(*seed, s),
            Material::Tiles { a, grout, size } => {
                let (i, fu) = cell(s.u, *size);
                let (j, fv) = cell(s.v, *size);
                let g = band(fu, 0.02, 0.02).max(band(fv, 0.02, 0.02));
                let tint = 0.9 + 0.1 * unit(hash3(i, j, 3, 11));
                lerp(scale(*a, tint), *grout, g)
            }
        }
    }
}

fn street_ground(pitch: f64, road_half: f64, walk: f64, s: &Surf) -> Rgb {
    let (x, z) = (s.u, s.v);
    let dx = (x - (x / pitch).round() * pitch).abs();
    let dz = (z - (z / pitch).round() * pitch).abs();
    let d_road = dx.min(dz);
    let grain = fbm2(x * 2.5, z * 2.5, 101, 3);
    let patches = value2(x * 0.15, z * 0.15, 102);
    if d_road < road_half {
        let mut c = scale([0.20, 0.20, 0.21], 0.75 + 0.35 * grain + 0.2 * patches);
        // Dashed centre line on roads, not inside intersections.
        let along_z = dx < dz;
        let (across, along, other) = if along_z { (dx, z, dz) } else { (dz, x, dx) };
        if other > road_half + 1.0 {
            let dash = band((along / 6.0).rem_euclid(1.0) * 0.5 + 0.25, 0.12, 0.02);
            let line = 1.0 - super::math::smoothstep((across - 0.08) / 0.03);
            c = lerp(c, [0.85, 0.85, 0.8], dash * line);
            // Solid edge lines near the curb.
            let edge = 1.0 - super::math::smoothstep(((across - (road_half - 0.35)).abs() - 0.06) / 0.03);
            c = lerp(c, [0.8, 0.8, 0.78], edge);
        }
        c
    } else if d_road < road_half + 0.3 {
        scale([0.55, 0.55, 0.53], 0.9 + 0.2 * grain)
    } else if d_road < road_half + walk {
        let (_, fx) = cell(x, 1.5);
        let (_, fz) = cell(z, 1.5);
        let seam = band(fx, 0.01, 0.015).max(band(fz, 0.01, 0.015));
        lerp(scale([0.48, 0.46, 0.43], 0.85 + 0.25 * grain), [0.25, 0.24, 0.23], seam)
    } else {
        scale([0.25, 0.33, 0.15], 0.7 + 0.5 * grain)
    }
}

fn facade(wall: Rgb, trim: Rgb, floor_h: f64, win_pitch: f64, brick: bool, seed: u64, s: &Surf) -> Rgb {
    if !s.vertical {
        let n = fbm2(s.u * 2.0, s.v * 2.0, seed, 3);
        return scale([0.3, 0.29, 0.28], 0.8 + 0.3 * n);
    }
    let n = fbm2(s.u * 1.7, s.v * 1.7, seed, 3);
    let mut c = if brick {
        let row_h = 0.25;
        let (row, fv) = cell(s.v, row_h);
        let shift = if row % 2 == 0 { 0.0 } else { 0.25 };
        let (col, fu) = cell(s.u + shift, 0.5);
        let mortar = band(fv, 0.04, 0.05).max(band(fu, 0.02, 0.025));
        let tint = 0.8 + 0.35 * unit(hash3(col, row, 1, seed));
        lerp(scale(wall, tint * (0.9 + 0.2 * n)), [0.6, 0.58, 0.55], mortar * 0.8)
    } else {
        scale(wall, 0.85 + 0.3 * n)
    };
    // Windows on a grid of floors and columns, framed, with a plinth below.
    let (floor, fv) = cell(s.v, floor_h);
    let (col, fu) = cell(s.u - 0.5 * (s.size_u % win_pitch), win_pitch);
    let in_face = s.u > 0.6 && s.u < s.size_u - 0.6 && s.v < s.size_v - 0.8;
    if s.v < 0.5 {
        return scale([0.35, 0.34, 0.33], 0.8 + 0.3 * n);
    }
    if in_face {
        let (w0, w1, h0, h1) = if floor == 0 { (0.12, 0.88, 0.18, 0.85) } else { (0.25, 0.75, 0.3, 0.8) };
        let fr = 0.06 / win_pitch;
        let frh = 0.06 / floor_h;
        if fu > w0 - fr && fu < w1 + fr && fv > h0 - frh && fv < h1 + frh {
            if fu > w0 && fu < w1 && fv > h0 && fv < h1 {
                let lit = unit(hash3(col, floor, 2, seed));
                let refl = value2(s.u * 0.4, s.v * 0.9, seed ^ 5);
                let base: Rgb = if lit > 0.85 { [0.55, 0.5, 0.35] } else { [0.08, 0.1, 0.13] };
                c = lerp(base, [0.35, 0.42, 0.5], 0.5 * refl);
                // Mullion in the middle of upper-floor windows.
                if floor > 0 && band((fu - 0.5).rem_euclid(1.0), 0.008, 0.006) > 0.5 {
                    c = trim;
                }
            } else {
                c = trim;
            }
        }
    }
    c
}

fn tree_alpha(seed: u64, s: &Surf) -> bool {
    let (w, h) = (s.size_u, s.size_v);
    let cu = s.u - 0.5 * w;
    if cu.abs() < 0.12 + 0.04 * (0.45 * h - s.v).max(0.0) / h && s.v < 0.55 * h {
        return true;
    }
    let ru = 0.5 * w;
    let rv = 0.36 * h;
    let cv = s.v - 0.62 * h;
    let r = ((cu / ru).powi(2) + (cv / rv).powi(2)).sqrt();
    // The noisy boundary lies in [0.78, 1.08]: decide outside it without noise.
    if r < 0.78 {
        return true;
    }
    if r > 1.08 {
        return false;
    }
    r < 0.78 + 0.3 * fbm2(s.u * 1.2, s.v * 1.2, seed, 3)
}

fn tree_color(seed: u64, s: &Surf) -> Rgb {
    let cu = s.u - 0.5 * s.size_u;
    let in_crown = s.v > 0.4 * s.size_v || cu.abs() > 0.2;
    if in_crown && s.v > 0.3 * s.size_v {
        let n = fbm2(s.u * 3.0, s.v * 3.0, seed ^ 9, 4);
        let hue = unit(seed);
        let base = lerp([0.10, 0.22, 0.05], [0.25, 0.30, 0.08], hue);
        scale(base, 0.5 + 1.0 * n)
    } else {
        let n = fbm2(s.u * 8.0, s.v * 2.0, seed ^ 3, 3);
        scale([0.25, 0.17, 0.10], 0.7 + 0.5 * n)
    }
}

fn wood(base: Rgb, plank: f64, seed: u64, s: &Surf) -> Rgb {
    let (p, fv) = cell(s.v, plank);
    let off = unit(hash3(p, 0, 4, seed)) * 10.0;
    let grain = fbm2((s.u + off) * 1.5, s.v * 7.0, seed, 2);
    let rings = 0.5 + 0.5 * libm::sin((s.u + off) * 3.0 + grain * 9.0);
    let tint = 0.8 + 0.35 * unit(hash3(p, 1, 4, seed));
    let seam = band(fv, 0.015, 0.02);
    lerp(scale(base, tint * (0.75 + 0.3 * rings)), scale(base, 0.35), seam)
}

fn rug(a: Rgb, b: Rgb, seed: u64, s: &Surf) -> Rgb {
    let border = s.u < 0.15 || s.v < 0.15 || s.u > s.size_u - 0.15 || s.v > s.size_v - 0.15;
    let n = fbm2(s.u * 6.0, s.v * 6.0, seed, 2);
    if border {
        return scale(b, 0.8 + 0.3 * n);
    }
    let (_, fu) = cell(s.u - 0.15, 0.4);
    let (_, fv) = cell(s.v - 0.15, 0.4);
    let diamond = ((fu - 0.5).abs() + (fv - 0.5).abs() < 0.35) as u8 as f64;
    scale(lerp(a, b, diamond * 0.8), 0.8 + 0.3 * n)
}

fn picture(seed: u64, s: &Surf) -> Rgb {
    let frame = 0.05;
    if s.u < frame || s.v < frame || s.u > s.size_u - frame || s.v > s.size_v - frame {
        return [0.12, 0.08, 0.05];
    }
    let n = fbm2(s.u * 2.5, s.v * 2.5, seed, 4);
    let palette: [Rgb; 4] = [[0.7, 0.2, 0.1], [0.1, 0.3, 0.6], [0.8, 0.7, 0.2], [0.2, 0.5, 0.25]];
    let k = ((n * 4.0) as usize).min(3);
    let k = (k + (seed % 4) as usize) % 4;
    scale(palette[k], 0.7 + 0.5 * value2(s.u * 8.0, s.v * 8.0, seed ^ 1))
}
