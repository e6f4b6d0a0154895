//! Gain design for the full-state balance law, done once at start (allocation is fine here):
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
//!
//! Matrices are 4×4 (state `[θ − π, φ, θ̇, φ̇]`), inputs scalar (torque, N·m).

use nalgebra::{DMatrix, DVector, Matrix4, RowVector4, SMatrix, Vector4};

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
