//! System identification: least-squares fits of the servo response and the valve hinge from
//! logged samples. Pure functions over plain numbers; reading logs and driving the bus are the
//! `visa-calib` tool's job.
//!
//! - Servo gain: an X-series servo in position mode applies τ = kp·(goal − q) − kd·q̇ (until the
//!   current limit), and its Present Current measures τ through the torque constant. A fit of
//!   τ on (goal − q, −q̇) gives the effective kp and kd; the instantaneous relation holds at any
//!   sampling rate, so runtime logs at 10 Hz serve as well as an excitation run.
//! - Response time constant: the first-order fit q_{k+1} − q_k = α·(goal_k − q_k), with
//!   α = 1 − exp(−Δt/τ).
//! - Valve hinge: coasting with its motor off, I·ω̇ = −b·ω − f·sign(ω); a fit of the finite-
//!   difference acceleration on (ω, sign ω) with the model's inertia I gives damping b and
//!   friction f.

/// One servo sample: the goal in force, where the joint was, how fast, and the torque.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoSample {
    /// goal − q, rad.
    pub error: f64,
    /// q̇, rad/s.
    pub velocity: f64,
    /// Motor torque (Present Current × torque constant), N·m.
    pub torque: f64,
}

/// A servo fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoFit {
    /// Effective position gain, N·m/rad.
    pub kp: f64,
    /// Effective velocity damping, N·m·s/rad.
    pub kd: f64,
    /// RMS torque residual, N·m.
    pub rms_residual: f64,
    /// RMS torque of the samples used, N·m (the residual's scale).
    pub rms_torque: f64,
    /// Samples used.
    pub samples: usize,
}

/// Solves the 2×2 least-squares problem min Σ (y − a·x₁ − b·x₂)².
fn lsq2(rows: &[(f64, f64, f64)]) -> Option<(f64, f64)> {
    let (mut s11, mut s12, mut s22, mut s1y, mut s2y) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for &(x1, x2, y) in rows {
        s11 += x1 * x1;
        s12 += x1 * x2;
        s22 += x2 * x2;
        s1y += x1 * y;
        s2y += x2 * y;
    }
    let det = s11 * s22 - s12 * s12;
    if det.is_nan() || det.abs() <= 1e-12 * (s11 * s22).max(1e-300) {
        return None;
    }
    Some(((s1y * s22 - s2y * s12) / det, (s2y * s11 - s1y * s12) / det))
}

/// Fits kp and kd to samples whose torque stayed below `torque_limit` (saturated samples say
/// nothing about the gain). `None` with fewer than 10 usable samples or no excitation.
pub fn fit_servo(samples: &[ServoSample], torque_limit: f64) -> Option<ServoFit> {
    let rows: Vec<(f64, f64, f64)> = samples
        .iter()
        .filter(|s| s.error.is_finite() && s.velocity.is_finite() && s.torque.is_finite())
        .filter(|s| s.torque.abs() < 0.95 * torque_limit)
        .map(|s| (s.error, -s.velocity, s.torque))
        .collect();
    if rows.len() < 10 {
        return None;
    }
    let (kp, kd) = lsq2(&rows)?;
    let n = rows.len() as f64;
    let rms_residual = (rows.iter().map(|(e, v, t)| (t - kp * e - kd * v).powi(2)).sum::<f64>() / n).sqrt();
    let rms_torque = (rows.iter().map(|r| r.2 * r.2).sum::<f64>() / n).sqrt();
    Some(ServoFit {
        kp,
        kd,
        rms_residual,
        rms_torque,
        samples: rows.len(),
    })
}

/// Fits the first-order time constant τ (s) to a sampled response: `q[k]` the position,
/// `goal[k]` the goal in force over (k, k+1], `dt` the sample interval. Returns τ and the RMS
/// one-step prediction error (rad).
///
/// Only runs of at least five samples with a constant goal are used, each demeaned: a load
/// such as gravity holds the joint a constant distance off its goal, which would otherwise
/// read as a very slow response.
pub fn fit_time_constant(q: &[f64], goal: &[f64], dt: f64) -> Option<(f64, f64)> {
    let n = q.len().min(goal.len());
    let mut rows = Vec::new();
    let mut start = 0;
    while start + 1 < n {
        let mut end = start + 1;
        while end < n - 1 && goal[end] == goal[start] {
            end += 1;
        }
        // Samples start..end share the goal; each gives (e_k, q_{k+1} − q_k).
        if end - start >= 5 {
            let run: Vec<(f64, f64)> = (start..end).map(|k| (goal[k] - q[k], q[k + 1] - q[k])).collect();
            let (me, md) = run.iter().fold((0.0, 0.0), |(a, b), (e, d)| (a + e, b + d));
            let len = run.len() as f64;
            rows.extend(run.iter().map(|(e, d)| (e - me / len, d - md / len)));
        }
        start = end;
    }
    let sxx: f64 = rows.iter().map(|(e, _)| e * e).sum();
    let sxy: f64 = rows.iter().map(|(e, d)| e * d).sum();
    if rows.len() < 5 || sxx <= 1e-12 {
        return None;
    }
    let alpha = (sxy / sxx).clamp(1e-6, 1.0 - 1e-9);
    let tau = -dt / (1.0 - alpha).ln();
    let rms = (rows.iter().map(|(e, d)| (d - alpha * e).powi(2)).sum::<f64>() / rows.len() as f64).sqrt();
    Some((tau, rms))
}

/// A valve-hinge fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValveFit {
    /// Damping, N·m·s/rad.
    pub damping: f64,
    /// Friction, N·m (negative values are reported as fitted: they mean a poor fit).
    pub friction: f64,
    /// RMS residual of I·ω̇, N·m.
    pub rms_residual: f64,
    /// Samples used.
    pub samples: usize,
}

/// Fits the hinge to coast-down speeds: `segments` of (time s, valve speed ω rad/s) samples,
/// taken with the motor off and nothing touching the valve; `inertia` about the hinge
/// (kg·m²). Samples slower than `min_speed` are left out (static friction and quantisation).
pub fn fit_valve(segments: &[Vec<(f64, f64)>], inertia: f64, min_speed: f64) -> Option<ValveFit> {
    let mut rows = Vec::new();
    for s in segments {
        let w: Vec<f64> = s.iter().map(|p| p.1).collect();
        for k in 1..w.len().saturating_sub(1) {
            let span = s[k + 1].0 - s[k - 1].0;
            if span > 0.0 && w[k - 1].abs() > min_speed && w[k].abs() > min_speed && w[k + 1].abs() > min_speed {
                let accel = (w[k + 1] - w[k - 1]) / span;
                // I·ω̇ = −b·ω − f·sign ω
                rows.push((-w[k], -w[k].signum(), inertia * accel));
            }
        }
    }
    if rows.len() < 5 {
        return None;
    }
    let (damping, friction) = lsq2(&rows)?;
    let n = rows.len() as f64;
    let rms_residual = (rows
        .iter()
        .map(|(a, b, y)| (y - damping * a - friction * b).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    Some(ValveFit {
        damping,
        friction,
        rms_residual,
        samples: rows.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn servo_fit_recovers_gain_and_damping_and_skips_saturation() {
        let mut s = Vec::new();
        for k in 0..200 {
            let e = ((k as f64) * 0.37).sin() * 0.4;
            let v = ((k as f64) * 0.21).cos() * 2.0;
            let t = (1.4 * e - 0.05 * v).clamp(-0.5, 0.5);
            s.push(ServoSample {
                error: e,
                velocity: v,
                torque: t,
            });
        }
        let f = fit_servo(&s, 0.5).unwrap();
        assert!((f.kp - 1.4).abs() < 1e-6 && (f.kd - 0.05).abs() < 1e-6, "{f:?}");
        assert!(f.samples < 200, "saturated samples left out");
        assert!(fit_servo(&s[..5], 0.5).is_none());
    }

    #[test]
    fn time_constant_of_a_first_order_response() {
        let (dt, tau): (f64, f64) = (0.01, 0.08);
        // Two steps, each settling a load-induced 0.05 rad short of its goal.
        let goal: Vec<f64> = (0..120).map(|k| if k < 60 { 0.3 } else { -0.2 }).collect();
        let mut q = vec![0.0];
        for k in 0..119 {
            let last: f64 = q[k];
            q.push(last + (1.0 - (-dt / tau).exp()) * (goal[k] - 0.05 - last));
        }
        let (t, rms) = fit_time_constant(&q, &goal, dt).unwrap();
        assert!((t - tau).abs() < 1e-3 && rms < 1e-3, "{t} {rms}");
        assert!(fit_time_constant(&q[..3], &goal[..3], dt).is_none());
    }

    #[test]
    fn valve_fit_recovers_damping_and_friction_from_a_coast_down() {
        let (dt, inertia, b, f) = (0.002, 0.0018, 0.05, 0.002);
        let mut segs = Vec::new();
        for w0 in [6.0, -5.0] {
            let mut w: f64 = w0;
            let mut seg = vec![(0.0, w)];
            for k in 0..400 {
                // Fine integration between samples.
                for _ in 0..20 {
                    let a = (-b * w - f * w.signum()) / inertia;
                    w += a * dt / 20.0;
                }
                seg.push(((k + 1) as f64 * dt, w));
            }
            segs.push(seg);
        }
        let fit = fit_valve(&segs, inertia, 0.2).unwrap();
        assert!((fit.damping - b).abs() < 0.01 * b, "{fit:?}");
        assert!((fit.friction - f).abs() < 0.05 * f, "{fit:?}");
    }
}
