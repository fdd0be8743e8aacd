//! The normal equations that the start points, the fit and the DOPs share.
//!
//! Input: a normal matrix N = A^T W A over (x, y, z, b) (and, for the fit with an unknown
//! sample clock, its ratio error), symmetric and on the stack.
//! Output: its Cholesky factor (for solves), or `None` when N is singular to working precision;
//! and N^-1, exactly symmetric (the covariance, or G for the DOPs).

use nalgebra::{Cholesky, Const, SMatrix};

/// A Cholesky pivot below this fraction of its diagonal entry marks the normal matrix singular: the
/// column is then within ~1e-6 rad of the span of the others (GDOP of order 1e6).
const RELATIVE_PIVOT_FLOOR: f64 = 1e-12;

/// The Cholesky factor of `normal`; `None` when it is not finite, not positive definite, or a pivot
/// falls below [`RELATIVE_PIVOT_FLOOR`] of its diagonal entry (ill-conditioned).
pub(super) fn factor<const D: usize>(normal: &SMatrix<f64, D, D>) -> Option<Cholesky<f64, Const<D>>> {
    let cholesky = Cholesky::new(*normal)?;
    // nalgebra refuses only a zero, negative or NaN pivot. The pivot is what is left of N_jj after
    // the earlier columns, L_jj^2, so the floor is checked on L's diagonal; NaN fails the comparison.
    let l = cholesky.l_dirty();
    (0..D)
        .all(|j| l[(j, j)].is_finite() && l[(j, j)] * l[(j, j)] > RELATIVE_PIVOT_FLOOR * normal[(j, j)])
        .then_some(cholesky)
}

/// N^-1 from its factor, averaged with its transpose: the solves leave rounding asymmetry, and a
/// covariance must be exactly symmetric (so its columns are its rows, too).
pub(super) fn symmetric_inverse<const D: usize>(cholesky: &Cholesky<f64, Const<D>>) -> SMatrix<f64, D, D> {
    let inverse = cholesky.inverse();
    (inverse + inverse.transpose()) * 0.5
}

#[cfg(test)]
mod tests {
    use nalgebra::{Matrix4, Vector4};

    use super::*;

    /// A^T A for columns e1, e2, e3 and (1, 1, 0, gap): positive definite, the last column `gap`
    /// from the span of the others, so the last pivot is gap^2 against a diagonal entry of 2 + gap^2.
    fn nearly_singular(gap: f64) -> Matrix4<f64> {
        let a = Matrix4::from_columns(&[
            Vector4::x(),
            Vector4::y(),
            Vector4::z(),
            Vector4::new(1.0, 1.0, 0.0, gap),
        ]);
        a.transpose() * a
    }

    #[test]
    fn a_positive_pivot_below_the_floor_is_singular() {
        // Last pivot over its diagonal entry: 5e-13, which nalgebra alone accepts; then 5e-11.
        assert!(Cholesky::new(nearly_singular(1e-6)).is_some());
        assert!(factor(&nearly_singular(1e-6)).is_none());
        assert!(factor(&nearly_singular(1e-5)).is_some());
        assert!(factor(&Matrix4::from_element(f64::NAN)).is_none());
        assert!(factor(&(Matrix4::identity() * f64::INFINITY)).is_none());
    }
}
