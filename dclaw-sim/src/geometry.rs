//! Closest points between segments: what capsule–capsule contact needs.

use nalgebra::Vector3;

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

    #[test]
    fn brute_force_agrees() {
        let mut seed = 12345u64;
        let mut rnd = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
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
