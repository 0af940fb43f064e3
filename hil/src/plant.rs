//! What the virtual servos move: a plant behind a trait, stepped with motor torques.
//!
//! The servo model (PD toward the goal, current and velocity limits) lives in the virtual
//! bus; a plant only integrates physics. The D'Claw simulator implements this trait too and
//! plugs in in place of [`InertiaPlant`].

/// Joint-space physics under motor torques.
pub trait Plant: Send {
    /// Number of joints (one per servo, in the bus's servo order).
    fn joints(&self) -> usize;
    /// Joint angle, rad.
    fn position(&self, joint: usize) -> f64;
    /// Joint velocity, rad/s.
    fn velocity(&self, joint: usize) -> f64;
    /// Advances by `dt` seconds with `torque[j]` N·m applied by joint `j`'s motor.
    fn step(&mut self, torque: &[f64], dt: f64);
}

/// One joint of an [`InertiaPlant`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointParams {
    /// Reflected inertia (link plus rotor armature), kg·m².
    pub inertia: f64,
    /// Viscous damping, N·m·s/rad.
    pub damping: f64,
    /// Coulomb friction, N·m.
    pub friction: f64,
    /// Hard stops, rad (none for a free-spinning valve).
    pub limits: Option<(f64, f64)>,
}

impl JointParams {
    /// A small servo horn: armature 0.001 plus a little load, damping 0.1, light friction.
    pub fn servo_horn(limits: Option<(f64, f64)>) -> JointParams {
        JointParams {
            inertia: 0.0015,
            damping: 0.1,
            friction: 0.003,
            limits,
        }
    }
}

/// Independent joints, each an inertia with damping, friction and stops: enough for generic
/// servos (`hil serve --robot servos`).
#[derive(Debug, Clone)]
pub struct InertiaPlant {
    params: Vec<JointParams>,
    q: Vec<f64>,
    v: Vec<f64>,
}

impl InertiaPlant {
    /// Joints with `params`, starting at angles `q0` at rest.
    pub fn new(params: Vec<JointParams>, q0: Vec<f64>) -> InertiaPlant {
        assert_eq!(params.len(), q0.len(), "one start angle per joint");
        let v = vec![0.0; q0.len()];
        InertiaPlant { params, q: q0, v }
    }

    /// Puts joint `j` at `q` at rest (a hand resetting the valve, a test fixture).
    pub fn set(&mut self, j: usize, q: f64) {
        self.q[j] = q;
        self.v[j] = 0.0;
    }
}

impl Plant for InertiaPlant {
    fn joints(&self) -> usize {
        self.q.len()
    }

    fn position(&self, joint: usize) -> f64 {
        self.q[joint]
    }

    fn velocity(&self, joint: usize) -> f64 {
        self.v[joint]
    }

    fn step(&mut self, torque: &[f64], dt: f64) {
        for (j, p) in self.params.iter().enumerate() {
            let (q, v) = (self.q[j], self.v[j]);
            let tau = torque.get(j).copied().unwrap_or(0.0);
            let moving = v.abs() > 1e-6;
            let mut v1 = if moving || tau.abs() > p.friction {
                // Coulomb friction opposes the motion, or the drive that starts it.
                let dir = if moving { v.signum() } else { tau.signum() };
                // Semi-implicit Euler, implicit in the damping so that it stays stable at
                // coarse steps.
                (v + (tau - p.friction * dir) / p.inertia * dt) / (1.0 + p.damping / p.inertia * dt)
            } else {
                0.0
            };
            // Friction stops a coasting joint; it never reverses it.
            if moving && v1.signum() != v.signum() && tau.abs() <= p.friction {
                v1 = 0.0;
            }
            let mut q1 = q + v1 * dt;
            if let Some((lo, hi)) = p.limits {
                if q1 < lo || q1 > hi {
                    q1 = q1.clamp(lo, hi);
                    v1 = 0.0;
                }
            }
            self.q[j] = q1;
            self.v[j] = v1;
        }
    }
}

/// The D'Claw simulator as a plant: nine finger joints and the valve, in bus order
/// (10-12, 20-22, 30-32, 50). The simulator's own position servos are switched off (kp = 0):
/// the harness's servo model supplies the motor torques, as the real servos would.
#[derive(Debug, Clone)]
pub struct DClawPlant {
    sim: dclaw_sim::Sim,
}

impl DClawPlant {
    /// The nominal claw with the fingers at `joints` and the valve at `valve`.
    pub fn new(joints: [f64; 9], valve: f64) -> DClawPlant {
        Self::with_valve(joints, valve, dclaw_sim::Params::default().valve_damping, 0.0)
    }

    /// A claw whose valve hinge has `damping` (N·m·s/rad) and `friction` (N·m): a plant set
    /// away from the nominal one, for system identification and sim-to-real tests.
    pub fn with_valve(joints: [f64; 9], valve: f64, damping: f64, friction: f64) -> DClawPlant {
        let params = dclaw_sim::Params {
            kp: [0.0; 9],
            valve_damping: damping,
            valve_friction: friction,
            ..dclaw_sim::Params::default()
        };
        let mut sim = dclaw_sim::Sim::new(dclaw_sim::DClawModel::robel(), params, 0.0005);
        sim.reset(joints, valve);
        DClawPlant { sim }
    }

    /// The simulator (for inspection and tests).
    pub fn sim(&self) -> &dclaw_sim::Sim {
        &self.sim
    }
}

impl Plant for DClawPlant {
    fn joints(&self) -> usize {
        10
    }

    fn position(&self, joint: usize) -> f64 {
        if joint < 9 {
            self.sim.joints()[joint]
        } else {
            self.sim.valve()
        }
    }

    fn velocity(&self, joint: usize) -> f64 {
        if joint < 9 {
            self.sim.joint_velocities()[joint]
        } else {
            self.sim.valve_velocity()
        }
    }

    fn step(&mut self, torque: &[f64], dt: f64) {
        let mut t = [0.0; 10];
        for (dst, src) in t.iter_mut().zip(torque) {
            *dst = *src;
        }
        self.sim.set_external_torque(t);
        self.sim.dt = dt;
        self.sim.step();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn torque_accelerates_and_stops_hold() {
        let mut p = InertiaPlant::new(vec![JointParams::servo_horn(Some((-0.5, 0.5)))], vec![0.0]);
        for _ in 0..2000 {
            p.step(&[0.2], 0.0005);
        }
        assert_eq!(p.position(0), 0.5, "the stop holds");
        assert_eq!(p.velocity(0), 0.0);
        // Below friction, a resting joint stays put.
        let mut p = InertiaPlant::new(
            vec![JointParams {
                inertia: 0.002,
                ..JointParams::servo_horn(None)
            }],
            vec![1.0],
        );
        p.step(&[0.001], 0.001);
        assert_eq!(p.position(0), 1.0);
        // A spun valve coasts down under damping.
        let mut p = InertiaPlant::new(
            vec![JointParams {
                inertia: 0.002,
                ..JointParams::servo_horn(None)
            }],
            vec![0.0],
        );
        for _ in 0..100 {
            p.step(&[0.05], 0.001);
        }
        let v0 = p.velocity(0);
        assert!(v0 > 0.1);
        for _ in 0..2000 {
            p.step(&[0.0], 0.001);
        }
        assert!(p.velocity(0).abs() < v0 * 0.01);
    }
}
