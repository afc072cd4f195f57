//! Bounds on the free text a client stores beside names: descriptions and skill labels. Each
//! record is read whole by every list call, so one client's 10 MB description or 10,000
//! labels would slow every other client's listing; the bounds leave room for any real use.

use super::error::{ServiceResult, invalid, shown};
use std::collections::BTreeMap;

/// The longest description of a skill, task or demonstration, in bytes.
pub const MAX_DESCRIPTION_BYTES: usize = 4096;
/// Labels per skill version.
pub const MAX_LABELS: usize = 64;
/// A label key: 1 to 128 bytes of ASCII letters, digits, '-', '_', '.' or '/'
/// (`app.kubernetes.io/name` fits).
pub const MAX_LABEL_KEY_BYTES: usize = 128;
/// A label value, in bytes of UTF-8 without control characters.
pub const MAX_LABEL_VALUE_BYTES: usize = 256;

pub fn check_description(field: &str, text: &str) -> ServiceResult<()> {
    if text.len() > MAX_DESCRIPTION_BYTES {
        return Err(invalid(format!(
            "{field}: {} bytes; at most {MAX_DESCRIPTION_BYTES}",
            text.len()
        )));
    }
    Ok(())
}

pub fn check_labels(field: &str, labels: &BTreeMap<String, String>) -> ServiceResult<()> {
    if labels.len() > MAX_LABELS {
        return Err(invalid(format!(
            "{field}: {} labels; at most {MAX_LABELS}",
            labels.len()
        )));
    }
    for (key, value) in labels {
        let key_ok = !key.is_empty()
            && key.len() <= MAX_LABEL_KEY_BYTES
            && key
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_./".contains(c));
        if !key_ok {
            return Err(invalid(format!(
                "{field}: key {} must be 1-{MAX_LABEL_KEY_BYTES} ASCII letters, digits, '-', '_', '.' or '/'",
                shown(key)
            )));
        }
        if value.len() > MAX_LABEL_VALUE_BYTES || value.chars().any(char::is_control) {
            return Err(invalid(format!(
                "{field}[{key}]: the value is {} bytes; at most {MAX_LABEL_VALUE_BYTES}, without control characters",
                value.len()
            )));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_accept_their_edges_and_refuse_past_them() {
        check_description("d", &"x".repeat(MAX_DESCRIPTION_BYTES)).unwrap();
        assert!(check_description("d", &"x".repeat(MAX_DESCRIPTION_BYTES + 1)).is_err());
        let labels = |n: usize, v: &str| {
            (0..n)
                .map(|i| (format!("app.io/k{i}"), v.to_string()))
                .collect::<BTreeMap<_, _>>()
        };
        check_labels("l", &labels(MAX_LABELS, &"v".repeat(256))).unwrap();
        assert!(check_labels("l", &labels(MAX_LABELS + 1, "v")).is_err());
        assert!(check_labels("l", &labels(1, &"v".repeat(257))).is_err());
        assert!(check_labels("l", &labels(1, "a\nb")).is_err());
        for key in ["", "a b", "k\0", &"k".repeat(129)] {
            let one = [(key.to_string(), "v".to_string())].into_iter().collect();
            let e = check_labels("manifest.labels", &one)
                .unwrap_err()
                .to_string();
            assert!(e.starts_with("manifest.labels: "), "{e}");
        }
    }
}
