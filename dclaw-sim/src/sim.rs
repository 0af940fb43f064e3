//! The physics step: three fingers and a valve, position servos, soft contacts.
//!
//! Integration follows MuJoCo's default Euler scheme, semi-implicit and implicit in joint
//! damping: v ← v + h·(M + hD)⁻¹·(τ − D·v), then q ← q + h·v. Contacts, joint limits and
//! friction losses are MuJoCo's soft constraints with its default impedance (solref 0.02 s /
//! damping ratio 1, solimp 0.9–0.95, `a_ref = k·d·δ − b·v`), solved by [`crate::solver`].
//!
//! The collision geoms are the model's: the fingertip capsules against the valve's spoke
//! capsules and against each other, and the links' boxes (brackets, servo housings) against
//! the other fingers' links and against the housing each finger hangs from. Each contact has
//! a normal, two sliding and one torsional friction row (`condim 4`). Sliding friction is the
//! larger of the two geoms': 0.2 for the plastic tips, spokes and distal plates, MuJoCo's
//! default 1 for the metal the ROBEL model gives none.

use nalgebra::{Matrix3, Rotation3, Vector3};

use crate::chain::FingerPose;
use crate::geometry::{box_box, capsule_box, capsule_capsule, Obb, Touch, Touches};
use crate::model::DClawModel;
use crate::solver::{self, Constraint, ForceSet, JacobianRow, MassMatrix, NV, VALVE};

/// MuJoCo's default constraint reference: time constant 0.02 s, damping ratio 1.
const TIME_CONSTANT: f64 = 0.02;
/// Impedance at zero and at full (`IMP_WIDTH`) violation.
const IMP_MIN: f64 = 0.9;
const IMP_MAX: f64 = 0.95;
const IMP_WIDTH: f64 = 0.001;
/// Torsional friction of every contact (the model's `friction=".2 0.005"` for plastic, MuJoCo's
/// default `1 0.005` for metal).
const TORSIONAL_FRICTION: f64 = 0.005;
/// Sliding friction where metal is involved: MuJoCo's default, since `phy_metal` sets none,
/// and a contact takes the larger of its two geoms' coefficients.
const METAL_FRICTION: f64 = 1.0;

/// The dynamics parameters that domain randomisation varies.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    /// Finger joint damping, N·m·s/rad.
    pub joint_damping: [f64; 9],
    /// Finger joint friction loss, N·m.
    pub joint_friction: [f64; 9],
    /// Valve hinge damping, N·m·s/rad.
    pub valve_damping: f64,
    /// Valve hinge friction loss, N·m.
    pub valve_friction: f64,
    /// Position-servo gains, N·m/rad.
    pub kp: [f64; 9],
    /// Sliding friction between fingertips and the valve.
    pub tip_friction: f64,
    /// Offset of the claw's mount from nominal, m.
    pub mount_offset: Vector3<f64>,
}

impl Default for Params {
    /// ROBEL's nominal values.
    fn default() -> Self {
        Params {
            joint_damping: [0.1; 9],
            joint_friction: [0.0; 9],
            valve_damping: 0.1,
            valve_friction: 0.0,
            kp: [2.0; 9],
            tip_friction: 0.2,
            mount_offset: Vector3::zeros(),
        }
    }
}

/// A contact found by the last step, for rendering and tests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactPoint {
    /// World position.
    pub at: Vector3<f64>,
    /// Normal force, N.
    pub normal_force: f64,
    /// Magnitude of the friction force, N.
    pub friction_force: f64,
}

/// The simulated claw and valve.
#[derive(Debug, Clone)]
pub struct Sim {
    model: DClawModel,
    params: Params,
    /// Physics step, s.
    pub dt: f64,
    q: [f64; 9],
    qd: [f64; 9],
    valve: f64,
    valve_vel: f64,
    ctrl: [f64; 9],
    /// Motor torques applied on top of (or, with kp = 0, instead of) the position servos.
    external: [f64; 10],
    contacts: Vec<ContactPoint>,
    constraints: Vec<Constraint>,
    /// Translational inverse inertia of each link at the reference pose (MuJoCo's
    /// `body_invweight0`), for the contact regulariser.
    link_invweight: [[f64; 3]; 3],
    /// Inverse joint inertia at the reference pose (`dof_invweight0`).
    dof_invweight: [f64; 9],
    /// The last step's constrained accelerations: where the next solve starts.
    acceleration: [f64; NV],
}

/// MuJoCo's impedance curve (solimp 0.9, 0.95, 0.001, midpoint 0.5, power 2).
fn impedance(violation: f64) -> f64 {
    let x = (violation / IMP_WIDTH).clamp(0.0, 1.0);
    let y = if x < 0.5 {
        2.0 * x * x
    } else {
        1.0 - 2.0 * (1.0 - x) * (1.0 - x)
    };
    IMP_MIN + (IMP_MAX - IMP_MIN) * y
}

/// The reference acceleration's gains, `a_ref = −b·v + k·d(r)·r`, with MuJoCo's
/// `k = 1/(dmax²·tc²·ζ²)` and `b = 2/(dmax·tc)`.
fn reference_gains() -> (f64, f64) {
    (
        1.0 / (IMP_MAX * IMP_MAX * TIME_CONSTANT * TIME_CONSTANT),
        2.0 / (IMP_MAX * TIME_CONSTANT),
    )
}

fn regulariser(d: f64, approx_inv_mass: f64) -> f64 {
    ((1.0 - d) / d * approx_inv_mass).max(1e-15)
}

/// A body a contact acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Body {
    /// Link `link` (0 at the base) of finger `finger`.
    Link { finger: usize, link: usize },
    /// The valve.
    Valve,
    /// Something fixed to the world (the claw's frame).
    Fixed,
}

impl Sim {
    /// A simulator at rest with the fingers at `q` and the valve at `valve`.
    pub fn new(model: DClawModel, params: Params, dt: f64) -> Sim {
        let mut link_invweight = [[0.0; 3]; 3];
        let mut dof_invweight = [0.0; 9];
        for (f, finger) in model.fingers.iter().enumerate() {
            let pose = FingerPose::at(finger, &[0.0; 3]);
            let mut m = pose.mass_matrix(finger);
            for i in 0..3 {
                m[(i, i)] += model.armature;
            }
            let minv = m.try_inverse().unwrap_or_else(Matrix3::zeros);
            for (b, w) in link_invweight[f].iter_mut().enumerate() {
                let jac = Matrix3::from_columns(&core::array::from_fn::<_, 3, _>(|i| {
                    if i <= b {
                        pose.axis[i].cross(&(pose.com[b] - pose.origin[i]))
                    } else {
                        Vector3::zeros()
                    }
                }));
                *w = (jac * minv * jac.transpose()).trace() / 3.0;
            }
            for i in 0..3 {
                dof_invweight[3 * f + i] = minv[(i, i)];
            }
        }
        Sim {
            link_invweight,
            dof_invweight,
            model,
            params,
            dt,
            q: [0.0; 9],
            qd: [0.0; 9],
            valve: 0.0,
            valve_vel: 0.0,
            ctrl: [0.0; 9],
            external: [0.0; 10],
            contacts: Vec::new(),
            constraints: Vec::new(),
            acceleration: [0.0; NV],
        }
    }

    /// Puts the claw at `q` and the valve at `valve`, at rest, with the servos holding `q`.
    pub fn reset(&mut self, q: [f64; 9], valve: f64) {
        self.q = q;
        self.qd = [0.0; 9];
        self.valve = valve;
        self.valve_vel = 0.0;
        self.set_ctrl(q);
        self.contacts.clear();
        // The solve's warm start is history too: an episode must not depend on the last one.
        self.acceleration = [0.0; NV];
    }

    /// The dynamics parameters.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// Replaces the dynamics parameters (domain randomisation at reset).
    pub fn set_params(&mut self, params: Params) {
        self.params = params;
    }

    /// The model.
    pub fn model(&self) -> &DClawModel {
        &self.model
    }

    /// Servo targets, clamped to the actuators' control ranges.
    pub fn set_ctrl(&mut self, ctrl: [f64; 9]) {
        for (i, c) in ctrl.iter().enumerate() {
            let (lo, hi) = self.model.ctrl_range[i % 3];
            self.ctrl[i] = c.clamp(lo, hi);
        }
    }

    /// Motor torques on the nine joints and the valve, N·m, added every step until changed.
    /// With the servo gains set to zero this turns the simulator into a torque-driven plant,
    /// which is how the HIL harness's own servo model drives it.
    pub fn set_external_torque(&mut self, torque: [f64; 10]) {
        self.external = torque;
    }

    /// Finger joint angles, rad.
    pub fn joints(&self) -> [f64; 9] {
        self.q
    }

    /// Finger joint velocities, rad/s.
    pub fn joint_velocities(&self) -> [f64; 9] {
        self.qd
    }

    /// Valve angle, rad, unwrapped (it counts turns).
    pub fn valve(&self) -> f64 {
        self.valve
    }

    /// Valve angular velocity, rad/s.
    pub fn valve_velocity(&self) -> f64 {
        self.valve_vel
    }

    /// Contacts found in the last step.
    pub fn contacts(&self) -> &[ContactPoint] {
        &self.contacts
    }

    /// Whether every state variable is finite and within sane bounds.
    pub fn is_sane(&self) -> bool {
        self.q.iter().chain(&self.qd).all(|x| x.is_finite() && x.abs() < 1e3)
            && self.valve.is_finite()
            && self.valve_vel.is_finite()
            && self.valve_vel.abs() < 1e3
    }

    fn pose(&self, f: usize) -> FingerPose {
        let q = [self.q[3 * f], self.q[3 * f + 1], self.q[3 * f + 2]];
        FingerPose::at_offset(&self.model.fingers[f], &q, &self.params.mount_offset)
    }

    /// World segment of spoke `k` at the current valve angle.
    pub fn spoke(&self, k: usize) -> (Vector3<f64>, Vector3<f64>) {
        let v = &self.model.valve;
        let (x, y) = v.spoke_centres[k];
        let rot = Rotation3::from_euler_angles(0.0, 0.0, self.valve);
        let c = rot * Vector3::new(x, y, v.spoke_height);
        let u = rot * v.spoke_axes[k];
        (c - u * v.spoke_half_length, c + u * v.spoke_half_length)
    }

    /// World fingertip sites.
    pub fn tips(&self) -> [Vector3<f64>; 3] {
        core::array::from_fn(|f| self.pose(f).point(2, &self.model.fingers[f].tip_site))
    }

    /// One physics step of `dt`.
    pub fn step(&mut self) {
        let h = self.dt;
        let poses: [FingerPose; 3] = core::array::from_fn(|f| self.pose(f));
        let gravity_up = -self.model.gravity;
        // Constraint forces are solved with the plain mass matrix (armature included); the
        // velocity update then applies all forces through M + hD, as MuJoCo's Euler does.
        let mut mass = MassMatrix {
            fingers: [Matrix3::zeros(); 3],
            valve: self.model.valve.inertia,
        };
        let mut damped_inv = [Matrix3::zeros(); 3];
        let mut tau_free = [Vector3::zeros(); 3];
        let mut a0 = [0.0f64; NV];
        for f in 0..3 {
            let finger = &self.model.fingers[f];
            let j = 3 * f;
            let qd = [self.qd[j], self.qd[j + 1], self.qd[j + 2]];
            let mut m = poses[f].mass_matrix(finger);
            for i in 0..3 {
                m[(i, i)] += self.model.armature;
            }
            mass.fingers[f] = m;
            for i in 0..3 {
                m[(i, i)] += h * self.params.joint_damping[j + i];
            }
            damped_inv[f] = m.try_inverse().unwrap_or_else(Matrix3::zeros);
            let bias = poses[f].inverse_dynamics(finger, &qd, &[0.0; 3], &gravity_up);
            tau_free[f] = Vector3::from_fn(|i, _| {
                self.params.kp[j + i] * (self.ctrl[j + i] - self.q[j + i]) + self.external[j + i]
                    - bias[i]
                    - self.params.joint_damping[j + i] * qd[i]
            });
            let a = mass.fingers[f].try_inverse().unwrap_or_else(Matrix3::zeros) * tau_free[f];
            a0[j..j + 3].copy_from_slice(a.as_slice());
        }
        let valve_tau_free = self.external[9] - self.params.valve_damping * self.valve_vel;
        a0[VALVE] = valve_tau_free / mass.valve;

        let mut constraints = std::mem::take(&mut self.constraints);
        self.collect_constraints(&poses, &mut constraints);
        self.acceleration = solver::solve(&mass, &a0, &self.acceleration, &mut constraints);
        // Generalised constraint forces Jᵀf.
        let mut gen = [0.0f64; NV];
        for c in &constraints {
            for i in 0..c.rows {
                for (g, j) in gen.iter_mut().zip(&c.jacobian[i]) {
                    *g += j * c.force[i];
                }
            }
        }
        for (c, p) in constraints.iter().zip(self.contacts.iter_mut()) {
            p.normal_force = c.force[0];
            p.friction_force = (c.force[1] * c.force[1] + c.force[2] * c.force[2]).sqrt();
        }
        self.constraints = constraints;

        for f in 0..3 {
            let a = damped_inv[f] * (tau_free[f] + Vector3::new(gen[3 * f], gen[3 * f + 1], gen[3 * f + 2]));
            for i in 0..3 {
                let j = 3 * f + i;
                self.qd[j] += h * a[i];
                self.q[j] += h * self.qd[j];
            }
        }
        let valve_acc = (valve_tau_free + gen[VALVE]) / (mass.valve + h * self.params.valve_damping);
        self.valve_vel += h * valve_acc;
        self.valve += h * self.valve_vel;
    }

    /// The Jacobian of a world point `at` fixed to `body`, along `dir`: linear if `angular`
    /// is false, else of the body's angular velocity about `dir`.
    fn body_jacobian(
        poses: &[FingerPose; 3],
        body: Body,
        at: &Vector3<f64>,
        dir: &Vector3<f64>,
        angular: bool,
    ) -> JacobianRow {
        let mut row = [0.0; NV];
        match body {
            Body::Link { finger, link } => {
                let pose = &poses[finger];
                for i in 0..=link {
                    row[3 * finger + i] = if angular {
                        pose.axis[i].dot(dir)
                    } else {
                        pose.axis[i].cross(&(at - pose.origin[i])).dot(dir)
                    };
                }
            }
            Body::Valve => {
                row[VALVE] = if angular {
                    dir.z
                } else {
                    Vector3::z().cross(at).dot(dir)
                };
            }
            Body::Fixed => {}
        }
        row
    }

    fn invweight(&self, body: Body) -> f64 {
        match body {
            Body::Link { finger, link } => self.link_invweight[finger][link],
            // The valve's centre of mass is on its axis, and fixed bodies do not move.
            Body::Valve | Body::Fixed => 0.0,
        }
    }

    /// A contact between bodies `a` and `b` at `at`, with unit normal `n` pointing from `b`
    /// to `a` and signed surface distance `dist`, as MuJoCo builds it: normal, two sliding
    /// and one torsional row in an elliptic cone, impedance from the penetration past the
    /// margin, regularisers from the bodies' reference inverse inertias.
    #[allow(clippy::too_many_arguments)]
    fn push_contact(
        &self,
        out: &mut Vec<Constraint>,
        contacts: &mut Vec<ContactPoint>,
        poses: &[FingerPose; 3],
        a: Body,
        b: Body,
        touch: &Touch,
        metal: bool,
    ) {
        let Touch { at, normal: n, dist } = *touch;
        let (k, bd) = reference_gains();
        let helper = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        let t1 = n.cross(&helper).normalize();
        let t2 = n.cross(&t1);
        let mu = if metal {
            METAL_FRICTION
        } else {
            self.params.tip_friction
        };
        let mut c = Constraint::new(ForceSet::Contact { mu }, 4);
        let vel = self.velocity();
        for (i, (dir, angular)) in [(n, false), (t1, false), (t2, false), (n, true)]
            .into_iter()
            .enumerate()
        {
            let ja = Self::body_jacobian(poses, a, &at, &dir, angular);
            let jb = Self::body_jacobian(poses, b, &at, &dir, angular);
            c.jacobian[i] = core::array::from_fn(|j| ja[j] - jb[j]);
            let v: f64 = c.jacobian[i].iter().zip(&vel).map(|(j, v)| j * v).sum();
            c.a_ref[i] = -bd * v;
        }
        let violation = self.model.contact_margin - dist;
        let d = impedance(violation);
        c.a_ref[0] += k * d * violation;
        let r = regulariser(d, self.invweight(a) + self.invweight(b));
        // MuJoCo's elliptic cones: friction rows share the normal's regulariser (impratio 1),
        // the torsional row's is scaled so that R·μ² is the same on every friction row.
        c.r = [r, r, r, r * (mu / TORSIONAL_FRICTION).powi(2)];
        out.push(c);
        contacts.push(ContactPoint {
            at,
            normal_force: 0.0,
            friction_force: 0.0,
        });
    }

    fn velocity(&self) -> [f64; NV] {
        let mut v = [0.0; NV];
        v[..9].copy_from_slice(&self.qd);
        v[VALVE] = self.valve_vel;
        v
    }

    /// Contacts of the links' boxes: between fingers (box on box, fingertip on box), and of
    /// each finger's first two links with the servo housing it hangs from. MuJoCo collides
    /// those too: the housing is welded to the world, which its parent-child filter exempts.
    fn collect_box_contacts(
        &self,
        poses: &[FingerPose; 3],
        tips: &[(Vector3<f64>, Vector3<f64>, f64); 3],
        out: &mut Vec<Constraint>,
        contacts: &mut Vec<ContactPoint>,
    ) {
        let margin = self.model.contact_margin;
        let spheres: [[(Vector3<f64>, f64); 3]; 3] = core::array::from_fn(|f| {
            core::array::from_fn(|l| {
                let (c, r) = self.model.fingers[f].link_spheres[l];
                (poses[f].point(l, &c), r)
            })
        });
        let near = |a: &(Vector3<f64>, f64), b: &(Vector3<f64>, f64)| (a.0 - b.0).norm() < a.1 + b.1 + margin;
        let housings: [Obb; 3] = core::array::from_fn(|f| {
            let mut h = self.model.fingers[f].base_box;
            h.centre += self.params.mount_offset;
            h
        });
        let any_near = (0..3).any(|f| {
            (f + 1..3).any(|g| (0..3).any(|lf| (0..3).any(|lg| near(&spheres[f][lf], &spheres[g][lg]))))
                || (0..2).any(|l| near(&spheres[f][l], &(housings[f].centre, housings[f].radius())))
        });
        if !any_near {
            return;
        }
        // Box centres in the world; a box's axes are its link's, built into a box only for
        // pairs whose bounding spheres meet.
        let mut centres = [[Vector3::zeros(); 14]; 3];
        for (f, row) in centres.iter_mut().enumerate() {
            for (c, b) in row.iter_mut().zip(&self.model.fingers[f].boxes) {
                *c = poses[f].point(b.link, &b.centre);
            }
        }
        let obb = |f: usize, i: usize| poses[f].box_in_world(&self.model.fingers[f].boxes[i]);
        let range = |f: usize, link: usize| self.model.fingers[f].link_box_range[link].clone();
        // A fingertip against box `i` of finger `owner`.
        let capsule_against = |tip: &(Vector3<f64>, Vector3<f64>, f64), owner: usize, i: usize| {
            let c = (tip.0 + tip.1) / 2.0;
            let r = (tip.1 - tip.0).norm() / 2.0 + tip.2;
            if (c - centres[owner][i]).norm() < r + self.model.fingers[owner].boxes[i].radius + margin {
                capsule_box(&tip.0, &tip.1, tip.2, &obb(owner, i), margin)
            } else {
                Touches::default()
            }
        };
        let mut keep = |a: Body, b: Body, touches: Touches, metal: bool| {
            for t in touches.iter() {
                self.push_contact(out, contacts, poses, a, b, t, metal);
            }
        };
        for f in 0..3 {
            for g in f + 1..3 {
                for lf in 0..3 {
                    for lg in 0..3 {
                        if !near(&spheres[f][lf], &spheres[g][lg]) {
                            continue;
                        }
                        let (bf, bg) = (Body::Link { finger: f, link: lf }, Body::Link { finger: g, link: lg });
                        let (boxes_f, boxes_g) = (&self.model.fingers[f].boxes, &self.model.fingers[g].boxes);
                        for i in range(f, lf) {
                            for j in range(g, lg) {
                                let reach = boxes_f[i].radius + boxes_g[j].radius + margin;
                                if (centres[f][i] - centres[g][j]).norm_squared() < reach * reach {
                                    let metal = !(boxes_f[i].plastic && boxes_g[j].plastic);
                                    keep(bf, bg, box_box(&obb(f, i), &obb(g, j), margin), metal);
                                }
                            }
                        }
                        // Fingertip capsules against the other finger's boxes, either way round.
                        for (tip_finger, tip_link, tip_body, owner, link, body) in
                            [(f, lf, bf, g, lg, bg), (g, lg, bg, f, lf, bf)]
                        {
                            if tip_link == 2 {
                                for i in range(owner, link) {
                                    let plastic = self.model.fingers[owner].boxes[i].plastic;
                                    keep(tip_body, body, capsule_against(&tips[tip_finger], owner, i), !plastic);
                                }
                            }
                        }
                    }
                }
            }
            let housing = &housings[f];
            let housing_sphere = (housing.centre, housing.radius());
            for (link, sphere) in spheres[f].iter().enumerate().take(2) {
                if !near(sphere, &housing_sphere) {
                    continue;
                }
                // The first links hang from their housing, so its bounding sphere always
                // meets theirs: bound each box by its distance to the housing itself.
                for i in range(f, link) {
                    let r = self.model.fingers[f].boxes[i].radius;
                    if housing.distance(&centres[f][i]) < r + margin {
                        keep(
                            Body::Link { finger: f, link },
                            Body::Fixed,
                            box_box(&obb(f, i), housing, margin),
                            true,
                        );
                    }
                }
            }
        }
    }

    /// Finds contacts, active joint limits and friction losses, and builds their rows.
    fn collect_constraints(&mut self, poses: &[FingerPose; 3], out: &mut Vec<Constraint>) {
        out.clear();
        let mut contacts = std::mem::take(&mut self.contacts);
        contacts.clear();
        let (k, b) = reference_gains();
        let margin = self.model.contact_margin;
        let tips: [(Vector3<f64>, Vector3<f64>, f64); 3] = core::array::from_fn(|f| {
            let (a, c, r) = self.model.fingers[f].tip;
            (poses[f].point(2, &a), poses[f].point(2, &c), r)
        });
        let spokes: [(Vector3<f64>, Vector3<f64>); 3] = core::array::from_fn(|s| self.spoke(s));
        for f in 0..3 {
            let (ta, tb, tr) = tips[f];
            let tip = Body::Link { finger: f, link: 2 };
            for (sa, sb) in &spokes {
                if let Some(t) = capsule_capsule(&ta, &tb, tr, sa, sb, self.model.valve.spoke_radius, margin) {
                    self.push_contact(out, &mut contacts, poses, tip, Body::Valve, &t, false);
                }
            }
            for (g, &(oa, ob, or)) in tips.iter().enumerate().skip(f + 1) {
                if let Some(t) = capsule_capsule(&ta, &tb, tr, &oa, &ob, or, margin) {
                    self.push_contact(
                        out,
                        &mut contacts,
                        poses,
                        tip,
                        Body::Link { finger: g, link: 2 },
                        &t,
                        false,
                    );
                }
            }
        }
        self.collect_box_contacts(poses, &tips, out, &mut contacts);
        self.contacts = contacts;
        // Joint limits of the model (one-sided), and friction losses.
        for f in 0..3 {
            for i in 0..3 {
                let j = 3 * f + i;
                let (lo, hi) = self.model.joint_range[i];
                for (violation, sign) in [(lo - self.q[j], 1.0), (self.q[j] - hi, -1.0)] {
                    if violation > 0.0 {
                        let mut c = Constraint::new(ForceSet::Limit, 1);
                        c.jacobian[0][j] = sign;
                        let d = impedance(violation);
                        c.r[0] = regulariser(d, self.dof_invweight[j]);
                        c.a_ref[0] = k * d * violation - b * sign * self.qd[j];
                        out.push(c);
                    }
                }
                let loss = self.params.joint_friction[j];
                if loss > 0.0 {
                    let mut c = Constraint::new(ForceSet::Loss { loss }, 1);
                    c.jacobian[0][j] = 1.0;
                    c.r[0] = regulariser(IMP_MIN, self.dof_invweight[j]);
                    c.a_ref[0] = -b * self.qd[j];
                    out.push(c);
                }
            }
        }
        if self.params.valve_friction > 0.0 {
            let mut c = Constraint::new(
                ForceSet::Loss {
                    loss: self.params.valve_friction,
                },
                1,
            );
            c.jacobian[0][VALVE] = 1.0;
            c.r[0] = regulariser(IMP_MIN, 1.0 / self.model.valve.inertia);
            c.a_ref[0] = -b * self.valve_vel;
            out.push(c);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::task::RESET_POSE;

    fn sim() -> Sim {
        Sim::new(DClawModel::robel(), Params::default(), 0.0025)
    }

    /// The deepest overlap of any box of finger `f` with any box of finger `g`, m (negative
    /// when they overlap).
    fn least_box_distance(s: &Sim, f: usize, g: usize) -> f64 {
        let world = |k: usize| -> Vec<Obb> {
            let pose = s.pose(k);
            s.model.fingers[k].boxes.iter().map(|b| pose.box_in_world(b)).collect()
        };
        let (a, b) = (world(f), world(g));
        a.iter()
            .flat_map(|x| b.iter().map(move |y| (x, y)))
            .flat_map(|(x, y)| box_box(x, y, 1.0).iter().map(|t| t.dist).collect::<Vec<_>>())
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn the_servo_housing_stops_the_base_joint_before_its_limit() {
        // MuJoCo's first link meets its housing near −0.43 rad, inside the joint's −0.45 limit.
        let mut s = sim();
        s.reset(RESET_POSE, 0.0);
        let mut ctrl = RESET_POSE;
        ctrl[0] = -0.48;
        s.set_ctrl(ctrl);
        for _ in 0..400 {
            s.step();
        }
        let q0 = s.joints()[0];
        assert!(q0 > -0.44 && q0 < -0.41, "q0 {q0}");
        assert!(s.contacts().iter().any(|c| c.normal_force > 0.0));
    }

    #[test]
    fn fingers_do_not_pass_through_each_other() {
        // Random servo targets over the whole action range drive the fingers into each other
        // again and again; their boxes must meet, and never sink far into each other.
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let transform = visa_runtime::contract::ActionTransform::dclaw();
        let mut s = sim();
        s.reset(RESET_POSE, 0.0);
        let (mut least, mut touching) = (f64::INFINITY, 0);
        for step in 0..1500 {
            if step % 40 == 0 {
                s.reset(RESET_POSE, rng.random_range(-3.0..3.0));
            }
            let action: [f32; 9] = core::array::from_fn(|_| rng.random_range(-1.0..1.0));
            s.set_ctrl(transform.apply(&action, &s.joints()).unwrap());
            for _ in 0..40 {
                s.step();
            }
            assert!(s.is_sane());
            let d = [(0, 1), (0, 2), (1, 2)]
                .iter()
                .map(|&(f, g)| least_box_distance(&s, f, g))
                .fold(f64::INFINITY, f64::min);
            least = least.min(d);
            touching += usize::from(d < s.model.contact_margin);
        }
        assert!(touching > 10, "the fingers met only {touching} times");
        // Soft contacts overlap by millimetres at these servo forces, not by centimetres.
        assert!(least > -0.004, "boxes overlapped by {} m", -least);
    }

    #[test]
    fn metal_contacts_take_metals_friction() {
        let s = sim();
        let poses: [FingerPose; 3] = core::array::from_fn(|f| s.pose(f));
        let mut out = Vec::new();
        let mut contacts = Vec::new();
        let t = Touch {
            at: s.tips()[0],
            normal: Vector3::z(),
            dist: 0.0,
        };
        let a = Body::Link { finger: 0, link: 2 };
        s.push_contact(&mut out, &mut contacts, &poses, a, Body::Fixed, &t, true);
        s.push_contact(&mut out, &mut contacts, &poses, a, Body::Valve, &t, false);
        assert_eq!(out[0].set, ForceSet::Contact { mu: METAL_FRICTION });
        assert_eq!(out[1].set, ForceSet::Contact { mu: 0.2 });
        // The torsional row is softer by (μ / μ_torsion)², as MuJoCo scales it.
        for c in &out {
            let ForceSet::Contact { mu } = c.set else {
                unreachable!()
            };
            assert!((c.r[3] / c.r[0] - (mu / TORSIONAL_FRICTION).powi(2)).abs() < 1e-9 * c.r[3] / c.r[0]);
        }
    }
}
