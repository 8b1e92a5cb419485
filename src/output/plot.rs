//! # Line charts, chart grids and heat maps (PNG)
//!
//! Axis ticks use the "nice numbers" rule (Heckbert, "Nice numbers for graph labels",
//! Graphics Gems, 1990): the step is 1, 2 or 5 × 10ᵏ, chosen so that about six ticks span the
//! data, and the axis runs from the tick at or below the minimum to the tick at or above the
//! maximum. Series colours are the ten-colour "Tableau 10" palette, distinct on screen and in
//! print; a chart with more series cycles through it with dashed lines for the second round.
//!
//! Heat maps use a perceptually uniform sequential map (viridis anchors) for one-signed ranges
//! and a blue–white–red diverging map when the range straddles zero; NaN marks a masked sample
//! (outside the lumen) and is drawn in grey.

use std::path::Path;

use super::font;
use super::png::{Canvas, Rgb};
use crate::error::{Error, Result};

/// One curve: `y[i]` against `x[i]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub name: String,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
}

/// A line chart: title, axis labels (with units), curves.
#[derive(Debug, Clone, PartialEq)]
pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
}

impl Series {
    pub fn new(name: impl Into<String>, x: Vec<f64>, y: Vec<f64>) -> Series {
        Series { name: name.into(), x, y }
    }
}

/// Tableau 10.
pub const PALETTE: [Rgb; 10] = [
    Rgb(31, 119, 180),
    Rgb(255, 127, 14),
    Rgb(44, 160, 44),
    Rgb(214, 39, 40),
    Rgb(148, 103, 189),
    Rgb(140, 86, 75),
    Rgb(227, 119, 194),
    Rgb(127, 127, 127),
    Rgb(188, 189, 34),
    Rgb(23, 190, 207),
];

/// Size of a single chart written by [`line_chart`] and of each panel of [`chart_grid`].
pub const CHART_W: usize = 960;
pub const CHART_H: usize = 600;

/// Draw `chart` as a PNG of [`CHART_W`] × [`CHART_H`] pixels.
pub fn line_chart(path: &Path, chart: &Chart) -> Result<()> {
    let mut c = Canvas::new(CHART_W, CHART_H);
    draw_chart(&mut c, 0, 0, CHART_W, CHART_H, chart)?;
    c.save_png(path)
}

/// Several charts in a grid of `cols` columns (row-major), one PNG.
pub fn chart_grid(path: &Path, charts: &[Chart], cols: usize) -> Result<()> {
    if charts.is_empty() || cols == 0 {
        return Err(Error::Output(format!(
            "chart grid {}: {} charts in {cols} columns (need at least one of each)",
            path.display(),
            charts.len()
        )));
    }
    let cols = cols.min(charts.len());
    let rows = charts.len().div_ceil(cols);
    let mut c = Canvas::new(cols * CHART_W, rows * CHART_H);
    for (k, chart) in charts.iter().enumerate() {
        draw_chart(&mut c, (k % cols) * CHART_W, (k / cols) * CHART_H, CHART_W, CHART_H, chart)?;
    }
    c.save_png(path)
}

/// Nice tick values covering [lo, hi]: returns (axis_lo, axis_hi, step).
pub fn nice_range(lo: f64, hi: f64, target_ticks: usize) -> (f64, f64, f64) {
    let (mut lo, mut hi) = (lo, hi);
    if !(hi > lo) {
        let pad = if lo == 0.0 { 1.0 } else { 0.1 * lo.abs() };
        lo -= pad;
        hi += pad;
    }
    let raw = (hi - lo) / target_ticks.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let f = raw / mag;
    let step = mag
        * if f < 1.5 {
            1.0
        } else if f < 3.0 {
            2.0
        } else if f < 7.0 {
            5.0
        } else {
            10.0
        };
    // The small slack keeps a maximum that is a tick up to round-off from adding one more.
    let a = (lo / step + 1e-9).floor() * step;
    let b = (hi / step - 1e-9).ceil() * step;
    (a, b, step)
}

/// Tick label for `v` on an axis with tick spacing `step`.
pub fn tick_label(v: f64, step: f64) -> String {
    let v = if v.abs() < 1e-9 * step { 0.0 } else { v };
    let big = v.abs().max(step);
    if big >= 1e5 || step < 1e-4 {
        let s = format!("{v:.1e}");
        return s.replace("e0", "").replace(".0e", "e");
    }
    let dec = (-step.log10().floor()).max(0.0) as usize;
    // A step like 2.5 needs one more digit than its magnitude says.
    let dec = if ((step * 10f64.powi(dec as i32)).round() - step * 10f64.powi(dec as i32)).abs() > 1e-6 {
        dec + 1
    } else {
        dec
    };
    format!("{v:.dec$}")
}

fn check_series(chart: &Chart) -> Result<()> {
    for s in &chart.series {
        if s.x.len() != s.y.len() {
            return Err(Error::Output(format!(
                "chart `{}`: series `{}` has {} x values and {} y values",
                chart.title,
                s.name,
                s.x.len(),
                s.y.len()
            )));
        }
        for (i, (x, y)) in s.x.iter().zip(&s.y).enumerate() {
            if !x.is_finite() || !y.is_finite() {
                return Err(Error::Output(format!(
                    "chart `{}`: series `{}` point {i} is ({x}, {y}), not finite",
                    chart.title, s.name
                )));
            }
        }
    }
    Ok(())
}

/// Draw `chart` into the rectangle (x0, y0, w, h) of `c`.
pub fn draw_chart(c: &mut Canvas, x0: usize, y0: usize, w: usize, h: usize, chart: &Chart) -> Result<()> {
    check_series(chart)?;
    let (xs, ys): (Vec<f64>, Vec<f64>) =
        chart.series.iter().flat_map(|s| s.x.iter().copied().zip(s.y.iter().copied())).unzip();
    let mm = |v: &[f64]| v.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
    let (xl, xh) = if xs.is_empty() { (0.0, 1.0) } else { mm(&xs) };
    let (yl, yh) = if ys.is_empty() { (0.0, 1.0) } else { mm(&ys) };
    let (xa, xb, xstep) = nice_range(xl, xh, 8);
    let (ya, yb, ystep) = nice_range(yl, yh, 6);

    let ts = 2; // text scale: 10 × 14 px glyphs
    let ch = font::GLYPH_H * ts;
    let ylabels: Vec<(f64, String)> = ticks(ya, yb, ystep).map(|v| (v, tick_label(v, ystep))).collect();
    let ylab_w = ylabels.iter().map(|(_, s)| font::text_width(s, ts)).max().unwrap_or(0);
    let left = x0 + 16 + ch + 12 + ylab_w + 8;
    let right = x0 + w - 24;
    let top = y0 + 16 + 3 * font::GLYPH_H + 16;
    let bottom = y0 + h - (16 + ch + 12 + ch + 8);
    if right <= left + 10 || bottom <= top + 10 {
        return Err(Error::Output(format!("chart `{}`: panel {w}×{h} px is too small", chart.title)));
    }
    let (pl, pr, pt, pb) = (left as f64, right as f64, top as f64, bottom as f64);
    let sx = |x: f64| pl + (x - xa) / (xb - xa) * (pr - pl);
    let sy = |y: f64| pb - (y - ya) / (yb - ya) * (pb - pt);

    // Title, centred, scale 3.
    let tw = font::text_width(&chart.title, 3);
    c.text((x0 + w / 2) as i64 - tw as i64 / 2, (y0 + 16) as i64, &chart.title, 3, Rgb::BLACK);
    // Grid and ticks.
    for (v, s) in &ylabels {
        let y = sy(*v).round() as i64;
        c.line_plain(left as i64, y, right as i64, y, Rgb::LIGHT_GREY);
        c.line_plain(left as i64 - 5, y, left as i64, y, Rgb::BLACK);
        let lw = font::text_width(s, ts) as i64;
        c.text(left as i64 - 8 - lw, y - ch as i64 / 2, s, ts, Rgb::BLACK);
    }
    for v in ticks(xa, xb, xstep) {
        let x = sx(v).round() as i64;
        c.line_plain(x, top as i64, x, bottom as i64, Rgb::LIGHT_GREY);
        c.line_plain(x, bottom as i64, x, bottom as i64 + 5, Rgb::BLACK);
        let s = tick_label(v, xstep);
        let lw = font::text_width(&s, ts) as i64;
        c.text(x - lw / 2, bottom as i64 + 10, &s, ts, Rgb::BLACK);
    }
    if ya < 0.0 && yb > 0.0 {
        let y = sy(0.0).round() as i64;
        c.line_plain(left as i64, y, right as i64, y, Rgb::GREY);
    }
    c.rect(left as i64, top as i64, right as i64, bottom as i64, Rgb::BLACK);
    // Axis labels.
    let xw = font::text_width(&chart.x_label, ts) as i64;
    c.text(((left + right) / 2) as i64 - xw / 2, (bottom + 12 + ch + 12) as i64, &chart.x_label, ts, Rgb::BLACK);
    let yw = font::text_width(&chart.y_label, ts) as i64;
    c.text_vertical((x0 + 16) as i64, ((top + bottom) / 2) as i64 - yw / 2, &chart.y_label, ts, Rgb::BLACK);
    // Curves.
    for (k, s) in chart.series.iter().enumerate() {
        let col = PALETTE[k % PALETTE.len()];
        let pts: Vec<(f64, f64)> = s.x.iter().zip(&s.y).map(|(&x, &y)| (sx(x), sy(y))).collect();
        if pts.len() == 1 {
            c.line(pts[0].0, pts[0].1, pts[0].0, pts[0].1, 6.0, col);
        } else if k < PALETTE.len() {
            c.polyline(&pts, 2.5, col);
        } else {
            dashed(c, &pts, 2.5, col);
        }
    }
    // Legend, top right inside the plot.
    if !chart.series.is_empty() {
        let lw = chart.series.iter().map(|s| font::text_width(&s.name, ts)).max().unwrap_or(0) + 48;
        let lh = chart.series.len() * (ch + 8) + 8;
        // Top right, unless data points lie under it: then the first free corner of top left,
        // bottom right, bottom left (top right again if none is free).
        let corners = [(right - 10 - lw, top + 10), (left + 10, top + 10), (right - 10 - lw, bottom.saturating_sub(10 + lh)), (left + 10, bottom.saturating_sub(10 + lh))];
        let hides = |(lx, ly): (usize, usize)| {
            chart.series.iter().flat_map(|s| s.x.iter().zip(&s.y)).any(|(&x, &y)| {
                let (px, py) = (sx(x), sy(y));
                px >= lx as f64 - 4.0 && px <= (lx + lw) as f64 + 4.0 && py >= ly as f64 - 4.0 && py <= (ly + lh) as f64 + 4.0
            })
        };
        let (lx, ly) = corners.iter().copied().find(|&c| !hides(c)).unwrap_or(corners[0]);
        c.fill_rect(lx as i64, ly as i64, (lx + lw) as i64, (ly + lh) as i64, Rgb::WHITE);
        c.rect(lx as i64, ly as i64, (lx + lw) as i64, (ly + lh) as i64, Rgb::GREY);
        for (k, s) in chart.series.iter().enumerate() {
            let col = PALETTE[k % PALETTE.len()];
            let yy = (ly + 8 + k * (ch + 8) + ch / 2) as f64;
            let seg = [((lx + 8) as f64, yy), ((lx + 36) as f64, yy)];
            if k < PALETTE.len() {
                c.polyline(&seg, 2.5, col);
            } else {
                dashed(c, &seg, 2.5, col);
            }
            c.text((lx + 42) as i64, (ly + 8 + k * (ch + 8)) as i64, &s.name, ts, Rgb::BLACK);
        }
    }
    Ok(())
}

fn ticks(a: f64, b: f64, step: f64) -> impl Iterator<Item = f64> {
    let n = ((b - a) / step).round() as i64;
    (0..=n.max(0)).map(move |i| a + i as f64 * step)
}

fn dashed(c: &mut Canvas, pts: &[(f64, f64)], width: f64, col: Rgb) {
    let (dash, gap) = (10.0, 6.0);
    let mut phase = 0.0f64;
    for w in pts.windows(2) {
        let (dx, dy) = (w[1].0 - w[0].0, w[1].1 - w[0].1);
        let len = (dx * dx + dy * dy).sqrt();
        let mut t = 0.0;
        while t < len {
            let in_dash = phase < dash;
            let run = if in_dash { dash - phase } else { dash + gap - phase };
            let t1 = (t + run).min(len);
            if in_dash {
                let (a, b) = (t / len, t1 / len);
                c.line(w[0].0 + a * dx, w[0].1 + a * dy, w[0].0 + b * dx, w[0].1 + b * dy, width, col);
            }
            phase = (phase + (t1 - t)) % (dash + gap);
            t = t1;
        }
    }
}

/// A scalar field on a regular `nx × ny` grid of samples, `values[i + nx·j]` (i along x, j along
/// y, y drawn upward), covering `extent = [x_min, x_max, y_min, y_max]`. NaN = masked.
#[derive(Debug, Clone, PartialEq)]
pub struct Heatmap<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub value_label: &'a str,
    pub nx: usize,
    pub ny: usize,
    pub values: &'a [f64],
    pub extent: [f64; 4],
    /// Colour range [lo, hi]; `None` takes the finite data range (symmetric about zero when the
    /// data change sign).
    pub range: Option<[f64; 2]>,
}

/// A heat map with default axis labels `x (cm)` / `y (cm)` and a value bar.
#[allow(clippy::too_many_arguments)]
pub fn heatmap(
    path: &Path,
    title: &str,
    nx: usize,
    ny: usize,
    values: &[f64],
    extent: [f64; 4],
    range: Option<[f64; 2]>,
) -> Result<()> {
    heatmap_with(
        path,
        &Heatmap { title, x_label: "x (cm)", y_label: "y (cm)", value_label: "", nx, ny, values, extent, range },
    )
}

/// Colour for `t` ∈ [0, 1] on the sequential (viridis anchors) or diverging map.
pub fn colour_map(t: f64, diverging: bool) -> Rgb {
    const VIRIDIS: [(f64, Rgb); 5] = [
        (0.0, Rgb(68, 1, 84)),
        (0.25, Rgb(59, 82, 139)),
        (0.5, Rgb(33, 145, 140)),
        (0.75, Rgb(94, 201, 98)),
        (1.0, Rgb(253, 231, 37)),
    ];
    const DIVERGING: [(f64, Rgb); 5] = [
        (0.0, Rgb(5, 48, 97)),
        (0.25, Rgb(67, 147, 195)),
        (0.5, Rgb(247, 247, 247)),
        (0.75, Rgb(214, 96, 77)),
        (1.0, Rgb(103, 0, 31)),
    ];
    let map = if diverging { &DIVERGING } else { &VIRIDIS };
    let t = t.clamp(0.0, 1.0);
    for w in map.windows(2) {
        if t <= w[1].0 {
            return w[0].1.mix(w[1].1, (t - w[0].0) / (w[1].0 - w[0].0));
        }
    }
    map[4].1
}

/// Draw a [`Heatmap`] to `path`.
pub fn heatmap_with(path: &Path, hm: &Heatmap<'_>) -> Result<()> {
    let Heatmap { title, nx, ny, values, extent, .. } = *hm;
    if nx == 0 || ny == 0 || values.len() != nx * ny {
        return Err(Error::Output(format!(
            "heat map `{title}`: {} values for {nx} × {ny} samples (need nx·ny = {} > 0)",
            values.len(),
            nx * ny
        )));
    }
    let [ex0, ex1, ey0, ey1] = extent;
    if !(extent.iter().all(|v| v.is_finite()) && ex1 > ex0 && ey1 > ey0) {
        return Err(Error::Output(format!(
            "heat map `{title}`: extent {extent:?} must be [x_min < x_max, y_min < y_max]"
        )));
    }
    if values.iter().any(|v| v.is_infinite()) {
        return Err(Error::Output(format!("heat map `{title}`: infinite value (NaN is allowed and means masked)")));
    }
    let (lo, hi) = match hm.range {
        Some([a, b]) if a.is_finite() && b.is_finite() && b > a => (a, b),
        Some(r) => {
            return Err(Error::Output(format!("heat map `{title}`: colour range {r:?} must be finite with lo < hi")))
        }
        None => {
            let (a, b) = values
                .iter()
                .filter(|v| v.is_finite())
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
            if !a.is_finite() {
                (0.0, 1.0)
            } else if a < 0.0 && b > 0.0 {
                let m = a.abs().max(b);
                (-m, m)
            } else if b > a {
                (a, b)
            } else {
                (a - 0.5, a + 0.5)
            }
        }
    };
    let diverging = lo < 0.0 && hi > 0.0;
    // Plot area: keep the physical aspect ratio inside at most 720 × 640 px.
    let aspect = (ey1 - ey0) / (ex1 - ex0);
    let (pw, ph) =
        if aspect > 640.0 / 720.0 { ((640.0 / aspect) as usize, 640) } else { (720, (720.0 * aspect) as usize) };
    let (pw, ph) = (pw.max(16), ph.max(16));
    let ts = 2;
    let chh = font::GLYPH_H * ts;
    let (left, top) = (16 + chh + 12 + 70, 16 + 3 * font::GLYPH_H + 16);
    let (w, h) = (left + pw + 40 + 30 + 100 + 16, top + ph + 16 + chh + 12 + chh + 16);
    // Wide enough for the title; the plot stays at the left.
    let w = w.max(font::text_width(title, 3) + 32);
    let mut c = Canvas::new(w, h);
    for py in 0..ph {
        let j = ((ph - 1 - py) * ny) / ph;
        for px in 0..pw {
            let i = (px * nx) / pw;
            let v = values[i + nx * j];
            let col = if v.is_nan() { Rgb(190, 190, 190) } else { colour_map((v - lo) / (hi - lo), diverging) };
            c.set((left + px) as i64, (top + py) as i64, col);
        }
    }
    c.rect(left as i64 - 1, top as i64 - 1, (left + pw) as i64, (top + ph) as i64, Rgb::BLACK);
    let tw = font::text_width(title, 3) as i64;
    c.text(w as i64 / 2 - tw / 2, 16, title, 3, Rgb::BLACK);
    let axis = |c: &mut Canvas, a: f64, b: f64, horizontal: bool| {
        let (ta, tb, st) = nice_range(a, b, 5);
        for v in ticks(ta, tb, st).filter(|v| *v >= a - 1e-9 * st && *v <= b + 1e-9 * st) {
            let s = tick_label(v, st);
            let lw = font::text_width(&s, ts) as i64;
            if horizontal {
                let x = left as i64 + ((v - a) / (b - a) * pw as f64).round() as i64;
                c.line_plain(x, (top + ph) as i64, x, (top + ph + 5) as i64, Rgb::BLACK);
                c.text(x - lw / 2, (top + ph + 10) as i64, &s, ts, Rgb::BLACK);
            } else {
                let y = (top + ph) as i64 - ((v - a) / (b - a) * ph as f64).round() as i64;
                c.line_plain(left as i64 - 6, y, left as i64 - 1, y, Rgb::BLACK);
                c.text(left as i64 - 10 - lw, y - chh as i64 / 2, &s, ts, Rgb::BLACK);
            }
        }
    };
    axis(&mut c, ex0, ex1, true);
    axis(&mut c, ey0, ey1, false);
    let xw = font::text_width(hm.x_label, ts) as i64;
    c.text((left + pw / 2) as i64 - xw / 2, (top + ph + 12 + chh + 12) as i64, hm.x_label, ts, Rgb::BLACK);
    let yw = font::text_width(hm.y_label, ts) as i64;
    c.text_vertical(16, (top + ph / 2) as i64 - yw / 2, hm.y_label, ts, Rgb::BLACK);
    // Colour bar.
    let bx = left + pw + 40;
    for py in 0..ph {
        let t = 1.0 - py as f64 / (ph - 1).max(1) as f64;
        let col = colour_map(t, diverging);
        c.fill_rect(bx as i64, (top + py) as i64, (bx + 30) as i64, (top + py + 1) as i64, col);
    }
    c.rect(bx as i64 - 1, top as i64 - 1, (bx + 30) as i64, (top + ph) as i64, Rgb::BLACK);
    let (ta, tb, st) = nice_range(lo, hi, 5);
    for v in ticks(ta, tb, st).filter(|v| *v >= lo - 1e-9 * st && *v <= hi + 1e-9 * st) {
        let y = (top + ph) as i64 - ((v - lo) / (hi - lo) * ph as f64).round() as i64;
        c.line_plain((bx + 30) as i64, y, (bx + 35) as i64, y, Rgb::BLACK);
        c.text((bx + 38) as i64, y - chh as i64 / 2, &tick_label(v, st), ts, Rgb::BLACK);
    }
    if !hm.value_label.is_empty() {
        c.text(bx as i64, (top + ph + 10) as i64, hm.value_label, ts, Rgb::BLACK);
    }
    c.save_png(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_ranges_cover_the_data_with_1_2_5_steps() {
        for &(lo, hi) in &[(0.0, 0.8), (-3.7, 12.2), (80.0, 121.0), (1e-6, 3e-6), (5.0, 5.0), (-1e7, 2e7)] {
            let (a, b, s) = nice_range(lo, hi, 6);
            assert!(a <= lo && b >= hi, "[{a}, {b}] must cover [{lo}, {hi}]");
            let m = s / 10f64.powf(s.log10().floor());
            // Mantissa of the step is 1, 2 or 5 up to round-off in powf/log10.
            assert!([1.0, 2.0, 5.0, 10.0].iter().any(|n| (m - n).abs() < 1e-9), "step {s}");
            let n = (b - a) / s;
            assert!((3.0..=13.0).contains(&n.round()), "{n} ticks for [{lo}, {hi}]");
        }
        assert_eq!(nice_range(0.0, 0.8, 8), (0.0, 0.8, 0.1));
        assert_eq!(tick_label(0.30000000000000004, 0.1), "0.3");
        assert_eq!(tick_label(120.0, 20.0), "120");
        assert_eq!(tick_label(-1e-17, 0.1), "0.0");
    }

    #[test]
    fn bad_series_is_an_error() {
        let chart = Chart {
            title: "t".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            series: vec![Series::new("a", vec![0.0, 1.0], vec![0.0])],
        };
        let mut c = Canvas::new(CHART_W, CHART_H);
        assert!(draw_chart(&mut c, 0, 0, CHART_W, CHART_H, &chart).is_err());
        let chart = Chart { series: vec![Series::new("a", vec![0.0, 1.0], vec![0.0, f64::NAN])], ..chart };
        assert!(draw_chart(&mut c, 0, 0, CHART_W, CHART_H, &chart).is_err());
    }

    #[test]
    fn legend_moves_off_a_point_it_would_hide() {
        // Full-colour pixels of series 2 (a single point) with the point at p: the legend's
        // sample segment is there in every case, so the point's own share is the difference to
        // the chart without it. Under the top-right legend (0.95, 0.9) it must stay visible,
        // at least half as many pixels as in the open (0.45, 0.55) — sub-pixel placement
        // changes the count by a few, a hidden point would lose them all.
        let count = |p: Option<(f64, f64)>| {
            let (x, y) = p.map(|(x, y)| (vec![x], vec![y])).unwrap_or_default();
            let chart = Chart {
                title: "t".into(),
                x_label: "x".into(),
                y_label: "y".into(),
                series: vec![Series::new("a", vec![0.0], vec![0.0]), Series::new("b", vec![1.0], vec![1.0]), Series::new("c", x, y)],
            };
            let mut c = Canvas::new(CHART_W, CHART_H);
            draw_chart(&mut c, 0, 0, CHART_W, CHART_H, &chart).unwrap();
            c.pixels().iter().filter(|&&q| q == PALETTE[2]).count() as i64
        };
        let none = count(None);
        let open = count(Some((0.45, 0.55))) - none;
        let corner = count(Some((0.95, 0.9))) - none;
        assert!(open >= 8, "a free point shows {open} full pixels");
        assert!(corner >= open / 2, "point under the legend corner shows {corner} of {open} pixels");
    }
}
