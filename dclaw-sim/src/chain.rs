//! Kinematics and inverse dynamics of one three-joint finger, in world coordinates.
//!
//! Three bodies in series need nothing more general: forward kinematics, recursive
//! Newton–Euler for the bias forces (gravity, Coriolis, centrifugal), and the mass matrix
//! from the bodies' Jacobians.

use nalgebra::{Matrix3, Rotation3, Unit, Vector3};

use crate::geometry::Obb;
use crate::model::{FingerModel, LinkBox};

/// A finger's pose: per body, its joint's origin and axis, its rotation, and its centre of
/// mass and inertia in world coordinates.
#[derive(Debug, Clone, Copy)]
pub struct FingerPose {
    /// Joint origins (body frame origins), world.
    pub origin: [Vector3<f64>; 3],
    /// Joint axes, world.
    pub axis: [Vector3<f64>; 3],
    /// Body rotations, world.
    pub rotation: [Matrix3<f64>; 3],
    /// Centres of mass, world.
    pub com: [Vector3<f64>; 3],
    /// Inertias about the centres of mass, world.
    pub inertia: [Matrix3<f64>; 3],
}

fn rot(axis: &Vector3<f64>, angle: f64) -> Matrix3<f64> {
    Rotation3::from_axis_angle(&Unit::new_unchecked(*axis), angle).into_inner()
}

impl FingerPose {
    /// Forward kinematics at joint angles `q`.
    pub fn at(f: &FingerModel, q: &[f64; 3]) -> FingerPose {
        Self::at_offset(f, q, &Vector3::zeros())
    }

    /// Forward kinematics at joint angles `q` with the claw's mount displaced by `offset`.
    pub fn at_offset(f: &FingerModel, q: &[f64; 3], offset: &Vector3<f64>) -> FingerPose {
        let mut origin = [f.base_position + offset; 3];
        let mut rotation = [Matrix3::identity(); 3];
        let mut axis = [Vector3::zeros(); 3];
        let mut parent = f.base_rotation;
        for i in 0..3 {
            if i > 0 {
                origin[i] = origin[i - 1] + rotation[i - 1] * f.link_offsets[i - 1];
                parent = rotation[i - 1];
            }
            // The axis is fixed in the body frame, so the parent's rotation carries it.
            axis[i] = parent * f.axes[i];
            rotation[i] = parent * rot(&f.axes[i], q[i]);
        }
        let com = core::array::from_fn(|i| origin[i] + rotation[i] * f.links[i].com);
        let inertia = core::array::from_fn(|i| rotation[i] * f.links[i].inertia * rotation[i].transpose());
        FingerPose {
            origin,
            axis,
            rotation,
            com,
            inertia,
        }
    }

    /// A point fixed in body `b`, given in that body's frame, in world coordinates.
    pub fn point(&self, b: usize, local: &Vector3<f64>) -> Vector3<f64> {
        self.origin[b] + self.rotation[b] * local
    }

    /// A link's collision box in the world.
    pub fn box_in_world(&self, b: &LinkBox) -> Obb {
        Obb {
            centre: self.point(b.link, &b.centre),
            axes: self.rotation[b.link],
            half: b.half,
        }
    }

    /// Joint torques that a force `force` at world point `at` on body `b` produces.
    pub fn torques_from(&self, b: usize, at: &Vector3<f64>, force: &Vector3<f64>) -> [f64; 3] {
        core::array::from_fn(|i| {
            if i <= b {
                self.axis[i].cross(&(at - self.origin[i])).dot(force)
            } else {
                0.0
            }
        })
    }

    /// World velocity of a point `at` on body `b` for joint velocities `qd`.
    pub fn point_velocity(&self, b: usize, at: &Vector3<f64>, qd: &[f64; 3]) -> Vector3<f64> {
        (0..=b)
            .map(|i| self.axis[i].cross(&(at - self.origin[i])) * qd[i])
            .sum()
    }

    /// Recursive Newton–Euler: the joint torques that produce accelerations `qdd` at velocities
    /// `qd`, with the base accelerating at `base_accel` (pass −gravity to include gravity).
    pub fn inverse_dynamics(
        &self,
        f: &FingerModel,
        qd: &[f64; 3],
        qdd: &[f64; 3],
        base_accel: &Vector3<f64>,
    ) -> [f64; 3] {
        let mut force = [Vector3::zeros(); 3];
        let mut moment = [Vector3::zeros(); 3];
        let (mut w, mut dw, mut a) = (Vector3::zeros(), Vector3::zeros(), *base_accel);
        for i in 0..3 {
            if i > 0 {
                let d = self.origin[i] - self.origin[i - 1];
                a += dw.cross(&d) + w.cross(&w.cross(&d));
            }
            let z = self.axis[i];
            dw += z * qdd[i] + w.cross(&(z * qd[i]));
            w += z * qd[i];
            let c = self.com[i] - self.origin[i];
            let ac = a + dw.cross(&c) + w.cross(&w.cross(&c));
            force[i] = ac * f.links[i].mass;
            moment[i] = self.inertia[i] * dw + w.cross(&(self.inertia[i] * w));
        }
        let mut tau = [0.0; 3];
        let (mut fc, mut nc) = (Vector3::zeros(), Vector3::zeros());
        for i in (0..3).rev() {
            let mut n = moment[i] + (self.com[i] - self.origin[i]).cross(&force[i]);
            if i < 2 {
                n += nc + (self.origin[i + 1] - self.origin[i]).cross(&fc);
            }
            fc += force[i];
            nc = n;
            tau[i] = n.dot(&self.axis[i]);
        }
        tau
    }

    /// The joint-space mass matrix (rotor armature not included), body by body:
    /// `M = Σ_k m_k J_v,kᵀ J_v,k + J_ω,kᵀ I_k J_ω,k` with body k's centre-of-mass Jacobian
    /// (columns `z_i × (c_k − o_i)` and `z_i` for the joints at or above it). A third of the
    /// work of three inverse-dynamics passes, one per column, and it is symmetric by
    /// construction.
    pub fn mass_matrix(&self, f: &FingerModel) -> Matrix3<f64> {
        let mut m = Matrix3::zeros();
        for k in 0..3 {
            let jv: [Vector3<f64>; 3] = core::array::from_fn(|i| self.axis[i].cross(&(self.com[k] - self.origin[i])));
            let iz: [Vector3<f64>; 3] = core::array::from_fn(|i| self.inertia[k] * self.axis[i]);
            for i in 0..=k {
                for j in 0..=i {
                    let v = f.links[k].mass * jv[i].dot(&jv[j]) + self.axis[i].dot(&iz[j]);
                    m[(i, j)] += v;
                    if i != j {
                        m[(j, i)] += v;
                    }
                }
            }
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::DClawModel;

    #[test]
    fn mass_matrix_is_symmetric_positive_and_matches_energy() {
        let m = DClawModel::robel();
        let f = &m.fingers[1];
        let q = [0.2, -0.7, 0.9];
        let pose = FingerPose::at(f, &q);
        let mm = pose.mass_matrix(f);
        assert!((mm - mm.transpose()).norm() < 1e-12);
        assert!(mm.cholesky().is_some());
        // Kinetic energy ½ q̇ᵀ M q̇ equals the sum over bodies of ½ m v² + ½ ωᵀ I ω.
        let qd = [0.3, -1.1, 2.0];
        let qv = Vector3::from(qd);
        let e_matrix = 0.5 * qv.dot(&(mm * qv));
        let mut e_bodies = 0.0;
        let mut w = Vector3::zeros();
        for b in 0..3 {
            w += pose.axis[b] * qd[b];
            let v = pose.point_velocity(b, &pose.com[b], &qd);
            e_bodies += 0.5 * f.links[b].mass * v.dot(&v) + 0.5 * w.dot(&(pose.inertia[b] * w));
        }
        assert!((e_matrix - e_bodies).abs() < 1e-12, "{e_matrix} vs {e_bodies}");
    }

    /// Without velocity or gravity, inverse dynamics of a unit acceleration is a column of M.
    #[test]
    fn mass_matrix_columns_are_inverse_dynamics_of_unit_accelerations() {
        let m = DClawModel::robel();
        for (f, q) in m
            .fingers
            .iter()
            .zip([[0.3, -0.2, 1.1], [-0.4, 0.9, -1.3], [0.0, -1.0, 0.5]])
        {
            let pose = FingerPose::at(f, &q);
            let mm = pose.mass_matrix(f);
            for j in 0..3 {
                let mut e = [0.0; 3];
                e[j] = 1.0;
                let col = pose.inverse_dynamics(f, &[0.0; 3], &e, &Vector3::zeros());
                for i in 0..3 {
                    assert!(
                        (mm[(i, j)] - col[i]).abs() < 1e-14,
                        "({i}, {j}): {} vs {}",
                        mm[(i, j)],
                        col[i]
                    );
                }
            }
        }
    }

    #[test]
    fn gravity_torque_is_the_gradient_of_potential_energy() {
        let m = DClawModel::robel();
        let f = &m.fingers[0];
        let q = [0.1, -0.9, 0.8];
        let g = -m.gravity;
        let tau = FingerPose::at(f, &q).inverse_dynamics(f, &[0.0; 3], &[0.0; 3], &g);
        let potential = |q: &[f64; 3]| {
            let p = FingerPose::at(f, q);
            (0..3).map(|b| -f.links[b].mass * m.gravity.dot(&p.com[b])).sum::<f64>()
        };
        for j in 0..3 {
            let (mut a, mut b) = (q, q);
            a[j] += 1e-6;
            b[j] -= 1e-6;
            let grad = (potential(&a) - potential(&b)) / 2e-6;
            assert!((tau[j] - grad).abs() < 1e-7, "joint {j}: {} vs {grad}", tau[j]);
        }
    }

    #[test]
    fn tip_hangs_below_the_plate() {
        let m = DClawModel::robel();
        for f in &m.fingers {
            let p = FingerPose::at(f, &[0.0; 3]);
            let tip = p.point(2, &f.tip_site);
            // Straight down: 0.0675 + 0.068 + 0.076 below the base joint.
            assert!((f.base_position.z - tip.z - 0.2115).abs() < 1e-4, "{}", tip.z);
        }
    }
}
