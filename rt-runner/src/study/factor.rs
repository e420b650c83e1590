//! A `[[factor]]`'s levels, and what is wrong with them.

use super::{Design, FactorSpec, MAX_FACTOR_STEPS};

/// What is wrong with a `[[factor]]`'s levels.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FactorError {
    /// `values` with a key of another form.
    #[error("`values` takes no `steps`, `mean` or `sd`")]
    ValuesWithOthers,
    /// A factorial range without enough steps.
    #[error("a range in a full factorial needs `steps` ≥ 2")]
    RangeSteps,
    /// More levels than [`MAX_FACTOR_STEPS`].
    #[error("`steps` = {0}: expected 2 to {MAX_FACTOR_STEPS} levels")]
    TooManySteps(usize),
    /// `values = []`.
    #[error("`values` is empty: expected at least one level")]
    EmptyValues,
    /// A level that is NaN or infinite (shown bounded).
    #[error("`values[{index}]` = {value}: expected a finite number")]
    ValueNotFinite {
        /// Its index in `values`.
        index: usize,
        /// The value, as shown.
        value: String,
    },
    /// A `range` that is not finite or not increasing (values shown bounded).
    #[error("`range` = [{lo}, {hi}]: expected finite numbers with min < max")]
    BadRange {
        /// The first bound, as shown.
        lo: String,
        /// The second bound, as shown.
        hi: String,
    },
    /// `range` with `mean` or `sd`: a range is uniform.
    #[error("`range` takes no `mean` or `sd` (a range is uniform; a normal distribution is `distribution = \"normal\"` with `mean` and `sd`)")]
    RangeWithNormal,
    /// `steps` outside a factorial.
    #[error(
        "`steps` is for full factorial designs; Monte Carlo and LHS draw uniformly from `range`"
    )]
    StepsNotFactorial,
    /// A distribution in a factorial.
    #[error("a distribution needs design = \"monte_carlo\" or \"latin_hypercube\"")]
    DistributionInFactorial,
    /// A normal distribution without a finite mean and a positive sd.
    #[error("distribution = \"normal\" needs a finite `mean` and `sd` > 0")]
    NormalParams,
    /// A distribution other than normal.
    #[error("unknown distribution `{0}`; expected \"normal\" (a `range` is uniform)")]
    UnknownDistribution(String),
    /// None or several of the forms.
    #[error("give exactly one of `values = [..]`, `range = [min, max]` (with `steps` for a factorial) or `distribution = \"normal\"` with `mean` and `sd`")]
    Form,
}

/// Levels of a factorial factor; for Monte Carlo and LHS the `values` set (or empty for
/// a continuous distribution).
pub(super) fn factor_levels(f: &FactorSpec, design: Design) -> Result<Vec<f64>, FactorError> {
    let finite = |v: f64| v.is_finite();
    let shown = crate::config::shown;
    match (&f.values, f.range, &f.distribution) {
        (Some(v), None, None) => {
            if f.steps.is_some() || f.mean.is_some() || f.sd.is_some() {
                return Err(FactorError::ValuesWithOthers);
            }
            if v.is_empty() {
                return Err(FactorError::EmptyValues);
            }
            if let Some(index) = v.iter().position(|x| !x.is_finite()) {
                return Err(FactorError::ValueNotFinite {
                    index,
                    value: shown(v[index]),
                });
            }
            Ok(v.clone())
        }
        (None, Some([lo, hi]), None) => {
            if !(finite(lo) && finite(hi) && lo < hi) {
                return Err(FactorError::BadRange {
                    lo: shown(lo),
                    hi: shown(hi),
                });
            }
            if f.mean.is_some() || f.sd.is_some() {
                return Err(FactorError::RangeWithNormal);
            }
            match (design, f.steps) {
                (Design::FullFactorial, Some(n)) if n > MAX_FACTOR_STEPS => {
                    Err(FactorError::TooManySteps(n))
                }
                (Design::FullFactorial, Some(n)) if n >= 2 => Ok((0..n)
                    .map(|k| lo + (hi - lo) * k as f64 / (n - 1) as f64)
                    .collect()),
                (Design::FullFactorial, _) => Err(FactorError::RangeSteps),
                (_, None) => Ok(vec![lo, hi]),
                (_, Some(_)) => Err(FactorError::StepsNotFactorial),
            }
        }
        (None, None, Some(d)) if d == "normal" => match (design, f.mean, f.sd) {
            (Design::FullFactorial, _, _) => Err(FactorError::DistributionInFactorial),
            (_, Some(m), Some(s)) if finite(m) && finite(s) && s > 0.0 => Ok(Vec::new()),
            _ => Err(FactorError::NormalParams),
        },
        (None, None, Some(d)) => Err(FactorError::UnknownDistribution(d.clone())),
        _ => Err(FactorError::Form),
    }
}
