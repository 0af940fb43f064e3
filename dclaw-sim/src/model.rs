//! The D'Claw's geometry and inertia, read off the public ROBEL model (`dclaw3xh_valve3_v0`):
//! positions, masses, joint axes, damping, armature, gains and contact shapes. Angles keep the
//! model's literal values (3.14, 1.57, 0.52, ...) rather than exact multiples of π, so that the
//! kinematics match MuJoCo's to the last digit it used.

use nalgebra::{Matrix3, Rotation3, Vector3};

use crate::geometry::Obb;

/// A rigid body's mass properties in its own frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inertial {
    /// Mass, kg.
    pub mass: f64,
    /// Centre of mass in the body frame, m.
    pub com: Vector3<f64>,
    /// Inertia about the centre of mass, in the body frame, kg·m².
    pub inertia: Matrix3<f64>,
}

/// Solid shapes the model builds its links from (its collision geoms, which carry the mass).
#[derive(Debug, Clone, Copy)]
enum Solid {
    /// Axis-aligned box: centre, half-sizes, mass.
    Box(Vector3<f64>, Vector3<f64>, f64),
    /// Capsule along z: centre, radius, half-length, mass.
    CapsuleZ(Vector3<f64>, f64, f64, f64),
}

fn combine(solids: &[Solid]) -> Inertial {
    let mass: f64 = solids
        .iter()
        .map(|s| match s {
            Solid::Box(_, _, m) | Solid::CapsuleZ(_, _, _, m) => *m,
        })
        .sum();
    let com = solids
        .iter()
        .map(|s| match s {
            Solid::Box(c, _, m) | Solid::CapsuleZ(c, _, _, m) => c * *m,
        })
        .sum::<Vector3<f64>>()
        / mass;
    let mut inertia = Matrix3::zeros();
    for s in solids {
        let (c, m, local) = match *s {
            Solid::Box(c, h, m) => {
                let d = |a: f64, b: f64| m / 3.0 * (a * a + b * b);
                (
                    c,
                    m,
                    Matrix3::from_diagonal(&Vector3::new(d(h.y, h.z), d(h.x, h.z), d(h.x, h.y))),
                )
            }
            Solid::CapsuleZ(c, r, h, m) => {
                // Mass split by volume between the cylinder and the two hemispheres.
                let full = 2.0 * h;
                let vc = std::f64::consts::PI * r * r * full;
                let vs = 4.0 / 3.0 * std::f64::consts::PI * r * r * r;
                let (mc, ms) = (m * vc / (vc + vs), m * vs / (vc + vs));
                let ixx = mc * (full * full / 12.0 + r * r / 4.0)
                    + ms * (0.4 * r * r + full * full / 4.0 + 3.0 * full * r / 8.0);
                let izz = mc * r * r / 2.0 + ms * 0.4 * r * r;
                (c, m, Matrix3::from_diagonal(&Vector3::new(ixx, ixx, izz)))
            }
        };
        // Parallel axis to the common centre of mass.
        let d = c - com;
        inertia += local + m * (Matrix3::identity() * d.dot(&d) - d * d.transpose());
    }
    Inertial { mass, com, inertia }
}

fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
    Vector3::new(x, y, z)
}

/// One finger: where it is mounted and what its three links weigh.
#[derive(Debug, Clone, PartialEq)]
pub struct FingerModel {
    /// World rotation of the base-joint body at q = 0.
    pub base_rotation: Matrix3<f64>,
    /// World position of the base joint.
    pub base_position: Vector3<f64>,
    /// Offset of each link's frame from its parent's, in the parent frame: base joint → middle
    /// joint, middle → distal.
    pub link_offsets: [Vector3<f64>; 2],
    /// Joint axes in each body's own frame: y for the base joint, x for the other two.
    pub axes: [Vector3<f64>; 3],
    /// Mass properties of the three moving bodies.
    pub links: [Inertial; 3],
    /// Fingertip capsule on the distal link: segment end points in its frame, and radius.
    pub tip: (Vector3<f64>, Vector3<f64>, f64),
    /// Fingertip site, in the distal frame.
    pub tip_site: Vector3<f64>,
    /// The links' collision boxes (the brackets and servo housings), in their link's frame.
    pub boxes: [LinkBox; 14],
    /// Which of `boxes` belong to each link (they are stored link by link).
    pub link_box_range: [core::ops::Range<usize>; 3],
    /// Bounding sphere of each link's collision shapes (boxes, and the fingertip on the
    /// last): centre in the link's frame, radius.
    pub link_spheres: [(Vector3<f64>, f64); 3],
    /// The servo housing the finger is mounted on, fixed to the claw: world, at the nominal
    /// mount.
    pub base_box: Obb,
}

/// A collision box of a link, axis-aligned in the link's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkBox {
    /// The link, 0 at the base.
    pub link: usize,
    /// Centre, in the link's frame.
    pub centre: Vector3<f64>,
    /// Half-sizes.
    pub half: Vector3<f64>,
    /// Plastic (the distal link's plate, sliding friction 0.2 like the fingertip) rather than
    /// metal (MuJoCo's default friction, 1).
    pub plastic: bool,
    /// Radius of its bounding sphere.
    pub radius: f64,
}

/// The valve: three spokes on a hub, turning about world z.
#[derive(Debug, Clone, PartialEq)]
pub struct ValveModel {
    /// Height of the spokes' axes, m.
    pub spoke_height: f64,
    /// Spoke centres at θ = 0, in the horizontal plane (x, y), m.
    pub spoke_centres: [(f64, f64); 3],
    /// Spoke capsule axes at θ = 0 (unit vectors, from the model's euler angles).
    pub spoke_axes: [Vector3<f64>; 3],
    /// Spoke capsule radius and half-length, m.
    pub spoke_radius: f64,
    /// Half-length of each spoke capsule's segment, m.
    pub spoke_half_length: f64,
    /// Moment of inertia about the hinge, armature included, kg·m².
    pub inertia: f64,
}

/// Everything the simulator needs to know about the robot.
#[derive(Debug, Clone, PartialEq)]
pub struct DClawModel {
    /// The three fingers, in qpos order.
    pub fingers: [FingerModel; 3],
    /// The valve.
    pub valve: ValveModel,
    /// Gravity, m/s².
    pub gravity: Vector3<f64>,
    /// Rotor armature added to each finger joint, kg·m².
    pub armature: f64,
    /// Contact margin: shapes interact from this distance on, m. MuJoCo adds the two geoms'
    /// margins (0.0005 each in the model).
    pub contact_margin: f64,
    /// Joint ranges of the model (wider than the action's limits), rad.
    pub joint_range: [(f64, f64); 3],
    /// Control ranges of the position actuators, rad.
    pub ctrl_range: [(f64, f64); 3],
}

impl DClawModel {
    /// The ROBEL D'Claw with the three-spoke valve.
    // 3.14 and 1.57 are the model file's literal angles, not approximations of π to fix.
    #[allow(clippy::approx_constant)]
    pub fn robel() -> DClawModel {
        // Bodies under the mount at z 0.335, flipped by euler x 3.14 so the fingers hang down.
        let mount = v(0.0, 0.0, 0.335);
        let flip = Rotation3::from_euler_angles(3.14, 0.0, 0.0);
        let base_joint = |pos: Vector3<f64>, yaw: f64| {
            let base = flip * Rotation3::from_euler_angles(0.0, 0.0, yaw);
            let joint_body = base * Rotation3::from_euler_angles(0.0, 0.0, 3.14);
            let position = mount + flip * (pos + Rotation3::from_euler_angles(0.0, 0.0, yaw) * v(0.0, 0.0, 0.01425));
            (joint_body.into_inner(), position)
        };
        let x0_solids = [
            Solid::Box(v(0.0, 0.0, 0.056), v(0.0175, 0.015, 0.024), 0.093),
            Solid::Box(v(0.0, 0.0, 0.026), v(0.0125, 0.0214, 0.003), 0.003),
            Solid::Box(v(0.0, 0.02, 0.013), v(0.011, 0.0012, 0.016), 0.002),
            Solid::Box(v(0.0, -0.02, 0.013), v(0.011, 0.0012, 0.016), 0.002),
            Solid::Box(v(0.0, 0.0, 0.033), v(0.019, 0.014, 0.006), 0.005),
        ];
        let l1_solids = [
            Solid::Box(v(0.0, 0.0, 0.056), v(0.0175, 0.015, 0.024), 0.093),
            Solid::Box(v(0.0, 0.0, 0.026), v(0.0214, 0.0125, 0.003), 0.003),
            Solid::Box(v(0.02, 0.0, 0.013), v(0.0012, 0.011, 0.016), 0.002),
            Solid::Box(v(-0.02, 0.0, 0.013), v(0.0012, 0.011, 0.016), 0.002),
            Solid::Box(v(0.0, 0.0, 0.033), v(0.019, 0.014, 0.006), 0.005),
        ];
        let l2_solids = [
            Solid::Box(v(0.0, 0.0, 0.026), v(0.0214, 0.0125, 0.003), 0.003),
            Solid::Box(v(0.02, 0.0, 0.013), v(0.0012, 0.011, 0.016), 0.002),
            Solid::Box(v(-0.02, 0.0, 0.013), v(0.0012, 0.011, 0.016), 0.002),
            Solid::CapsuleZ(v(0.0, 0.0, 0.053), 0.011, 0.02, 0.018),
            Solid::Box(v(0.0, 0.0, 0.03), v(0.0245, 0.014, 0.003), 0.007),
        ];
        let (x0, l1, l2) = (combine(&x0_solids), combine(&l1_solids), combine(&l2_solids));
        // The same boxes collide (MuJoCo's `phy_metal` and `phy_plastic` geoms).
        let mut boxes = [LinkBox {
            link: 0,
            centre: Vector3::zeros(),
            half: Vector3::zeros(),
            plastic: false,
            radius: 0.0,
        }; 14];
        let all = [&x0_solids[..], &l1_solids[..], &l2_solids[..]];
        for (slot, (link, solid)) in boxes.iter_mut().zip(
            all.iter()
                .enumerate()
                .flat_map(|(link, solids)| solids.iter().map(move |s| (link, s)))
                .filter(|(_, s)| matches!(s, Solid::Box(..))),
        ) {
            if let Solid::Box(centre, half, _) = *solid {
                // The one `phy_plastic` box: the distal link's plate at z 0.03.
                let plastic = link == 2 && half == v(0.0245, 0.014, 0.003);
                *slot = LinkBox {
                    link,
                    centre,
                    half,
                    plastic,
                    radius: half.norm(),
                };
            }
        }
        let tip = (v(0.0, 0.0, 0.033), v(0.0, 0.0, 0.073), 0.011);
        let link_spheres: [(Vector3<f64>, f64); 3] = core::array::from_fn(|link| {
            let mut shapes: Vec<(Vector3<f64>, f64)> = boxes
                .iter()
                .filter(|b| b.link == link)
                .map(|b| (b.centre, b.radius))
                .collect();
            if link == 2 {
                shapes.push(((tip.0 + tip.1) / 2.0, (tip.1 - tip.0).norm() / 2.0 + tip.2));
            }
            let centre = shapes.iter().map(|(c, _)| c).sum::<Vector3<f64>>() / shapes.len() as f64;
            let radius = shapes.iter().map(|(c, r)| (c - centre).norm() + r).fold(0.0, f64::max);
            (centre, radius)
        });
        let link_box_range: [core::ops::Range<usize>; 3] = core::array::from_fn(|link| {
            let first = boxes.iter().position(|b| b.link == link).unwrap_or(0);
            first..first + boxes.iter().filter(|b| b.link == link).count()
        });
        let finger = |pos: Vector3<f64>, yaw: f64| {
            let (base_rotation, base_position) = base_joint(pos, yaw);
            // The housing's box, in the base body (which the finger's first joint hangs from).
            let base = flip * Rotation3::from_euler_angles(0.0, 0.0, yaw);
            let base_box = Obb {
                centre: mount + flip * pos + base * v(0.012, 0.0, 0.014),
                axes: base.into_inner(),
                half: v(0.024, 0.0175, 0.015),
            };
            FingerModel {
                base_rotation,
                base_position,
                link_offsets: [v(0.0, 0.0, 0.0675), v(0.0, 0.0, 0.068)],
                axes: [Vector3::y(), Vector3::x(), Vector3::x()],
                links: [x0, l1, l2],
                tip,
                tip_site: v(0.0, 0.0, 0.076),
                boxes,
                link_box_range: link_box_range.clone(),
                link_spheres,
                base_box,
            }
        };
        // Valve body: object 0.0001 + base 0.01 + 0.038; spokes 0.054 higher; body yaw −1.57.
        let yaw = Rotation3::from_euler_angles(0.0, 0.0, -1.57);
        let spoke = |x: f64, y: f64| {
            let c = yaw * v(x, y, 0.0);
            (c.x, c.y)
        };
        let spoke_centres = [spoke(0.0, 0.038), spoke(-0.034, -0.019), spoke(0.034, -0.019)];
        // Capsule axes: MuJoCo's intrinsic x-y-z euler (1.57, β, 0) applied to the capsule's z,
        // then the body's yaw.
        let axis = |beta: f64| {
            (yaw * Rotation3::from_axis_angle(&Vector3::x_axis(), 1.57)
                * Rotation3::from_axis_angle(&Vector3::y_axis(), beta))
                * Vector3::z()
        };
        let spoke_axes = [axis(0.0), axis(2.0944), axis(4.1887)];
        // Spokes: three capsules r 0.021, half-length 0.035 (density 1000: 0.136 kg each), hub
        // cylinder r 0.02, half-height 0.0275 (0.069 kg); plus armature 0.001.
        let rho = 1000.0;
        let (r, h) = (0.021f64, 0.035f64);
        let vc = std::f64::consts::PI * r * r * 2.0 * h;
        let vs = 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
        let (mc, ms) = (rho * vc, rho * vs);
        // About a vertical axis through the spoke centre (the capsule lies horizontally).
        let own = mc * ((2.0 * h).powi(2) / 12.0 + r * r / 4.0) + ms * (0.4 * r * r + h * h + 3.0 * h * r / 4.0);
        let spoke_inertia: f64 = spoke_centres
            .iter()
            .map(|(x, y)| own + (mc + ms) * (x * x + y * y))
            .sum();
        let hub_mass = rho * std::f64::consts::PI * 0.02f64.powi(2) * 0.055;
        let inertia = spoke_inertia + hub_mass * 0.02f64.powi(2) / 2.0 + 0.001;
        DClawModel {
            fingers: [
                finger(v(0.03, -0.052, 0.003), 0.52),
                finger(v(0.03, 0.052, 0.003), 2.6),
                finger(v(-0.06, 0.0, 0.003), -1.57),
            ],
            valve: ValveModel {
                spoke_height: 0.0001 + 0.01 + 0.038 + 0.054,
                spoke_centres,
                spoke_axes,
                spoke_radius: r,
                spoke_half_length: h,
                inertia,
            },
            gravity: v(0.0, 0.0, -9.81),
            armature: 0.001,
            contact_margin: 0.001,
            joint_range: [(-0.45, 1.35), (-2.0, 2.0), (-2.0, 2.0)],
            ctrl_range: [(-0.48, 0.48), (-1.57, 1.57), (-1.57, 1.57)],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn masses_match_the_robot_doc() {
        let m = DClawModel::robel();
        let masses: Vec<f64> = m.fingers[0].links.iter().map(|l| l.mass).collect();
        for (got, want) in masses.iter().zip([0.105, 0.105, 0.032]) {
            assert!((got - want).abs() < 1e-9, "{got} vs {want}");
        }
        // About 0.48 kg of valve with Izz about 0.001 (before armature).
        assert!((m.valve.inertia - 0.001 - 0.0008).abs() < 0.0003, "{}", m.valve.inertia);
        assert!((m.valve.spoke_height - 0.1021).abs() < 1e-9);
    }

    #[test]
    fn fingers_hang_down_around_the_valve() {
        let m = DClawModel::robel();
        for f in &m.fingers {
            // Base joints 0.06 m from the axis, just under the plate.
            let r = (f.base_position.x.powi(2) + f.base_position.y.powi(2)).sqrt();
            assert!((r - 0.06).abs() < 1e-3, "{r}");
            assert!((f.base_position.z - (0.335 - 0.003 - 0.01425)).abs() < 1e-4);
            // Links point down (body z is world −z).
            assert!((f.base_rotation * Vector3::z()).z < -0.99);
        }
        // The marked spoke lies along +x at θ = 0.
        let (x, y) = m.valve.spoke_centres[0];
        assert!(x > 0.037 && y.abs() < 1e-3, "({x}, {y})");
    }
}
