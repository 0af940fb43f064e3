//! Quick fidelity check during development: `cargo run --release -p dclaw-sim --example trace_check -- <CSV>`.
fn main() {
    let path = std::env::args().nth(1).expect("trace CSV");
    let reference = dclaw_sim::traces::parse(&std::fs::read_to_string(path).unwrap()).unwrap();
    let t = std::time::Instant::now();
    let ours: Vec<_> = reference
        .iter()
        .map(|e| dclaw_sim::traces::replay(e, &dclaw_sim::Params::default(), 0.0025, 40))
        .collect();
    let dt = t.elapsed();
    let r = dclaw_sim::traces::compare(&reference, &ours);
    println!(
        "joint rms {:.4} (lag {:.4}); {} episodes in {:?}",
        r.joint_rms, r.tracking_lag_rms, r.episodes, dt
    );
    let mut per = [0.0f64; 3];
    let mut n = 0.0;
    for (re, oe) in reference.iter().zip(&ours) {
        for (qr, qo) in re.joints.iter().zip(&oe.joints) {
            for j in 0..9 {
                per[j % 3] += (qr[j] - qo[j]).powi(2);
            }
            n += 3.0;
        }
    }
    println!(
        "per joint type rms: base {:.4} middle {:.4} distal {:.4}",
        (per[0] / n).sqrt(),
        (per[1] / n).sqrt(),
        (per[2] / n).sqrt()
    );
    let mut firsts = Vec::new();
    for (re, oe) in reference.iter().zip(&ours) {
        let first = re
            .joints
            .iter()
            .zip(&oe.joints)
            .position(|(a, b)| a.iter().zip(b).any(|(x, y)| (x - y).abs() > 1e-3));
        let vfirst = re.valve.iter().zip(&oe.valve).position(|(a, b)| (a - b).abs() > 1e-3);
        firsts.push((first, vfirst));
    }
    for t in 4..9 {
        println!(
            "ep0 step {t}: ref {:?} v {:.4}\n             ours {:?} v {:.4}",
            reference[0].joints[t]
                .iter()
                .map(|x| (x * 1e4).round() / 1e4)
                .collect::<Vec<_>>(),
            reference[0].valve[t],
            ours[0].joints[t]
                .iter()
                .map(|x| (x * 1e4).round() / 1e4)
                .collect::<Vec<_>>(),
            ours[0].valve[t]
        );
    }
    let diverged = firsts.iter().filter(|f| f.0.is_some()).count();
    println!("episodes with joint divergence > 1e-3: {diverged}/{}", firsts.len());
    for (i, f) in firsts.iter().enumerate().take(12) {
        println!(
            "ep {i} ({}): joint diverges at {:?}, valve at {:?}",
            reference[i].kind, f.0, f.1
        );
    }
    for (k, a, b) in &r.valve {
        println!(
            "{k}: ref {:.3}/{:.3}/{:.2}/{:.3}  ours {:.3}/{:.3}/{:.2}/{:.3}",
            a.mean_displacement,
            a.median_displacement,
            a.fraction_above_half,
            a.mean_travel,
            b.mean_displacement,
            b.median_displacement,
            b.fraction_above_half,
            b.mean_travel
        );
    }
}
