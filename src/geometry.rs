//! Small geometry shared across the crate: 3-vector arithmetic on `[f64; 3]` (difference, dot
//! and cross products, Euclidean norm) and the even–odd point-in-polygon test in a plane. Each
//! is the plain component formula, evaluated in the order written.

/// a − b.
#[inline(always)]
pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// a · b, summed x, y, z in order.
#[inline(always)]
pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// a × b.
#[inline(always)]
pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// |a| = √(a · a).
#[inline(always)]
pub(crate) fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// Whether `q` lies inside the closed polygon `poly` (vertices in order, either orientation):
/// the even–odd rule, counting the edges that cross the horizontal ray from `q` towards +u.
pub(crate) fn point_in_polygon(q: (f64, f64), poly: &[(f64, f64)]) -> bool {
    let mut inside = false;
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
        if (a.1 <= q.1) != (b.1 <= q.1) {
            let x = a.0 + (q.1 - a.1) / (b.1 - a.1) * (b.0 - a.0);
            if q.0 < x {
                inside = !inside;
            }
        }
    }
    inside
}
