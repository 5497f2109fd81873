//! Nonlinear least squares through the `levenberg-marquardt` crate, for residuals given as a
//! closure (central-difference Jacobian), with the parameters' covariance at the optimum.

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::{storage::Owned, DMatrix, DVector, Dyn};

/// What a fit found.
#[derive(Debug, Clone, PartialEq)]
pub struct LsqFit {
    pub params: Vec<f64>,
    /// Sum of squared residuals.
    pub rss: f64,
    pub residuals: usize,
    /// Standard errors of the parameters (σ̂² (JᵀJ)⁻¹), NaN where JᵀJ is singular.
    pub std_err: Vec<f64>,
    pub evaluations: usize,
}

/// The fit stopped without converging.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("the least-squares fit did not converge ({0})")]
pub struct NotConverged(pub String);

struct Problem<'a, F: Fn(&[f64]) -> Option<Vec<f64>>> {
    x: Vec<f64>,
    f: &'a F,
    step: &'a [f64],
}

impl<F: Fn(&[f64]) -> Option<Vec<f64>>> Problem<'_, F> {
    /// Central differences: two evaluations per parameter (the residuals at x itself are
    /// not needed).
    fn jac(&self) -> Option<DMatrix<f64>> {
        let mut columns = Vec::with_capacity(self.x.len());
        for k in 0..self.x.len() {
            let mut hi = self.x.clone();
            let mut lo = self.x.clone();
            hi[k] += self.step[k];
            lo[k] -= self.step[k];
            let (rh, rl) = ((self.f)(&hi)?, (self.f)(&lo)?);
            if rh.len() != rl.len() {
                return None;
            }
            let h = 2.0 * self.step[k];
            columns.push(
                rh.iter()
                    .zip(&rl)
                    .map(|(a, b)| (a - b) / h)
                    .collect::<Vec<_>>(),
            );
        }
        let m = columns.first()?.len();
        if columns.iter().any(|c| c.len() != m) {
            return None;
        }
        Some(DMatrix::from_fn(m, columns.len(), |i, k| columns[k][i]))
    }
}

impl<F: Fn(&[f64]) -> Option<Vec<f64>>> LeastSquaresProblem<f64, Dyn, Dyn> for Problem<'_, F> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.x = x.iter().copied().collect();
    }

    fn params(&self) -> DVector<f64> {
        DVector::from_vec(self.x.clone())
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        (self.f)(&self.x).map(DVector::from_vec)
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        self.jac()
    }
}

/// Minimises the squared norm of `residuals` from `start`; `step` is each parameter's
/// finite-difference step.
pub fn fit<F: Fn(&[f64]) -> Option<Vec<f64>>>(
    residuals: &F,
    start: &[f64],
    step: &[f64],
) -> Result<LsqFit, NotConverged> {
    let problem = Problem {
        x: start.to_vec(),
        f: residuals,
        step,
    };
    let (problem, report) = LevenbergMarquardt::new()
        .with_patience(200)
        .minimize(problem);
    if !report.termination.was_successful() {
        return Err(NotConverged(format!("{:?}", report.termination)));
    }
    let r = residuals(&problem.x).ok_or_else(|| NotConverged("no residuals".into()))?;
    let rss: f64 = r.iter().map(|v| v * v).sum();
    let p = problem.x.len();
    let dof = r.len().saturating_sub(p).max(1) as f64;
    let std_err = match problem.jac() {
        Some(j) => {
            let jtj = j.transpose() * &j;
            match jtj.try_inverse() {
                Some(inv) => (0..p)
                    .map(|k| (inv[(k, k)] * rss / dof).max(0.0).sqrt())
                    .collect(),
                None => vec![f64::NAN; p],
            }
        }
        None => vec![f64::NAN; p],
    };
    Ok(LsqFit {
        params: problem.x,
        rss,
        residuals: r.len(),
        std_err,
        evaluations: report.number_of_evaluations,
    })
}
