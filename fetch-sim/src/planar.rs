//! The block pushed in the table's plane: where a finger's footprint overlaps the block's, and
//! how the block moves, turning as well as sliding, to clear it.
//!
//! Pure geometry and quasi-static mechanics, no time: a finger box seen from above is an
//! axis-aligned rectangle (the gripper never turns), the block a square turned by its yaw.
//! A finger that overlaps the block pushes it along the separating axis of least overlap, at
//! the centroid of the overlap. Over a table with friction the block moves as the
//! ellipsoidal limit surface says (Goyal, Ruina and Papadopoulos; Lynch's approximation): a
//! force `f` at lever arm `r` gives a twist proportional to `(f, (r × f) / c²)`, where `c` is
//! the support's characteristic length. The contact point clears the overlap along the
//! normal and, where friction holds it, follows the finger along the tangent.

/// A 2-d vector, m.
pub type V2 = [f64; 2];

/// The characteristic length `c` of the block's support, m: MuJoCo's box–plane contact holds
/// the block up at its four bottom corners, `BLOCK_HALF · √2` from its centre, so the most
/// friction moment the table can exert is `μ N` times that distance.
pub const SUPPORT_RADIUS: f64 = crate::plant::BLOCK_HALF * core::f64::consts::SQRT_2;

/// A finger's footprint overlapping the block's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Overlap {
    /// Unit normal from the finger into the block: the way the block is pushed.
    pub normal: V2,
    /// How far along `normal` the block must move to clear the finger, m.
    pub depth: f64,
    /// The overlap's centroid, where the push acts, m.
    pub point: V2,
}

/// Where an axis-aligned rectangle (centre `c`, half extents `half`) overlaps a square
/// (centre `b`, half side `h`, turned by `yaw`), or `None` if they do not.
pub fn overlap(c: V2, half: V2, b: V2, h: f64, yaw: f64) -> Option<Overlap> {
    let (s, co) = yaw.sin_cos();
    let (u, v) = ([co, s], [-s, co]);
    let d = [b[0] - c[0], b[1] - c[1]];
    let mut best: Option<(f64, V2)> = None;
    for n in [[1.0, 0.0], [0.0, 1.0], u, v] {
        let reach = half[0] * n[0].abs() + half[1] * n[1].abs() + h * (dot(n, u).abs() + dot(n, v).abs());
        let along = dot(d, n);
        let depth = reach - along.abs();
        if depth <= 0.0 {
            return None;
        }
        if best.is_none_or(|(b, _)| depth < b) {
            let sign = if along < 0.0 { -1.0 } else { 1.0 };
            best = Some((depth, [sign * n[0], sign * n[1]]));
        }
    }
    let (depth, normal) = best?;
    let square =
        [[h, h], [-h, h], [-h, -h], [h, -h]].map(|[x, y]| [b[0] + x * u[0] + y * v[0], b[1] + x * u[1] + y * v[1]]);
    let point = centroid(&clip(&square, c, half)).unwrap_or([(b[0] + c[0]) / 2.0, (b[1] + c[1]) / 2.0]);
    Some(Overlap { normal, depth, point })
}

/// The block's move (Δx, Δy, Δyaw) that clears `o` for a block centred at `b`, while the
/// finger moves by `finger` along the contact's tangent. The finger–block contact sticks
/// (MuJoCo's μ = 1 for the pair) where the force that makes the overlap's centroid follow
/// the finger lies in the friction cone, and slips on the cone's edge where it does not; the
/// centroid moves out along the normal by the overlap's depth either way.
pub fn push(o: &Overlap, b: V2, finger: V2) -> (V2, f64) {
    let r = [o.point[0] - b[0], o.point[1] - b[1]];
    let n = o.normal;
    let t = [-n[1], n[0]];
    // The limit surface's twist for a force f at r: (f, (r × f) / c²); the contact point's
    // motion is then A f, A = I + w wᵀ / c² with w = (−r_y, r_x).
    let c2 = SUPPORT_RADIUS * SUPPORT_RADIUS;
    let w = [-r[1], r[0]];
    let a = |f: V2| {
        let k = dot(w, f) / c2;
        [f[0] + k * w[0], f[1] + k * w[1]]
    };
    // Sticking: the contact point moves by depth along n and by the finger's slide along t.
    let want = [
        o.depth * n[0] + dot(finger, t) * t[0],
        o.depth * n[1] + dot(finger, t) * t[1],
    ];
    // A⁻¹ = I − w wᵀ / (c² + |w|²) (Sherman–Morrison).
    let k = dot(w, want) / (c2 + dot(w, w));
    let mut f = [want[0] - k * w[0], want[1] - k * w[1]];
    let (fn_, ft) = (dot(f, n), dot(f, t));
    if ft.abs() > FRICTION * fn_ {
        // Slipping: the force on the cone's edge, on the side the finger drags toward.
        let edge = FRICTION * ft.signum();
        f = [n[0] + edge * t[0], n[1] + edge * t[1]];
    }
    // Scaled so that the contact point clears the overlap along the normal.
    let s = o.depth / dot(a(f), n);
    let f = [s * f[0], s * f[1]];
    (f, (r[0] * f[1] - r[1] * f[0]) / c2)
}

/// Friction between a finger and the block: MuJoCo takes the larger of the two geoms'
/// sliding friction, the default 1 for both in the Fetch model.
pub const FRICTION: f64 = 1.0;

fn dot(a: V2, b: V2) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

/// The part of convex polygon `poly` inside the axis-aligned rectangle (Sutherland–Hodgman).
fn clip(poly: &[V2], c: V2, half: V2) -> Vec<V2> {
    let mut out = poly.to_vec();
    for (axis, sign) in [(0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0)] {
        let limit = c[axis] + sign * half[axis];
        let inside = |p: &V2| sign * (p[axis] - limit) <= 0.0;
        let input = std::mem::take(&mut out);
        for (i, p) in input.iter().enumerate() {
            let q = input[(i + 1) % input.len()];
            if inside(p) {
                out.push(*p);
            }
            if inside(p) != inside(&q) {
                let t = (limit - p[axis]) / (q[axis] - p[axis]);
                out.push([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])]);
            }
        }
        if out.is_empty() {
            break;
        }
    }
    out
}

/// A polygon's area centroid, or `None` for a degenerate one.
fn centroid(poly: &[V2]) -> Option<V2> {
    let (mut a, mut cx, mut cy) = (0.0, 0.0, 0.0);
    for (i, p) in poly.iter().enumerate() {
        let q = poly[(i + 1) % poly.len()];
        let cross = p[0] * q[1] - q[0] * p[1];
        a += cross;
        cx += (p[0] + q[0]) * cross;
        cy += (p[1] + q[1]) * cross;
    }
    (a.abs() > 1e-12).then(|| [cx / (3.0 * a), cy / (3.0 * a)])
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: f64 = 0.025;

    #[test]
    fn apart_footprints_do_not_overlap() {
        assert_eq!(overlap([0.0, 0.0], [0.01, 0.01], [0.036, 0.0], H, 0.0), None);
        // Turned 45°, the square's corner reaches h·√2 = 35.4 mm: 36.5 mm away clears it,
        // 34 mm does not.
        let q = core::f64::consts::FRAC_PI_4;
        assert_eq!(overlap([0.0, 0.0], [0.001, 0.01], [0.0364, 0.0], H, q), None);
        assert!(overlap([0.0, 0.0], [0.001, 0.01], [0.035, 0.0], H, q).is_some());
    }

    #[test]
    fn a_centred_push_slides_the_block_without_turning_it() {
        let o = overlap([0.0, 0.0], [0.01, 0.01], [0.033, 0.0], H, 0.0).unwrap();
        assert_eq!(o.normal, [1.0, 0.0]);
        assert!((o.depth - 0.002).abs() < 1e-12);
        let (slide, turn) = push(&o, [0.033, 0.0], [0.0; 2]);
        assert!((slide[0] - 0.002).abs() < 1e-12 && slide[1].abs() < 1e-12 && turn.abs() < 1e-12);
    }

    #[test]
    fn an_off_centre_push_turns_the_block_away_from_the_finger_and_clears_the_overlap() {
        // A finger 15 mm left of the block's axis pushes it along +x: the block turns
        // clockwise seen from above (negative yaw), the side the finger is on going ahead.
        let (c, half, mut b, mut yaw) = ([0.0, 0.015], [0.01, 0.007], [0.034, 0.0], 0.0);
        let o = overlap(c, half, b, H, yaw).unwrap();
        let (slide, turn) = push(&o, b, [0.0; 2]);
        assert!(turn < 0.0 && slide[0] > 0.0 && slide[0] < o.depth, "{slide:?} {turn}");
        b = [b[0] + slide[0], b[1] + slide[1]];
        yaw += turn;
        // One move leaves a residue of second order in the turn; a few clear it.
        for _ in 0..5 {
            if let Some(o) = overlap(c, half, b, H, yaw) {
                let (slide, turn) = push(&o, b, [0.0; 2]);
                b = [b[0] + slide[0], b[1] + slide[1]];
                yaw += turn;
            }
        }
        let left = overlap(c, half, b, H, yaw).map_or(0.0, |o| o.depth);
        assert!(left < 1e-6, "{left}");
    }

    /// Where the overlap's centroid goes when the block moves by `(slide, turn)`.
    fn point_motion(o: &Overlap, b: V2, (slide, turn): (V2, f64)) -> V2 {
        let r = [o.point[0] - b[0], o.point[1] - b[1]];
        [slide[0] - turn * r[1], slide[1] + turn * r[0]]
    }

    #[test]
    fn friction_drags_the_contact_sideways_with_the_finger_until_it_slips() {
        let b = [0.033, 0.0];
        let o = overlap([0.0, 0.0], [0.01, 0.01], b, H, 0.0).unwrap();
        // A small sideways motion: the contact point follows the finger (the block slides
        // and turns about its support to let it).
        let m = point_motion(&o, b, push(&o, b, [0.0, 0.001]));
        assert!((m[0] - 0.002).abs() < 1e-12 && (m[1] - 0.001).abs() < 1e-12, "{m:?}");
        // A large one needs more tangential than μ times the normal force: it slips, the
        // force on the cone's edge, and the contact still clears the overlap.
        let (slide, turn) = push(&o, b, [0.0, 0.01]);
        assert!((slide[1] - FRICTION * slide[0]).abs() < 1e-12, "{slide:?}");
        let m = point_motion(&o, b, (slide, turn));
        assert!((m[0] - 0.002).abs() < 1e-12 && m[1] > 0.0 && m[1] < 0.01, "{m:?}");
    }

    #[test]
    fn the_overlap_centroid_lies_in_both_footprints() {
        let o = overlap([0.0, 0.0], [0.0135, 0.007], [0.03, 0.01], H, 0.3).unwrap();
        assert!(o.point[0].abs() <= 0.0135 && o.point[1].abs() <= 0.007, "{o:?}");
        assert!(o.depth > 0.0 && (o.normal[0].hypot(o.normal[1]) - 1.0).abs() < 1e-12);
    }
}
