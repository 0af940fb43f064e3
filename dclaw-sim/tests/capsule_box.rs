//! `geometry::capsule_box` against MuJoCo's own capsule-box contacts, pose by pose: the same
//! number of contacts (MuJoCo's doubled contact included), at the same points, with the same
//! normals and distances. The fixture is `scripts/mujoco_capsule_box.py --seed 7` (MuJoCo
//! 4.0.1): the fingertip capsule against the distal plate's box, at random poses, half of
//! them touching, some deep inside; `nearly along the box's axes` poses are tilted by under 1 mrad, since exactly along them the contact set turns on rounding.

use dclaw_sim::geometry::{capsule_box, Obb};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// What the fixture's geoms are: ROBEL's fingertip capsule and plastic plate, and each geom's
/// margin (0.5 mm) added, as MuJoCo does.
const RADIUS: f64 = 0.011;
const HALF_LENGTH: f64 = 0.02;
const HALF: [f64; 3] = [0.0245, 0.014, 0.003];
const MARGIN: f64 = 0.001;

struct Pose {
    box_at: Vector3<f64>,
    box_rot: UnitQuaternion<f64>,
    cap_at: Vector3<f64>,
    cap_rot: UnitQuaternion<f64>,
    /// MuJoCo's contacts: point, normal from the box to the capsule, distance.
    contacts: Vec<(Vector3<f64>, Vector3<f64>, f64)>,
}

fn poses() -> Vec<Pose> {
    let text = include_str!("../data/mujoco-capsule-box.csv");
    let mut out: Vec<Pose> = Vec::new();
    let mut last = None;
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let num = |i: usize| f[i].parse::<f64>().unwrap();
        let v = |i: usize| Vector3::new(num(i), num(i + 1), num(i + 2));
        let q = |i: usize| UnitQuaternion::from_quaternion(Quaternion::new(num(i), num(i + 1), num(i + 2), num(i + 3)));
        let pose: usize = f[0].parse().unwrap();
        if last != Some(pose) {
            out.push(Pose {
                box_at: v(1),
                box_rot: q(4),
                cap_at: v(8),
                cap_rot: q(11),
                contacts: Vec::new(),
            });
            last = Some(pose);
        }
        if f[15] != "0" {
            out.last_mut().unwrap().contacts.push((v(16), v(19), num(22)));
        }
    }
    out
}

#[test]
fn capsule_box_reproduces_mujocos_contacts() {
    let poses = poses();
    assert_eq!(poses.len(), 1000);
    let (mut doubled, mut pairs, mut inside) = (0, 0, 0);
    for (k, p) in poses.iter().enumerate() {
        let b = Obb {
            centre: p.box_at,
            axes: *p.box_rot.to_rotation_matrix().matrix(),
            half: Vector3::from(HALF),
        };
        let axis = p.cap_rot * Vector3::z() * HALF_LENGTH;
        let ours: Vec<_> = capsule_box(&(p.cap_at - axis), &(p.cap_at + axis), RADIUS, &b, MARGIN)
            .iter()
            .copied()
            .collect();
        assert_eq!(
            ours.len(),
            p.contacts.len(),
            "pose {k}: {ours:?} against {:?}",
            p.contacts
        );
        for (t, (at, normal, dist)) in ours.iter().zip(&p.contacts) {
            assert!(
                (t.at - at).norm() < 1e-9 && (t.normal - normal).norm() < 1e-9 && (t.dist - dist).abs() < 1e-9,
                "pose {k}: {t:?} against {at:?} {normal:?} {dist}"
            );
        }
        pairs += usize::from(ours.len() == 2);
        inside += usize::from(ours.iter().any(|t| t.dist < -RADIUS));
        doubled += usize::from(ours.len() == 2 && (ours[0].at - ours[1].at).norm() < 1e-12);
    }
    // The fixture covers what the contact set distinguishes.
    assert!(
        pairs > 50 && doubled > 10 && inside > 5,
        "pairs {pairs}, doubled {doubled}, inside {inside}"
    );
}
