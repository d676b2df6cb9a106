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
