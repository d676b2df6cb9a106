//! Contact of the arm with circular regions (goals, obstacles).

use serde::{Deserialize, Serialize};

/// A disc in the arm's plane.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Circle {
    /// Centre x.
    pub x: f64,
    /// Centre y.
    pub y: f64,
    /// Radius (≥ 0).
    pub r: f64,
}

impl Circle {
    /// A disc of radius `r` centred at (x, y).
    pub fn new(x: f64, y: f64, r: f64) -> Self {
        Circle { x, y, r }
    }
}

/// Which part of the arm a contact refers to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ContactPart {
    /// Some compartment polygon intersects the disc: one of its edges comes within r of the
    /// centre, or the centre lies inside it.
    Any,
    /// One of the two tip nodes u_N, l_N lies inside the disc (distance ≤ r).
    Tip,
}

/// The task-file spelling (`any`, `tip`).
impl std::fmt::Display for ContactPart {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ContactPart::Any => "any",
            ContactPart::Tip => "tip",
        })
    }
}

/// When a contact was first seen within a decision interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ContactEvent {
    /// Substep index: 0 is the interval's initial state, k the state after k substeps.
    pub substep: usize,
    /// Time since the start of the interval (substep × dt).
    pub time: f64,
}

/// Contact results of one circle over one decision interval (checked at every substep).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CircleContact {
    /// First contact of any part of the arm, if any.
    pub any: Option<ContactEvent>,
    /// First contact of a tip node, if any.
    pub tip: Option<ContactEvent>,
}

impl CircleContact {
    /// The event for `part`.
    pub fn get(&self, part: ContactPart) -> Option<ContactEvent> {
        match part {
            ContactPart::Any => self.any,
            ContactPart::Tip => self.tip,
        }
    }
}

#[inline]
fn dist2_point_segment(px: f64, py: f64, a: [f64; 4], b: [f64; 4]) -> f64 {
    let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
    let (wx, wy) = (px - a[0], py - a[1]);
    let len2 = ex * ex + ey * ey;
    let t = if len2 > 0.0 { ((wx * ex + wy * ey) / len2).clamp(0.0, 1.0) } else { 0.0 };
    let (dx, dy) = (wx - t * ex, wy - t * ey);
    dx * dx + dy * dy
}

/// Non-zero winding test of a point against the quadrilateral `q` (any orientation).
fn inside_quad(px: f64, py: f64, q: [[f64; 4]; 4]) -> bool {
    let mut winding = 0i32;
    for k in 0..4 {
        let a = q[k];
        let b = q[(k + 1) % 4];
        let cross = (b[0] - a[0]) * (py - a[1]) - (px - a[0]) * (b[1] - a[1]);
        if a[1] <= py {
            if b[1] > py && cross > 0.0 {
                winding += 1;
            }
        } else if b[1] <= py && cross < 0.0 {
            winding -= 1;
        }
    }
    winding != 0
}

/// Whether any compartment polygon of the arm (nodes pair-major) intersects the disc.
pub fn arm_touches(nodes: &[[f64; 4]], c: &Circle) -> bool {
    let r2 = c.r * c.r;
    let pairs = nodes.len() / 2;
    // Every polygon edge is a transverse edge u_i–l_i or a longitudinal edge u_{i-1}–u_i,
    // l_{i-1}–l_i; testing each once covers all compartments.
    for i in 0..pairs {
        if dist2_point_segment(c.x, c.y, nodes[2 * i], nodes[2 * i + 1]) <= r2 {
            return true;
        }
        if i > 0
            && (dist2_point_segment(c.x, c.y, nodes[2 * i - 2], nodes[2 * i]) <= r2
                || dist2_point_segment(c.x, c.y, nodes[2 * i - 1], nodes[2 * i + 1]) <= r2)
        {
            return true;
        }
    }
    (1..pairs).any(|i| {
        let q = [nodes[2 * i - 2], nodes[2 * i], nodes[2 * i + 1], nodes[2 * i - 1]];
        inside_quad(c.x, c.y, q)
    })
}

/// Whether a tip node (u_N or l_N) lies inside the disc.
pub fn tip_touches(nodes: &[[f64; 4]], c: &Circle) -> bool {
    let k = nodes.len();
    let r2 = c.r * c.r;
    [nodes[k - 2], nodes[k - 1]].iter().any(|n| {
        let (dx, dy) = (n[0] - c.x, n[1] - c.y);
        dx * dx + dy * dy <= r2
    })
}
