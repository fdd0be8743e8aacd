//! Bancroft's closed-form fix: the start points of the Gauss-Newton fit.
//!
//! Input: the used measurements as rows (speaker position, pseudorange P_i = |X - S_i| + b, weight
//! 1/sigma^2), weighted least squares when over-determined.
//! Output: 0, 1 or 2 candidate states (x, y, z, b) (m); for exact data one of them is the true fix.

use nalgebra::{Matrix4, Vector3, Vector4};

use super::{normal_equations, Rejection, Row};

/// Bancroft's closed-form solution of P_i = |X - S_i| + b, weighted least squares when
/// over-determined. Returns the (x, y, z, b) candidates (0, 1 or 2); for exact data one of them is
/// the true fix. `speakers[i]` is the position of the speaker behind `pseudoranges[i]`; slices of
/// unequal length, non-finite values or a singular system give no candidates.
pub fn bancroft(speakers: &[[f64; 3]], pseudoranges: &[f64], weights: &[f64]) -> Vec<[f64; 4]> {
    if speakers.len() != pseudoranges.len() || speakers.len() != weights.len() {
        return Vec::new();
    }
    let rows: Vec<Row> = speakers
        .iter()
        .zip(pseudoranges)
        .zip(weights)
        .map(|((&position, &pseudorange), &weight)| Row {
            position: Vector3::from(position),
            pseudorange,
            weight,
        })
        .collect();
    candidates(&rows)
        .map(|c| c.into_iter().map(Into::into).collect())
        .unwrap_or_default()
}

/// Bancroft with the speakers centred on their weighted centroid and the pseudoranges shifted so
/// their weighted mean equals the speakers' spread: both leave P_i - b and X - S_i unchanged and
/// keep B^T W B well conditioned (with the mean pseudorange at zero it would be singular for four
/// speakers).
pub(super) fn candidates(rows: &[Row]) -> Result<Vec<Vector4<f64>>, Rejection> {
    let total_weight: f64 = rows.iter().map(|r| r.weight).sum();
    let centroid = rows
        .iter()
        .fold(Vector3::zeros(), |sum, r| sum + r.position * r.weight / total_weight);
    let mean_pseudorange: f64 = rows.iter().map(|r| r.weight * r.pseudorange / total_weight).sum();
    let spread = (rows
        .iter()
        .map(|r| r.weight * (r.position - centroid).norm_squared())
        .sum::<f64>()
        / total_weight)
        .sqrt();
    let time_shift = spread - mean_pseudorange;

    // Rows a_i = (S_i, P_i) satisfy <a_i, y> = <a_i, a_i>/2 + <y, y>/2 for y = (X, b) under the
    // Lorentz product <u, v> = u0 v0 + u1 v1 + u2 v2 - u3 v3; so B M y = alpha + lambda e with
    // lambda = <y, y>/2, solved in the least-squares sense for M y = u + lambda v.
    let mut normal = Matrix4::zeros();
    let mut b_alpha = Vector4::zeros();
    let mut b_ones = Vector4::zeros();
    for r in rows {
        let a = (r.position - centroid).push(r.pseudorange + time_shift);
        let alpha = 0.5 * lorentz(&a, &a);
        normal += r.weight * a * a.transpose();
        b_alpha += r.weight * alpha * a;
        b_ones += r.weight * a;
    }
    if !normal.iter().chain(b_alpha.iter()).all(|v| v.is_finite()) {
        return Err(Rejection::NonFinite);
    }
    let cholesky = normal_equations::factor(&normal).ok_or(Rejection::Degenerate)?;
    let u = cholesky.solve(&b_alpha);
    let v = cholesky.solve(&b_ones);

    // <y, y> = 2 lambda gives <v,v> lambda^2 + 2 (<u,v> - 1) lambda + <u,u> = 0.
    let lambdas = lambda_roots(lorentz(&v, &v), lorentz(&u, &v), lorentz(&u, &u));
    Ok(lambdas
        .into_iter()
        .map(|lambda| {
            let my = u + lambda * v;
            (my.xyz() + centroid).push(-my.w - time_shift)
        })
        .filter(|c| c.iter().all(|x| x.is_finite()))
        .collect())
}

/// The Lorentz product <u, v> = u0 v0 + u1 v1 + u2 v2 - u3 v3.
fn lorentz(u: &Vector4<f64>, v: &Vector4<f64>) -> f64 {
    u.xyz().dot(&v.xyz()) - u.w * v.w
}

/// The roots of <v,v> lambda^2 + 2 (<u,v> - 1) lambda + <u,u> = 0, given the three Lorentz
/// products, under whichever Lorentz product the caller's problem has (4D here, 3D with the
/// depth known): one where the quadratic degenerates, the vertex where noise pushed the
/// discriminant slightly negative (it is then the best start), else both.
pub(super) fn lambda_roots(vv: f64, uv: f64, uu: f64) -> Vec<f64> {
    let (qa, qb, qc) = (vv, 2.0 * (uv - 1.0), uu);
    if qa.abs() <= 1e-12 * (qb.abs() + qc.abs()) {
        return vec![-qc / qb];
    }
    let root = (qb * qb - 4.0 * qa * qc).max(0.0).sqrt();
    if root == 0.0 {
        vec![-qb / (2.0 * qa)]
    } else {
        let q = -0.5 * (qb + qb.signum() * root);
        vec![q / qa, qc / q]
    }
}
