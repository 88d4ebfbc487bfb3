//! The procedural scene's geometry and materials: a textured room with furniture and objects.
//!
//! World frame: metres, z up, floor at z = 0, room centred on x = y = 0. Every surface is
//! diffuse (view-independent colour, as a 3DGS model with SH degree 0 can fit it) with a
//! procedural texture evaluated in surface coordinates measured in metres, so texture detail
//! has the same physical size everywhere. The whole description serialises to `scene.json`.

use glam::{DVec2, DVec3};
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::stream_rng;
use crate::dataset::Bounds;

/// Room extent ranges in metres (x width, y depth, z height): a mid-sized office or living room,
/// the scale of the larger 7-Scenes scenes (office, redkitchen).
pub const ROOM_WIDTH: (f64, f64) = (6.2, 7.0);
pub const ROOM_DEPTH: (f64, f64) = (5.8, 6.4);
pub const ROOM_HEIGHT: (f64, f64) = (2.6, 3.0);
/// Central table: half extents, height and slab thickness (a dining table).
pub const TABLE_HALF: DVec2 = DVec2::new(0.6, 0.4);
pub const TABLE_HEIGHT: f64 = 0.75;
pub const TABLE_TOP: f64 = 0.04;
pub const TABLE_LEG: f64 = 0.06;
/// Depth of the furniture standing against the walls (cabinets, shelves).
pub const WALL_FURNITURE_DEPTH: (f64, f64) = (0.35, 0.45);
/// Gap that keeps posters and rugs off the surface they lie on (avoids coplanar surfaces).
pub const DECAL_OFFSET: f64 = 0.005;
/// Where the hand-held camera may be: an annulus around the table at standing/sitting eye height.
/// Its outer radius leaves >= 0.4 m to the wall furniture of the smallest room.
pub const CAMERA_RADIUS: (f64, f64) = (1.25, 1.95);
pub const CAMERA_HEIGHT: (f64, f64) = (1.1, 1.7);
/// Ambient irradiance and the ceiling lights' intensity (linear units chosen so that typical
/// surfaces land mid-range after the default exposure).
pub const AMBIENT: f64 = 0.22;
pub const LIGHT_INTENSITY: f64 = 2.6;
pub const LIGHTS: usize = 2;
/// Distance of the lights below the ceiling.
pub const LIGHT_DROP: f64 = 0.35;

// The generator's design choices below: sizes in metres, albedos linear in [0, 1], `(lo, hi)`
// uniform ranges. They aim at a 7-Scenes-like room: furniture and posters with texture at the
// 5-20 cm scale that features and a 3DGS model can latch on to, mid-grey average albedo.
/// Furniture surfaces: albedo, the four pattern kinds and their scales.
const FURNITURE_ALBEDO: (f64, f64) = (0.08, 0.75);
const FURNITURE_PATTERNS: u32 = 4;
const CHECKER_SIZE: (f64, f64) = (0.05, 0.15);
const STRIPE_PERIOD: (f64, f64) = (0.06, 0.2);
const STRIPE_DUTY: f64 = 0.5;
const NOISE_SCALE: (f64, f64) = (0.05, 0.2);
const NOISE_OCTAVES: u32 = 4;
const MOSAIC_CELL: (f64, f64) = (0.06, 0.14);
/// Posters and the rug: palette size and colours, mosaic cell size.
const POSTER_COLOURS: (usize, usize) = (3, 5);
const POSTER_ALBEDO: (f64, f64) = (0.05, 0.95);
const POSTER_CELL: (f64, f64) = (0.07, 0.16);
/// Floor: wooden planks or tiles, chosen by a coin flip.
const PLANK_LIGHT: (f64, f64) = (0.25, 0.55);
const PLANK_DARK: (f64, f64) = (0.1, 0.3);
const PLANK_WIDTH: f64 = 0.18;
const TILE_ALBEDO: (f64, f64) = (0.35, 0.7);
const GROUT_ALBEDO: (f64, f64) = (0.05, 0.2);
const TILE_SIZE: f64 = 0.4;
const GROUT_WIDTH: f64 = 0.012;
const TILE_VARIATION: f64 = 0.2;
/// Ceiling: light plaster.
const CEILING_ALBEDO: (f64, f64) = (0.62, 0.78);
const CEILING_NOISE_SCALE: f64 = 0.5;
/// Walls: plaster noise, one wall with wallpaper stripes; the darker colour is the lighter one
/// times this factor.
const WALL_ALBEDO: (f64, f64) = (0.35, 0.8);
const WALL_DARKER: (f64, f64) = (0.6, 0.9);
const WALLPAPER_PERIOD: (f64, f64) = (0.15, 0.35);
const WALL_NOISE_SCALE: (f64, f64) = (0.2, 0.6);
/// Rug half extents under the table.
const RUG_HALF_X: (f64, f64) = (0.9, 1.1);
const RUG_HALF_Y: (f64, f64) = (0.7, 0.9);
/// Lights lie within this share of the room's half extents; warm white; the second is dimmer.
const LIGHT_SPREAD: f64 = 0.5;
const LIGHT_COLOUR: DVec3 = DVec3::new(1.0, 0.95, 0.85);
const SECOND_LIGHT: f64 = 0.7;
/// Each wall is cut into slots: one holds a cabinet, the others a poster each (most of the time).
const WALL_SLOTS: usize = 4;
const SLOT_MARGIN: f64 = 0.1;
const CABINET_WIDTH_MIN: f64 = 0.6;
const CABINET_HEIGHT: (f64, f64) = (0.5, 1.9);
const POSTER_PROBABILITY: f64 = 0.8;
const POSTER_WIDTH_MIN: f64 = 0.5;
const POSTER_HEIGHT: (f64, f64) = (0.4, 1.0);
const POSTER_BOTTOM_MIN: f64 = 0.9;
const POSTER_CEILING_GAP: f64 = 0.2;
/// Table: wood-like noise.
const TABLE_ALBEDO: (f64, f64) = (0.2, 0.45);
const TABLE_GRAIN_DARKER: f64 = 0.6;
const TABLE_GRAIN_SCALE: f64 = 0.08;
/// Objects on the table: a sphere, a box or a cylinder in each quadrant (all stay below the
/// camera region's lowest eye height).
const OBJECT_KINDS: u32 = 3;
const OBJECT_SPHERE_RADIUS: (f64, f64) = (0.07, 0.14);
const OBJECT_BOX_HALF: [(f64, f64); 3] = [(0.06, 0.14), (0.05, 0.1), (0.03, 0.12)];
const OBJECT_CYLINDER_RADIUS: (f64, f64) = (0.04, 0.08);
const OBJECT_CYLINDER_HEIGHT: (f64, f64) = (0.12, 0.3);
/// Corner columns with a sphere on top (sunk into the column by this share of its radius).
const COLUMN_INSET: f64 = 0.45;
const COLUMN_RADIUS: (f64, f64) = (0.1, 0.2);
const COLUMN_HEIGHT: (f64, f64) = (0.8, 1.6);
const COLUMN_TOP_SCALE: (f64, f64) = (1.3, 1.8);
const COLUMN_TOP_SINK: f64 = 0.8;

/// Linear RGB albedo in [0, 1].
pub type Rgb = DVec3;

/// A surface.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Shape {
    /// Solid axis-aligned box.
    Cuboid {
        min: DVec3,
        max: DVec3,
    },
    Sphere {
        centre: DVec3,
        radius: f64,
    },
    /// Solid cylinder with a vertical (world z) axis, standing on `base`, with caps.
    Cylinder {
        base: DVec3,
        radius: f64,
        height: f64,
    },
    /// The flat rectangle `origin + a u + b v`, a, b in [0, 1], seen from both sides (walls,
    /// floor, ceiling, posters, rugs).
    Panel {
        origin: DVec3,
        u: DVec3,
        v: DVec3,
    },
}

/// A procedural texture over surface coordinates `(s, t)` in metres.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Pattern {
    Checker {
        a: Rgb,
        b: Rgb,
        size: f64,
    },
    /// Bands of `a` (share `duty`) and `b` along s (`along_t` false) or t.
    Stripes {
        a: Rgb,
        b: Rgb,
        period: f64,
        duty: f64,
        along_t: bool,
    },
    /// Fractal value noise blending `a` into `b`.
    Noise {
        a: Rgb,
        b: Rgb,
        scale: f64,
        octaves: u32,
        seed: u64,
    },
    /// Square tiles with grout lines; each tile's brightness varies by up to `variation`.
    Tiles {
        tile: Rgb,
        grout: Rgb,
        size: f64,
        grout_width: f64,
        variation: f64,
        seed: u64,
    },
    /// Floor boards along s, each with its own tint, with grain noise.
    Planks {
        a: Rgb,
        b: Rgb,
        width: f64,
        seed: u64,
    },
    /// Cells of random palette colours, each with a disc of another palette colour: distinctive,
    /// feature-rich posters.
    Mosaic {
        palette: Vec<Rgb>,
        cell: f64,
        seed: u64,
    },
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Material {
    pub name: String,
    pub pattern: Pattern,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Primitive {
    pub name: String,
    pub shape: Shape,
    /// Index into [`Scene::materials`].
    pub material: usize,
}

/// A point light (irradiance `intensity cos / d^2`), with hard shadows.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Light {
    pub position: DVec3,
    pub intensity: Rgb,
}

/// Where cameras may be placed: an annulus around `centre` (horizontal radius and height ranges).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraRegion {
    pub centre: DVec3,
    pub radius: (f64, f64),
    pub height: (f64, f64),
}

/// The whole scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// Interior of the room (floor to ceiling).
    pub room: Bounds,
    pub primitives: Vec<Primitive>,
    pub materials: Vec<Material>,
    pub lights: Vec<Light>,
    pub ambient: Rgb,
    pub camera_region: CameraRegion,
}

/// RNG stream of the scene layout.
const STREAM_SCENE: u64 = 1;

impl Scene {
    /// The room for `seed`: deterministic, different rooms for different seeds.
    pub fn generate(seed: u64) -> Scene {
        let mut rng = stream_rng(seed, STREAM_SCENE, 0);
        Builder::new(&mut rng).build()
    }

    /// Checks indices and numbers (for a `scene.json` read from disk).
    pub fn validate(&self) -> Result<(), String> {
        for p in &self.primitives {
            if p.material >= self.materials.len() {
                return Err(format!("primitive {} uses material {} of {}", p.name, p.material, self.materials.len()));
            }
            let ok = match &p.shape {
                Shape::Cuboid { min, max } => min.is_finite() && max.is_finite() && min.cmplt(*max).all(),
                Shape::Sphere { centre, radius } => centre.is_finite() && *radius > 0.0,
                Shape::Cylinder { base, radius, height } => base.is_finite() && *radius > 0.0 && *height > 0.0,
                Shape::Panel { origin, u, v } => origin.is_finite() && u.cross(*v).length() > 0.0,
            };
            if !ok {
                return Err(format!("primitive {} has a degenerate or non-finite shape", p.name));
            }
        }
        if !(self.room.min.is_finite() && self.room.max.is_finite() && self.room.min.cmplt(self.room.max).all()) {
            return Err("room bounds are empty or non-finite".into());
        }
        Ok(())
    }
}

impl Pattern {
    /// Albedo at surface coordinates `st` (metres).
    pub fn albedo(&self, st: DVec2) -> Rgb {
        match self {
            Pattern::Checker { a, b, size } => {
                let c = (st / *size).floor();
                if (c.x + c.y).rem_euclid(2.0) < 1.0 {
                    *a
                } else {
                    *b
                }
            }
            Pattern::Stripes { a, b, period, duty, along_t } => {
                let x = if *along_t { st.y } else { st.x };
                if (x / period).rem_euclid(1.0) < *duty {
                    *a
                } else {
                    *b
                }
            }
            Pattern::Noise { a, b, scale, octaves, seed } => a.lerp(*b, fbm(*seed, st / *scale, *octaves)),
            Pattern::Tiles { tile, grout, size, grout_width, variation, seed } => tiles(st, *tile, *grout, *size, *grout_width, *variation, *seed),
            Pattern::Planks { a, b, width, seed } => planks(st, *a, *b, *width, *seed),
            Pattern::Mosaic { palette, cell, seed } => mosaic(st, palette, *cell, *seed),
        }
    }
}

/// Square tiles of `size` with `grout_width` joints, each tile's brightness varied by up to
/// `±variation`.
fn tiles(st: DVec2, tile: Rgb, grout: Rgb, size: f64, grout_width: f64, variation: f64, seed: u64) -> Rgb {
    let cell = (st / size).floor();
    let local = st - cell * size;
    if local.x < grout_width || local.y < grout_width {
        grout
    } else {
        let h = hash2(seed, cell.x as i64, cell.y as i64);
        (tile * (1.0 + variation * (2.0 * h - 1.0))).clamp(DVec3::ZERO, DVec3::ONE)
    }
}

/// Floor boards `width` wide along s: a tint per board between `a` and `b`, a grain of noise
/// stretched along the board, a dark gap between boards.
fn planks(st: DVec2, a: Rgb, b: Rgb, width: f64, seed: u64) -> Rgb {
    let row = (st.y / width).floor();
    let tint = hash2(seed, row as i64, 0);
    let grain = fbm(seed.wrapping_add(1), st * PLANK_GRAIN_STRETCH, PLANK_GRAIN_OCTAVES);
    let base = a.lerp(b, PLANK_TINT.0 + PLANK_TINT.1 * tint);
    let edge = ((st.y / width).rem_euclid(1.0) * width) < PLANK_GAP;
    if edge {
        base * PLANK_GAP_SHADE
    } else {
        base * (PLANK_GRAIN_SHADE.0 + PLANK_GRAIN_SHADE.1 * grain)
    }
}

/// Cells of `cell` size, each a palette colour with a disc of another one at a random centre
/// and radius inside it.
fn mosaic(st: DVec2, palette: &[Rgb], cell: f64, seed: u64) -> Rgb {
    if palette.is_empty() {
        return DVec3::splat(0.5);
    }
    let c = (st / cell).floor();
    let (ix, iy) = (c.x as i64, c.y as i64);
    let draw = |salt: u64| hash2(seed.wrapping_add(salt), ix, iy);
    let pick = |salt: u64| palette[((draw(salt) * palette.len() as f64) as usize).min(palette.len() - 1)];
    let local = st / cell - c;
    let centre = DVec2::new(
        MOSAIC_CENTRE.0 + MOSAIC_CENTRE.1 * draw(MOSAIC_SALT_CENTRE_X),
        MOSAIC_CENTRE.0 + MOSAIC_CENTRE.1 * draw(MOSAIC_SALT_CENTRE_Y),
    );
    let radius = MOSAIC_RADIUS.0 + MOSAIC_RADIUS.1 * draw(MOSAIC_SALT_RADIUS);
    if (local - centre).length() < radius {
        pick(MOSAIC_SALT_DISC)
    } else {
        pick(MOSAIC_SALT_CELL)
    }
}

/// Board grain: fBm coordinates scaled (s, t), so streaks run along the board, and its octaves.
const PLANK_GRAIN_STRETCH: DVec2 = DVec2::new(2.0, 25.0);
const PLANK_GRAIN_OCTAVES: u32 = 3;
/// A board's tint between `a` and `b`: `offset + span * hash` (boards stay off both ends).
const PLANK_TINT: (f64, f64) = (0.25, 0.5);
/// The grain's brightness factor: `offset + span * fbm`, i.e. 0.8-1.2.
const PLANK_GRAIN_SHADE: (f64, f64) = (0.8, 0.4);
/// Mosaic disc: its centre in cell units, `offset + span * hash` per axis (kept off the
/// cell's edge), and its radius the same way.
const MOSAIC_CENTRE: (f64, f64) = (0.3, 0.4);
const MOSAIC_RADIUS: (f64, f64) = (0.15, 0.2);
/// Hash salts of a mosaic cell's draws (distinct, so the draws are independent).
const MOSAIC_SALT_CELL: u64 = 1;
const MOSAIC_SALT_DISC: u64 = 2;
const MOSAIC_SALT_CENTRE_X: u64 = 3;
const MOSAIC_SALT_CENTRE_Y: u64 = 4;
const MOSAIC_SALT_RADIUS: u64 = 5;

/// Width of the dark gap between floor boards, metres, and its shade.
const PLANK_GAP: f64 = 0.006;
const PLANK_GAP_SHADE: f64 = 0.35;

/// A uniform value in [0, 1) for an integer lattice point (SplitMix64 finaliser).
pub fn hash2(seed: u64, x: i64, y: i64) -> f64 {
    let h = splitmix64(seed ^ splitmix64((x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (y as u64).rotate_left(32)));
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// SplitMix64 (Steele et al. 2014) finaliser.
pub fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Smooth value noise in [0, 1] (quintic interpolation of lattice values).
pub fn value_noise(seed: u64, p: DVec2) -> f64 {
    let c = p.floor();
    let f = p - c;
    let s = f * f * f * (f * (f * 6.0 - 15.0) + 10.0);
    let (x, y) = (c.x as i64, c.y as i64);
    let v00 = hash2(seed, x, y);
    let v10 = hash2(seed, x + 1, y);
    let v01 = hash2(seed, x, y + 1);
    let v11 = hash2(seed, x + 1, y + 1);
    let a = v00 + (v10 - v00) * s.x;
    let b = v01 + (v11 - v01) * s.x;
    a + (b - a) * s.y
}

/// Fractal sum of `octaves` value-noise octaves (gain 1/2, lacunarity 2), normalised to [0, 1].
pub fn fbm(seed: u64, p: DVec2, octaves: u32) -> f64 {
    let (mut sum, mut norm, mut amp, mut freq) = (0.0, 0.0, 1.0, 1.0);
    for o in 0..octaves.max(1) {
        sum += amp * value_noise(seed.wrapping_add(o as u64), p * freq);
        norm += amp;
        amp *= 0.5;
        freq *= 2.0;
    }
    sum / norm
}

struct Builder<'a, R: Rng> {
    rng: &'a mut R,
    scene: Scene,
}

impl<'a, R: Rng> Builder<'a, R> {
    fn new(rng: &'a mut R) -> Self {
        let w = rng.random_range(ROOM_WIDTH.0..ROOM_WIDTH.1);
        let d = rng.random_range(ROOM_DEPTH.0..ROOM_DEPTH.1);
        let h = rng.random_range(ROOM_HEIGHT.0..ROOM_HEIGHT.1);
        let room = Bounds { min: DVec3::new(-w / 2.0, -d / 2.0, 0.0), max: DVec3::new(w / 2.0, d / 2.0, h) };
        let scene = Scene {
            room,
            primitives: Vec::new(),
            materials: Vec::new(),
            lights: Vec::new(),
            ambient: DVec3::splat(AMBIENT),
            camera_region: CameraRegion { centre: DVec3::ZERO, radius: CAMERA_RADIUS, height: CAMERA_HEIGHT },
        };
        Builder { rng, scene }
    }

    fn uniform(&mut self, (lo, hi): (f64, f64)) -> f64 {
        self.rng.random_range(lo..hi)
    }

    /// A random albedo, each channel uniform in the range.
    fn colour(&mut self, range: (f64, f64)) -> Rgb {
        DVec3::new(self.uniform(range), self.uniform(range), self.uniform(range))
    }

    fn seed(&mut self) -> u64 {
        self.rng.random()
    }

    fn material(&mut self, name: &str, pattern: Pattern) -> usize {
        self.scene.materials.push(Material { name: name.into(), pattern });
        self.scene.materials.len() - 1
    }

    fn add(&mut self, name: impl Into<String>, shape: Shape, material: usize) {
        self.scene.primitives.push(Primitive { name: name.into(), shape, material });
    }

    /// A random textured material from the furniture family.
    fn furniture_material(&mut self, name: &str) -> usize {
        let a = self.colour(FURNITURE_ALBEDO);
        let b = self.colour(FURNITURE_ALBEDO);
        let pattern = match self.rng.random_range(0..FURNITURE_PATTERNS) {
            0 => Pattern::Checker { a, b, size: self.uniform(CHECKER_SIZE) },
            1 => Pattern::Stripes {
                a,
                b,
                period: self.uniform(STRIPE_PERIOD),
                duty: STRIPE_DUTY,
                along_t: self.rng.random(),
            },
            2 => Pattern::Noise { a, b, scale: self.uniform(NOISE_SCALE), octaves: NOISE_OCTAVES, seed: self.seed() },
            _ => Pattern::Mosaic {
                palette: vec![a, b, self.colour(POSTER_ALBEDO)],
                cell: self.uniform(MOSAIC_CELL),
                seed: self.seed(),
            },
        };
        self.material(name, pattern)
    }

    fn poster_material(&mut self, name: &str) -> usize {
        let n = self.rng.random_range(POSTER_COLOURS.0..=POSTER_COLOURS.1);
        let palette: Vec<Rgb> = (0..n).map(|_| self.colour(POSTER_ALBEDO)).collect();
        let cell = self.uniform(POSTER_CELL);
        let seed = self.seed();
        self.material(name, Pattern::Mosaic { palette, cell, seed })
    }

    /// The room, stage by stage. Each stage draws from the one random stream, so their order
    /// is part of the scene: reordering them changes every scene made from a seed.
    fn build(mut self) -> Scene {
        self.floor();
        self.ceiling();
        self.walls();
        self.rug();
        self.table();
        self.corner_columns();
        self.lights();
        self.scene
    }

    /// Planks or tiles, one coin flip.
    fn floor(&mut self) {
        let room = self.scene.room;
        let size = room.size();
        let floor = if self.rng.random() {
            let a = self.colour(PLANK_LIGHT);
            let b = self.colour(PLANK_DARK);
            let seed = self.seed();
            self.material("floor", Pattern::Planks { a, b, width: PLANK_WIDTH, seed })
        } else {
            let tile = self.colour(TILE_ALBEDO);
            let grout = self.colour(GROUT_ALBEDO);
            let seed = self.seed();
            self.material(
                "floor",
                Pattern::Tiles {
                    tile,
                    grout,
                    size: TILE_SIZE,
                    grout_width: GROUT_WIDTH,
                    variation: TILE_VARIATION,
                    seed,
                },
            )
        };
        self.add("floor", Shape::Panel { origin: room.min, u: DVec3::X * size.x, v: DVec3::Y * size.y }, floor);
    }

    fn ceiling(&mut self) {
        let (lo, hi) = (self.scene.room.min, self.scene.room.max);
        let size = self.scene.room.size();
        let ceiling_seed = self.seed();
        let ceiling = self.material(
            "ceiling",
            Pattern::Noise {
                a: DVec3::splat(CEILING_ALBEDO.0),
                b: DVec3::splat(CEILING_ALBEDO.1),
                scale: CEILING_NOISE_SCALE,
                octaves: NOISE_OCTAVES - 1,
                seed: ceiling_seed,
            },
        );
        self.add(
            "ceiling",
            Shape::Panel { origin: DVec3::new(lo.x, lo.y, hi.z), u: DVec3::X * size.x, v: DVec3::Y * size.y },
            ceiling,
        );
    }

    /// Four walls, noise but for striped wallpaper on the north one, each with its decor.
    fn walls(&mut self) {
        let (lo, hi) = (self.scene.room.min, self.scene.room.max);
        let size = self.scene.room.size();
        // (name, origin, horizontal edge, inward normal).
        let walls = [
            ("wall_south", DVec3::new(lo.x, lo.y, 0.0), DVec3::X * size.x, DVec3::Y),
            ("wall_north", DVec3::new(hi.x, hi.y, 0.0), -DVec3::X * size.x, -DVec3::Y),
            ("wall_west", DVec3::new(lo.x, hi.y, 0.0), -DVec3::Y * size.y, DVec3::X),
            ("wall_east", DVec3::new(hi.x, lo.y, 0.0), DVec3::Y * size.y, -DVec3::X),
        ];
        for (i, (name, origin, along, inward)) in walls.iter().enumerate() {
            let a = self.colour(WALL_ALBEDO);
            let b = a * self.uniform(WALL_DARKER);
            let seed = self.seed();
            let pattern = if i == 1 {
                Pattern::Stripes { a, b, period: self.uniform(WALLPAPER_PERIOD), duty: STRIPE_DUTY, along_t: false }
            } else {
                Pattern::Noise { a, b, scale: self.uniform(WALL_NOISE_SCALE), octaves: NOISE_OCTAVES, seed }
            };
            let m = self.material(name, pattern);
            self.add(*name, Shape::Panel { origin: *origin, u: *along, v: DVec3::Z * size.z }, m);
            self.wall_decor(name, *origin, *along, *inward, size.z);
        }
    }

    /// A rug under the table, centred on the origin.
    fn rug(&mut self) {
        let rug = self.poster_material("rug");
        let rug_half = DVec2::new(self.uniform(RUG_HALF_X), self.uniform(RUG_HALF_Y));
        self.add(
            "rug",
            Shape::Panel {
                origin: DVec3::new(-rug_half.x, -rug_half.y, DECAL_OFFSET),
                u: DVec3::X * 2.0 * rug_half.x,
                v: DVec3::Y * 2.0 * rug_half.y,
            },
            rug,
        );
    }

    /// Point lights near the ceiling, the first the brightest.
    fn lights(&mut self) {
        let (lo, hi) = (self.scene.room.min, self.scene.room.max);
        for k in 0..LIGHTS {
            let p = DVec3::new(
                self.rng.random_range(lo.x * LIGHT_SPREAD..hi.x * LIGHT_SPREAD),
                self.rng.random_range(lo.y * LIGHT_SPREAD..hi.y * LIGHT_SPREAD),
                hi.z - LIGHT_DROP,
            );
            let warm = LIGHT_COLOUR * LIGHT_INTENSITY * if k == 0 { 1.0 } else { SECOND_LIGHT };
            self.scene.lights.push(Light { position: p, intensity: warm });
        }
    }

    /// Posters and one piece of furniture against a wall.
    fn wall_decor(&mut self, wall: &str, origin: DVec3, along: DVec3, inward: DVec3, height: f64) {
        let length = along.length();
        let dir = along / length;
        // Furniture occupies one slot; posters the others (slots keep them apart).
        let slot = length / WALL_SLOTS as f64;
        let furniture_slot = self.rng.random_range(0..WALL_SLOTS);
        for s in 0..WALL_SLOTS {
            let start = s as f64 * slot;
            if s == furniture_slot {
                let width =
                    self.rng.random_range(CABINET_WIDTH_MIN..(slot - SLOT_MARGIN).max(CABINET_WIDTH_MIN + SLOT_MARGIN));
                let depth = self.rng.random_range(WALL_FURNITURE_DEPTH.0..WALL_FURNITURE_DEPTH.1);
                let tall = self.uniform(CABINET_HEIGHT);
                let a = origin + dir * (start + (slot - width) / 2.0);
                let b = a + dir * width + inward * depth + DVec3::Z * tall;
                let m = self.furniture_material(&format!("{wall}_cabinet"));
                self.add(format!("{wall}_cabinet"), Shape::Cuboid { min: a.min(b), max: a.max(b) }, m);
            } else if self.rng.random_range(0.0..1.0) < POSTER_PROBABILITY {
                let w = self
                    .rng
                    .random_range(POSTER_WIDTH_MIN..(slot - 2.0 * SLOT_MARGIN).max(POSTER_WIDTH_MIN + SLOT_MARGIN));
                let h = self.uniform(POSTER_HEIGHT);
                let bottom = self.rng.random_range(
                    POSTER_BOTTOM_MIN..(height - h - POSTER_CEILING_GAP).max(POSTER_BOTTOM_MIN + SLOT_MARGIN),
                );
                let m = self.poster_material(&format!("{wall}_poster{s}"));
                let o = origin + dir * (start + (slot - w) / 2.0) + DVec3::Z * bottom + inward * DECAL_OFFSET;
                self.add(format!("{wall}_poster{s}"), Shape::Panel { origin: o, u: dir * w, v: DVec3::Z * h }, m);
            }
        }
    }

    /// The central table with a few objects on it.
    fn table(&mut self) {
        let wood = {
            let a = self.colour(TABLE_ALBEDO);
            let b = a * TABLE_GRAIN_DARKER;
            let seed = self.seed();
            self.material("table", Pattern::Noise { a, b, scale: TABLE_GRAIN_SCALE, octaves: NOISE_OCTAVES, seed })
        };
        let top_z = TABLE_HEIGHT;
        self.add(
            "table_top",
            Shape::Cuboid {
                min: DVec3::new(-TABLE_HALF.x, -TABLE_HALF.y, top_z - TABLE_TOP),
                max: DVec3::new(TABLE_HALF.x, TABLE_HALF.y, top_z),
            },
            wood,
        );
        for (i, (sx, sy)) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)].into_iter().enumerate() {
            let c = DVec2::new(sx * (TABLE_HALF.x - TABLE_LEG), sy * (TABLE_HALF.y - TABLE_LEG));
            self.add(
                format!("table_leg{i}"),
                Shape::Cuboid {
                    min: DVec3::new(c.x - TABLE_LEG / 2.0, c.y - TABLE_LEG / 2.0, 0.0),
                    max: DVec3::new(c.x + TABLE_LEG / 2.0, c.y + TABLE_LEG / 2.0, top_z - TABLE_TOP),
                },
                wood,
            );
        }
        // Objects in the four quadrants of the table top (so they never overlap).
        let quadrants = [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)];
        for (i, (qx, qy)) in quadrants.into_iter().enumerate() {
            let c = DVec3::new(qx * TABLE_HALF.x * 0.5, qy * TABLE_HALF.y * 0.5, top_z);
            let m = self.furniture_material(&format!("object{i}"));
            match self.rng.random_range(0..OBJECT_KINDS) {
                0 => {
                    let r = self.uniform(OBJECT_SPHERE_RADIUS);
                    self.add(format!("object{i}_sphere"), Shape::Sphere { centre: c + DVec3::Z * r, radius: r }, m);
                }
                1 => {
                    let half = DVec3::new(
                        self.uniform(OBJECT_BOX_HALF[0]),
                        self.uniform(OBJECT_BOX_HALF[1]),
                        self.uniform(OBJECT_BOX_HALF[2]),
                    );
                    self.add(
                        format!("object{i}_box"),
                        Shape::Cuboid {
                            min: c - DVec3::new(half.x, half.y, 0.0),
                            max: c + DVec3::new(half.x, half.y, 2.0 * half.z),
                        },
                        m,
                    );
                }
                _ => {
                    let radius = self.uniform(OBJECT_CYLINDER_RADIUS);
                    let height = self.uniform(OBJECT_CYLINDER_HEIGHT);
                    self.add(format!("object{i}_cylinder"), Shape::Cylinder { base: c, radius, height }, m);
                }
            }
        }
    }

    /// A column with a sphere on top (a plant, a lamp) in two of the corners.
    fn corner_columns(&mut self) {
        let room = self.scene.room;
        let inset = COLUMN_INSET;
        let corners = [
            DVec3::new(room.min.x + inset, room.min.y + inset, 0.0),
            DVec3::new(room.max.x - inset, room.max.y - inset, 0.0),
            DVec3::new(room.min.x + inset, room.max.y - inset, 0.0),
            DVec3::new(room.max.x - inset, room.min.y + inset, 0.0),
        ];
        let first = self.rng.random_range(0..2);
        for (k, base) in [corners[first], corners[2 + first]].into_iter().enumerate() {
            let radius = self.uniform(COLUMN_RADIUS);
            let height = self.uniform(COLUMN_HEIGHT);
            let m = self.furniture_material(&format!("column{k}"));
            self.add(format!("column{k}"), Shape::Cylinder { base, radius, height }, m);
            let top = self.furniture_material(&format!("column{k}_top"));
            let r = radius * self.uniform(COLUMN_TOP_SCALE);
            self.add(
                format!("column{k}_top"),
                Shape::Sphere { centre: base + DVec3::Z * (height + r * COLUMN_TOP_SINK), radius: r },
                top,
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generation_is_deterministic_and_valid() {
        let a = Scene::generate(7);
        assert!(a == Scene::generate(7));
        assert!(a != Scene::generate(8));
        a.validate().unwrap();
        let json = serde_json::to_string(&a).unwrap();
        let back: Scene = serde_json::from_str(&json).unwrap();
        assert!(back == a, "scene.json must read back exactly");
    }

    #[test]
    fn furniture_stays_clear_of_the_camera_region() {
        for seed in 0..20 {
            let s = Scene::generate(seed);
            let r_max = s.camera_region.radius.1;
            for p in &s.primitives {
                // The horizontal distance from the room centre to each solid's nearest point.
                let near = match &p.shape {
                    Shape::Cuboid { min, max } => {
                        let c = DVec2::ZERO.clamp(min.truncate(), max.truncate());
                        (c.length(), max.z)
                    }
                    Shape::Sphere { centre, radius } => (centre.truncate().length() - radius, centre.z + radius),
                    Shape::Cylinder { base, radius, height } => (base.truncate().length() - radius, base.z + height),
                    Shape::Panel { .. } => continue,
                };
                let on_table = near.0 < TABLE_HALF.length();
                if on_table {
                    assert!(near.1 < s.camera_region.height.0, "seed {seed}: {} reaches {}", p.name, near.1);
                } else {
                    assert!(near.0 > r_max + 0.3, "seed {seed}: {} at {}", p.name, near.0);
                }
            }
        }
    }

    #[test]
    fn noise_is_in_range() {
        for i in 0..1000 {
            let p = DVec2::new(i as f64 * 0.37, i as f64 * -0.11);
            let v = fbm(3, p, 4);
            assert!((0.0..=1.0).contains(&v));
        }
    }
}
