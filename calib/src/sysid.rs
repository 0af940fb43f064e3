//! System identification: least-squares fits of the servo response and the valve hinge from
//! logged samples. Pure functions over plain numbers; reading logs and driving the bus are the
//! `visa-calib` tool's job.
//!
//! - Servo gain: an X-series servo in position mode applies τ = kp·(goal − q) − kd·q̇ (until the
//!   current limit), less a dead band d·sign(goal − q) that real drives have, and its Present
//!   Current measures τ through the torque constant. A fit of τ on (goal − q, −q̇, −sign(goal −
//!   q)) gives the effective kp, kd and d; left out, the dead band reads as a weaker gain (a
//!   third weaker on the HIL's realistic drive, `results/sysid-truth`). The instantaneous
//!   relation holds at any sampling rate, so runtime logs at 10 Hz serve as well as an
//!   excitation run.
//! - Dead time: a servo that acts on each goal late (a bus adapter's queue, a drive's latency)
//!   is fitted against the goal written d samples before, for the d whose gain fit explains
//!   the torque best; otherwise it reads as a much weaker gain.
//! - Response time constant: the first-order fit q_{k+1} − q_k = α·(goal_k − q_k), with
//!   α = 1 − exp(−Δt/τ), the goal taken after the dead time.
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
    /// The drive's dead band, N·m (0 when the errors never change sign, so it cannot be told
    /// apart from a constant load).
    pub deadband: f64,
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

/// Solves min Σ (y − x·β)² for three regressors by the normal equations (Cramer's rule);
/// `None` when they are (nearly) collinear.
fn lsq3(rows: &[([f64; 3], f64)]) -> Option<[f64; 3]> {
    let mut a = [[0.0f64; 3]; 3];
    let mut b = [0.0f64; 3];
    for (x, y) in rows {
        for i in 0..3 {
            b[i] += x[i] * y;
            for j in 0..3 {
                a[i][j] += x[i] * x[j];
            }
        }
    }
    let det3 = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let det = det3(&a);
    let scale = a[0][0] * a[1][1] * a[2][2];
    if det.is_nan() || det.abs() <= 1e-9 * scale.max(1e-300) {
        return None;
    }
    Some(core::array::from_fn(|k| {
        let mut m = a;
        for (row, bi) in m.iter_mut().zip(b) {
            row[k] = bi;
        }
        det3(&m) / det
    }))
}

/// Fits kp, kd and the dead band to samples whose torque stayed below `torque_limit`
/// (saturated samples say nothing about the gain). Falls back to kp and kd alone when the
/// errors keep one sign. `None` with fewer than 10 usable samples or no excitation.
pub fn fit_servo(samples: &[ServoSample], torque_limit: f64) -> Option<ServoFit> {
    let rows: Vec<([f64; 3], f64)> = samples
        .iter()
        .filter(|s| s.error.is_finite() && s.velocity.is_finite() && s.torque.is_finite())
        .filter(|s| s.torque.abs() < 0.95 * torque_limit)
        .map(|s| ([s.error, -s.velocity, -s.error.signum()], s.torque))
        .collect();
    if rows.len() < 10 {
        return None;
    }
    // With errors of one sign, sign(e) is a constant: a dead band then cannot be told from a
    // constant load, and is not fitted.
    let both_signs = rows.iter().any(|(x, _)| x[2] > 0.0) && rows.iter().any(|(x, _)| x[2] < 0.0);
    let [kp, kd, deadband] = match lsq3(&rows).filter(|_| both_signs) {
        Some(beta) => beta,
        None => {
            let two: Vec<(f64, f64, f64)> = rows.iter().map(|(x, y)| (x[0], x[1], *y)).collect();
            let (kp, kd) = lsq2(&two)?;
            [kp, kd, 0.0]
        }
    };
    let n = rows.len() as f64;
    let predicted = |x: &[f64; 3]| kp * x[0] + kd * x[1] + deadband * x[2];
    let rms_residual = (rows.iter().map(|(x, y)| (y - predicted(x)).powi(2)).sum::<f64>() / n).sqrt();
    let rms_torque = (rows.iter().map(|r| r.1 * r.1).sum::<f64>() / n).sqrt();
    Some(ServoFit {
        kp,
        kd,
        deadband,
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

/// The dead time whose servo fit explains the torque best: `fits[d]` is [`fit_servo`] on the
/// samples paired with the goal written d samples before the one in force without a delay.
/// The torque law is instantaneous, so only the goal the servo is really acting on fits it;
/// a position response cannot tell a dead time from a second-order servo's slow start (on the
/// HIL's prompt servos a first-order fit put 10–20 ms of dead time on some joints). Judged by
/// the residual relative to the torque, a longer delay winning only by more than 1 %.
pub fn best_dead_time(fits: &[Option<ServoFit>]) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for (d, f) in fits.iter().enumerate() {
        let Some(f) = f else { continue };
        let rel = f.rms_residual / f.rms_torque.max(1e-12);
        if best.is_none_or(|(_, b)| rel < 0.99 * b) {
            best = Some((d, rel));
        }
    }
    best.map(|b| b.0)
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
        assert!(f.deadband.abs() < 1e-6, "no dead band: {f:?}");
        assert!(f.samples < 200, "saturated samples left out");
        assert!(fit_servo(&s[..5], 0.5).is_none());
    }

    #[test]
    fn a_dead_band_is_fitted_not_read_as_a_weaker_gain() {
        let law = |e: f64, v: f64| {
            let t = 2.0 * e - 0.05 * v;
            // The drive gives nothing below 0.01 N·m, and 0.01 N·m less above it.
            if t.abs() <= 0.01 {
                0.0
            } else {
                t - 0.01 * t.signum()
            }
        };
        let s: Vec<ServoSample> = (0..400)
            .map(|k| {
                // Mostly small errors, as near a goal, with both signs.
                let e = ((k as f64) * 0.37).sin() * 0.03 + 0.01 * ((k as f64) * 1.3).cos();
                let v = ((k as f64) * 0.21).cos() * 0.05;
                ServoSample {
                    error: e,
                    velocity: v,
                    torque: law(e, v),
                }
            })
            .collect();
        let f = fit_servo(&s, 1.0).unwrap();
        assert!((f.kp - 2.0).abs() < 0.1, "{f:?}");
        assert!((f.deadband - 0.01).abs() < 0.003, "{f:?}");
        // Errors of one sign: the dead band is a constant offset, not identifiable; no fit of it.
        let one_sign: Vec<ServoSample> = s
            .iter()
            .map(|x| ServoSample {
                error: x.error.abs() + 0.05,
                torque: 2.0 * (x.error.abs() + 0.05) - 0.05 * x.velocity,
                ..*x
            })
            .collect();
        let f = fit_servo(&one_sign, 1.0).unwrap();
        assert!((f.kp - 2.0).abs() < 1e-6 && f.deadband == 0.0, "{f:?}");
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

    /// Torque samples of a servo that acts on each goal `late` samples after it is written:
    /// only the fit paired with that delay explains them, and a prompt servo's delay is zero.
    #[test]
    fn the_dead_time_is_the_delay_whose_gain_fit_explains_the_torque() {
        let (kp, kd) = (1.4, 0.05);
        let goal: Vec<f64> = (0..400).map(|k| 0.3 * ((k / 7) as f64 * 1.3).sin()).collect();
        let q: Vec<f64> = (0..400).map(|k| 0.2 * (k as f64 * 0.05).cos()).collect();
        let v: Vec<f64> = (0..400).map(|k| 0.4 * (k as f64 * 0.11).sin()).collect();
        let fits_for = |late: usize| -> Vec<Option<ServoFit>> {
            (0..=20)
                .map(|d| {
                    let samples: Vec<ServoSample> = (1 + d.max(late)..400)
                        .map(|t| ServoSample {
                            error: goal[t - 1 - d] - q[t],
                            velocity: v[t],
                            torque: kp * (goal[t - 1 - late] - q[t]) - kd * v[t],
                        })
                        .collect();
                    fit_servo(&samples, 10.0)
                })
                .collect()
        };
        let late = fits_for(10);
        assert_eq!(best_dead_time(&late), Some(10));
        let f = late[10].unwrap();
        assert!((f.kp - kp).abs() < 1e-6, "{f:?}");
        assert!(
            late[0].unwrap().kp < 0.8 * kp,
            "read without it, the gain is low: {:?}",
            late[0]
        );
        assert_eq!(best_dead_time(&fits_for(0)), Some(0));
        assert_eq!(best_dead_time(&[None, None]), None);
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
