//! The constraint solve: MuJoCo's soft-constraint problem, solved to convergence.
//!
//! MuJoCo states contact, joint-limit and friction-loss constraints as one convex problem in
//! the joint accelerations `a` (its "reduced primal"):
//!
//! ```text
//! minimise  ½ (a − a₀)ᵀ M (a − a₀) + Σ_c s_c(J_c a − a_ref,c)
//! ```
//!
//! where `a₀` is the unconstrained acceleration and each constraint's cost `s_c` is the
//! conjugate of its force set: `s(x) = max_{f ∈ K} (−fᵀx − ½ fᵀ R f)`, so that the force it
//! exerts is the `R`-metric projection of `−R⁻¹x` onto `K`. `K` is `f ≥ 0` for a limit,
//! `|f| ≤ loss` for friction loss, and for a contact the elliptic cone
//! `‖(f_j / μ_j)‖ ≤ f_n` over the sliding and torsional rows. The problem is strictly convex,
//! so its minimiser is unique: any solver run to convergence gives MuJoCo's answer. We use
//! Newton's method with MuJoCo's line search (Newton steps on the slope), over only the
//! degrees of freedom the constraints touch (a dense Cholesky factorisation of at most 10×10).
//!
//! MuJoCo chooses the friction rows' regularisers so that `R_j μ_j²` is the same for every
//! friction row of a contact; in the scaled coordinates `z = √R ⊙ f` the cone is then
//! circular, `‖z_t‖ ≤ μ̃ z_n` with `μ̃ = μ₁ √(R_t / R_n)`, and the projection has a closed form.

use nalgebra::Matrix3;

/// Degrees of freedom: nine finger joints and the valve hinge.
pub const NV: usize = 10;

/// Index of the valve's degree of freedom.
pub const VALVE: usize = 9;

/// A constraint row's Jacobian over the ten degrees of freedom.
pub type JacobianRow = [f64; NV];

/// Newton iterations at most (MuJoCo's model asks for 50).
const MAX_ITERATIONS: usize = 50;
/// Line-search iterations at most.
const MAX_LINE_ITERATIONS: usize = 50;
/// Convergence: gradient norm relative to the size of the smooth forces, and the step
/// relative to the accelerations. Tighter gains nothing measurable against MuJoCo (whose own
/// tolerance is 1e-10) and costs iterations.
const TOLERANCE: f64 = 1e-10;
/// The line search stops once the slope has shrunk to this fraction of its start, as
/// MuJoCo's does (`ls_tolerance`, default 0.01; the ROBEL model leaves it). An exact line
/// search took 6.4 evaluations per Newton iteration on the reference traces, this one 1.1,
/// with 1.7 % more Newton iterations and the same trajectories: the Newton iterations, not the
/// line search, carry the convergence to `TOLERANCE`.
const LINE_TOLERANCE: f64 = 0.01;

/// What force set a constraint's rows live in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ForceSet {
    /// A contact: normal row then `rows − 1` friction rows, in the elliptic cone of slope
    /// `mu` (the regularised cone's, `μ₁ √(R_t / R_n)`).
    Contact {
        /// Slope of the cone in the scaled coordinates.
        mu: f64,
    },
    /// A one-sided limit: `f ≥ 0`.
    Limit,
    /// Friction loss: `|f| ≤ loss`.
    Loss {
        /// The largest force, N·m.
        loss: f64,
    },
}

/// One constraint: up to four rows (a contact with torsional friction).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Constraint {
    /// The force set.
    pub set: ForceSet,
    /// Rows in use.
    pub rows: usize,
    /// Jacobian rows.
    pub jacobian: [JacobianRow; 4],
    /// Reference accelerations.
    pub a_ref: [f64; 4],
    /// Regularisers (constraint softness), one per row.
    pub r: [f64; 4],
    /// Forces found by the last solve.
    pub force: [f64; 4],
    /// Scratch of the solve: residuals at the current iterate and their rate along the
    /// search direction.
    x: [f64; 4],
    jp: [f64; 4],
    /// The Jacobian rows over the solve's reduced degrees of freedom.
    reduced: [JacobianRow; 4],
}

impl Constraint {
    /// A constraint with `rows` rows, zero forces.
    pub fn new(set: ForceSet, rows: usize) -> Constraint {
        Constraint {
            set,
            rows,
            jacobian: [[0.0; NV]; 4],
            a_ref: [0.0; 4],
            r: [1.0; 4],
            force: [0.0; 4],
            x: [0.0; 4],
            jp: [0.0; 4],
            reduced: [[0.0; NV]; 4],
        }
    }

    /// The forces for constraint residual `x = J a − a_ref`, and the (symmetric, positive
    /// semi-definite) derivative `C = −∂f/∂x`.
    fn response(&self, x: &[f64; 4]) -> ([f64; 4], [[f64; 4]; 4]) {
        let mut f = [0.0; 4];
        let mut c = [[0.0; 4]; 4];
        match self.set {
            ForceSet::Limit => {
                if x[0] < 0.0 {
                    f[0] = -x[0] / self.r[0];
                    c[0][0] = 1.0 / self.r[0];
                }
            }
            ForceSet::Loss { loss } => {
                let want = -x[0] / self.r[0];
                if want.abs() < loss {
                    f[0] = want;
                    c[0][0] = 1.0 / self.r[0];
                } else {
                    f[0] = want.signum() * loss;
                }
            }
            ForceSet::Contact { mu } => {
                let n = self.rows;
                let s: [f64; 4] = core::array::from_fn(|i| self.r[i].sqrt());
                let z: [f64; 4] = core::array::from_fn(|i| if i < n { -x[i] / s[i] } else { 0.0 });
                let t = z[1..n].iter().map(|v| v * v).sum::<f64>().sqrt();
                if t <= mu * z[0] {
                    // Inside the cone: every row acts as an equality.
                    for i in 0..n {
                        f[i] = z[i] / s[i];
                        c[i][i] = 1.0 / self.r[i];
                    }
                } else if mu * t + z[0] > 0.0 {
                    // On the cone's surface: project.
                    let k = 1.0 / (1.0 + mu * mu);
                    let zn = (z[0] + mu * t) * k;
                    let u: [f64; 4] = core::array::from_fn(|i| if (1..n).contains(&i) { z[i] / t } else { 0.0 });
                    f[0] = zn / s[0];
                    for i in 1..n {
                        f[i] = mu * zn * u[i] / s[i];
                    }
                    // Jacobian of the projection in z, scaled back to x.
                    let mut p = [[0.0; 4]; 4];
                    p[0][0] = k;
                    for i in 1..n {
                        p[0][i] = mu * k * u[i];
                        p[i][0] = p[0][i];
                        for j in 1..n {
                            let id = if i == j { 1.0 } else { 0.0 };
                            p[i][j] = mu * mu * k * u[i] * u[j] + mu * zn / t * (id - u[i] * u[j]);
                        }
                    }
                    for i in 0..n {
                        for j in 0..n {
                            c[i][j] = p[i][j] / (s[i] * s[j]);
                        }
                    }
                }
                // Otherwise separating: no force.
            }
        }
        (f, c)
    }
}

/// The joint-space mass matrix: one 3×3 block per finger (they share nothing) and the valve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MassMatrix {
    /// Finger blocks, armature included.
    pub fingers: [Matrix3<f64>; 3],
    /// The valve's inertia about its hinge, armature included.
    pub valve: f64,
}

impl MassMatrix {
    /// Entry (i, j).
    fn entry(&self, i: usize, j: usize) -> f64 {
        match (i, j) {
            (VALVE, VALVE) => self.valve,
            (VALVE, _) | (_, VALVE) => 0.0,
            _ if i / 3 == j / 3 => self.fingers[i / 3][(i % 3, j % 3)],
            _ => 0.0,
        }
    }
}

/// A square matrix over at most [`NV`] degrees of freedom, row-major.
type Square = [[f64; NV]; NV];

/// The solve's problem restricted to the degrees of freedom the constraints touch. The mass
/// matrix is block-diagonal (three fingers and the valve), so a block no constraint reaches
/// keeps its free acceleration, and the rest is a smaller problem: one finger and the valve,
/// four of ten, for the usual fingertip-on-spoke contact.
struct Reduced {
    /// Which full degree of freedom each reduced one is.
    idx: [usize; NV],
    /// How many there are.
    k: usize,
    /// The mass matrix over them.
    m: Square,
    /// The free accelerations over them.
    a0: [f64; NV],
}

impl Reduced {
    fn new(mass: &MassMatrix, a0: &[f64; NV], constraints: &[Constraint]) -> Reduced {
        let mut touched = [false; 4];
        for c in constraints {
            for row in &c.jacobian[..c.rows] {
                for (j, v) in row.iter().enumerate() {
                    if *v != 0.0 {
                        touched[j / 3] = true;
                    }
                }
            }
        }
        let mut idx = [0; NV];
        let mut k = 0;
        for (block, _) in touched.iter().enumerate().filter(|(_, t)| **t) {
            let dofs = if block == 3 {
                VALVE..NV
            } else {
                3 * block..3 * block + 3
            };
            for j in dofs {
                idx[k] = j;
                k += 1;
            }
        }
        let mut m = [[0.0; NV]; NV];
        let mut a0r = [0.0; NV];
        for r in 0..k {
            a0r[r] = a0[idx[r]];
            for c in 0..k {
                m[r][c] = mass.entry(idx[r], idx[c]);
            }
        }
        Reduced { idx, k, m, a0: a0r }
    }

    fn dot(&self, a: &[f64; NV], b: &[f64; NV]) -> f64 {
        a[..self.k].iter().zip(&b[..self.k]).map(|(x, y)| x * y).sum()
    }

    fn mul(&self, x: &[f64; NV]) -> [f64; NV] {
        core::array::from_fn(|r| if r < self.k { self.dot(&self.m[r], x) } else { 0.0 })
    }

    /// The residuals `x = J a − a_ref` of a constraint's rows at `a`.
    fn residual(&self, c: &Constraint, a: &[f64; NV]) -> [f64; 4] {
        core::array::from_fn(|i| {
            if i < c.rows {
                self.dot(&c.reduced[i], a) - c.a_ref[i]
            } else {
                0.0
            }
        })
    }

    /// The problem's cost at `a`.
    fn cost(&self, a: &[f64; NV], constraints: &[Constraint]) -> f64 {
        let d: [f64; NV] = core::array::from_fn(|r| a[r] - self.a0[r]);
        let mut s = 0.5 * self.dot(&d, &self.mul(&d));
        for c in constraints {
            let x = self.residual(c, a);
            let (f, _) = c.response(&x);
            // s(x) = −fᵀx − ½ fᵀRf at the maximising f.
            s -= (0..c.rows)
                .map(|i| f[i] * x[i] + 0.5 * c.r[i] * f[i] * f[i])
                .sum::<f64>();
        }
        s
    }
}

/// Cholesky factorisation of the leading `k`×`k` block in place (lower triangle); false if
/// it is not positive definite.
fn cholesky(h: &mut Square, k: usize) -> bool {
    for j in 0..k {
        let d = h[j][j] - h[j][..j].iter().map(|x| x * x).sum::<f64>();
        if d <= 0.0 || !d.is_finite() {
            return false;
        }
        let d = d.sqrt();
        h[j][j] = d;
        for i in j + 1..k {
            let v = h[i][j] - h[i][..j].iter().zip(&h[j][..j]).map(|(a, b)| a * b).sum::<f64>();
            h[i][j] = v / d;
        }
    }
    true
}

/// Solves `L Lᵀ x = b` with the factor from [`cholesky`].
fn cholesky_solve(l: &Square, k: usize, b: &[f64; NV]) -> [f64; NV] {
    let mut y = *b;
    for i in 0..k {
        for p in 0..i {
            y[i] -= l[i][p] * y[p];
        }
        y[i] /= l[i][i];
    }
    for i in (0..k).rev() {
        for p in i + 1..k {
            y[i] -= l[p][i] * y[p];
        }
        y[i] /= l[i][i];
    }
    y
}

/// Solves for the constrained accelerations given the unconstrained ones `a0`, starting from
/// `warm` (the last step's answer, usually close) where that costs less than `a0`, and
/// leaves each constraint's forces in [`Constraint::force`].
pub fn solve(mass: &MassMatrix, a0: &[f64; NV], warm: &[f64; NV], constraints: &mut [Constraint]) -> [f64; NV] {
    if constraints.is_empty() {
        return *a0;
    }
    let red = Reduced::new(mass, a0, constraints);
    let k = red.k;
    for c in constraints.iter_mut() {
        for i in 0..c.rows {
            c.reduced[i] = core::array::from_fn(|r| if r < k { c.jacobian[i][red.idx[r]] } else { 0.0 });
        }
    }
    let scale = 1.0 + red.mul(&red.a0)[..k].iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let warm_r: [f64; NV] = core::array::from_fn(|r| if r < k { warm[red.idx[r]] } else { 0.0 });
    let mut a = if red.cost(&warm_r, constraints) < red.cost(&red.a0, constraints) {
        warm_r
    } else {
        red.a0
    };
    for _ in 0..MAX_ITERATIONS {
        let d: [f64; NV] = core::array::from_fn(|r| a[r] - red.a0[r]);
        let mut grad = red.mul(&d);
        let mut hess = red.m;
        for c in constraints.iter_mut() {
            c.x = red.residual(c, &a);
            let (f, cm) = c.response(&c.x);
            for i in 0..c.rows {
                let ji = &c.reduced[i];
                for (g, j) in grad[..k].iter_mut().zip(ji) {
                    *g -= j * f[i];
                }
                // Row i of C·J, then its outer product with row i of J.
                let mut w = [0.0; NV];
                let mut any = false;
                for (j, cij) in cm[i].iter().enumerate().take(c.rows) {
                    if *cij != 0.0 {
                        any = true;
                        for (wr, jr) in w[..k].iter_mut().zip(&c.reduced[j]) {
                            *wr += cij * jr;
                        }
                    }
                }
                if any {
                    for (row, jr) in hess[..k].iter_mut().zip(ji) {
                        for (h, wc) in row[..k].iter_mut().zip(&w) {
                            *h += jr * wc;
                        }
                    }
                }
            }
        }
        if grad[..k].iter().all(|g| g.abs() <= TOLERANCE * scale) {
            break;
        }
        if !cholesky(&mut hess, k) {
            break;
        }
        let step = cholesky_solve(&hess, k, &grad);
        let p: [f64; NV] = core::array::from_fn(|r| -step[r]);
        let slope0 = red.dot(&grad, &p);
        let alpha = line_search(&red, &a, &p, slope0, constraints, scale);
        for r in 0..k {
            a[r] += alpha * p[r];
        }
        let (pmax, amax) = (0..k).fold((0.0f64, 0.0f64), |(pm, am), r| (pm.max(p[r].abs()), am.max(a[r].abs())));
        if alpha * pmax <= TOLERANCE * (1.0 + amax) {
            break;
        }
    }
    for c in constraints.iter_mut() {
        c.force = c.response(&red.residual(c, &a)).0;
    }
    let mut full = *a0;
    for r in 0..k {
        full[red.idx[r]] = a[r];
    }
    full
}

/// A step length near the minimum of the cost along `p`, where its derivative (non-decreasing
/// in the step: the cost is convex) has shrunk to [`LINE_TOLERANCE`] of its start, by
/// safeguarded Newton steps. Expects each constraint's residual at `a` in its `x`, and the
/// slope at zero (the gradient along `p`).
fn line_search(
    red: &Reduced,
    a: &[f64; NV],
    p: &[f64; NV],
    slope0: f64,
    constraints: &mut [Constraint],
    scale: f64,
) -> f64 {
    let mp = red.mul(p);
    let d: [f64; NV] = core::array::from_fn(|r| a[r] - red.a0[r]);
    let (g0, pmp) = (red.dot(&mp, &d), red.dot(&mp, p));
    for c in constraints.iter_mut() {
        c.jp = core::array::from_fn(|i| if i < c.rows { red.dot(&c.reduced[i], p) } else { 0.0 });
    }
    // First and second derivative of the cost along p at step `t`.
    let slope = |t: f64| {
        let (mut d1, mut d2) = (g0 + t * pmp, pmp);
        for c in constraints.iter() {
            let x: [f64; 4] = core::array::from_fn(|i| c.x[i] + t * c.jp[i]);
            let (f, cm) = c.response(&x);
            for (i, row) in cm.iter().enumerate().take(c.rows) {
                d1 -= c.jp[i] * f[i];
                d2 += c.jp[i]
                    * row
                        .iter()
                        .zip(&c.jp)
                        .take(c.rows)
                        .map(|(cij, jpj)| cij * jpj)
                        .sum::<f64>();
            }
        }
        (d1, d2)
    };
    // The slope at zero is negative (p descends); stop once it has shrunk by the tolerance.
    let tol = (LINE_TOLERANCE * slope0.abs()).max(f64::MIN_POSITIVE * scale);
    let (mut lo, mut hi) = (0.0f64, f64::INFINITY);
    let mut t = 1.0;
    for _ in 0..MAX_LINE_ITERATIONS {
        let (d1, d2) = slope(t);
        if d1.abs() <= tol {
            return t;
        }
        if d1 < 0.0 {
            lo = t;
        } else {
            hi = t;
        }
        let newton = t - d1 / d2;
        t = if newton > lo && newton < hi {
            newton
        } else if hi.is_finite() {
            0.5 * (lo + hi)
        } else {
            2.0 * t
        };
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_mass() -> MassMatrix {
        MassMatrix {
            fingers: [Matrix3::identity(); 3],
            valve: 1.0,
        }
    }

    #[test]
    fn no_constraints_leave_the_free_acceleration() {
        let a0 = [1.0, -2.0, 3.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 7.0];
        assert_eq!(solve(&unit_mass(), &a0, &a0, &mut []), a0);
    }

    #[test]
    fn a_limit_pushes_back_as_a_spring_with_its_softness() {
        // One dof with unit mass pressed into a limit: a = a0 + f, f = (a_ref − a)/R.
        let mut c = Constraint::new(ForceSet::Limit, 1);
        c.jacobian[0][0] = 1.0;
        c.a_ref[0] = 0.0;
        c.r[0] = 0.5;
        let mut cs = [c];
        let mut a0 = [0.0; NV];
        a0[0] = -3.0;
        let a = solve(&unit_mass(), &a0, &a0, &mut cs);
        // Stationarity: (a − a0) = f = −a/R  ⇒  a = a0 / (1 + 1/R).
        let want = -3.0 / (1.0 + 2.0);
        assert!((a[0] - want).abs() < 1e-12, "{}", a[0]);
        assert!((cs[0].force[0] - (-want / 0.5)).abs() < 1e-12);
        // Pulling away from the limit: no force.
        a0[0] = 3.0;
        let a = solve(&unit_mass(), &a0, &a0, &mut cs);
        assert_eq!(a[0], 3.0);
        assert_eq!(cs[0].force[0], 0.0);
    }

    #[test]
    fn friction_loss_saturates_at_its_bound() {
        let mut c = Constraint::new(ForceSet::Loss { loss: 0.25 }, 1);
        c.jacobian[0][VALVE] = 1.0;
        c.r[0] = 1e-3;
        let mut cs = [c];
        let mut a0 = [0.0; NV];
        a0[VALVE] = 10.0;
        let a = solve(&unit_mass(), &a0, &a0, &mut cs);
        assert!((cs[0].force[0] + 0.25).abs() < 1e-12, "{:?}", cs[0].force);
        assert!((a[VALVE] - 9.75).abs() < 1e-12);
    }

    /// The solution satisfies the optimality conditions of the dual problem: forces in the
    /// cone, and the cone's complementarity.
    #[test]
    fn a_sliding_contact_lies_on_its_cone_and_opposes_the_slip() {
        // A point on dof 0 (normal) and dofs 1, 2 (tangential), torsion on dof 3.
        let mu1 = 0.2;
        let mut c = Constraint::new(ForceSet::Contact { mu: mu1 }, 4);
        for i in 0..4 {
            c.jacobian[i][i] = 1.0;
        }
        let r = 0.01;
        c.r = [r, r, r, r * (mu1 / 0.005f64).powi(2)];
        c.a_ref = [1.0, 0.0, 0.0, 0.0];
        let mut cs = [c];
        // Pressed in and sliding hard along dof 1.
        let mut a0 = [0.0; NV];
        a0[0] = -5.0;
        a0[1] = 50.0;
        a0[3] = 1.0;
        let a = solve(&unit_mass(), &a0, &a0, &mut cs);
        let f = cs[0].force;
        assert!(f[0] > 0.0);
        let weighted = ((f[1] / mu1).powi(2) + (f[2] / mu1).powi(2) + (f[3] / 0.005).powi(2)).sqrt();
        assert!((weighted - f[0]).abs() < 1e-9 * f[0], "{weighted} vs {}", f[0]);
        assert!(f[1] < 0.0, "friction opposes the slide: {f:?}");
        // Newton's second law per dof: (a − a0) = Jᵀ f with unit masses.
        for i in 0..4 {
            assert!((a[i] - a0[i] - f[i]).abs() < 1e-9, "dof {i}");
        }
    }

    #[test]
    fn the_solve_minimises_the_cost_against_random_perturbations() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let mut mass = unit_mass();
        mass.fingers[0] = Matrix3::new(2.0, 0.3, 0.1, 0.3, 1.0, 0.2, 0.1, 0.2, 0.5) * 1e-3;
        mass.valve = 2e-3;
        for _ in 0..20 {
            let mut c = Constraint::new(ForceSet::Contact { mu: 0.2 }, 4);
            for row in c.jacobian.iter_mut() {
                for k in [0, 1, 2, VALVE] {
                    row[k] = rng.random_range(-0.1..0.1);
                }
            }
            c.r = [0.5, 0.5, 0.5, 800.0];
            c.a_ref = [rng.random_range(-5.0..5.0), 0.0, 0.0, 0.0];
            let mut lim = Constraint::new(ForceSet::Limit, 1);
            lim.jacobian[0][1] = 1.0;
            lim.r[0] = 30.0;
            lim.a_ref[0] = 2.0;
            let mut cs = [c, lim];
            let a0: [f64; NV] = core::array::from_fn(|i| {
                if i < 3 || i == VALVE {
                    rng.random_range(-50.0..50.0)
                } else {
                    0.0
                }
            });
            let a = solve(&mass, &a0, &[0.0; NV], &mut cs);
            // The cost over all ten degrees of freedom, from the problem's definition.
            let full = |a: &[f64; NV]| -> f64 {
                let d: [f64; NV] = core::array::from_fn(|i| a[i] - a0[i]);
                let mut s = 0.0;
                for i in 0..NV {
                    for j in 0..NV {
                        s += 0.5 * d[i] * mass.entry(i, j) * d[j];
                    }
                }
                for c in &cs {
                    let x: [f64; 4] = core::array::from_fn(|i| {
                        if i < c.rows {
                            c.jacobian[i].iter().zip(a).map(|(j, v)| j * v).sum::<f64>() - c.a_ref[i]
                        } else {
                            0.0
                        }
                    });
                    let (f, _) = c.response(&x);
                    s -= (0..c.rows)
                        .map(|i| f[i] * x[i] + 0.5 * c.r[i] * f[i] * f[i])
                        .sum::<f64>();
                }
                s
            };
            let cost = |a: &[f64; NV]| full(a);
            let best = cost(&a);
            for _ in 0..50 {
                let mut b = a;
                for k in [0, 1, 2, VALVE] {
                    b[k] += rng.random_range(-1e-3..1e-3);
                }
                assert!(
                    cost(&b) >= best - 1e-12 * best.abs().max(1.0),
                    "a perturbation did better"
                );
            }
        }
    }
}
