//! Exploration (ignored): does one balance gain K stabilise every perturbed gymnast of
//! `rig scenario gymnast-robust --save-rigs DIR` (`GYM_RIGS=DIR`)? Each plant's linearisation
//! at the handstand, its motor's torque per commanded N·m, the stream period and the
//! actuation delay (zero-order hold, the delayed torque as a fifth state) give the sampled
//! closed loop's spectral radius for a K: the nominal design's, then the best a random search
//! around it finds for the worst plant.
mod common;

use nalgebra::{DMatrix, Matrix4, RowVector4, Vector4};
use rig_model::config::{ControllerConfig, RigFile};
use rig_model::{AnyPlant, Plant};

/// e^{A t} and ∫0^t e^{A s} ds B by a fine midpoint sum (4x4: plenty fast).
fn zoh(a: &Matrix4<f64>, b: &Vector4<f64>, t: f64) -> (Matrix4<f64>, Vector4<f64>) {
    let n = 400;
    let h = t / n as f64;
    let step = (a * h).exp();
    let mut e = Matrix4::identity();
    let mut g = Vector4::zeros();
    let half = (a * (h / 2.0)).exp();
    for _ in 0..n {
        g += e * half * b * h;
        e = step * e;
    }
    (e, g)
}

/// Spectral radius of the sampled loop with delay `d` < period `t`: x+ = Φx + Γ1 u_prev + Γ0 u,
/// u = −K x.
fn radius(a: &Matrix4<f64>, b: &Vector4<f64>, k: &RowVector4<f64>, t: f64, d: f64) -> f64 {
    let (phi, _) = zoh(a, b, t);
    let (e_rest, g_rest) = zoh(a, b, t - d);
    let (_, g_d) = zoh(a, b, d);
    let g0 = g_rest;
    let g1 = e_rest * g_d;
    let mut m = DMatrix::<f64>::zeros(5, 5);
    let acl = phi - g0 * k;
    for i in 0..4 {
        for j in 0..4 {
            m[(i, j)] = acl[(i, j)];
        }
        m[(i, 4)] = g1[i];
    }
    for j in 0..4 {
        m[(4, j)] = -k[j];
    }
    m.complex_eigenvalues()
        .iter()
        .map(|c| c.norm())
        .fold(0.0, f64::max)
}

#[test]
#[ignore]
fn robust_balance_explore() {
    let mut plants = Vec::new();
    let mut nominal_k = None;
    let paths = common::rig_files("GYM_RIGS", "/tmp/grigs");
    let (t, d) = (0.004, 0.0029);
    for p in &paths {
        let rig = RigFile::load(Some(p)).unwrap();
        let AnyPlant::Gymnast(truth) = rig.simulated_plant() else {
            panic!()
        };
        let AnyPlant::Gymnast(model) = rig.plant_model() else {
            panic!()
        };
        let gain = rig.simulated_motor().stall_torque_nm / rig.motor.stall_torque_nm;
        let (a, b) = truth.linearize();
        let ControllerConfig::Gymnast(c) = &rig.controller else {
            panic!()
        };
        let k = rig_controller::gymnast::BalanceDesign::new(&model, &c.balance, 3.823)
            .unwrap()
            .k;
        nominal_k.get_or_insert(k);
        plants.push((
            p.file_stem().unwrap().to_string_lossy().to_string(),
            a,
            b * gain,
        ));
    }
    let k0 = nominal_k.unwrap();
    let worst = |k: &RowVector4<f64>| {
        plants
            .iter()
            .map(|(_, a, b)| radius(a, b, k, t, d))
            .fold(0.0, f64::max)
    };
    for (name, a, b) in &plants {
        println!("{name}: nominal K radius {:.4}", radius(a, b, &k0, t, d));
    }
    println!("nominal K {k0:.3}: worst radius {:.4}", worst(&k0));
    // Random search in log-gain space around the nominal K.
    let mut best = (worst(&k0), k0);
    let mut seed = 12345u64;
    let mut rnd = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    let mut spread = 0.5;
    for it in 0..3000 {
        let mut k = best.1;
        for j in 0..4 {
            k[j] *= (spread * rnd()).exp();
        }
        let w = worst(&k);
        if w < best.0 {
            best = (w, k);
        }
        if it % 500 == 499 {
            spread *= 0.6;
            println!(
                "after {} tries: worst radius {:.4} with K {:.3}",
                it + 1,
                best.0,
                best.1
            );
        }
    }
    for (name, a, b) in &plants {
        println!("{name}: best K radius {:.4}", radius(a, b, &best.1, t, d));
    }
}
