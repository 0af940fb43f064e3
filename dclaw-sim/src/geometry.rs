//! Contact geometry of the claw's collision shapes: capsules (fingertips, valve spokes) and
//! oriented boxes (the links' brackets and the servo housings).
//!
//! Every function reports a [`Touch`]: the point halfway between the two surfaces, the unit
//! normal pointing from the second shape to the first, and the signed surface distance
//! (negative when they overlap). Shapes within `margin` of each other touch, as in MuJoCo.

use nalgebra::{Matrix3, Vector2, Vector3};

/// One contact point between two shapes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Touch {
    /// Halfway between the surfaces, world.
    pub at: Vector3<f64>,
    /// Unit normal from the second shape to the first.
    pub normal: Vector3<f64>,
    /// Signed distance between the surfaces, m.
    pub dist: f64,
}

/// Up to eight contact points of one pair of shapes (a box's face clipped by another's).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Touches {
    items: [Option<Touch>; 8],
}

impl Touches {
    fn push(&mut self, t: Touch) {
        if let Some(slot) = self.items.iter_mut().find(|s| s.is_none()) {
            *slot = Some(t);
        }
    }

    /// The contact points.
    pub fn iter(&self) -> impl Iterator<Item = &Touch> {
        self.items.iter().flatten()
    }

    /// How many there are.
    pub fn len(&self) -> usize {
        self.iter().count()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.items[0].is_none()
    }
}

/// An oriented box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obb {
    /// Centre, world.
    pub centre: Vector3<f64>,
    /// Columns: the box's axes, world.
    pub axes: Matrix3<f64>,
    /// Half-sizes along its axes.
    pub half: Vector3<f64>,
}

impl Obb {
    /// Radius of the bounding sphere.
    pub fn radius(&self) -> f64 {
        self.half.norm()
    }

    /// Distance from `p` to the box, 0 inside: a cheap broad-phase bound (a body within `r`
    /// of `p` is at least this less `r` away).
    pub fn distance(&self, p: &Vector3<f64>) -> f64 {
        let q = self.axes.transpose() * (p - self.centre);
        (q.abs() - self.half).sup(&Vector3::zeros()).norm()
    }
}

/// Contact between two capsules (segments with radii): the point halfway between the
/// surfaces, the unit normal from the second to the first, and the signed surface distance,
/// when that distance is below `margin`.
pub fn capsule_capsule(
    a0: &Vector3<f64>,
    a1: &Vector3<f64>,
    ra: f64,
    b0: &Vector3<f64>,
    b1: &Vector3<f64>,
    rb: f64,
    margin: f64,
) -> Option<Touch> {
    let (p, o) = closest_points(a0, a1, b0, b1);
    let centre_dist = (p - o).norm();
    let dist = centre_dist - ra - rb;
    if dist >= margin || centre_dist < 1e-12 {
        return None;
    }
    let n = (p - o) / centre_dist;
    Some(Touch {
        at: o + n * (rb + dist / 2.0),
        normal: n,
        dist,
    })
}

/// Contact between a capsule (segment `p0–p1`, radius `r`) and a box, with MuJoCo's contact
/// set (its `mjc_CapsuleBox`, reproduced for its behaviour): the segment's point nearest the
/// box (a face below one end, or an edge) and, where the capsule lies within 45° of a face or
/// an edge, a second point farther along it, each collided with the box as a sphere. Where the
/// second point lands on the first (the nearest point is the capsule's end and the capsule
/// points off the box), MuJoCo keeps both, so the same contact counts twice in its solve,
/// which makes that contact stiffer: this reproduces that too, because the fingers' paths
/// depend on it (on the held-out MuJoCo traces the first difference between the two
/// simulators was such a doubled fingertip contact).
pub fn capsule_box(p0: &Vector3<f64>, p1: &Vector3<f64>, r: f64, b: &Obb, margin: f64) -> Touches {
    /// MuJoCo's `mjMINVAL`.
    const TINY: f64 = 1e-15;
    let mut out = Touches::default();
    let to_local = b.axes.transpose();
    // The segment as centre ± half-axis, in the box's frame.
    let c = to_local * ((p0 + p1) / 2.0 - b.centre);
    let h = to_local * ((p1 - p0) / 2.0);
    let len2 = h.norm_squared();
    let axis = if len2 > 0.0 { h / len2.sqrt() } else { h };
    let s = b.half;
    let clamp = |p: &Vector3<f64>| Vector3::from_fn(|i, _| p[i].clamp(-s[i], s[i]));

    // The nearest feature, as squared distance and segment parameter in [-1, 1].
    let mut best = f64::INFINITY;
    let mut nearest = Nearest::None;
    let mut seg = 0.0;
    for end in [-1.0, 1.0] {
        let p = c + h * end;
        let mut outside = (0..3).filter(|&i| p[i].abs() > s[i]);
        let face = outside.next();
        if outside.next().is_some() {
            // Beyond an edge or a corner: the edges below find it.
            continue;
        }
        let d2 = (clamp(&p) - p).norm_squared();
        if d2 < best {
            best = d2;
            seg = end;
            nearest = Nearest::Face { end, face };
        }
    }
    let mut box_pos = 0.0;
    for j in 0..3 {
        for corner in (0u8..8).filter(|k| k & (1 << j) == 0) {
            // The edge along axis j through this corner: its centre `e`, points e + x1·s_j·ê_j.
            let mut e = Vector3::from_fn(|i, _| if corner & (1 << i) != 0 { s[i] } else { -s[i] });
            e[j] = 0.0;
            let dif = e - c;
            let (ma, mb, mc) = (s[j] * s[j], -s[j] * h[j], len2);
            let (u, v) = (-s[j] * dif[j], h.dot(&dif));
            let det = ma * mc - mb * mb;
            if det.abs() < TINY {
                continue;
            }
            let (mut x1, mut x2) = ((mc * u - mb * v) / det, (ma * v - mb * u) / det);
            // Which end of the edge the nearest point is at (0, 2) or its interior (1).
            let mut s1 = 1u8;
            if x1 > 1.0 {
                (x1, s1, x2) = (1.0, 2, (v - mb) / mc);
            } else if x1 < -1.0 {
                (x1, s1, x2) = (-1.0, 0, (v + mb) / mc);
            }
            let clamp_edge = |x1: f64| {
                if x1 > 1.0 {
                    (1.0, 2)
                } else if x1 < -1.0 {
                    (-1.0, 0)
                } else {
                    (x1, s1)
                }
            };
            if x2 > 1.0 {
                x2 = 1.0;
                (x1, s1) = clamp_edge((u - mb) / ma);
            } else if x2 < -1.0 {
                x2 = -1.0;
                (x1, s1) = clamp_edge((u + mb) / ma);
            }
            let mut gap = dif - h * x2;
            gap[j] += s[j] * x1;
            let d2 = gap.norm_squared();
            if d2 < best - TINY {
                best = d2;
                seg = x2;
                box_pos = x1;
                nearest = Nearest::Edge {
                    edge: j,
                    corner: corner + if s1 == 2 { 1 << j } else { 0 },
                    at_corner: s1 != 1,
                };
            }
        }
    }
    // Along the segment from the nearest point to the second one (in half-axis units).
    let axis_dir = (0..3).filter(|&i| h[i] > 0.0).fold(0u8, |a, i| a | (1 << i));
    let reach = |i: usize, span: f64| span / h[i].abs();
    let second: Option<f64> = match nearest {
        Nearest::None => return out,
        Nearest::Edge {
            corner,
            at_corner: true,
            ..
        } => {
            let mut rel = axis_dir ^ corner;
            if rel == 0 || rel == 7 {
                None
            } else {
                let (mul, ahead, behind) = if rel.count_ones() == 1 {
                    (1.0, 1.0 - seg, 1.0 + seg)
                } else {
                    rel = 7 - rel;
                    (-1.0, 1.0 + seg, 1.0 - seg)
                };
                let ax = rel.trailing_zeros() as usize;
                let (ax1, ax2) = ((ax + 1) % 3, (ax + 2) % 3);
                Some(if axis[ax] * axis[ax] > 0.5 {
                    mul * ahead.min(reach(ax, 2.0 * s[ax]))
                } else {
                    -mul * behind.min(reach(ax1, 2.0 * s[ax1])).min(reach(ax2, 2.0 * s[ax2]))
                })
            }
        }
        Nearest::Edge {
            edge,
            corner,
            at_corner: false,
        } => {
            let rel = (axis_dir ^ corner) & (7 - (1 << edge));
            if rel.count_ones() != 1 {
                None
            } else {
                let (mut ax1, ax2) = ((edge + 1) % 3, (edge + 2) % 3);
                if axis[ax1].abs() > axis[ax2].abs() {
                    ax1 = ax2;
                }
                let ax2 = 3 - edge - ax1;
                let towards = rel & (1 << ax2) != 0;
                let (mul, room) = if towards { (1.0, 1.0 - seg) } else { (-1.0, 1.0 + seg) };
                let along_edge = if (axis_dir & (1 << edge) != 0) == towards {
                    1.0 - box_pos
                } else {
                    1.0 + box_pos
                };
                Some(
                    mul * room
                        .min(reach(ax2, 2.0 * s[ax2]))
                        .min(reach(edge, s[edge] * along_edge)),
                )
            }
        }
        Nearest::Face { face: None, .. } => None,
        Nearest::Face { end, face: Some(face) } => {
            // From the nearest end towards the other, until the segment leaves the face's slab.
            let mul = -end;
            let from = c + h * end;
            let mut t = 2.0f64;
            for i in (0..3).filter(|&i| i != face) {
                for bound in [s[i], -s[i]] {
                    let e = (bound - from[i]) / h[i] * mul;
                    if e > 0.0 && e < t {
                        t = e;
                    }
                }
            }
            Some(t * mul)
        }
    };
    let at_seg = |t: f64| c + h * t;
    if let Some(t) = sphere_box_local(&at_seg(seg), r, &s, margin) {
        out.push(t.to_world(b));
    }
    if let Some(delta) = second {
        if let Some(t) = sphere_box_local(&at_seg(seg + delta), r, &s, margin) {
            out.push(t.to_world(b));
        }
    }
    out
}

/// The feature of a box nearest a capsule's segment, as `capsule_box` classifies it.
#[derive(Debug, Clone, Copy)]
enum Nearest {
    /// No candidate (every edge test degenerate): no contact.
    None,
    /// An end of the segment (`end` ±1) is nearest, over `face` (the axis it lies beyond; none
    /// when that end is inside the box).
    Face { end: f64, face: Option<usize> },
    /// An edge along axis `edge` is nearest, at its `corner` (bits: the positive side of each
    /// axis) when `at_corner`, else in its interior.
    Edge { edge: usize, corner: u8, at_corner: bool },
}

/// A contact in a box's frame (`normal` from the box to the other shape).
struct LocalTouch {
    at: Vector3<f64>,
    normal: Vector3<f64>,
    dist: f64,
}

impl LocalTouch {
    fn to_world(&self, b: &Obb) -> Touch {
        Touch {
            at: b.centre + b.axes * self.at,
            normal: b.axes * self.normal,
            dist: self.dist,
        }
    }
}

/// A sphere (centre `q` in the box's frame, radius `r`) against a box of half-sizes `s`, as
/// MuJoCo collides them: the point halfway between the surfaces; for a centre inside the box,
/// the nearest face's normal and the depth to it.
fn sphere_box_local(q: &Vector3<f64>, r: f64, s: &Vector3<f64>, margin: f64) -> Option<LocalTouch> {
    let clamped = Vector3::from_fn(|i, _| q[i].clamp(-s[i], s[i]));
    let gap = clamped - q;
    let d = gap.norm();
    if d - r > margin {
        return None;
    }
    if d <= 1e-15 {
        // Inside: the nearest face, the first of equals in the order −x, +x, −y, +y, −z, +z.
        let (mut face, mut depth) = (0, f64::INFINITY);
        for k in 0..6 {
            let side = if k % 2 == 1 { s[k / 2] } else { -s[k / 2] };
            let e = (side - q[k / 2]).abs();
            if e < depth {
                (face, depth) = (k, e);
            }
        }
        let mut inward = Vector3::zeros();
        inward[face / 2] = if face % 2 == 1 { -1.0 } else { 1.0 };
        Some(LocalTouch {
            at: q + inward * ((r - depth) / 2.0),
            normal: -inward,
            dist: -depth - r,
        })
    } else {
        let towards_box = gap / d;
        Some(LocalTouch {
            at: (clamped + q + towards_box * r) / 2.0,
            normal: -towards_box,
            dist: d - r,
        })
    }
}

/// Contact between two boxes, as MuJoCo 4 makes it (its `mjc_BoxBox`, reproduced for its
/// behaviour): by the separating-axis test, where a face of one is the axis of least
/// penetration, the other's nearest face is clipped against it and every clipped vertex within
/// the margin is a contact (up to eight); where an edge pair is, one point between the two
/// edges. An edge axis wins only if it beats the faces by a relative 1e-6, and not at all when
/// it lies within about 8° of the best face's normal and beats it by less than 5 % of its depth
/// (MuJoCo's preference for the face's several points, which hold a resting box steady).
pub fn box_box(a: &Obb, b: &Obb, margin: f64) -> Touches {
    /// How much of its separation an edge axis gives up against a face axis on near-ties.
    const EDGE_BIAS: f64 = 1e-6;
    /// A winning edge axis this aligned with the best face's normal (|cos|, about 8°) ...
    const ALIAS_COS: f64 = 0.99;
    /// ... gives way to the face unless it is better by this share of the face's depth.
    const ALIAS_GAIN: f64 = 0.05;
    let mut out = Touches::default();
    let d = b.centre - a.centre;
    let project =
        |o: &Obb, l: &Vector3<f64>| -> f64 { (0..3).map(|i| o.half[i] * o.axes.column(i).dot(l).abs()).sum() };
    // (separation, axis, which): which 0..3 face of a, 3..6 face of b, 6.. edge pair.
    let mut best = (f64::NEG_INFINITY, Vector3::zeros(), 0usize);
    for k in 0..6 {
        let l: Vector3<f64> = if k < 3 {
            a.axes.column(k).into()
        } else {
            b.axes.column(k - 3).into()
        };
        let sep = d.dot(&l).abs() - project(a, &l) - project(b, &l);
        if sep > margin {
            return out;
        }
        if sep > best.0 {
            best = (sep, l, k);
        }
    }
    let face = best;
    for i in 0..3 {
        for j in 0..3 {
            let c = a.axes.column(i).cross(&b.axes.column(j));
            let len2 = c.norm_squared();
            // Nearly parallel edges: the direction is rounding noise, and the faces cover it.
            if len2 < 1e-16 {
                continue;
            }
            let l = c / len2.sqrt();
            let sep = d.dot(&l).abs() - project(a, &l) - project(b, &l);
            if sep > margin {
                return out;
            }
            if sep - EDGE_BIAS * sep.abs() > best.0 && sep > face.0 {
                best = (sep, l, 6 + 3 * i + j);
            }
        }
    }
    if best.2 >= 6 && best.1.dot(&face.1).abs() > ALIAS_COS && best.0 < face.0 + ALIAS_GAIN * face.0.abs() + 1e-15 {
        best = face;
    }
    let (_, axis, which) = best;
    // Orient the axis from a towards b.
    let l = if d.dot(&axis) < 0.0 { -axis } else { axis };
    if which >= 6 {
        let (i, j) = ((which - 6) / 3, (which - 6) % 3);
        let edge = |o: &Obb, k: usize, toward: &Vector3<f64>| {
            let mut c = o.centre;
            for m in 0..3 {
                if m != k {
                    let axis = o.axes.column(m);
                    c += axis * (o.half[m] * axis.dot(toward).signum());
                }
            }
            let u: Vector3<f64> = o.axes.column(k) * o.half[k];
            (c - u, c + u)
        };
        let (a0, a1) = edge(a, i, &l);
        let (b0, b1) = edge(b, j, &(-l));
        let (pa, pb) = closest_points(&a0, &a1, &b0, &b1);
        // The depth between the two edges' nearest points, along the axis (the axis's own
        // separation where they meet within both edges).
        let dist = (pb - pa).dot(&l);
        if dist < margin {
            out.push(Touch {
                at: (pa + pb) / 2.0,
                normal: -l,
                dist,
            });
        }
        return out;
    }
    // Reference box `r` owns the face; `n` points from it to the incident box `i`.
    let (r, inc, k, n) = if which < 3 {
        (a, b, which, l)
    } else {
        (b, a, which - 3, -l)
    };
    let face_centre = r.centre + n * r.half[k];
    let (u, v) = ((k + 1) % 3, (k + 2) % 3);
    let (ua, va): (Vector3<f64>, Vector3<f64>) = (r.axes.column(u).into(), r.axes.column(v).into());
    // Incident face: the one whose outward normal is most against n (the first of equals).
    let m = (1..3).fold(0, |m, x| {
        if inc.axes.column(x).dot(&n).abs() > inc.axes.column(m).dot(&n).abs() {
            x
        } else {
            m
        }
    });
    let out_n: Vector3<f64> = inc.axes.column(m) * (-inc.axes.column(m).dot(&n).signum());
    let ic = inc.centre + out_n * inc.half[m];
    let (p, q) = ((m + 1) % 3, (m + 2) % 3);
    let (pa, qa): (Vector3<f64>, Vector3<f64>) = (inc.axes.column(p) * inc.half[p], inc.axes.column(q) * inc.half[q]);
    let mut poly = [Vector3::zeros(); 8];
    let mut len = 4;
    poly[..4].copy_from_slice(&[ic + pa + qa, ic - pa + qa, ic - pa - qa, ic + pa - qa]);
    // Clip against the reference face's four side planes.
    for (axis, half) in [(ua, r.half[u]), (-ua, r.half[u]), (va, r.half[v]), (-va, r.half[v])] {
        let mut next = [Vector3::zeros(); 8];
        let mut n_next = 0;
        for e in 0..len {
            let (s, t) = (poly[e], poly[(e + 1) % len]);
            let (ds, dt) = ((s - face_centre).dot(&axis) - half, (t - face_centre).dot(&axis) - half);
            if ds <= 0.0 && n_next < 8 {
                next[n_next] = s;
                n_next += 1;
            }
            // Only an edge that strictly crosses the plane adds a vertex.
            if ((ds < 0.0 && dt > 0.0) || (ds > 0.0 && dt < 0.0)) && n_next < 8 {
                next[n_next] = s + (t - s) * (ds / (ds - dt));
                n_next += 1;
            }
        }
        poly = next;
        len = n_next;
        if len == 0 {
            return out;
        }
    }
    // Every vertex within the margin is a contact, less near-duplicates that clipping at a
    // corner of the polygon makes (within 1e-7 of the face's size, in its plane).
    let normal = if which < 3 { -n } else { n };
    let same = 1e-14 * (r.half[u] * r.half[u] + r.half[v] * r.half[v]);
    let in_plane = |x: &Vector3<f64>| Vector2::new(x.dot(&ua), x.dot(&va));
    let mut kept = [Vector3::zeros(); 8];
    let mut n_kept = 0;
    for p in &poly[..len] {
        let depth = (p - face_centre).dot(&n);
        if depth > margin
            || kept[..n_kept]
                .iter()
                .any(|k| (in_plane(k) - in_plane(p)).norm_squared() < same)
        {
            continue;
        }
        kept[n_kept] = *p;
        n_kept += 1;
        out.push(Touch {
            at: p - n * (depth / 2.0),
            normal,
            dist: depth,
        });
    }
    out
}

/// Closest points between segments `p1–q1` and `p2–q2`: returns (point on the first, point on
/// the second). Degenerate (zero-length) segments are points.
pub fn closest_points(
    p1: &Vector3<f64>,
    q1: &Vector3<f64>,
    p2: &Vector3<f64>,
    q2: &Vector3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let d1 = q1 - p1;
    let d2 = q2 - p2;
    let r = p1 - p2;
    let a = d1.dot(&d1);
    let e = d2.dot(&d2);
    let f = d2.dot(&r);
    const EPS: f64 = 1e-18;
    let (s, t);
    if a <= EPS && e <= EPS {
        return (*p1, *p2);
    }
    if a <= EPS {
        s = 0.0;
        t = (f / e).clamp(0.0, 1.0);
    } else {
        let c = d1.dot(&r);
        if e <= EPS {
            t = 0.0;
            s = (-c / a).clamp(0.0, 1.0);
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s0 = if denom > EPS {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t0 = (b * s0 + f) / e;
            if t0 < 0.0 {
                t0 = 0.0;
                s0 = (-c / a).clamp(0.0, 1.0);
            } else if t0 > 1.0 {
                t0 = 1.0;
                s0 = ((b - c) / a).clamp(0.0, 1.0);
            }
            s = s0;
            t = t0;
        }
    }
    (p1 + d1 * s, p2 + d2 * t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
        Vector3::new(x, y, z)
    }

    #[test]
    fn crossing_parallel_and_degenerate() {
        let (a, b) = closest_points(
            &v(-1.0, 0.0, 0.0),
            &v(1.0, 0.0, 0.0),
            &v(0.0, -1.0, 1.0),
            &v(0.0, 1.0, 1.0),
        );
        assert!((a - v(0.0, 0.0, 0.0)).norm() < 1e-12 && (b - v(0.0, 0.0, 1.0)).norm() < 1e-12);
        // Parallel, overlapping: distance 1.
        let (a, b) = closest_points(
            &v(0.0, 0.0, 0.0),
            &v(2.0, 0.0, 0.0),
            &v(1.0, 1.0, 0.0),
            &v(3.0, 1.0, 0.0),
        );
        assert!(((a - b).norm() - 1.0).abs() < 1e-12);
        // End to end.
        let (a, b) = closest_points(
            &v(0.0, 0.0, 0.0),
            &v(1.0, 0.0, 0.0),
            &v(2.0, 0.0, 0.0),
            &v(3.0, 0.0, 0.0),
        );
        assert!((a - v(1.0, 0.0, 0.0)).norm() < 1e-12 && (b - v(2.0, 0.0, 0.0)).norm() < 1e-12);
        // A point against a segment.
        let (a, b) = closest_points(
            &v(0.5, 1.0, 0.0),
            &v(0.5, 1.0, 0.0),
            &v(0.0, 0.0, 0.0),
            &v(1.0, 0.0, 0.0),
        );
        assert!((a - v(0.5, 1.0, 0.0)).norm() < 1e-12 && (b - v(0.5, 0.0, 0.0)).norm() < 1e-12);
    }

    /// A seeded stream of numbers uniform on [−1, 1).
    fn uniform(mut seed: u64) -> impl FnMut() -> f64 {
        move || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        }
    }

    fn aligned(centre: Vector3<f64>, half: Vector3<f64>) -> Obb {
        Obb {
            centre,
            axes: Matrix3::identity(),
            half,
        }
    }

    /// The broad-phase distance is the signed distance outside and 0 inside, and no point of
    /// the box is nearer than it.
    #[test]
    fn box_distance_is_the_outside_distance() {
        let mut u = uniform(17);
        let axes = Rotation3::from_euler_angles(0.3, -0.8, 1.9).into_inner();
        let b = Obb {
            centre: v(0.1, -0.2, 0.3),
            axes,
            half: v(0.3, 0.1, 0.2),
        };
        for _ in 0..500 {
            let p = b.centre + v(u(), u(), u());
            let d = b.distance(&p);
            let sd = signed_distance(&b, &p);
            assert!((d - sd.max(0.0)).abs() < 1e-12, "{d} vs {sd}");
            let q = b.centre + b.axes * v(u() * b.half.x, u() * b.half.y, u() * b.half.z);
            assert!((p - q).norm() >= d - 1e-12);
        }
    }

    #[test]
    fn stacked_boxes_touch_at_the_four_corners_of_the_overlap() {
        let a = aligned(v(0.0, 0.0, 0.0), v(1.0, 1.0, 1.0));
        // b sits 0.0004 above a's top face, shifted so that its face overlaps a quarter of a's.
        let b = aligned(v(1.0, 1.0, 1.5004), v(1.0, 1.0, 0.5));
        let t = box_box(&a, &b, 0.001);
        assert_eq!(t.len(), 4);
        for c in t.iter() {
            assert!((c.dist - 0.0004).abs() < 1e-12, "{c:?}");
            // Normal from b to a: down.
            assert!((c.normal - v(0.0, 0.0, -1.0)).norm() < 1e-12);
            assert!((c.at.z - 1.0002).abs() < 1e-12);
            assert!(c.at.x >= -1e-12 && c.at.x <= 1.0 + 1e-12 && c.at.y >= -1e-12 && c.at.y <= 1.0 + 1e-12);
        }
        // Beyond the margin: nothing; overlapping: negative distance.
        assert!(box_box(&a, &aligned(v(0.0, 0.0, 2.0 + 0.5 + 0.0011), v(1.0, 1.0, 0.5)), 0.001).is_empty());
        let deep = box_box(&a, &aligned(v(0.0, 0.0, 1.4), v(0.5, 0.5, 0.5)), 0.001);
        assert_eq!(deep.len(), 4);
        assert!(deep.iter().all(|c| (c.dist + 0.1).abs() < 1e-12));
    }

    #[test]
    fn crossed_edges_touch_at_one_point() {
        // Two unit cubes rotated 45° about perpendicular axes, edge over edge.
        let r = |axis: Vector3<f64>| {
            nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), std::f64::consts::FRAC_PI_4)
                .into_inner()
        };
        let s = std::f64::consts::SQRT_2;
        let a = Obb {
            centre: v(0.0, 0.0, 0.0),
            axes: r(Vector3::x()),
            half: v(0.5, 0.5, 0.5),
        };
        let gap = 0.0003;
        let b = Obb {
            centre: v(0.0, 0.0, s + gap),
            axes: r(Vector3::y()),
            half: v(0.5, 0.5, 0.5),
        };
        let t = box_box(&a, &b, 0.001);
        assert_eq!(t.len(), 1);
        let c = t.iter().next().unwrap();
        assert!((c.dist - gap).abs() < 1e-9, "{c:?}");
        assert!((c.normal - v(0.0, 0.0, -1.0)).norm() < 1e-6);
        assert!((c.at - v(0.0, 0.0, s / 2.0 + gap / 2.0)).norm() < 1e-9);
        // Swapping the boxes flips the normal, not the point.
        let u = box_box(&b, &a, 0.001);
        let d = u.iter().next().unwrap();
        assert!((d.normal + c.normal).norm() < 1e-9 && (d.at - c.at).norm() < 1e-9);
    }

    #[test]
    fn a_capsule_along_a_face_touches_at_both_ends_and_a_tilted_one_at_its_low_end() {
        let b = aligned(v(0.0, 0.0, 0.0), v(0.05, 0.05, 0.01));
        let r = 0.01;
        let flat = capsule_box(&v(-0.02, 0.0, 0.0205), &v(0.02, 0.0, 0.0205), r, &b, 0.001);
        assert_eq!(flat.len(), 2);
        for c in flat.iter() {
            assert!(
                (c.dist - 0.0005).abs() < 1e-12 && (c.normal - v(0.0, 0.0, 1.0)).norm() < 1e-12,
                "{c:?}"
            );
        }
        let tilted = capsule_box(&v(-0.02, 0.0, 0.0205), &v(0.02, 0.0, 0.03), r, &b, 0.001);
        assert_eq!(tilted.len(), 1);
        let c = tilted.iter().next().unwrap();
        assert!((c.dist - 0.0005).abs() < 1e-9 && (c.at.x + 0.02).abs() < 1e-6, "{c:?}");
        assert!(capsule_box(&v(-0.02, 0.0, 0.0215), &v(0.02, 0.0, 0.03), r, &b, 0.001).is_empty());
    }

    /// Signed distance from `p` to the surface of `b` (negative inside), by its definition.
    fn signed_distance(b: &Obb, p: &Vector3<f64>) -> f64 {
        let e = (b.axes.transpose() * (p - b.centre)).abs() - b.half;
        if e.max() > 0.0 {
            e.sup(&Vector3::zeros()).norm()
        } else {
            e.max()
        }
    }

    /// Against brute force: where the capsule's segment stays outside the box, the reported
    /// distance is the least surface distance between the capsule and the box, found by
    /// sampling the segment; where the segment enters the box, the capsule is reported
    /// overlapping it (MuJoCo's depth there is a sphere's at the segment's point nearest an
    /// edge or an end, not the deepest, so only its sign is checked).
    #[test]
    fn capsule_box_distance_agrees_with_sampling() {
        let mut rnd = uniform(99);
        let rot = nalgebra::Rotation3::from_euler_angles(0.3, -0.7, 1.1).into_inner();
        let b = Obb {
            centre: v(0.0, 0.0, 0.0),
            axes: rot,
            half: v(0.02, 0.012, 0.004),
        };
        let (mut outside, mut entering) = (0, 0);
        for _ in 0..2000 {
            let p0 = v(rnd(), rnd(), rnd()) * 0.04;
            let p1 = p0 + v(rnd(), rnd(), rnd()) * 0.03;
            let r = 0.005;
            let t = capsule_box(&p0, &p1, r, &b, 1.0);
            let centre_line = (0..=2000)
                .map(|i| signed_distance(&b, &(p0 + (p1 - p0) * (i as f64 / 2000.0))))
                .fold(f64::INFINITY, f64::min);
            let got = t.iter().map(|c| c.dist).fold(f64::INFINITY, f64::min);
            if centre_line > 1e-6 {
                let best = centre_line - r;
                assert!(got <= best + 1e-9 && got >= best - 1e-5, "{got} vs {best}");
                outside += 1;
            } else {
                assert!(got < 0.0, "a segment entering the box reported at {got}");
                entering += 1;
            }
        }
        assert!(
            outside > 500 && entering > 100,
            "{outside} outside, {entering} entering"
        );
    }

    #[test]
    fn brute_force_agrees() {
        let mut rnd = uniform(12345);
        for _ in 0..300 {
            let p: Vec<Vector3<f64>> = (0..4).map(|_| v(rnd(), rnd(), rnd())).collect();
            let (a, b) = closest_points(&p[0], &p[1], &p[2], &p[3]);
            let d = (a - b).norm();
            let mut best = f64::INFINITY;
            for i in 0..=100 {
                for j in 0..=100 {
                    let x = p[0] + (p[1] - p[0]) * (i as f64 / 100.0);
                    let y = p[2] + (p[3] - p[2]) * (j as f64 / 100.0);
                    best = best.min((x - y).norm());
                }
            }
            assert!(d <= best + 1e-9 && d >= best - 0.03, "{d} vs {best}");
        }
    }
}
