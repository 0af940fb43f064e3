//! Contact geometry of the claw's collision shapes: capsules (fingertips, valve spokes) and
//! oriented boxes (the links' brackets and the servo housings).
//!
//! Every function reports a [`Touch`]: the point halfway between the two surfaces, the unit
//! normal pointing from the second shape to the first, and the signed surface distance
//! (negative when they overlap). Shapes within `margin` of each other touch, as in MuJoCo.

use nalgebra::{Matrix3, Vector3};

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

/// Up to four contact points of one pair of shapes.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Touches {
    items: [Option<Touch>; 4],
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

    /// Signed distance from `p` to the box's surface, and the outward unit normal there.
    fn signed_distance(&self, p: &Vector3<f64>) -> (f64, Vector3<f64>) {
        let q = self.axes.transpose() * (p - self.centre);
        let (d, n) = self.local_signed_distance(&q);
        (d, self.axes * n)
    }

    /// The signed distance of a point `q` given in the box's frame; normal in that frame.
    fn local_signed_distance(&self, q: &Vector3<f64>) -> (f64, Vector3<f64>) {
        let e = q.abs() - self.half;
        if e.max() > 0.0 {
            let outside = Vector3::from_fn(|i, _| if e[i] > 0.0 { e[i] * q[i].signum() } else { 0.0 });
            let d = outside.norm();
            (d, outside / d)
        } else {
            let i = e.imax();
            let mut n = Vector3::zeros();
            n[i] = q[i].signum();
            (e[i], n)
        }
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

/// Contact between a capsule (segment `p0–p1`, radius `r`) and a box. One point where the
/// capsule meets the box at a corner or an edge; two, at the capsule's ends, where it lies
/// along a face.
pub fn capsule_box(p0: &Vector3<f64>, p1: &Vector3<f64>, r: f64, b: &Obb, margin: f64) -> Touches {
    let mut out = Touches::default();
    let at = |t: f64| p0 + (p1 - p0) * t;
    // Search in the box's frame.
    let (q0, dq) = (b.axes.transpose() * (p0 - b.centre), b.axes.transpose() * (p1 - p0));
    let sd = |t: f64| b.local_signed_distance(&(q0 + dq * t)).0;
    // The signed distance to a convex set is convex along a line: golden-section search.
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut x1, mut x2) = (hi - g * (hi - lo), lo + g * (hi - lo));
    let (mut f1, mut f2) = (sd(x1), sd(x2));
    // 0.618^30 of a 4-cm fingertip: 0.02 µm.
    for _ in 0..30 {
        if f1 <= f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - g * (hi - lo);
            f1 = sd(x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + g * (hi - lo);
            f2 = sd(x2);
        }
    }
    let mut best = 0.5 * (lo + hi);
    for end in [0.0, 1.0] {
        if sd(end) <= sd(best) {
            best = end;
        }
    }
    let touch = |t: f64| {
        let p = at(t);
        let (d, n) = b.signed_distance(&p);
        let dist = d - r;
        Touch {
            at: p - n * (r + dist / 2.0),
            normal: n,
            dist,
        }
    };
    let main = touch(best);
    if main.dist >= margin {
        return out;
    }
    // Lying along a face: both ends touch with the same normal.
    let ends = [touch(0.0), touch(1.0)];
    if ends
        .iter()
        .all(|e| e.dist < margin && e.normal.dot(&main.normal) > 1.0 - 1e-6)
    {
        out.push(ends[0]);
        out.push(ends[1]);
    } else {
        out.push(main);
    }
    out
}

/// Contact between two boxes, by the separating-axis test: where a face of one is the axis
/// of least penetration, the other's nearest face is clipped against it (up to four points);
/// where an edge pair is, one point between the two edges.
pub fn box_box(a: &Obb, b: &Obb, margin: f64) -> Touches {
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
        if sep >= margin {
            return out;
        }
        if sep > best.0 {
            best = (sep, l, k);
        }
    }
    // Edge pairs win only by a clear amount: face contacts are the stable ones.
    let face_best = best.0;
    for i in 0..3 {
        for j in 0..3 {
            let c = a.axes.column(i).cross(&b.axes.column(j));
            let len = c.norm();
            if len < 1e-6 {
                continue;
            }
            let l = c / len;
            let sep = d.dot(&l).abs() - project(a, &l) - project(b, &l);
            if sep >= margin {
                return out;
            }
            if sep > best.0 && sep > face_best + 1e-5 {
                best = (sep, l, 6 + 3 * i + j);
            }
        }
    }
    let (sep, axis, which) = best;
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
        out.push(Touch {
            at: (pa + pb) / 2.0,
            normal: -l,
            dist: sep,
        });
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
    // Incident face: the one whose outward normal is most against n.
    let m = (0..3)
        .max_by(|&x, &y| {
            let ax = inc.axes.column(x).dot(&n).abs();
            let ay = inc.axes.column(y).dot(&n).abs();
            ax.total_cmp(&ay)
        })
        .unwrap_or(0);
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
            if (ds <= 0.0) != (dt <= 0.0) && n_next < 8 {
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
    // Keep points within the margin; at most four, spread out, deepest first.
    let mut pts: [(f64, Vector3<f64>); 8] = [(0.0, Vector3::zeros()); 8];
    let mut np = 0;
    for p in &poly[..len] {
        let depth = (p - face_centre).dot(&n);
        if depth < margin {
            pts[np] = (depth, *p);
            np += 1;
        }
    }
    let normal = if which < 3 { -n } else { n };
    let mut chosen = [usize::MAX; 4];
    for slot in 0..np.min(4) {
        let pick = (0..np).filter(|i| !chosen.contains(i)).max_by(|&x, &y| {
            let score = |i: usize| {
                if slot == 0 {
                    -pts[i].0
                } else {
                    chosen[..slot]
                        .iter()
                        .map(|&c| (pts[i].1 - pts[c].1).norm())
                        .fold(f64::INFINITY, f64::min)
                }
            };
            score(x).total_cmp(&score(y))
        });
        if let Some(i) = pick {
            chosen[slot] = i;
            let (depth, p) = pts[i];
            out.push(Touch {
                at: p - n * (depth / 2.0),
                normal,
                dist: depth,
            });
        }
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
            let (sd, _) = b.signed_distance(&p);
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

    /// Against brute force: the reported distance is the least surface distance between the
    /// capsule and the box, found by sampling the segment.
    #[test]
    fn capsule_box_distance_agrees_with_sampling() {
        let mut rnd = uniform(99);
        let rot = nalgebra::Rotation3::from_euler_angles(0.3, -0.7, 1.1).into_inner();
        let b = Obb {
            centre: v(0.0, 0.0, 0.0),
            axes: rot,
            half: v(0.02, 0.012, 0.004),
        };
        let mut checked = 0;
        for _ in 0..2000 {
            let p0 = v(rnd(), rnd(), rnd()) * 0.04;
            let p1 = p0 + v(rnd(), rnd(), rnd()) * 0.03;
            let r = 0.005;
            let t = capsule_box(&p0, &p1, r, &b, 1.0);
            let best = (0..=2000)
                .map(|i| b.signed_distance(&(p0 + (p1 - p0) * (i as f64 / 2000.0))).0 - r)
                .fold(f64::INFINITY, f64::min);
            let got = t.iter().map(|c| c.dist).fold(f64::INFINITY, f64::min);
            assert!(got <= best + 1e-9 && got >= best - 1e-5, "{got} vs {best}");
            checked += 1;
        }
        assert_eq!(checked, 2000);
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
