//! The only module that names nalgebra.
//!
//! Everything else in the crate speaks plain `[f64; N]` arrays, so that a nalgebra upgrade (or a
//! swap for a hand-written solver) touches this file alone, and so that the public APIs of
//! [`crate::ode`] and [`crate::kinetic`] never leak a third-party type.

use nalgebra::{SMatrix, SVector};

/// A fixed-size column vector.
pub(crate) type Vector<const N: usize> = SVector<f64, N>;

/// A fixed-size square matrix.
pub(crate) type Matrix<const N: usize> = SMatrix<f64, N, N>;

/// Converts a row-major array (`m[row][column]`, the layout of a Jacobian `∂f_i/∂y_j`) into a
/// matrix.
fn matrix_from_rows<const N: usize>(m: &[[f64; N]; N]) -> Matrix<N> {
    Matrix::<N>::from_fn(|i, j| m[i][j])
}

/// An LU factorisation with partial pivoting, kept so that one factorisation serves the several
/// right-hand sides of a Rosenbrock step.
///
/// Written out rather than taken from `nalgebra::linalg::LU`: nalgebra's factorisations need
/// typenum-backed `DimMin` bounds that a `const N: usize` generic cannot satisfy, and those
/// bounds would then leak into every generic signature of the ODE module. For the 2–6
/// equations this crate integrates, the textbook algorithm is as fast and as accurate.
pub(crate) struct Lu<const N: usize> {
    /// `L` (unit diagonal, below) and `U` (on and above the diagonal) in one matrix.
    lu: Matrix<N>,
    /// Row `i` of the factorised matrix is row `perm[i]` of the original.
    perm: [usize; N],
}

impl<const N: usize> Lu<N> {
    /// Factorises `m` (row-major); `None` when it is singular to working precision or holds a
    /// non-finite entry, which the caller treats as a failed step rather than a crash.
    pub(crate) fn new(m: &[[f64; N]; N]) -> Option<Self> {
        if m.iter().flatten().any(|v| !v.is_finite()) {
            return None;
        }
        let mut lu = matrix_from_rows(m);
        let mut perm: [usize; N] = std::array::from_fn(|i| i);
        let scale = m.iter().flatten().fold(0.0_f64, |a, v| a.max(v.abs()));
        for k in 0..N {
            let pivot_row = (k..N)
                .max_by(|&i, &j| lu[(i, k)].abs().total_cmp(&lu[(j, k)].abs()))
                .unwrap_or(k);
            let pivot = lu[(pivot_row, k)];
            if pivot.abs() <= f64::EPSILON * scale * N as f64 || pivot == 0.0 {
                return None;
            }
            if pivot_row != k {
                lu.swap_rows(k, pivot_row);
                perm.swap(k, pivot_row);
            }
            for i in k + 1..N {
                let l = lu[(i, k)] / pivot;
                lu[(i, k)] = l;
                for j in k + 1..N {
                    lu[(i, j)] -= l * lu[(k, j)];
                }
            }
        }
        Some(Self { lu, perm })
    }

    /// Solves `M x = b`.
    pub(crate) fn solve(&self, b: &[f64; N]) -> [f64; N] {
        let mut x = Vector::<N>::from_fn(|i, _| b[self.perm[i]]);
        for i in 0..N {
            for j in 0..i {
                x[i] -= self.lu[(i, j)] * x[j];
            }
        }
        for i in (0..N).rev() {
            for j in i + 1..N {
                x[i] -= self.lu[(i, j)] * x[j];
            }
            x[i] /= self.lu[(i, i)];
        }
        std::array::from_fn(|i| x[i])
    }
}

/// Eigenvalues of a real 2×2 matrix as `(re, im)` pairs, sorted by decreasing real part.
///
/// Computed by nalgebra's Schur decomposition rather than the trace/determinant formula, so
/// that tests comparing it with a closed form exercise an independent route.
#[cfg(test)]
pub(crate) fn eigenvalues_2x2(m: &[[f64; 2]; 2]) -> [(f64, f64); 2] {
    let ev = matrix_from_rows(m).complex_eigenvalues();
    let mut out = [(ev[0].re, ev[0].im), (ev[1].re, ev[1].im)];
    out.sort_by(|p, q| q.0.total_cmp(&p.0));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lu_solves_a_pivoting_system() {
        // A zero leading pivot: fails without row exchanges.
        let m = [[0.0, 2.0, 1.0], [1.0, 1.0, 0.0], [3.0, 0.0, 1.0]];
        let x_true = [1.0, -2.0, 0.5];
        let b: [f64; 3] = std::array::from_fn(|i| (0..3).map(|j| m[i][j] * x_true[j]).sum());
        let x = Lu::new(&m).unwrap().solve(&b);
        for (xi, ti) in x.iter().zip(x_true) {
            assert!((xi - ti).abs() < 1e-14, "{x:?}");
        }
    }

    #[test]
    fn lu_refuses_singular_and_non_finite() {
        assert!(Lu::new(&[[1.0, 2.0], [2.0, 4.0]]).is_none());
        assert!(Lu::new(&[[f64::NAN, 0.0], [0.0, 1.0]]).is_none());
    }

    #[test]
    fn eigenvalues_of_triangular_and_rotation() {
        let ev = eigenvalues_2x2(&[[-1.0, 5.0], [0.0, -3.0]]);
        assert!((ev[0].0 + 1.0).abs() < 1e-14 && (ev[1].0 + 3.0).abs() < 1e-14);
        let rot = eigenvalues_2x2(&[[0.0, -1.0], [1.0, 0.0]]);
        assert!(rot[0].0.abs() < 1e-14 && (rot[0].1.abs() - 1.0).abs() < 1e-14);
    }
}
