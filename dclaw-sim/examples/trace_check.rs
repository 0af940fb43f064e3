//! Quick fidelity check during development: `cargo run --release -p dclaw-sim --example trace_check -- <CSV>`.
fn main() {
    let path = std::env::args().nth(1).expect("trace CSV");
    if std::env::var("DEBUG").is_ok() {
        let reference = dclaw_sim::traces::parse(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let ep = &reference[147];
        let transform = visa_runtime::contract::ActionTransform::dclaw();
        let mut sim = dclaw_sim::Sim::new(dclaw_sim::DClawModel::robel(), dclaw_sim::Params::default(), 0.0025);
        sim.reset(dclaw_sim::task::RESET_POSE, ep.theta0);
        for (t, a) in ep.actions.iter().enumerate().take(4) {
            sim.set_ctrl(transform.apply(a, &sim.joints()).unwrap());
            for k in 0..40 { sim.step(); if k % 8 == 0 { for c in sim.contacts() { println!("t{t} k{k} contact at {:?} n {:.4} f {:.4} v {:.4}", c.at.as_slice(), c.normal_force, c.friction_force, sim.valve_velocity()); } } }
        }
        return;
    }
    let reference = dclaw_sim::traces::parse(&std::fs::read_to_string(path).unwrap()).unwrap();
    let t = std::time::Instant::now();
    let mut params = dclaw_sim::Params::default();
    if let Ok(f) = std::env::var("TIPF") { params.tip_friction = f.parse().unwrap(); }
    if let Ok(f) = std::env::var("VDAMP") { params.valve_damping = f.parse().unwrap(); }
    let ours: Vec<_> = reference.iter().map(|e| dclaw_sim::traces::replay(e, &params, 0.0025, 40)).collect();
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
    let mut per_ep: Vec<(f64, usize)> = reference.iter().zip(&ours).enumerate().map(|(i, (re, oe))| {
        let mut se = 0.0; let mut n = 0.0;
        for (qr, qo) in re.joints.iter().zip(&oe.joints) { for j in 0..9 { se += (qr[j]-qo[j]).powi(2); n += 1.0; } }
        ((se/n).sqrt(), i)
    }).collect();
    per_ep.sort_by(|a, b| b.0.total_cmp(&a.0));
    println!("worst episodes: {:?}", &per_ep[..8]);
    let w = per_ep[0].1;
    for t in 0..40 { let e: Vec<f64> = (0..9).map(|j| ((reference[w].joints[t][j]-ours[w].joints[t][j])*1000.0).round()/1000.0).collect(); println!("ep{w} t{t} err {:?} v ref {:.3} ours {:.3}", e, reference[w].valve[t], ours[w].valve[t]); }
    let med = per_ep[per_ep.len()/2].0;
    println!("median episode rms {med:.4}");
    let mut by_step = vec![0.0f64; 40];
    for (re, oe) in reference.iter().zip(&ours) { for t in 0..40 { for j in 0..9 { by_step[t] += (re.joints[t][j]-oe.joints[t][j]).powi(2) / (200.0*9.0); } } }
    println!("rms by step: {:?}", by_step.iter().map(|x| (x.sqrt()*1000.0).round()/1000.0).collect::<Vec<_>>());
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
