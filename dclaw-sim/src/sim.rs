//! The physics step: three fingers and a valve, position servos, capsule contacts.
//!
//! Integration follows MuJoCo's default Euler scheme, semi-implicit and implicit in joint
//! damping: v ← v + h·(M + hD)⁻¹·(τ − D·v), then q ← q + h·v. Contacts, joint limits and
//! friction losses are soft constraints solved on accelerations by projected Gauss–Seidel,
//! with MuJoCo's default impedance (solref 0.02 s / damping ratio 1, solimp 0.9–0.95): each
//! constraint pulls its acceleration toward `d·a_ref + (1 − d)·a_free`, `a_ref = k·δ − b·v`.

use nalgebra::{Matrix3, Rotation3, Vector3};

use crate::chain::FingerPose;
use crate::geometry::closest_points;
use crate::model::DClawModel;

/// MuJoCo's default constraint reference: time constant 0.02 s, damping ratio 1.
const TIME_CONSTANT: f64 = 0.02;
/// Impedance at zero and at full (`IMP_WIDTH`) violation.
const IMP_MIN: f64 = 0.9;
const IMP_MAX: f64 = 0.95;
const IMP_WIDTH: f64 = 0.001;
/// Gauss–Seidel sweeps per step.
const SWEEPS: usize = 8;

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

/// One constraint row: its Jacobian over the bodies it touches.
#[derive(Debug, Clone, Copy, Default)]
struct Row {
    /// (finger, coefficients) of the first body.
    a: Option<(usize, [f64; 3])>,
    /// (finger, coefficients) of the second body, when it is a finger.
    b: Option<(usize, [f64; 3])>,
    /// Coefficient of the valve.
    valve: f64,
    /// Diagonal of the Delassus operator, J M⁻¹ Jᵀ.
    inv_mass: f64,
    /// Reference acceleration.
    a_ref: f64,
    /// Impedance.
    d: f64,
    /// Regulariser R = (1 − d)/d · Â, with Â MuJoCo's configuration-independent estimate of
    /// the row's inverse inertia (from the reference pose): this, not the exact J M⁻¹ Jᵀ, sets
    /// how soft a constraint is.
    reg: f64,
    /// Current force.
    force: f64,
}

/// What kind of constraint, and its bounds.
#[derive(Debug, Clone, Copy)]
enum Kind {
    /// A contact: normal row, then two friction rows bounded by μ·normal.
    Contact { mu: f64 },
    /// A one-sided joint limit.
    Limit,
    /// Friction loss: a row bounded by ±loss.
    Loss { loss: f64 },
}

#[derive(Debug, Clone, Copy)]
struct Constraint {
    kind: Kind,
    rows: [Row; 3],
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
    /// Translational inverse inertia of each fingertip body at the reference pose (MuJoCo's
    /// `body_invweight0`), for the constraint regulariser.
    tip_invweight: [f64; 3],
    /// Inverse joint inertia at the reference pose (`dof_invweight0`).
    dof_invweight: [f64; 9],
}

fn regulariser(d: f64, approx_inv_mass: f64) -> f64 {
    ((1.0 - d) / d * approx_inv_mass).max(1e-15)
}

fn rows_dot(r: &Row, fingers: &[[f64; 3]; 3], valve: f64) -> f64 {
    let mut s = r.valve * valve;
    for (f, c) in r.a.iter().chain(r.b.iter()) {
        s += c[0] * fingers[*f][0] + c[1] * fingers[*f][1] + c[2] * fingers[*f][2];
    }
    s
}

impl Sim {
    /// A simulator at rest with the fingers at `q` and the valve at `valve`.
    pub fn new(model: DClawModel, params: Params, dt: f64) -> Sim {
        let mut tip_invweight = [0.0; 3];
        let mut dof_invweight = [0.0; 9];
        for (f, finger) in model.fingers.iter().enumerate() {
            let pose = FingerPose::at(finger, &[0.0; 3]);
            let mut m = pose.mass_matrix(finger);
            for i in 0..3 {
                m[(i, i)] += model.armature;
            }
            let minv = m.try_inverse().unwrap_or_else(Matrix3::zeros);
            let jac = Matrix3::from_columns(&core::array::from_fn::<_, 3, _>(|i| {
                pose.axis[i].cross(&(pose.com[2] - pose.origin[i]))
            }));
            tip_invweight[f] = (jac * minv * jac.transpose()).trace() / 3.0;
            for i in 0..3 {
                dof_invweight[3 * f + i] = minv[(i, i)];
            }
        }
        Sim {
            tip_invweight,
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
        let mut finger = self.model.fingers[f].clone();
        finger.base_position += self.params.mount_offset;
        FingerPose::at(&finger, &[self.q[3 * f], self.q[3 * f + 1], self.q[3 * f + 2]])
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

    /// One physics step of `dt`.
    pub fn step(&mut self) {
        let h = self.dt;
        let poses: [FingerPose; 3] = core::array::from_fn(|f| self.pose(f));
        let gravity_up = -self.model.gravity;
        // Constraint forces are solved with the plain mass matrix (armature included); the
        // velocity update then applies all forces through M + hD, as MuJoCo's Euler does.
        let mut msolve = [Matrix3::zeros(); 3];
        let mut minv = [Matrix3::zeros(); 3];
        let mut tau_free = [Vector3::zeros(); 3];
        let mut acc = [[0.0f64; 3]; 3];
        for f in 0..3 {
            let finger = &self.model.fingers[f];
            let j = 3 * f;
            let qd = [self.qd[j], self.qd[j + 1], self.qd[j + 2]];
            let mut m = poses[f].mass_matrix(finger);
            for i in 0..3 {
                m[(i, i)] += self.model.armature;
            }
            msolve[f] = m.try_inverse().unwrap_or_else(Matrix3::zeros);
            for i in 0..3 {
                m[(i, i)] += h * self.params.joint_damping[j + i];
            }
            minv[f] = m.try_inverse().unwrap_or_else(Matrix3::zeros);
            let bias = poses[f].inverse_dynamics(finger, &qd, &[0.0; 3], &gravity_up);
            tau_free[f] = Vector3::from_fn(|i, _| {
                self.params.kp[j + i] * (self.ctrl[j + i] - self.q[j + i]) + self.external[j + i]
                    - bias[i]
                    - self.params.joint_damping[j + i] * qd[i]
            });
            let a = msolve[f] * tau_free[f];
            acc[f] = [a.x, a.y, a.z];
        }
        let valve_inertia = self.model.valve.inertia;
        let valve_tau_free = self.external[9] - self.params.valve_damping * self.valve_vel;
        let mut valve_acc = valve_tau_free / valve_inertia;

        self.collect_constraints(&poses, &msolve, valve_inertia);
        let mut gen_force = [Vector3::zeros(); 3];
        let mut valve_force = 0.0;
        let mut apply = |row: &Row, df: f64, acc: &mut [[f64; 3]; 3], valve_acc: &mut f64| {
            for (f, c) in row.a.iter().chain(row.b.iter()) {
                let g = Vector3::new(c[0], c[1], c[2]) * df;
                gen_force[*f] += g;
                let da = msolve[*f] * g;
                acc[*f][0] += da.x;
                acc[*f][1] += da.y;
                acc[*f][2] += da.z;
            }
            valve_force += row.valve * df;
            *valve_acc += row.valve * df / valve_inertia;
        };
        let mut constraints = std::mem::take(&mut self.constraints);
        for _ in 0..SWEEPS {
            for c in constraints.iter_mut() {
                match c.kind {
                    Kind::Contact { mu } => {
                        let r = &mut c.rows[0];
                        let a_free = rows_dot(r, &acc, valve_acc) - r.inv_mass * r.force;
                        let f_new = ((r.a_ref - a_free) / (r.inv_mass + r.reg)).max(0.0);
                        let df = f_new - r.force;
                        r.force = f_new;
                        apply(r, df, &mut acc, &mut valve_acc);
                        let limit = mu * f_new;
                        let mut want = [0.0; 2];
                        for (k, w) in want.iter_mut().enumerate() {
                            let r = &c.rows[1 + k];
                            let a_free = rows_dot(r, &acc, valve_acc) - r.inv_mass * r.force;
                            *w = (r.a_ref - a_free) / (r.inv_mass + r.reg);
                        }
                        let norm = (want[0] * want[0] + want[1] * want[1]).sqrt();
                        let scale = if norm > limit && norm > 0.0 { limit / norm } else { 1.0 };
                        for (k, w) in want.iter().enumerate() {
                            let r = &mut c.rows[1 + k];
                            let df = w * scale - r.force;
                            r.force = w * scale;
                            apply(r, df, &mut acc, &mut valve_acc);
                        }
                    }
                    Kind::Limit | Kind::Loss { .. } => {
                        let r = &mut c.rows[0];
                        let a_free = rows_dot(r, &acc, valve_acc) - r.inv_mass * r.force;
                        let f = (r.a_ref - a_free) / (r.inv_mass + r.reg);
                        let f_new = match c.kind {
                            Kind::Limit => f.max(0.0),
                            Kind::Loss { loss } => f.clamp(-loss, loss),
                            Kind::Contact { .. } => unreachable!("handled above"),
                        };
                        let df = f_new - r.force;
                        r.force = f_new;
                        apply(r, df, &mut acc, &mut valve_acc);
                    }
                }
            }
        }
        for (c, p) in constraints.iter().zip(self.contacts.iter_mut()) {
            p.normal_force = c.rows[0].force;
            p.friction_force = c.rows[1].force.hypot(c.rows[2].force);
        }
        self.constraints = constraints;

        for f in 0..3 {
            let a = minv[f] * (tau_free[f] + gen_force[f]);
            for i in 0..3 {
                let j = 3 * f + i;
                self.qd[j] += h * a[i];
                self.q[j] += h * self.qd[j];
            }
        }
        let valve_acc = (valve_tau_free + valve_force) / (valve_inertia + h * self.params.valve_damping);
        self.valve_vel += h * valve_acc;
        self.valve += h * self.valve_vel;
    }

    /// Finds contacts, active joint limits and friction losses, and builds their rows.
    fn collect_constraints(&mut self, poses: &[FingerPose; 3], minv: &[Matrix3<f64>; 3], valve_inertia: f64) {
        self.constraints.clear();
        self.contacts.clear();
        // a_ref = −b·v − k·d(r)·r, with MuJoCo's k = 1/(dmax²·tc²·ζ²) and b = 2/(dmax·tc).
        let k = 1.0 / (IMP_MAX * IMP_MAX * TIME_CONSTANT * TIME_CONSTANT);
        let b = 2.0 / (IMP_MAX * TIME_CONSTANT);
        let qd: [[f64; 3]; 3] = core::array::from_fn(|f| [self.qd[3 * f], self.qd[3 * f + 1], self.qd[3 * f + 2]]);
        let inv_mass = |row: &Row| {
            let mut s = row.valve * row.valve / valve_inertia;
            for (f, c) in row.a.iter().chain(row.b.iter()) {
                let v = Vector3::new(c[0], c[1], c[2]);
                s += v.dot(&(minv[*f] * v));
            }
            s.max(1e-12)
        };
        let margin = self.model.contact_margin;
        let tips: [(Vector3<f64>, Vector3<f64>, f64); 3] = core::array::from_fn(|f| {
            let (a, c, r) = self.model.fingers[f].tip;
            (poses[f].point(2, &a), poses[f].point(2, &c), r)
        });
        // (finger, other finger or None for a spoke, spoke index)
        let mut pairs: Vec<(usize, Option<usize>, usize)> = Vec::with_capacity(12);
        for f in 0..3 {
            for s in 0..3 {
                pairs.push((f, None, s));
            }
            for g in f + 1..3 {
                pairs.push((f, Some(g), 0));
            }
        }
        for (f, other, s) in pairs {
            let (ta, tb, tr) = tips[f];
            let (oa, ob, or) = match other {
                Some(g) => tips[g],
                None => {
                    let (a, c) = self.spoke(s);
                    (a, c, self.model.valve.spoke_radius)
                }
            };
            let (p, o) = closest_points(&ta, &tb, &oa, &ob);
            let dist = (p - o).norm();
            let depth = tr + or + margin - dist;
            if depth <= 0.0 || dist < 1e-12 {
                continue;
            }
            // Normal from the other body to the finger; the point halfway between surfaces.
            let n = (p - o) / dist;
            let at = o + n * (or + (dist - or - tr) / 2.0);
            let jac = |dir: &Vector3<f64>| -> Row {
                let coeffs = |pose: &FingerPose| -> [f64; 3] {
                    core::array::from_fn(|i| pose.axis[i].cross(&(at - pose.origin[i])).dot(dir))
                };
                let a = Some((f, coeffs(&poses[f])));
                match other {
                    Some(g) => {
                        let c = coeffs(&poses[g]);
                        Row {
                            a,
                            b: Some((g, [-c[0], -c[1], -c[2]])),
                            ..Row::default()
                        }
                    }
                    None => Row {
                        a,
                        valve: -Vector3::z().cross(&at).dot(dir),
                        ..Row::default()
                    },
                }
            };
            let rel_vel = {
                let vf = poses[f].point_velocity(2, &at, &qd[f]);
                let vo = match other {
                    Some(g) => poses[g].point_velocity(2, &at, &qd[g]),
                    None => Vector3::z().cross(&at) * self.valve_vel,
                };
                vf - vo
            };
            let vn = rel_vel.dot(&n);
            let vt = rel_vel - n * vn;
            let t1 = if vt.norm() > 1e-9 {
                vt.normalize()
            } else {
                let helper = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
                n.cross(&helper).normalize()
            };
            let t2 = n.cross(&t1);
            let d = Self::impedance(depth);
            // The valve's centre of mass is on its axis: it adds nothing to the estimate.
            let approx = self.tip_invweight[f] + other.map_or(0.0, |g| self.tip_invweight[g]);
            let mut rows = [jac(&n), jac(&t1), jac(&t2)];
            for (row, (dir, stiff)) in rows.iter_mut().zip([(n, true), (t1, false), (t2, false)]) {
                row.inv_mass = inv_mass(row);
                row.d = d;
                row.reg = regulariser(d, approx);
                let v = rel_vel.dot(&dir);
                row.a_ref = if stiff { k * d * depth - b * v } else { -b * v };
            }
            // Plastic on plastic, fingertip to fingertip or fingertip to spoke.
            let mu = self.params.tip_friction;
            self.constraints.push(Constraint {
                kind: Kind::Contact { mu },
                rows,
            });
            self.contacts.push(ContactPoint {
                at,
                normal_force: 0.0,
                friction_force: 0.0,
            });
        }
        // Joint limits of the model (one-sided), and friction losses.
        for f in 0..3 {
            for i in 0..3 {
                let j = 3 * f + i;
                let (lo, hi) = self.model.joint_range[i];
                let mut coeffs = [0.0; 3];
                coeffs[i] = 1.0;
                for (violation, sign) in [(lo - self.q[j], 1.0), (self.q[j] - hi, -1.0)] {
                    if violation > 0.0 {
                        let c = [coeffs[0] * sign, coeffs[1] * sign, coeffs[2] * sign];
                        let mut row = Row {
                            a: Some((f, c)),
                            ..Row::default()
                        };
                        row.inv_mass = inv_mass(&row);
                        row.d = Self::impedance(violation);
                        row.reg = regulariser(row.d, self.dof_invweight[j]);
                        row.a_ref = k * row.d * violation - b * sign * self.qd[j];
                        self.constraints.push(Constraint {
                            kind: Kind::Limit,
                            rows: [row, Row::default(), Row::default()],
                        });
                    }
                }
                let loss = self.params.joint_friction[j];
                if loss > 0.0 {
                    let mut row = Row {
                        a: Some((f, coeffs)),
                        ..Row::default()
                    };
                    row.inv_mass = inv_mass(&row);
                    row.d = IMP_MIN;
                    row.reg = regulariser(row.d, self.dof_invweight[j]);
                    row.a_ref = -b * self.qd[j];
                    self.constraints.push(Constraint {
                        kind: Kind::Loss { loss },
                        rows: [row, Row::default(), Row::default()],
                    });
                }
            }
        }
        if self.params.valve_friction > 0.0 {
            let mut row = Row {
                valve: 1.0,
                ..Row::default()
            };
            row.inv_mass = inv_mass(&row);
            row.d = IMP_MIN;
            row.reg = regulariser(row.d, 1.0 / self.model.valve.inertia);
            row.a_ref = -b * self.valve_vel;
            let loss = self.params.valve_friction;
            self.constraints.push(Constraint {
                kind: Kind::Loss { loss },
                rows: [row, Row::default(), Row::default()],
            });
        }
    }
}
