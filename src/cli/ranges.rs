//! Value parsers for numeric flags, so a value outside what a command can use is refused when
//! the flags are read (clap names the flag), not after minutes of work or with a result that
//! means nothing: counts of episodes, steps, epochs and environments are at least 1, rates and
//! coefficients are finite, shares and discounts lie in [0, 1], layer widths in 1..=65536 (the
//! widest layer a skill package stores).

use std::str::FromStr;

use crate::policy::mlp::MAX_WIDTH;

/// A count that must be at least 1 (episodes, steps, epochs, environments).
pub fn count<T>(s: &str) -> Result<T, String>
where
    T: FromStr + PartialOrd + From<u8>,
    T::Err: std::fmt::Display,
{
    let n: T = s.trim().parse().map_err(|e| format!("{e}"))?;
    if n < T::from(1) {
        return Err("must be at least 1".into());
    }
    Ok(n)
}

/// A layer width: 1..=65536.
pub fn width(s: &str) -> Result<usize, String> {
    let n: usize = count(s)?;
    if n > MAX_WIDTH {
        return Err(format!("{n} is wider than {MAX_WIDTH}"));
    }
    Ok(n)
}

/// A width that may be 0 (a layer that is left out): 0..=65536.
pub fn width_or_none(s: &str) -> Result<usize, String> {
    match s.trim() {
        "0" => Ok(0),
        _ => width(s),
    }
}

/// A number type a flag takes (f32 or f64).
pub trait Real: FromStr<Err: std::fmt::Display> + Copy + Into<f64> {}
impl<T: FromStr<Err: std::fmt::Display> + Copy + Into<f64>> Real for T {}

/// A finite number for which `ok` holds, else the value and `not` ("is below 0").
fn finite_where<T: Real>(s: &str, ok: impl Fn(f64) -> bool, not: &str) -> Result<T, String> {
    let x: T = s.trim().parse().map_err(|e| format!("{e}"))?;
    if !x.into().is_finite() {
        return Err(format!("{s} is not a finite number"));
    }
    if !ok(x.into()) {
        return Err(format!("{s} {not}"));
    }
    Ok(x)
}

/// A finite number above 0 (a learning rate, a distance threshold).
pub fn positive<T: Real>(s: &str) -> Result<T, String> {
    finite_where(s, |x| x > 0.0, "is not above 0")
}

/// A finite number of at least 0 (a coefficient, a penalty).
pub fn non_negative<T: Real>(s: &str) -> Result<T, String> {
    finite_where(s, |x| x >= 0.0, "is below 0")
}

/// A share or a discount: a number in [0, 1].
pub fn share<T: Real>(s: &str) -> Result<T, String> {
    finite_where(s, |x| (0.0..=1.0).contains(&x), "is not in [0, 1]")
}

/// A success rate to reach: in (0, 1] (0 would be reached before any training).
pub fn target_rate(s: &str) -> Result<f64, String> {
    let x: f64 = share(s)?;
    if x == 0.0 {
        return Err("0 is reached before any training; give a rate in (0, 1]".into());
    }
    Ok(x)
}

/// A natural log of a standard deviation: in [-20, 5] (e^-20 to e^5, about 1e-9 to 148).
pub fn log_std(s: &str) -> Result<f32, String> {
    finite_where(s, |x| (-20.0..=5.0).contains(&x), "is not in [-20, 5]")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_parser_takes_its_range_and_refuses_the_rest() {
        assert_eq!(count::<usize>("1"), Ok(1));
        assert!(count::<usize>("0").is_err() && count::<u64>("-1").is_err());
        assert_eq!(width("65536"), Ok(65_536));
        assert!(width("65537").is_err() && width("0").is_err());
        assert_eq!(width_or_none("0"), Ok(0));
        assert!(width_or_none("70000").is_err());
        for bad in ["nan", "inf", "-inf", "1e400", "x"] {
            assert!(positive::<f64>(bad).is_err(), "{bad}");
            assert!(share::<f64>(bad).is_err(), "{bad}");
            assert!(non_negative::<f32>(bad).is_err(), "{bad}");
        }
        assert!(positive::<f64>("0").is_err() && positive::<f64>("1e-3").is_ok());
        assert!(non_negative::<f32>("-0.1").is_err() && non_negative::<f32>("0").is_ok());
        assert!(share::<f32>("1.01").is_err() && share::<f32>("0.99").is_ok());
        assert!(target_rate("0").is_err() && target_rate("1").is_ok());
        assert!(log_std("6").is_err() && log_std("-0.5").is_ok());
        // f32 overflow parses to inf and is refused.
        assert!(positive::<f32>("1e39").is_err());
    }
}
