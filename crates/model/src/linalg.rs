//! Linear-algebra routines for designing gains and filters on a plant's linearisation, done
//! once before a loop starts (allocation is fine here). One set, used by the controller's gain
//! design, its linear balance observer and the simulator's sanity check.
//!
//! * [`ackermann`] — pole placement for a single-input system, K = e_nᵀ 𝒞⁻¹ p(A) with 𝒞 the
//!   controllability matrix and p the desired characteristic polynomial.
//! * [`care_hamiltonian`] — the continuous algebraic Riccati equation
//!   AᵀP + PA − PBR⁻¹BᵀP + Q = 0 through the stable invariant subspace of the Hamiltonian matrix
//!   H = [[A, −BR⁻¹Bᵀ], [−Q, −Aᵀ]], found with the matrix sign function (scaled Newton
//!   iteration): with W = sign(H), [W12; W22 + I] P = −[W11 + I; W21].
//! * [`care_kleinman`] — the same equation by Newton–Kleinman iteration from a stabilising gain
//!   (Lyapunov equations solved through their Kronecker form), an independent check.
//! * [`lyapunov`] — AᵀP + PA + Q = 0 (Kronecker form), used for the capture ellipsoid of the
//!   pole-placement design.
//! * [`discretise`] — zero-order-hold discretisation `(exp(A dt), ∫exp(A s) ds B)`, by scaling
//!   and squaring a 16-term series on the augmented matrix.
//! * [`dare`] — the discrete algebraic Riccati equation, iterated to convergence (`None` if it
//!   does not converge or becomes non-finite).
//! * [`kalman_gain`] — the steady-state Kalman gain from the DARE of the dual system.
//!
//! Matrices are 4×4 (state `[θ − θ*, φ − φ*, θ̇, φ̇]`, rad and rad/s), inputs scalar (torque,
//! N·m), times in s; [`dare`] takes dynamic matrices of any consistent size.

use nalgebra::{
    DMatrix, DVector, Matrix2, Matrix2x4, Matrix4, Matrix4x2, RowVector4, SMatrix, Vector4,
};

type M8 = SMatrix<f64, 8, 8>;

/// Complex number as (re, im).
type C = (f64, f64);

fn cmul(a: C, b: C) -> C {
    (a.0 * b.0 - a.1 * b.1, a.0 * b.1 + a.1 * b.0)
}

/// Coefficients [c0, c1, c2, c3] of the monic polynomial s⁴ + c3 s³ + c2 s² + c1 s + c0 with the
/// given roots (`[re, im]`, complex roots in conjugate pairs). Errors if the result is not real.
pub fn poly_from_roots(roots: &[[f64; 2]]) -> Result<[f64; 4], String> {
    if roots.len() != 4 {
        return Err(format!("need 4 poles, got {}", roots.len()));
    }
    // p(s) = Π (s − r), coefficients lowest first, complex.
    let mut p: Vec<C> = vec![(1.0, 0.0)];
    for r in roots {
        let mut q = vec![(0.0, 0.0); p.len() + 1];
        for (i, &c) in p.iter().enumerate() {
            q[i + 1].0 += c.0;
            q[i + 1].1 += c.1;
            let m = cmul(c, (-r[0], -r[1]));
            q[i].0 += m.0;
            q[i].1 += m.1;
        }
        p = q;
    }
    let scale = p.iter().map(|c| c.0.abs()).fold(1.0, f64::max);
    if p.iter().any(|c| c.1.abs() > 1e-9 * scale) {
        return Err("poles must come in complex-conjugate pairs".into());
    }
    Ok([p[0].0, p[1].0, p[2].0, p[3].0])
}

/// Ackermann's formula: the gain K (τ = −K x) that places the eigenvalues of A − BK at `poles`.
pub fn ackermann(
    a: &Matrix4<f64>,
    b: &Vector4<f64>,
    poles: &[[f64; 2]],
) -> Result<RowVector4<f64>, String> {
    let c = poly_from_roots(poles)?;
    let ctrb = Matrix4::from_columns(&[*b, a * b, a * a * b, a * a * a * b]);
    let inv = ctrb
        .try_inverse()
        .ok_or_else(|| "the linearisation is not controllable".to_string())?;
    let a2 = a * a;
    let a3 = a2 * a;
    let pa = a3 * a + a3 * c[3] + a2 * c[2] + a * c[1] + Matrix4::identity() * c[0];
    Ok(inv.row(3) * pa)
}

/// The unique symmetric P with AᵀP + PA + Q = 0 (A Hurwitz), by the Kronecker form.
pub fn lyapunov(a: &Matrix4<f64>, q: &Matrix4<f64>) -> Result<Matrix4<f64>, String> {
    let n = 4;
    let mut m = DMatrix::<f64>::zeros(n * n, n * n);
    // vec(AᵀP + PA) = (I ⊗ Aᵀ + Aᵀ ⊗ I) vec(P), column-major vec.
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                // (I ⊗ Aᵀ): block (j, j) is Aᵀ → row (j n + i), col (j n + k) = A[k, i].
                m[(j * n + i, j * n + k)] += a[(k, i)];
                // (Aᵀ ⊗ I): block (j, k) is A[k, j] I → row (j n + i), col (k n + i).
                m[(j * n + i, k * n + i)] += a[(k, j)];
            }
        }
    }
    let rhs = DVector::from_iterator(n * n, q.iter().map(|x| -x));
    let sol = m
        .lu()
        .solve(&rhs)
        .ok_or_else(|| "Lyapunov equation is singular".to_string())?;
    let p = Matrix4::from_iterator(sol.iter().copied());
    Ok((p + p.transpose()) * 0.5)
}

/// Residual AᵀP + PA − PBR⁻¹BᵀP + Q of the continuous Riccati equation.
pub fn care_residual(
    a: &Matrix4<f64>,
    b: &Vector4<f64>,
    q: &Matrix4<f64>,
    r: f64,
    p: &Matrix4<f64>,
) -> Matrix4<f64> {
    a.transpose() * p + p * a - p * b * b.transpose() * p / r + q
}

/// The stabilising solution of the CARE by the matrix sign function of the Hamiltonian.
pub fn care_hamiltonian(
    a: &Matrix4<f64>,
    b: &Vector4<f64>,
    q: &Matrix4<f64>,
    r: f64,
) -> Result<Matrix4<f64>, String> {
    if r.is_nan() || r <= 0.0 {
        return Err("LQR input weight must be > 0".into());
    }
    let g = b * b.transpose() / r;
    let mut h = M8::zeros();
    h.fixed_view_mut::<4, 4>(0, 0).copy_from(a);
    h.fixed_view_mut::<4, 4>(0, 4).copy_from(&(-g));
    h.fixed_view_mut::<4, 4>(4, 0).copy_from(&(-q));
    h.fixed_view_mut::<4, 4>(4, 4).copy_from(&(-a.transpose()));
    let mut z = h;
    for _ in 0..100 {
        let zi = z
            .try_inverse()
            .ok_or_else(|| "Hamiltonian has eigenvalues on the imaginary axis".to_string())?;
        // Determinant scaling speeds up convergence.
        let det = z.determinant().abs();
        let c = if det.is_finite() && det > 0.0 {
            det.powf(-1.0 / 8.0)
        } else {
            1.0
        };
        let zn = (z * c + zi / c) * 0.5;
        let diff = (zn - z).norm() / zn.norm();
        z = zn;
        if diff < 1e-13 {
            break;
        }
    }
    let w = z;
    let i4 = Matrix4::<f64>::identity();
    let mut lhs = DMatrix::<f64>::zeros(8, 4);
    let mut rhs = DMatrix::<f64>::zeros(8, 4);
    for i in 0..4 {
        for j in 0..4 {
            lhs[(i, j)] = w[(i, 4 + j)];
            lhs[(4 + i, j)] = w[(4 + i, 4 + j)] + i4[(i, j)];
            rhs[(i, j)] = -(w[(i, j)] + i4[(i, j)]);
            rhs[(4 + i, j)] = -w[(4 + i, j)];
        }
    }
    let svd = lhs.svd(true, true);
    let sol = svd.solve(&rhs, 1e-12)?;
    let p = Matrix4::from_iterator(sol.iter().copied());
    let p = (p + p.transpose()) * 0.5;
    if p.iter().any(|x| !x.is_finite()) {
        return Err("Riccati solution is not finite".into());
    }
    Ok(p)
}

/// The stabilising solution of the CARE by Newton–Kleinman iteration from the stabilising gain
/// `k0`: repeatedly solve (A − BK)ᵀP + P(A − BK) + Q + KᵀRK = 0 and set K = R⁻¹BᵀP.
pub fn care_kleinman(
    a: &Matrix4<f64>,
    b: &Vector4<f64>,
    q: &Matrix4<f64>,
    r: f64,
    k0: &RowVector4<f64>,
) -> Result<Matrix4<f64>, String> {
    let mut k = *k0;
    let mut p = Matrix4::zeros();
    for _ in 0..60 {
        let acl = a - b * k;
        let pn = lyapunov(&acl, &(q + k.transpose() * k * r))?;
        k = b.transpose() * pn / r;
        let diff = (pn - p).norm() / pn.norm().max(1e-300);
        p = pn;
        if diff < 1e-13 {
            break;
        }
    }
    Ok(p)
}

/// Eigenvalues (re, im) of a 4×4 matrix.
pub fn eigenvalues(m: &Matrix4<f64>) -> Vec<(f64, f64)> {
    m.complex_eigenvalues()
        .iter()
        .map(|c| (c.re, c.im))
        .collect()
}

/// Zero-order-hold discretisation of `ẋ = A x + B u` at `dt`: `(exp(A dt), ∫exp(A s) ds B)`.
pub fn discretise(a: &Matrix4<f64>, b: &Vector4<f64>, dt: f64) -> (Matrix4<f64>, Vector4<f64>) {
    // Scaling and squaring on the augmented system keeps the series short and accurate.
    let mut m = nalgebra::Matrix5::<f64>::zeros();
    m.fixed_view_mut::<4, 4>(0, 0).copy_from(&(a * dt));
    m.fixed_view_mut::<4, 1>(0, 4).copy_from(&(b * dt));
    let norm = m.abs().row_sum().max();
    let squarings = if norm > 0.5 {
        (norm / 0.5).log2().ceil() as u32
    } else {
        0
    };
    let ms = m / f64::from(2u32.pow(squarings));
    let mut e = nalgebra::Matrix5::<f64>::identity();
    let mut term = nalgebra::Matrix5::<f64>::identity();
    for k in 1..=16 {
        term = term * ms / k as f64;
        e += term;
    }
    for _ in 0..squarings {
        e = e * e;
    }
    (
        e.fixed_view::<4, 4>(0, 0).into_owned(),
        e.fixed_view::<4, 1>(0, 4).into_owned(),
    )
}

/// Solves the discrete algebraic Riccati equation
/// `P = AᵀPA − AᵀPB (R + BᵀPB)⁻¹ BᵀPA + Q` by iterating it from `P = Q`; `None` if it does
/// not converge. Dynamic matrices: it runs once, before the loop.
pub fn dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Option<DMatrix<f64>> {
    let mut p = q.clone();
    for _ in 0..200_000 {
        let s = r + b.transpose() * &p * b;
        let k = s.try_inverse()? * b.transpose() * &p * a;
        let next = q + a.transpose() * &p * a - a.transpose() * &p * b * k;
        let next = (&next + next.transpose()) * 0.5;
        let diff = (&next - &p).abs().max();
        p = next;
        if !p.iter().all(|x| x.is_finite()) {
            return None;
        }
        if diff <= 1e-11 * p.abs().max().max(1.0) {
            return Some(p);
        }
    }
    None
}

/// Steady-state Kalman gain `M` (x̂ = x̄ + M (y − C x̄)) for `x⁺ = A x + B u + w`, `y = C x + v`,
/// `cov w = W`, `cov v = V`: the DARE of the dual system gives the prior covariance `P`, and
/// `M = P Cᵀ (C P Cᵀ + V)⁻¹`.
pub fn kalman_gain(
    a: &Matrix4<f64>,
    c: &Matrix2x4<f64>,
    w: &Matrix4<f64>,
    v: &Matrix2<f64>,
) -> Option<Matrix4x2<f64>> {
    let p = dare(
        &dyn_of(&a.transpose()),
        &dyn_of(&c.transpose()),
        &dyn_of(w),
        &dyn_of(v),
    )?;
    let p = Matrix4::from_iterator(p.iter().copied());
    let s = (c * p * c.transpose() + v).try_inverse()?;
    Some(p * c.transpose() * s)
}

fn dyn_of<R: nalgebra::Dim, C: nalgebra::Dim, S: nalgebra::RawStorage<f64, R, C>>(
    m: &nalgebra::Matrix<f64, R, C, S>,
) -> DMatrix<f64> {
    DMatrix::from_iterator(m.nrows(), m.ncols(), m.iter().copied())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Plant;

    fn lin() -> (Matrix4<f64>, Vector4<f64>) {
        crate::Gymnast::new(crate::GymnastParams::default()).linearize()
    }

    #[test]
    fn polynomial_from_poles() {
        // (s + 1)(s + 2)(s² + 2s + 5) = s⁴ + 5s³ + 13s² + 19s + 10.
        let c = poly_from_roots(&[[-1.0, 0.0], [-2.0, 0.0], [-1.0, 2.0], [-1.0, -2.0]]).unwrap();
        let want = [10.0, 19.0, 13.0, 5.0];
        for i in 0..4 {
            assert!((c[i] - want[i]).abs() < 1e-12, "{c:?}");
        }
        assert!(poly_from_roots(&[[-1.0, 1.0], [-2.0, 0.0], [-1.0, 2.0], [-1.0, -2.0]]).is_err());
    }

    #[test]
    fn ackermann_places_the_report_poles() {
        let (a, b) = lin();
        let poles = [[-4.6, 6.13], [-4.6, -6.13], [-23.0, 0.0], [-23.0, 0.0]];
        let k = ackermann(&a, &b, &poles).unwrap();
        let mut ev = eigenvalues(&(a - b * k));
        ev.sort_by(|x, y| x.1.partial_cmp(&y.1).unwrap());
        // Characteristic polynomial of A − BK must equal the desired one (robust to the double pole).
        let c = poly_from_roots(&poles).unwrap();
        let acl = a - b * k;
        let m = acl * acl * acl * acl
            + acl * acl * acl * c[3]
            + acl * acl * c[2]
            + acl * c[1]
            + Matrix4::identity() * c[0];
        assert!(
            m.norm() < 1e-6 * (acl.norm().powi(4)),
            "Cayley–Hamilton residual {}",
            m.norm()
        );
        let complex: Vec<_> = ev.iter().filter(|e| e.1.abs() > 1.0).collect();
        assert_eq!(complex.len(), 2, "{ev:?}");
        for e in complex {
            assert!(
                (e.0 + 4.6).abs() < 1e-6 && (e.1.abs() - 6.13).abs() < 1e-6,
                "{ev:?}"
            );
        }
        for e in ev.iter().filter(|e| e.1.abs() <= 1.0) {
            assert!((e.0 + 23.0).abs() < 1e-3 && e.1.abs() < 1e-3, "{ev:?}");
        }
    }

    #[test]
    fn lqr_hamiltonian_matches_kleinman_and_solves_the_riccati_equation() {
        let (a, b) = lin();
        let rig = crate::RigFile::default_gymnast();
        let bc = &rig.gymnast_controller().unwrap().balance;
        for (qd, r) in [
            (bc.lqr_q_diag, bc.lqr_r),
            ([1.0, 1.0, 1.0, 1.0], 0.1),
            ([500.0, 50.0, 5.0, 1.0], 3.0),
        ] {
            let q = Matrix4::from_diagonal(&Vector4::from(qd));
            let ph = care_hamiltonian(&a, &b, &q, r).unwrap();
            let res = care_residual(&a, &b, &q, r, &ph);
            assert!(
                res.norm() < 1e-8 * ph.norm().max(1.0),
                "residual {}",
                res.norm()
            );
            // Independent: Newton–Kleinman from the pole-placement gain.
            let k0 = ackermann(&a, &b, &bc.poles).unwrap();
            let pk = care_kleinman(&a, &b, &q, r, &k0).unwrap();
            assert!((ph - pk).norm() < 1e-7 * ph.norm(), "{ph} vs {pk}");
            let k: RowVector4<f64> = b.transpose() * ph / r;
            assert!(eigenvalues(&(a - b * k)).iter().all(|e| e.0 < 0.0));
            // P is symmetric positive definite.
            assert!(ph.symmetric_eigenvalues().iter().all(|&l| l > 0.0));
        }
    }

    #[test]
    fn scalar_riccati_by_hand() {
        // ẋ = a x + b u embedded in 4×4 with decoupled stable states: for the first state
        // 2 a p − p² b² / r + q = 0 → p = r (a + sqrt(a² + b² q / r)) / b².
        let mut a = Matrix4::zeros();
        a[(0, 0)] = 2.0;
        a[(1, 1)] = -1.0;
        a[(2, 2)] = -2.0;
        a[(3, 3)] = -3.0;
        let b = Vector4::new(1.5, 0.0, 0.0, 0.0);
        let q = Matrix4::from_diagonal(&Vector4::new(3.0, 1.0, 1.0, 1.0));
        let r = 0.5;
        let p = care_hamiltonian(&a, &b, &q, r).unwrap();
        let want = r * (2.0 + (4.0 + 2.25 * 3.0 / r).sqrt()) / 2.25;
        assert!((p[(0, 0)] - want).abs() < 1e-9, "{} vs {want}", p[(0, 0)]);
        // Uncontrolled stable states: 2 a_i p_i + 1 = 0.
        assert!((p[(1, 1)] - 0.5).abs() < 1e-9);
        assert!((p[(3, 3)] - 1.0 / 6.0).abs() < 1e-9);
    }

    #[test]
    fn lyapunov_by_hand() {
        let a = Matrix4::from_diagonal(&Vector4::new(-1.0, -2.0, -4.0, -0.5));
        let q = Matrix4::identity();
        let p = lyapunov(&a, &q).unwrap();
        for (i, ai) in [-1.0, -2.0, -4.0, -0.5].iter().enumerate() {
            assert!((p[(i, i)] + 1.0 / (2.0 * ai)).abs() < 1e-12);
        }
    }

    #[test]
    fn discretisation_matches_a_double_integrator() {
        let mut a = Matrix4::zeros();
        a[(0, 2)] = 1.0;
        a[(1, 3)] = 1.0;
        let b = Vector4::new(0.0, 0.0, 0.0, 1.0);
        let (ad, bd) = discretise(&a, &b, 0.1);
        assert!((ad[(0, 2)] - 0.1).abs() < 1e-14);
        assert!((bd[1] - 0.005).abs() < 1e-14 && (bd[3] - 0.1).abs() < 1e-14);
    }
}
