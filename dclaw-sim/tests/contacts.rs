//! The contact geometry against MuJoCo's own contacts, pose by pose: the same number of
//! contacts, at the same points, with the same normals and distances. The fixtures are
//! `scripts/mujoco_contacts.py` (MuJoCo 4.0.1).
//!
//! `box_box` (`--pair box-box --seed 8`): a link's servo box against a bracket plate, at
//! random poses overlapping by at most 4 mm (a deeper set, seed 9 without that bound, matched
//! as well when checked, 2026-12-21), the face-or-edge choice and every clipped vertex included.
//!
//! `capsule_capsule` (`--pair capsule-capsule --seed 10`): the fingertip capsule against a
//! spoke-sized one (radius 10 mm, half-length 40 mm); MuJoCo reports one contact for every
//! pose, parallel ones included.
//!
//! `capsule_box` (`--pair capsule-box --seed 7`): the fingertip capsule against the distal
//! plate's box, at random poses, half of them touching, some deep inside (MuJoCo's doubled
//! contact included). Poses "along the box's axes" are tilted by under 1 mrad, since exactly
//! along them the contact set turns on how a zero rounds.

use dclaw_sim::geometry::{box_box, capsule_box, capsule_capsule, Obb, Touch};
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

fn poses(text: &str) -> Vec<Pose> {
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

/// Ours and MuJoCo's contacts of pose `k` are the same set: as many, each of ours equal to one
/// of MuJoCo's (point, normal and depth to 1e-9).
fn assert_same(k: usize, ours: &[Touch], p: &Pose) {
    assert_eq!(
        ours.len(),
        p.contacts.len(),
        "pose {k}: {ours:?} against {:?}",
        p.contacts
    );
    for t in ours {
        assert!(
            p.contacts.iter().any(|(at, normal, dist)| (t.at - at).norm() < 1e-9
                && (t.normal - normal).norm() < 1e-9
                && (t.dist - dist).abs() < 1e-9),
            "pose {k}: {t:?} not among {:?}",
            p.contacts
        );
    }
}

#[test]
fn capsule_box_reproduces_mujocos_contacts() {
    let poses = poses(include_str!("../data/mujoco-capsule-box.csv"));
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
        assert_same(k, &ours, p);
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

#[test]
fn box_box_reproduces_mujocos_contacts() {
    let poses = poses(include_str!("../data/mujoco-box-box.csv"));
    assert_eq!(poses.len(), 1000);
    let mut by_count = [0usize; 9];
    for (k, p) in poses.iter().enumerate() {
        let fixed = Obb {
            centre: p.box_at,
            axes: *p.box_rot.to_rotation_matrix().matrix(),
            half: Vector3::new(0.0214, 0.0125, 0.003),
        };
        let moving = Obb {
            centre: p.cap_at,
            axes: *p.cap_rot.to_rotation_matrix().matrix(),
            half: Vector3::new(0.0175, 0.015, 0.024),
        };
        // The normal from the fixed box to the moving one, as the fixture reports it.
        let ours: Vec<Touch> = box_box(&moving, &fixed, MARGIN).iter().copied().collect();
        assert_same(k, &ours, p);
        by_count[ours.len()] += 1;
    }
    // The fixture covers no contact, an edge pair's one point, face manifolds of up to four
    // points and the clipped polygons with more.
    assert!(
        by_count[0] > 100
            && by_count[1] > 100
            && by_count[2] + by_count[3] > 50
            && by_count[4] > 100
            && by_count[5..].iter().sum::<usize>() >= 3,
        "{by_count:?}"
    );
}

#[test]
fn capsule_capsule_reproduces_mujocos_contacts() {
    let poses = poses(include_str!("../data/mujoco-capsule-capsule.csv"));
    assert_eq!(poses.len(), 1000);
    let ends = |at: &Vector3<f64>, rot: &UnitQuaternion<f64>, half: f64| {
        let axis = rot * Vector3::z() * half;
        (at - axis, at + axis)
    };
    let mut touching = 0;
    for (k, p) in poses.iter().enumerate() {
        let (f0, f1) = ends(&p.box_at, &p.box_rot, 0.04);
        let (m0, m1) = ends(&p.cap_at, &p.cap_rot, HALF_LENGTH);
        let ours: Vec<Touch> = capsule_capsule(&m0, &m1, RADIUS, &f0, &f1, 0.01, MARGIN)
            .into_iter()
            .collect();
        assert_same(k, &ours, p);
        touching += ours.len();
    }
    assert!(touching > 200, "{touching} touching");
}
