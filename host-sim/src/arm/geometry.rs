//! Planar geometry helpers shared by the force laws, checks and contact tests.

/// Signed area of the compartment with corners d, dt, tv, v, computed as Java's
/// `Compartment.computeArea`: A = ½·rot90(tv − d)·(dt − v). Positive for the clockwise rest
/// layout (dorsal side up, tip to the right).
#[inline]
pub fn signed_area(d: [f64; 2], dt: [f64; 2], tv: [f64; 2], v: [f64; 2]) -> f64 {
    let (px, py) = (tv[0] - d[0], tv[1] - d[1]);
    let (qx, qy) = (dt[0] - v[0], dt[1] - v[1]);
    0.5 * ((-py) * qx + px * qy)
}

/// Gradient of [`signed_area`] with respect to each corner, in corner order d, dt, tv, v:
/// ∂A/∂x_k = −½·rot270(x_next − x_prev) with rot270(x, y) = (y, −x).
#[inline]
pub fn area_gradient(c: [[f64; 2]; 4]) -> [[f64; 2]; 4] {
    let mut g = [[0.0; 2]; 4];
    for k in 0..4 {
        let prev = c[(k + 3) % 4];
        let next = c[(k + 1) % 4];
        let (ex, ey) = (next[0] - prev[0], next[1] - prev[1]);
        g[k] = [-0.5 * ey, 0.5 * ex];
    }
    g
}

/// Twice the signed area of the triangle (a, b, c).
#[inline]
fn orient(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// True if the closed segments pq and rs share a point in their interiors (a proper crossing).
#[inline]
fn segments_cross(p: [f64; 2], q: [f64; 2], r: [f64; 2], s: [f64; 2]) -> bool {
    let (d1, d2) = (orient(p, q, r), orient(p, q, s));
    let (d3, d4) = (orient(r, s, p), orient(r, s, q));
    d1 * d2 < 0.0 && d3 * d4 < 0.0
}

/// True if the quadrilateral d, dt, tv, v crosses itself (a "bow-tie": an edge crosses the
/// opposite one). A crossed compartment can keep a positive signed area, so this completes the
/// inversion test.
#[inline]
pub fn is_twisted(d: [f64; 2], dt: [f64; 2], tv: [f64; 2], v: [f64; 2]) -> bool {
    segments_cross(d, dt, tv, v) || segments_cross(dt, tv, v, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn twisted_quadrilaterals_are_detected() {
        let (d, dt, tv, v) = ([0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]);
        assert!(!is_twisted(d, dt, tv, v));
        // Swap the distal pair: dorsal and ventral edges now cross.
        assert!(is_twisted(d, tv, dt, v));
        // A concave (but simple) quadrilateral is not twisted.
        assert!(!is_twisted(d, dt, [0.5, 0.8], v));
    }
}
