//! The value rules of one step's `s^m` and features, in a demonstration or an action query.

use super::error::{ServiceResult, invalid};
use crate::policy::{MAX_ABS_VALUE, first_out_of_range};

/// The most `s^m` or feature values one step may send (docs/operations.md "Limits and guarantees"): the controller's
/// input, far more than any minimal observation needs.
pub const MAX_STEP_VALUES: usize = 1024;

/// A step's `s^m` or feature values, in a demonstration or an action query: at most
/// [`MAX_STEP_VALUES`], each finite within ±`MAX_ABS_VALUE`. Errors name `field`.
pub fn check_step_values(field: &str, values: &[f32]) -> ServiceResult<()> {
    if values.len() > MAX_STEP_VALUES {
        return Err(invalid(format!(
            "{field}: {} values; at most {MAX_STEP_VALUES}",
            values.len()
        )));
    }
    if let Some(i) = first_out_of_range(values, MAX_ABS_VALUE) {
        return Err(invalid(format!(
            "{field}[{i}]: {} is not finite or beyond ±{MAX_ABS_VALUE:e}",
            values[i]
        )));
    }
    Ok(())
}
