//! A small CPU ray tracer for the procedural scene (rayon over rows). It shares no code with
//! `splat`'s rasterizer: it is the independent ground truth that 3DGS models are fit to.
//!
//! Rays go through pixel centres `(u + 0.5, v + 0.5)` (DESIGN.md) with direction
//! `R K^-1 [u, v, 1]^T`, left unnormalised so that the ray parameter `t` of a hit is its camera
//! z: the depth map is exact for the centre ray. Colour averages `samples x samples` stratified
//! rays per pixel. Shading is Lambertian: ambient plus point lights with hard shadows. Camera
//! rays go through a BVH over all primitives ([`Tracer`]); [`intersect`] tests every primitive
//! and is the reference the BVH is checked against.

use glam::{DMat3, DVec2, DVec3};
use rayon::prelude::*;
use splat::camera::Camera;

use super::scene::{Scene, Shape};

/// Rays start this far off a surface they leave (shadow rays), metres.
const SURFACE_EPSILON: f64 = 1e-6;
/// Panel hits may overshoot the rectangle by this much (closes seams where walls meet).
const PANEL_EDGE_SLACK: f64 = 1e-9;
/// Denominators below this count as a ray parallel to a plane.
const PARALLEL_EPSILON: f64 = 1e-12;

/// A ray-surface intersection.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Ray parameter (camera z for camera rays).
    pub t: f64,
    pub point: DVec3,
    /// Unit normal facing the ray's origin.
    pub normal: DVec3,
    /// Surface coordinates in metres.
    pub st: DVec2,
    pub primitive: usize,
}

/// A rendered view: linear radiance and camera-z depth.
#[derive(Clone, Debug, PartialEq)]
pub struct View {
    pub width: u32,
    pub height: u32,
    /// Linear RGB `[h][w][3]`.
    pub radiance: Vec<f32>,
    /// Camera z in metres `[h][w]`; 0 where the ray hit nothing.
    pub depth: Vec<f32>,
}

/// Nearest hit of `origin + t dir` with `t` in `(t_min, t_max)`, testing every primitive (the
/// reference that [`Tracer`]'s BVH is checked against).
pub fn intersect(scene: &Scene, origin: DVec3, dir: DVec3, t_min: f64, t_max: f64) -> Option<Hit> {
    let mut best: Option<Hit> = None;
    let mut limit = t_max;
    for (i, p) in scene.primitives.iter().enumerate() {
        if let Some((t, normal, st)) = intersect_shape(&p.shape, origin, dir, t_min, limit) {
            limit = t;
            best = Some(Hit { t, point: origin + dir * t, normal, st, primitive: i });
        }
    }
    best.map(|mut h| {
        if h.normal.dot(dir) > 0.0 {
            h.normal = -h.normal;
        }
        h
    })
}

/// Nearest hit with one shape: (t, outward or plane normal, surface coordinates).
fn intersect_shape(shape: &Shape, o: DVec3, d: DVec3, t_min: f64, t_max: f64) -> Option<(f64, DVec3, DVec2)> {
    match shape {
        Shape::Cuboid { min, max } => intersect_cuboid(*min, *max, o, d, t_min, t_max),
        Shape::Sphere { centre, radius } => intersect_sphere(*centre, *radius, o, d, t_min, t_max),
        Shape::Cylinder { base, radius, height } => intersect_cylinder(*base, *radius, *height, o, d, t_min, t_max),
        Shape::Panel { origin, u, v } => intersect_panel(*origin, *u, *v, o, d, t_min, t_max),
    }
}

/// Slab test: the entry face, or the exit face when `o` is inside.
fn intersect_cuboid(min: DVec3, max: DVec3, o: DVec3, d: DVec3, t_min: f64, t_max: f64) -> Option<(f64, DVec3, DVec2)> {
    let inv = d.recip();
    let t0 = (min - o) * inv;
    let t1 = (max - o) * inv;
    let near = t0.min(t1);
    let far = t0.max(t1);
    let t_near = near.max_element();
    let t_far = far.min_element();
    if t_near > t_far {
        return None;
    }
    // Entry face: the axis whose slab is entered last.
    let (t, axis, sign) = if t_near > t_min {
        let axis = if near.x >= near.y && near.x >= near.z {
            0
        } else if near.y >= near.z {
            1
        } else {
            2
        };
        (t_near, axis, -d[axis].signum())
    } else {
        // The origin is inside: the exit face.
        let axis = if far.x <= far.y && far.x <= far.z {
            0
        } else if far.y <= far.z {
            1
        } else {
            2
        };
        (t_far, axis, d[axis].signum())
    };
    if t <= t_min || t >= t_max {
        return None;
    }
    let mut n = DVec3::ZERO;
    n[axis] = sign;
    let p = o + d * t - min;
    let st = match axis {
        0 => DVec2::new(p.y, p.z),
        1 => DVec2::new(p.x, p.z),
        _ => DVec2::new(p.x, p.y),
    };
    Some((t, n, st))
}

/// The nearer root in range; (longitude, colatitude) arc lengths as surface coordinates.
fn intersect_sphere(centre: DVec3, radius: f64, o: DVec3, d: DVec3, t_min: f64, t_max: f64) -> Option<(f64, DVec3, DVec2)> {
    let oc = o - centre;
    let a = d.length_squared();
    let half_b = oc.dot(d);
    let c = oc.length_squared() - radius * radius;
    let disc = half_b * half_b - a * c;
    if disc < 0.0 {
        return None;
    }
    let sq = disc.sqrt();
    let t = [(-half_b - sq) / a, (-half_b + sq) / a].into_iter().find(|t| *t > t_min && *t < t_max)?;
    let n = (o + d * t - centre) / radius;
    let st = DVec2::new(n.y.atan2(n.x) * radius, n.z.clamp(-1.0, 1.0).acos() * radius);
    Some((t, n, st))
}

/// Upright (z) cylinder on `base`: the side wall, then the two caps, the nearest in range.
fn intersect_cylinder(base: DVec3, radius: f64, height: f64, o: DVec3, d: DVec3, t_min: f64, t_max: f64) -> Option<(f64, DVec3, DVec2)> {
    let oc = o - base;
    let mut best: Option<(f64, DVec3, DVec2)> = None;
    let mut limit = t_max;
    let a = d.x * d.x + d.y * d.y;
    if a > PARALLEL_EPSILON {
        let half_b = oc.x * d.x + oc.y * d.y;
        let c = oc.x * oc.x + oc.y * oc.y - radius * radius;
        let disc = half_b * half_b - a * c;
        if disc >= 0.0 {
            let sq = disc.sqrt();
            for t in [(-half_b - sq) / a, (-half_b + sq) / a] {
                let z = oc.z + d.z * t;
                if t > t_min && t < limit && (0.0..=height).contains(&z) {
                    let p = oc + d * t;
                    let n = DVec3::new(p.x, p.y, 0.0) / radius;
                    best = Some((t, n, DVec2::new(p.y.atan2(p.x) * radius, z)));
                    limit = t;
                    break;
                }
            }
        }
    }
    if d.z.abs() > PARALLEL_EPSILON {
        for (z, nz) in [(0.0, -1.0), (height, 1.0)] {
            let t = (z - oc.z) / d.z;
            if t > t_min && t < limit {
                let p = oc + d * t;
                if p.x * p.x + p.y * p.y <= radius * radius {
                    best = Some((t, DVec3::new(0.0, 0.0, nz), DVec2::new(p.x, p.y)));
                    limit = t;
                }
            }
        }
    }
    best
}

/// Parallelogram `origin + a u + b v`, a, b in [0, 1] (with a little slack at the edges).
fn intersect_panel(origin: DVec3, u: DVec3, v: DVec3, o: DVec3, d: DVec3, t_min: f64, t_max: f64) -> Option<(f64, DVec3, DVec2)> {
    let n = u.cross(v);
    let denom = n.dot(d);
    if denom.abs() < PARALLEL_EPSILON {
        return None;
    }
    let t = n.dot(origin - o) / denom;
    if t <= t_min || t >= t_max {
        return None;
    }
    let p = o + d * t - origin;
    let a = p.dot(u) / u.length_squared();
    let b = p.dot(v) / v.length_squared();
    let range = -PANEL_EDGE_SLACK..=1.0 + PANEL_EDGE_SLACK;
    if !range.contains(&a) || !range.contains(&b) {
        return None;
    }
    Some((t, n.normalize(), DVec2::new(a * u.length(), b * v.length())))
}

/// Renders `camera`'s view: colour from `samples x samples` rays per pixel, depth from the
/// pixel-centre ray. Parallel over rows; the result does not depend on the thread count.
pub fn render(scene: &Scene, camera: &Camera, samples: u32) -> View {
    Tracer::new(scene).render(camera, samples)
}

/// Largest number of primitives in a BVH leaf.
const LEAF_SIZE: usize = 2;
/// Traversal stack entries: one per level plus one, so 64 holds any tree of < 2^60 leaves.
const STACK_SIZE: usize = 64;

/// An axis-aligned box of a BVH node.
#[derive(Clone, Copy, Debug)]
struct Aabb {
    min: DVec3,
    max: DVec3,
}

impl Aabb {
    fn union(self, o: Aabb) -> Aabb {
        Aabb { min: self.min.min(o.min), max: self.max.max(o.max) }
    }

    fn centre(&self) -> DVec3 {
        (self.min + self.max) * 0.5
    }

    /// Entry parameter of the ray `o + t d` (with `inv = 1 / d`) if it meets the box in
    /// `(t_min, t_max)`.
    fn entry(&self, o: DVec3, inv: DVec3, t_min: f64, t_max: f64) -> Option<f64> {
        let t0 = (self.min - o) * inv;
        let t1 = (self.max - o) * inv;
        let near = t0.min(t1).max_element().max(t_min);
        let far = t0.max(t1).min_element().min(t_max);
        (near <= far).then_some(near)
    }
}

/// Bounds of a shape, padded so that flat panels have some thickness.
fn shape_bounds(shape: &Shape) -> Aabb {
    const PAD: f64 = 1e-6;
    let b = match shape {
        Shape::Cuboid { min, max } => Aabb { min: *min, max: *max },
        Shape::Sphere { centre, radius } => {
            Aabb { min: *centre - DVec3::splat(*radius), max: *centre + DVec3::splat(*radius) }
        }
        Shape::Cylinder { base, radius, height } => {
            Aabb { min: *base - DVec3::new(*radius, *radius, 0.0), max: *base + DVec3::new(*radius, *radius, *height) }
        }
        Shape::Panel { origin, u, v } => {
            let corners = [*origin, *origin + *u, *origin + *v, *origin + *u + *v];
            let mut b = Aabb { min: corners[0], max: corners[0] };
            for c in &corners[1..] {
                b = b.union(Aabb { min: *c, max: *c });
            }
            b
        }
    };
    Aabb { min: b.min - DVec3::splat(PAD), max: b.max + DVec3::splat(PAD) }
}

#[derive(Clone, Copy, Debug)]
enum NodeKind {
    Leaf { start: usize, count: usize },
    Inner { left: usize, right: usize },
}

#[derive(Clone, Copy, Debug)]
struct Node {
    bounds: Aabb,
    kind: NodeKind,
}

/// A bounding-volume hierarchy over some of the scene's primitives (median split on the longest
/// axis of the centroids).
#[derive(Clone, Debug, Default)]
struct Bvh {
    nodes: Vec<Node>,
    prims: Vec<usize>,
}

impl Bvh {
    fn build(scene: &Scene, members: Vec<usize>) -> Bvh {
        let bounds: Vec<Aabb> = scene.primitives.iter().map(|p| shape_bounds(&p.shape)).collect();
        let mut bvh = Bvh::default();
        if !members.is_empty() {
            bvh.node(&bounds, members);
        }
        bvh
    }

    fn node(&mut self, bounds: &[Aabb], mut members: Vec<usize>) -> usize {
        let b = members.iter().skip(1).fold(bounds[members[0]], |acc, &i| acc.union(bounds[i]));
        let id = self.nodes.len();
        self.nodes.push(Node { bounds: b, kind: NodeKind::Leaf { start: self.prims.len(), count: 0 } });
        if members.len() <= LEAF_SIZE {
            self.nodes[id].kind = NodeKind::Leaf { start: self.prims.len(), count: members.len() };
            self.prims.extend(members);
            return id;
        }
        let c = members
            .iter()
            .skip(1)
            .fold(Aabb { min: bounds[members[0]].centre(), max: bounds[members[0]].centre() }, |acc, &i| {
                acc.union(Aabb { min: bounds[i].centre(), max: bounds[i].centre() })
            });
        let extent = c.max - c.min;
        let axis = if extent.x >= extent.y && extent.x >= extent.z {
            0
        } else if extent.y >= extent.z {
            1
        } else {
            2
        };
        members.sort_by(|&a, &b| bounds[a].centre()[axis].total_cmp(&bounds[b].centre()[axis]).then(a.cmp(&b)));
        let right_members = members.split_off(members.len() / 2);
        let left = self.node(bounds, members);
        let right = self.node(bounds, right_members);
        self.nodes[id].kind = NodeKind::Inner { left, right };
        id
    }

    /// Nearest hit among the BVH's primitives, or (`any`) the first found.
    fn trace(
        &self,
        scene: &Scene,
        o: DVec3,
        d: DVec3,
        t_min: f64,
        t_max: f64,
        any: bool,
    ) -> Option<(f64, DVec3, DVec2, usize)> {
        if self.nodes.is_empty() {
            return None;
        }
        let inv = d.recip();
        let mut limit = t_max;
        let mut best = None;
        // A fixed stack: the tree's depth is log2 of the primitive count, far below its size.
        let mut stack = [(0usize, 0.0f64); STACK_SIZE];
        let mut top = 0;
        if let Some(t) = self.nodes[0].bounds.entry(o, inv, t_min, limit) {
            stack[0] = (0, t);
            top = 1;
        }
        while top > 0 {
            top -= 1;
            let (id, entry) = stack[top];
            if entry > limit {
                continue;
            }
            match self.nodes[id].kind {
                NodeKind::Leaf { start, count } => {
                    for &p in &self.prims[start..start + count] {
                        if let Some((t, n, st)) = intersect_shape(&scene.primitives[p].shape, o, d, t_min, limit) {
                            limit = t;
                            best = Some((t, n, st, p));
                            if any {
                                return best;
                            }
                        }
                    }
                }
                NodeKind::Inner { left, right } => {
                    let l = self.nodes[left].bounds.entry(o, inv, t_min, limit);
                    let r = self.nodes[right].bounds.entry(o, inv, t_min, limit);
                    // Push the farther child first so that the nearer one is visited first.
                    let mut push = |item: (usize, f64)| {
                        stack[top] = item;
                        top += 1;
                    };
                    match (l, r) {
                        (Some(tl), Some(tr)) if tl <= tr => {
                            push((right, tr));
                            push((left, tl));
                        }
                        (Some(tl), Some(tr)) => {
                            push((left, tl));
                            push((right, tr));
                        }
                        (Some(tl), None) => push((left, tl)),
                        (None, Some(tr)) => push((right, tr)),
                        (None, None) => {}
                    }
                }
            }
        }
        best
    }
}

/// The scene prepared for tracing: one BVH over every primitive for camera rays, one over the
/// solids for shadow rays. Panels (the room's floor, walls and ceiling and the decals on them)
/// cast no shadows: the lights are inside the room, so a segment from a visible surface point to
/// a light never crosses them.
pub struct Tracer<'a> {
    scene: &'a Scene,
    all: Bvh,
    occluders: Bvh,
}

impl<'a> Tracer<'a> {
    pub fn new(scene: &'a Scene) -> Self {
        let all = Bvh::build(scene, (0..scene.primitives.len()).collect());
        let solids = (0..scene.primitives.len())
            .filter(|&i| !matches!(scene.primitives[i].shape, Shape::Panel { .. }))
            .collect();
        Tracer { scene, all, occluders: Bvh::build(scene, solids) }
    }

    /// Nearest hit of `origin + t dir`, `t` in `(t_min, t_max)` (same as [`intersect`]).
    pub fn intersect(&self, origin: DVec3, dir: DVec3, t_min: f64, t_max: f64) -> Option<Hit> {
        self.all.trace(self.scene, origin, dir, t_min, t_max, false).map(|(t, n, st, primitive)| {
            let normal = if n.dot(dir) > 0.0 { -n } else { n };
            Hit { t, point: origin + dir * t, normal, st, primitive }
        })
    }

    /// Irradiance at a hit: ambient plus the unshadowed lights.
    pub fn irradiance(&self, hit: &Hit) -> DVec3 {
        let origin = hit.point + hit.normal * SURFACE_EPSILON;
        let mut e = self.scene.ambient;
        for light in &self.scene.lights {
            let to = light.position - origin;
            let dist2 = to.length_squared();
            let dist = dist2.sqrt();
            let l = to / dist;
            let cos = hit.normal.dot(l);
            if cos <= 0.0 || self.occluders.trace(self.scene, origin, l, 0.0, dist, true).is_some() {
                continue;
            }
            e += light.intensity * (cos / dist2);
        }
        e
    }

    /// Radiance at a hit; `irradiance` reuses one computed nearby on the same surface.
    pub fn radiance(&self, hit: &Hit, irradiance: Option<DVec3>) -> DVec3 {
        let prim = &self.scene.primitives[hit.primitive];
        let albedo = self.scene.materials[prim.material].pattern.albedo(hit.st);
        albedo * irradiance.unwrap_or_else(|| self.irradiance(hit))
    }

    /// Renders `camera`'s view (see [`render`]). Lighting (shadow rays) is evaluated once per
    /// pixel and surface, at the pixel-centre hit, and reused by the pixel's other rays that hit
    /// the same primitive; texture is evaluated per ray.
    pub fn render(&self, camera: &Camera, samples: u32) -> View {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let r = DMat3::from_mat4(camera.c2w);
        let origin = camera.centre();
        let n = samples.max(1);
        let offsets: Vec<f64> = (0..n).map(|i| (i as f64 + 0.5) / n as f64).collect();
        let weight = 1.0 / (n * n) as f64;
        let dir = |x: f64, y: f64| r * DVec3::new((x - camera.cx) / camera.fx, (y - camera.cy) / camera.fy, 1.0);
        let rows: Vec<(Vec<f32>, Vec<f32>)> = (0..h)
            .into_par_iter()
            .map(|v| {
                let mut rad = Vec::with_capacity(w * 3);
                let mut depth = Vec::with_capacity(w);
                for u in 0..w {
                    let centre = self.intersect(origin, dir(u as f64 + 0.5, v as f64 + 0.5), 0.0, f64::INFINITY);
                    depth.push(centre.map_or(0.0, |hit| hit.t as f32));
                    let centre_e = centre.map(|hit| (hit.primitive, self.irradiance(&hit)));
                    let mut sum = DVec3::ZERO;
                    for oy in &offsets {
                        for ox in &offsets {
                            let hit = if n == 1 {
                                centre
                            } else {
                                self.intersect(origin, dir(u as f64 + ox, v as f64 + oy), 0.0, f64::INFINITY)
                            };
                            if let Some(hit) = hit {
                                let reuse = centre_e.filter(|(p, _)| *p == hit.primitive).map(|(_, e)| e);
                                sum += self.radiance(&hit, reuse);
                            }
                        }
                    }
                    let c = sum * weight;
                    rad.extend_from_slice(&[c.x as f32, c.y as f32, c.z as f32]);
                }
                (rad, depth)
            })
            .collect();
        let mut view = View {
            width: camera.width,
            height: camera.height,
            radiance: Vec::with_capacity(w * h * 3),
            depth: Vec::with_capacity(w * h),
        };
        for (rad, depth) in rows {
            view.radiance.extend(rad);
            view.depth.extend(depth);
        }
        view
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::procedural::scene::{CameraRegion, Material, Pattern, Primitive};
    use crate::dataset::Bounds;

    fn one(shape: Shape) -> Scene {
        Scene {
            room: Bounds { min: DVec3::splat(-10.0), max: DVec3::splat(10.0) },
            primitives: vec![Primitive { name: "p".into(), shape, material: 0 }],
            materials: vec![Material {
                name: "m".into(),
                pattern: Pattern::Checker { a: DVec3::ONE, b: DVec3::ONE, size: 1.0 },
            }],
            lights: vec![],
            ambient: DVec3::ONE,
            camera_region: CameraRegion { centre: DVec3::ZERO, radius: (1.0, 2.0), height: (1.0, 2.0) },
        }
    }

    #[test]
    fn closed_form_hits() {
        let o = DVec3::ZERO;
        let d = DVec3::new(0.0, 0.0, 2.0); // unnormalised: t is in units of |d|
        let s = one(Shape::Sphere { centre: DVec3::new(0.0, 0.0, 5.0), radius: 1.0 });
        let h = intersect(&s, o, d, 0.0, f64::INFINITY).unwrap();
        assert!((h.t - 2.0).abs() < 1e-12 && (h.normal - DVec3::NEG_Z).length() < 1e-12);
        let c = one(Shape::Cuboid { min: DVec3::new(-1.0, -1.0, 3.0), max: DVec3::new(1.0, 1.0, 4.0) });
        let h = intersect(&c, o, d, 0.0, f64::INFINITY).unwrap();
        assert!((h.t - 1.5).abs() < 1e-12 && (h.normal - DVec3::NEG_Z).length() < 1e-12);
        let y = one(Shape::Cylinder { base: DVec3::new(3.0, 0.0, -1.0), radius: 0.5, height: 2.0 });
        let h = intersect(&y, o, DVec3::X, 0.0, f64::INFINITY).unwrap();
        assert!((h.t - 2.5).abs() < 1e-12 && (h.normal - DVec3::NEG_X).length() < 1e-12);
        let cap = intersect(&y, DVec3::new(3.0, 0.0, 5.0), DVec3::NEG_Z, 0.0, f64::INFINITY).unwrap();
        assert!((cap.t - 4.0).abs() < 1e-12 && (cap.normal - DVec3::Z).length() < 1e-12);
        let p = one(Shape::Panel { origin: DVec3::new(-1.0, -1.0, 7.0), u: DVec3::X * 2.0, v: DVec3::Y * 2.0 });
        let h = intersect(&p, o, d, 0.0, f64::INFINITY).unwrap();
        assert!((h.t - 3.5).abs() < 1e-12 && (h.normal - DVec3::NEG_Z).length() < 1e-12);
        assert!((h.st - DVec2::new(1.0, 1.0)).length() < 1e-12);
        assert!(intersect(&p, o, DVec3::new(1.0, 0.0, 1.0), 0.0, f64::INFINITY).is_none());
    }

    #[test]
    fn bvh_agrees_with_brute_force() {
        use rand::{Rng, SeedableRng};
        let scene = Scene::generate(1);
        let tracer = Tracer::new(&scene);
        let mut rng = rand_pcg::Pcg64::seed_from_u64(9);
        let room = scene.room;
        for _ in 0..5000 {
            let o = DVec3::new(
                rng.random_range(room.min.x..room.max.x),
                rng.random_range(room.min.y..room.max.y),
                rng.random_range(room.min.z..room.max.z),
            );
            let d = DVec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            let a = intersect(&scene, o, d, 0.0, f64::INFINITY);
            let b = tracer.intersect(o, d, 0.0, f64::INFINITY);
            match (a, b) {
                // Equal t on two primitives is a tie (a cabinet's base on the floor) that either
                // may win; the hit distance must be the same.
                (Some(a), Some(b)) => assert!(
                    a.t == b.t && (a.primitive == b.primitive || a.point == b.point),
                    "{o:?} {d:?}\n{a:?}\n{b:?}"
                ),
                (None, None) => {}
                _ => panic!("brute force {a:?}, BVH {b:?}"),
            }
        }
    }

    #[test]
    fn depth_is_camera_z() {
        // A wall 4 m ahead: every pixel's camera z is 4 whatever the ray's angle.
        let s = one(Shape::Panel { origin: DVec3::new(-50.0, -50.0, 4.0), u: DVec3::X * 100.0, v: DVec3::Y * 100.0 });
        let cam = Camera { c2w: glam::DMat4::IDENTITY, fx: 20.0, fy: 20.0, cx: 8.0, cy: 6.0, width: 16, height: 12 };
        let v = render(&s, &cam, 2);
        assert!(v.depth.iter().all(|d| (d - 4.0).abs() < 1e-6));
        assert!(v.radiance.iter().all(|c| (c - 1.0).abs() < 1e-6));
    }
}
