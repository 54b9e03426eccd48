//! The paper's contact-force baseline: a linear regression of the count on
//! the vertical tactile force, fitted on frames before the lift or after it
//! (its Table I).

use serde::{Deserialize, Serialize};

use handful_core::arm::ArmModel;
use handful_core::hand::HandModel;
use handful_core::msg::{CountEstimate, Method};

use crate::features::vertical_tactile_force;
use crate::{finite_inputs, point_estimate, Estimator, TrialInput};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ForceRegression {
    /// count = intercept + slope * force (N).
    pub intercept: f64,
    pub slope: f64,
    /// "before_lift" or "after_lift": which frames it was fitted on.
    pub moment: String,
    #[serde(skip)]
    pub hand: HandModel,
    #[serde(skip)]
    pub arm: ArmModel,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FitError {
    #[error("no trials to fit on")]
    Empty,
    #[error("every trial has the same vertical force ({0} N): the slope is undetermined")]
    Degenerate(f64),
}

impl ForceRegression {
    /// Least squares over `(input, count)` pairs.
    pub fn fit(samples: &[(TrialInput, u32)], moment: &str) -> Result<Self, FitError> {
        let (hand, arm) = (HandModel::default(), ArmModel::default());
        let pts: Vec<(f64, f64)> = samples
            .iter()
            .filter(|(i, _)| finite_inputs(i))
            .map(|(i, c)| (vertical_tactile_force(&hand, &arm, i), *c as f64))
            .collect();
        let (intercept, slope) = least_squares(&pts)?;
        Ok(ForceRegression {
            intercept,
            slope,
            moment: moment.into(),
            hand,
            arm,
        })
    }
}

/// The line through `(x, y)` points by least squares: (intercept, slope).
pub fn least_squares(pts: &[(f64, f64)]) -> Result<(f64, f64), FitError> {
    if pts.is_empty() {
        return Err(FitError::Empty);
    }
    let n = pts.len() as f64;
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    if sxx <= 1e-18 * n {
        return Err(FitError::Degenerate(mx));
    }
    let slope = sxy / sxx;
    Ok((my - slope * mx, slope))
}

impl Estimator for ForceRegression {
    fn method(&self) -> Method {
        Method::Force
    }

    fn estimate(&self, input: &TrialInput) -> CountEstimate {
        let valid = finite_inputs(input);
        let expected = if valid {
            (self.intercept + self.slope * vertical_tactile_force(&self.hand, &self.arm, input))
                .max(0.0)
        } else {
            f64::NAN
        };
        point_estimate(
            Method::Force,
            &format!("force-{}", self.moment),
            input,
            expected,
            valid,
        )
    }
}
