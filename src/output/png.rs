//! # An RGB raster canvas, saved as PNG
//!
//! Pixel (x, y) has its centre at (x + ½, y + ½), x to the right, y down. Drawing primitives:
//!
//! - anti-aliased lines of any width: each pixel's coverage is
//!   clamp(w/2 + ½ − d, 0, 1) with d the distance from the pixel centre to the segment (a
//!   one-pixel box filter of the stroke's signed distance), blended over the background;
//! - plain (aliased) lines by Bresenham's algorithm, for grids and crisp axes;
//! - filled triangles by edge functions with the top-left rule, filled polygons by even–odd
//!   scanlines at pixel centres, rectangles;
//! - text with the built-in 5×7 font ([`super::font`]) at any integer scale, horizontal or
//!   rotated 90° counter-clockwise (for y-axis labels).
//!
//! [`Canvas::save_png`] writes 8-bit RGB with the `png` crate.

use std::io::BufWriter;
use std::path::Path;

use super::font;
use crate::error::{Error, Result};

/// An 8-bit sRGB colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rgb(pub u8, pub u8, pub u8);

impl Rgb {
    pub const WHITE: Rgb = Rgb(255, 255, 255);
    pub const BLACK: Rgb = Rgb(0, 0, 0);
    pub const GREY: Rgb = Rgb(128, 128, 128);
    pub const LIGHT_GREY: Rgb = Rgb(225, 225, 225);

    /// `self` blended toward `other` by `t` ∈ [0, 1] (t = 0 gives `self`).
    pub fn mix(self, other: Rgb, t: f64) -> Rgb {
        let t = t.clamp(0.0, 1.0);
        let m = |a: u8, b: u8| (a as f64 + (b as f64 - a as f64) * t).round() as u8;
        Rgb(m(self.0, other.0), m(self.1, other.1), m(self.2, other.2))
    }

    /// Each channel scaled by `f` ∈ [0, 1] (shading).
    pub fn scale(self, f: f64) -> Rgb {
        let f = f.clamp(0.0, 1.0);
        let s = |a: u8| (a as f64 * f).round() as u8;
        Rgb(s(self.0), s(self.1), s(self.2))
    }
}

/// A `width × height` RGB image, row-major from the top-left.
#[derive(Debug, Clone, PartialEq)]
pub struct Canvas {
    width: usize,
    height: usize,
    pixels: Vec<Rgb>,
}

impl Canvas {
    /// A white canvas.
    pub fn new(width: usize, height: usize) -> Canvas {
        Canvas { width, height, pixels: vec![Rgb::WHITE; width * height] }
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    /// All pixels, row-major from the top-left.
    pub fn pixels(&self) -> &[Rgb] {
        &self.pixels
    }

    pub fn fill(&mut self, c: Rgb) {
        self.pixels.fill(c);
    }

    /// The pixel at (x, y), `None` outside.
    pub fn get(&self, x: usize, y: usize) -> Option<Rgb> {
        (x < self.width && y < self.height).then(|| self.pixels[x + self.width * y])
    }

    /// Set a pixel; coordinates outside the canvas are clipped (ignored).
    pub fn set(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = x as usize + self.width * y as usize;
            self.pixels[i] = c;
        }
    }

    /// Blend `c` over the pixel with opacity `alpha` ∈ [0, 1].
    pub fn blend(&mut self, x: i64, y: i64, c: Rgb, alpha: f64) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height && alpha > 0.0 {
            let i = x as usize + self.width * y as usize;
            self.pixels[i] = self.pixels[i].mix(c, alpha);
        }
    }

    /// An anti-aliased line of `width` pixels from (x0, y0) to (x1, y1) (continuous pixel
    /// coordinates: the centre of pixel (i, j) is (i + ½, j + ½)), with round caps.
    pub fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, width: f64, c: Rgb) {
        if ![x0, y0, x1, y1, width].iter().all(|v| v.is_finite()) || width <= 0.0 {
            return;
        }
        let r = 0.5 * width + 0.5;
        let xmin = (x0.min(x1) - r).floor().max(0.0) as i64;
        let xmax = (x0.max(x1) + r).ceil().min(self.width as f64) as i64;
        let ymin = (y0.min(y1) - r).floor().max(0.0) as i64;
        let ymax = (y0.max(y1) + r).ceil().min(self.height as f64) as i64;
        let (dx, dy) = (x1 - x0, y1 - y0);
        let len2 = dx * dx + dy * dy;
        for y in ymin..ymax {
            for x in xmin..xmax {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let t = if len2 > 0.0 { (((px - x0) * dx + (py - y0) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
                let (qx, qy) = (x0 + t * dx - px, y0 + t * dy - py);
                let d = (qx * qx + qy * qy).sqrt();
                let cover = (0.5 * width + 0.5 - d).clamp(0.0, 1.0);
                self.blend(x, y, c, cover);
            }
        }
    }

    /// A connected anti-aliased polyline.
    pub fn polyline(&mut self, pts: &[(f64, f64)], width: f64, c: Rgb) {
        for w in pts.windows(2) {
            self.line(w[0].0, w[0].1, w[1].0, w[1].1, width, c);
        }
    }

    /// A one-pixel aliased line between pixel (x0, y0) and pixel (x1, y1) (Bresenham).
    pub fn line_plain(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: Rgb) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        loop {
            self.set(x, y, c);
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    /// Fill pixels x0 ≤ x < x1, y0 ≤ y < y1 (clipped).
    pub fn fill_rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: Rgb) {
        for y in y0.max(0)..y1.min(self.height as i64) {
            for x in x0.max(0)..x1.min(self.width as i64) {
                self.set(x, y, c);
            }
        }
    }

    /// Outline of the rectangle with corners at pixels (x0, y0) and (x1, y1).
    pub fn rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: Rgb) {
        self.line_plain(x0, y0, x1, y0, c);
        self.line_plain(x1, y0, x1, y1, c);
        self.line_plain(x1, y1, x0, y1, c);
        self.line_plain(x0, y1, x0, y0, c);
    }

    /// Fill the triangle (continuous coordinates): every pixel whose centre is inside, with the
    /// top-left rule so triangles sharing an edge never both paint a pixel.
    pub fn fill_triangle(&mut self, p: [(f64, f64); 3], c: Rgb) {
        raster_triangle(self.width, self.height, p, |x, y, _| self.set(x as i64, y as i64, c));
    }

    /// Fill a simple or self-intersecting polygon by the even–odd rule at pixel centres.
    pub fn fill_polygon(&mut self, pts: &[(f64, f64)], c: Rgb) {
        if pts.len() < 3 || !pts.iter().all(|p| p.0.is_finite() && p.1.is_finite()) {
            return;
        }
        let ymin = pts.iter().map(|p| p.1).fold(f64::INFINITY, f64::min).floor().max(0.0) as usize;
        let ymax = pts.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max).ceil().min(self.height as f64) as usize;
        let mut xs = Vec::new();
        for y in ymin..ymax {
            let py = y as f64 + 0.5;
            xs.clear();
            for i in 0..pts.len() {
                let (a, b) = (pts[i], pts[(i + 1) % pts.len()]);
                if (a.1 <= py) != (b.1 <= py) {
                    xs.push(a.0 + (py - a.1) / (b.1 - a.1) * (b.0 - a.0));
                }
            }
            xs.sort_by(|a, b| a.total_cmp(b));
            for pair in xs.chunks_exact(2) {
                // Pixel x is inside when its centre x + ½ lies in [x_in, x_out).
                let x0 = (pair[0] - 0.5).ceil().max(0.0) as i64;
                let x1 = (pair[1] - 0.5).ceil().min(self.width as f64) as i64;
                for x in x0..x1 {
                    self.set(x, y as i64, c);
                }
            }
        }
    }

    /// Draw `text` with its top-left corner at pixel (x, y), glyphs `scale` pixels per dot.
    pub fn text(&mut self, x: i64, y: i64, text: &str, scale: usize, c: Rgb) {
        let s = scale.max(1) as i64;
        let mut cx = x;
        for ch in text.chars() {
            let g = font::glyph(ch);
            for (row, bits) in g.iter().enumerate() {
                for col in 0..font::GLYPH_W {
                    if bits & (1 << (font::GLYPH_W - 1 - col)) != 0 {
                        let (px, py) = (cx + col as i64 * s, y + row as i64 * s);
                        self.fill_rect(px, py, px + s, py + s, c);
                    }
                }
            }
            cx += font::ADVANCE as i64 * s;
        }
    }

    /// Draw `text` rotated 90° counter-clockwise (reading bottom to top); (x, y) is the
    /// top-left corner of its bounding box, which is glyph-height wide and text-width tall.
    pub fn text_vertical(&mut self, x: i64, y: i64, text: &str, scale: usize, c: Rgb) {
        let s = scale.max(1) as i64;
        let total = font::text_width(text, 1) as i64;
        let mut adv = 0i64;
        for ch in text.chars() {
            let g = font::glyph(ch);
            for (row, bits) in g.iter().enumerate() {
                for col in 0..font::GLYPH_W {
                    if bits & (1 << (font::GLYPH_W - 1 - col)) != 0 {
                        // Unrotated dot (u, v) = (adv + col, row) maps to (v, total − 1 − u).
                        let (px, py) = (x + row as i64 * s, y + (total - 1 - (adv + col as i64)) * s);
                        self.fill_rect(px, py, px + s, py + s, c);
                    }
                }
            }
            adv += font::ADVANCE as i64;
        }
    }

    /// Write the canvas as an 8-bit RGB PNG.
    pub fn save_png(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        if self.width == 0 || self.height == 0 {
            return Err(Error::Output(format!("PNG {}: empty canvas {}×{}", path.display(), self.width, self.height)));
        }
        let (w, h) = (
            u32::try_from(self.width)
                .map_err(|_| Error::Output(format!("PNG {}: width {} too large", path.display(), self.width)))?,
            u32::try_from(self.height)
                .map_err(|_| Error::Output(format!("PNG {}: height {} too large", path.display(), self.height)))?,
        );
        let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
        let mut enc = ::png::Encoder::new(BufWriter::new(file), w, h);
        enc.set_color(::png::ColorType::Rgb);
        enc.set_depth(::png::BitDepth::Eight);
        let perr = |e: ::png::EncodingError| Error::Output(format!("PNG {}: {e}", path.display()));
        let mut writer = enc.write_header().map_err(perr)?;
        let data: Vec<u8> = self.pixels.iter().flat_map(|p| [p.0, p.1, p.2]).collect();
        writer.write_image_data(&data).map_err(perr)?;
        writer.finish().map_err(perr)
    }
}

/// Rasterise a triangle: calls `f(x, y, bary)` for each pixel whose centre is inside (top-left
/// rule), with the barycentric weights of that centre. Shared by the canvas and the 3D renderer.
pub(crate) fn raster_triangle(
    width: usize,
    height: usize,
    p: [(f64, f64); 3],
    mut f: impl FnMut(usize, usize, [f64; 3]),
) {
    if !p.iter().all(|q| q.0.is_finite() && q.1.is_finite()) {
        return;
    }
    let edge = |a: (f64, f64), b: (f64, f64), x: f64, y: f64| (b.0 - a.0) * (y - a.1) - (b.1 - a.1) * (x - a.0);
    let area = edge(p[0], p[1], p[2].0, p[2].1);
    if area == 0.0 {
        return;
    }
    // Orient counter-clockwise in a y-down frame (positive area) so "inside" is all ≥ 0.
    let p = if area < 0.0 { [p[0], p[2], p[1]] } else { p };
    let area = area.abs();
    // Top-left rule: an edge owns its pixels when it is a top edge or a left edge.
    let owns = |a: (f64, f64), b: (f64, f64)| {
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        (dy == 0.0 && dx < 0.0) || dy > 0.0
    };
    let bias = [owns(p[1], p[2]), owns(p[2], p[0]), owns(p[0], p[1])];
    let xmin = p.iter().map(|q| q.0).fold(f64::INFINITY, f64::min).floor().max(0.0) as usize;
    let xmax = p.iter().map(|q| q.0).fold(f64::NEG_INFINITY, f64::max).ceil().min(width as f64) as usize;
    let ymin = p.iter().map(|q| q.1).fold(f64::INFINITY, f64::min).floor().max(0.0) as usize;
    let ymax = p.iter().map(|q| q.1).fold(f64::NEG_INFINITY, f64::max).ceil().min(height as f64) as usize;
    for y in ymin..ymax {
        let py = y as f64 + 0.5;
        for x in xmin..xmax {
            let px = x as f64 + 0.5;
            let w = [edge(p[1], p[2], px, py), edge(p[2], p[0], px, py), edge(p[0], p[1], px, py)];
            let inside = (0..3).all(|i| w[i] > 0.0 || (w[i] == 0.0 && bias[i]));
            if inside {
                f(x, y, [w[0] / area, w[1] / area, w[2] / area]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn triangles_sharing_an_edge_cover_each_pixel_once() {
        // Top-left rule: a square split along its diagonal paints every pixel exactly once.
        // The diagonal y = x passes through pixel centres, so the tie rule is exercised.
        let (w, h) = (13, 13);
        let mut count = vec![0u32; w * h];
        let sq = [(1.0, 1.0), (11.0, 1.0), (11.0, 11.0), (1.0, 11.0)];
        for tri in [[sq[0], sq[1], sq[2]], [sq[0], sq[2], sq[3]]] {
            raster_triangle(w, h, tri, |x, y, b| {
                // Barycentric weights sum to one (round-off tolerance).
                assert!((b.iter().sum::<f64>() - 1.0).abs() < 1e-12);
                count[x + w * y] += 1;
            });
        }
        let painted = count.iter().filter(|&&c| c == 1).count();
        assert!(count.iter().all(|&c| c <= 1), "a pixel was painted twice");
        assert_eq!(painted, 10 * 10, "a 10×10 square covers 100 pixel centres");
    }

    #[test]
    fn polygon_fill_counts_centres_and_lines_cover_their_width() {
        let mut c = Canvas::new(20, 20);
        c.fill_polygon(&[(2.0, 2.0), (12.0, 2.0), (12.0, 7.0), (2.0, 7.0)], Rgb::BLACK);
        assert_eq!(c.pixels().iter().filter(|p| **p == Rgb::BLACK).count(), 50);
        // A horizontal 3-px line along a pixel-row centre: full coverage on 3 rows in its
        // interior, none two rows beyond.
        let mut c = Canvas::new(20, 20);
        c.line(2.0, 10.5, 18.0, 10.5, 3.0, Rgb::BLACK);
        for y in 9..=11 {
            assert_eq!(c.get(10, y), Some(Rgb::BLACK));
        }
        assert_eq!(c.get(10, 7), Some(Rgb::WHITE));
        assert_eq!(c.get(10, 13), Some(Rgb::WHITE));
    }

    #[test]
    fn text_draws_the_glyph_bits() {
        let mut c = Canvas::new(12, 9);
        c.text(1, 1, "T", 1, Rgb::BLACK);
        // 'T': full top row of 5, then a centre column of 6.
        assert_eq!(c.pixels().iter().filter(|p| **p == Rgb::BLACK).count(), 5 + 6);
        assert_eq!(c.get(3, 7), Some(Rgb::BLACK));
        let mut v = Canvas::new(9, 12);
        v.text_vertical(1, 1, "T", 1, Rgb::BLACK);
        assert_eq!(v.pixels().iter().filter(|p| **p == Rgb::BLACK).count(), 11);
    }
}
