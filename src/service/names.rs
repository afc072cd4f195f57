//! The one name rule for skills and tasks, checked wherever a name arrives (every RPC field
//! that names a skill or a task, lookups included): 1 to 128 characters, each an ASCII
//! letter, digit, `-`, `_` or `.`, the first a letter or digit. So `.`, `..`, hidden or
//! option-like names and names with NUL or other control bytes are refused: a stored key is
//! the name followed by a NUL byte, and `"bcopy\0"` used to alias `bcopy`.

use super::error::{ServiceResult, invalid, shown};

/// The longest name, in characters (= bytes: names are ASCII).
pub const MAX_NAME_LEN: usize = 128;

/// What the rule says, for error messages and docs/service.md.
pub const NAME_RULE: &str = "a name is 1-128 characters of ASCII letters, digits, '-', '_' or '.', beginning with a letter or digit";

/// Checks `name` against the rule; the error names `field`.
pub fn check_name(field: &str, name: &str) -> ServiceResult<()> {
    let why = if name.is_empty() {
        "is empty".to_string()
    } else if name.len() > MAX_NAME_LEN {
        format!("is {} bytes long", name.len())
    } else if let Some(c) = name
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || "-_.".contains(*c)))
    {
        format!("contains {}", shown(&c))
    } else if !name.starts_with(|c: char| c.is_ascii_alphanumeric()) {
        "does not begin with a letter or digit".to_string()
    } else {
        return Ok(());
    };
    Err(invalid(format!(
        "{field}: {} {why}; {NAME_RULE}",
        shown(&name)
    )))
}

/// Checks a field that may be left empty (a filter or page token meaning "all" / "from the
/// start"), else holds a name.
pub fn check_optional_name(field: &str, name: &str) -> ServiceResult<()> {
    if name.is_empty() {
        Ok(())
    } else {
        check_name(field, name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rule_refuses_dots_nul_controls_and_long_names() {
        for good in ["a", "red", "open-red_2.v1", "7", &"x".repeat(128)] {
            check_name("name", good).unwrap();
        }
        for bad in [
            "",
            ".",
            "..",
            ".hidden",
            "-rf",
            "bcopy\0",
            "a/b",
            "a b",
            "tab\t",
            "é",
            &"x".repeat(129),
        ] {
            let e = check_name("spec.name", bad).unwrap_err().to_string();
            assert!(e.starts_with("spec.name: "), "{e}");
            assert!(e.len() < 300, "{e}");
        }
        check_optional_name("page_token", "").unwrap();
        assert!(check_optional_name("page_token", "..").is_err());
    }
}
