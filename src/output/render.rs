//! # A small software 3D renderer for pictures of structures
//!
//! Enough to look at a valve or an aorta without ParaView: triangles with flat Lambert shading,
//! lines and points, hidden surfaces removed with a z-buffer, 2 × 2 supersampling for smooth
//! edges.
//!
//! - Camera: `View { eye, target, up }` spans the orthonormal frame f = (target − eye)/|…|,
//!   r = f × up/|…|, u = r × f. A point p has camera coordinates (x, y, z) = ((p − eye)·r,
//!   (p − eye)·u, (p − eye)·f). Orthographic projection maps (x, y) linearly to the image
//!   (`half_height` cm from centre to top edge); perspective divides by z (`fov_y_deg`).
//! - Depth: the z-buffer stores a key that is affine in screen space, −z for orthographic and
//!   1/z for perspective (Heckbert & Moreton's perspective-correct interpolation), larger =
//!   nearer.
//! - Shading: intensity = a + (1 − a)·|n·l| (two-sided Lambert, ambient a = 0.25) with n the
//!   facet normal and l a light direction fixed to the camera (up-left, over the shoulder).

use std::path::Path;

use super::font;
use super::png::{raster_triangle, Canvas, Rgb};
use crate::error::{Error, Result};
use crate::geometry::{cross, dot, norm, sub};

/// Camera projection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Projection {
    /// Parallel projection; the image spans ±`half_height` (cm) vertically around the target.
    Orthographic { half_height: f64 },
    /// Pinhole camera with a vertical field of view in degrees.
    Perspective { fov_y_deg: f64 },
}

/// Where the camera is and what it looks at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    pub eye: [f64; 3],
    pub target: [f64; 3],
    pub up: [f64; 3],
    pub projection: Projection,
}

impl View {
    /// An orthographic view from `direction` (pointing from the eye toward the object) that
    /// fits the box [lo, hi] with a 5 % margin.
    pub fn fit(lo: [f64; 3], hi: [f64; 3], direction: [f64; 3], up: [f64; 3]) -> View {
        let c = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, (lo[2] + hi[2]) / 2.0];
        let r = 0.5 * norm(sub(hi, lo)).max(1e-9);
        let d = normalize(direction).unwrap_or([0.0, 0.0, -1.0]);
        View {
            eye: [c[0] - 3.0 * r * d[0], c[1] - 3.0 * r * d[1], c[2] - 3.0 * r * d[2]],
            target: c,
            up,
            projection: Projection::Orthographic { half_height: 1.05 * r },
        }
    }

    fn frame(&self) -> Option<([f64; 3], [f64; 3], [f64; 3])> {
        let f = normalize(sub(self.target, self.eye))?;
        let r = normalize(cross(f, self.up))?;
        Some((r, cross(r, f), f))
    }
}

/// A filled triangle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Triangle3 {
    pub p: [[f64; 3]; 3],
    pub colour: Rgb,
}

/// A line segment drawn `width` output pixels wide.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Line3 {
    pub a: [f64; 3],
    pub b: [f64; 3],
    pub colour: Rgb,
    pub width: f64,
}

/// Everything to draw, and from where.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene3d {
    pub view: View,
    pub background: Rgb,
    pub title: String,
    pub triangles: Vec<Triangle3>,
    pub lines: Vec<Line3>,
    /// Points drawn as discs: position, colour, radius in output pixels.
    pub points: Vec<([f64; 3], Rgb, f64)>,
}

impl Scene3d {
    pub fn new(view: View) -> Scene3d {
        Scene3d { view, background: Rgb::WHITE, title: String::new(), triangles: vec![], lines: vec![], points: vec![] }
    }

    /// Add an indexed triangle mesh in one colour.
    pub fn add_mesh(&mut self, points: &[[f64; 3]], triangles: &[[u32; 3]], colour: Rgb) -> Result<()> {
        for (k, t) in triangles.iter().enumerate() {
            if let Some(&v) = t.iter().find(|&&v| v as usize >= points.len()) {
                return Err(Error::Output(format!(
                    "render: triangle {k} uses point {v}, only {} points",
                    points.len()
                )));
            }
            self.triangles.push(Triangle3 { p: t.map(|i| points[i as usize]), colour });
        }
        Ok(())
    }

    /// The bounding box of everything in the scene (None if empty).
    pub fn bounds(&self) -> Option<([f64; 3], [f64; 3])> {
        let pts = self
            .triangles
            .iter()
            .flat_map(|t| t.p)
            .chain(self.lines.iter().flat_map(|l| [l.a, l.b]))
            .chain(self.points.iter().map(|p| p.0));
        let mut any = false;
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for p in pts {
            any = true;
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        any.then_some((lo, hi))
    }
}

const SS: usize = 2;

/// Render `scene` into a `w × h` canvas.
pub fn render(scene: &Scene3d, w: usize, h: usize) -> Result<Canvas> {
    if w == 0 || h == 0 {
        return Err(Error::Output(format!("render: image size {w}×{h} must be positive")));
    }
    let v = &scene.view;
    let (r, u, f) = v.frame().ok_or_else(|| {
        Error::Output(format!(
            "render: degenerate view (eye {:?}, target {:?}, up {:?}: eye ≠ target and up not along the view)",
            v.eye, v.target, v.up
        ))
    })?;
    match v.projection {
        Projection::Orthographic { half_height } if !(half_height > 0.0 && half_height.is_finite()) => {
            return Err(Error::Output(format!("render: orthographic half_height {half_height} must be positive")))
        }
        Projection::Perspective { fov_y_deg } if !(fov_y_deg > 0.0 && fov_y_deg < 179.0) => {
            return Err(Error::Output(format!("render: field of view {fov_y_deg}° must be in (0, 179)")))
        }
        _ => {}
    }
    let (sw, sh) = (w * SS, h * SS);
    let (cx, cy) = (sw as f64 / 2.0, sh as f64 / 2.0);
    // Screen position and depth key of a world point; None if behind a perspective camera.
    let project = |p: [f64; 3]| -> Option<(f64, f64, f64)> {
        let d = sub(p, v.eye);
        let (x, y, z) = (dot(d, r), dot(d, u), dot(d, f));
        match v.projection {
            Projection::Orthographic { half_height } => {
                let s = cy / half_height;
                Some((cx + x * s, cy - y * s, -z))
            }
            Projection::Perspective { fov_y_deg } => {
                if z <= 1e-9 {
                    return None;
                }
                let s = cy / (0.5 * fov_y_deg.to_radians()).tan();
                Some((cx + x / z * s, cy - y / z * s, 1.0 / z))
            }
        }
    };
    let mut colour = vec![scene.background; sw * sh];
    let mut depth = vec![f64::NEG_INFINITY; sw * sh];
    let light = normalize([
        -0.4 * r[0] + 0.6 * u[0] - 0.7 * f[0],
        -0.4 * r[1] + 0.6 * u[1] - 0.7 * f[1],
        -0.4 * r[2] + 0.6 * u[2] - 0.7 * f[2],
    ])
    .unwrap_or(u);
    for t in &scene.triangles {
        let Some(n) = normalize(cross(sub(t.p[1], t.p[0]), sub(t.p[2], t.p[0]))) else { continue };
        let shade = 0.25 + 0.75 * dot(n, light).abs();
        let c = t.colour.scale(shade);
        let (Some(a), Some(b), Some(d)) = (project(t.p[0]), project(t.p[1]), project(t.p[2])) else { continue };
        let zs = [a.2, b.2, d.2];
        raster_triangle(sw, sh, [(a.0, a.1), (b.0, b.1), (d.0, d.1)], |x, y, bc| {
            // raster_triangle may reorder vertices 1 and 2 for orientation; the weights it
            // returns belong to its own order, so recompute depth from screen position instead.
            let _ = bc;
            let z =
                depth_at(&[(a.0, a.1, zs[0]), (b.0, b.1, zs[1]), (d.0, d.1, zs[2])], x as f64 + 0.5, y as f64 + 0.5);
            let i = x + sw * y;
            if z > depth[i] {
                depth[i] = z;
                colour[i] = c;
            }
        });
    }
    // Lines and points are depth-tested with a small bias so that edges drawn on a surface win.
    let bias = {
        let (lo, hi) = scene.bounds().unwrap_or(([0.0; 3], [1.0; 3]));
        1e-3 * norm(sub(hi, lo)).max(1e-12)
    };
    let bias_key = |z: f64| match v.projection {
        Projection::Orthographic { .. } => z + bias,
        Projection::Perspective { .. } => z * (1.0 + bias * z),
    };
    let mut stamp = |x: f64, y: f64, z: f64, rad: f64, c: Rgb| {
        let (x0, x1) = ((x - rad).floor().max(0.0) as usize, ((x + rad).ceil().max(0.0) as usize).min(sw));
        let (y0, y1) = ((y - rad).floor().max(0.0) as usize, ((y + rad).ceil().max(0.0) as usize).min(sh));
        for py in y0..y1 {
            for px in x0..x1 {
                let (dx, dy) = (px as f64 + 0.5 - x, py as f64 + 0.5 - y);
                if dx * dx + dy * dy <= rad * rad {
                    let i = px + sw * py;
                    if bias_key(z) >= depth[i] {
                        depth[i] = depth[i].max(z);
                        colour[i] = c;
                    }
                }
            }
        }
    };
    for l in &scene.lines {
        let (Some(a), Some(b)) = (project(l.a), project(l.b)) else { continue };
        let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
        let steps = (len / 0.5).ceil().max(1.0) as usize;
        let rad = (0.5 * l.width * SS as f64).max(0.5);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            stamp(a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1), a.2 + t * (b.2 - a.2), rad, l.colour);
        }
    }
    for (p, c, rad) in &scene.points {
        if let Some(q) = project(*p) {
            stamp(q.0, q.1, q.2, rad * SS as f64, *c);
        }
    }
    // Box-filter down to the output size.
    let mut out = Canvas::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0u32; 3];
            for dy in 0..SS {
                for dx in 0..SS {
                    let c = colour[(x * SS + dx) + sw * (y * SS + dy)];
                    acc[0] += c.0 as u32;
                    acc[1] += c.1 as u32;
                    acc[2] += c.2 as u32;
                }
            }
            let n = (SS * SS) as u32;
            out.set(
                x as i64,
                y as i64,
                Rgb(((acc[0] + n / 2) / n) as u8, ((acc[1] + n / 2) / n) as u8, ((acc[2] + n / 2) / n) as u8),
            );
        }
    }
    if !scene.title.is_empty() {
        let scale = if w >= 600 { 2 } else { 1 };
        let tw = font::text_width(&scene.title, scale) as i64;
        out.text(w as i64 / 2 - tw / 2, 8, &scene.title, scale, Rgb::BLACK);
    }
    Ok(out)
}

/// Render `scene` to a `w × h` PNG.
pub fn render_png(path: impl AsRef<Path>, scene: &Scene3d, w: usize, h: usize) -> Result<()> {
    render(scene, w, h)?.save_png(path)
}

/// Depth key at screen point (x, y) by affine interpolation over the triangle's vertices.
fn depth_at(v: &[(f64, f64, f64); 3], x: f64, y: f64) -> f64 {
    let e = |a: (f64, f64, f64), b: (f64, f64, f64)| (b.0 - a.0) * (y - a.1) - (b.1 - a.1) * (x - a.0);
    let area = (v[1].0 - v[0].0) * (v[2].1 - v[0].1) - (v[1].1 - v[0].1) * (v[2].0 - v[0].0);
    let w0 = e(v[1], v[2]) / area;
    let w1 = e(v[2], v[0]) / area;
    let w2 = 1.0 - w0 - w1;
    w0 * v[0].2 + w1 * v[1].2 + w2 * v[2].2
}

fn normalize(a: [f64; 3]) -> Option<[f64; 3]> {
    let n = norm(a);
    (n > 0.0 && n.is_finite()).then(|| [a[0] / n, a[1] / n, a[2] / n])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearer_triangle_hides_farther_one_in_both_projections() {
        // Two overlapping squares facing the camera at different depths: the centre pixel must
        // take the near one's colour whichever is drawn first (z-buffer, not painter's order).
        let quad = |z: f64, s: f64| [[-s, -s, z], [s, -s, z], [s, s, z], [-s, s, z]];
        for proj in [Projection::Orthographic { half_height: 2.0 }, Projection::Perspective { fov_y_deg: 40.0 }] {
            for order in [false, true] {
                let view = View { eye: [0.0, 0.0, 10.0], target: [0.0; 3], up: [0.0, 1.0, 0.0], projection: proj };
                let mut s = Scene3d::new(view);
                let near = (quad(1.0, 0.5), Rgb(255, 0, 0));
                let far = (quad(-1.0, 1.0), Rgb(0, 0, 255));
                let items = if order { [near, far] } else { [far, near] };
                for (q, c) in items {
                    s.add_mesh(&q, &[[0, 1, 2], [0, 2, 3]], c).unwrap();
                }
                let img = render(&s, 64, 64).unwrap();
                let px = img.get(32, 32).unwrap();
                assert!(px.0 > 0 && px.2 == 0, "{proj:?} order {order}: centre is {px:?}, expected the red quad");
                // Off the near square but on the far one: blue. Ortho: near ±8 px, far ±16 px;
                // perspective (40°, distances 9 and 11 cm): near ±4.9 px, far ±8 px.
                let off = if matches!(proj, Projection::Orthographic { .. }) { 12 } else { 6 };
                let px = img.get(32, 32 + off).unwrap();
                assert!(px.2 > 0 && px.0 == 0, "{proj:?}: below centre is {px:?}, expected blue");
            }
        }
    }
}
