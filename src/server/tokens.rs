//! Bearer tokens: the tokens file (`auth.tokens_file`) and new tokens (`firl token create`).
//!
//! One line per token, `<role> <hex sha256 of the token> <label>`; blank lines and lines
//! starting with `#` are ignored. The file holds only hashes, so reading it does not give
//! anyone a token. SHA-256 (not a slow password hash) is enough because every token is 32
//! bytes from the operating system's CSPRNG: with 256 bits of entropy a preimage search is
//! hopeless however fast the hash, and a fast hash keeps the per-request check at about a
//! microsecond. The presented token's hash is compared with every entry in constant time
//! (`subtle`), so the time taken tells nothing about how much of a stored hash matched.

use anyhow::{Context, Result, bail};
use sha2::{Digest, Sha256};
use std::path::Path;
use subtle::ConstantTimeEq;

/// What a token may do; each role may do everything the roles below it may.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Role {
    /// Reads (Get/List/Watch), acting (Act, ActBatch, ActStream, ReportEpisode) and Ping.
    Reader,
    /// A reader that also teaches: tasks, demonstrations, fits.
    Instructor,
    /// An instructor that also manages the library: skill uploads, deprecations, admin.
    Operator,
}

impl Role {
    pub const ALL: [Role; 3] = [Role::Reader, Role::Instructor, Role::Operator];

    pub fn name(self) -> &'static str {
        match self {
            Role::Reader => "reader",
            Role::Instructor => "instructor",
            Role::Operator => "operator",
        }
    }

    pub fn parse(s: &str) -> Option<Role> {
        Role::ALL.into_iter().find(|r| r.name() == s)
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// What every token starts with (lets secret scanners and people recognise one).
pub const TOKEN_PREFIX: &str = "firl_";

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TokenEntry {
    pub role: Role,
    pub sha256: [u8; 32],
    /// Names the token in logs and messages (the token itself is never logged).
    pub label: String,
}

impl TokenEntry {
    /// The tokens-file line for this entry.
    pub fn line(&self) -> String {
        format!("{} {} {}", self.role, hex::encode(self.sha256), self.label)
    }
}

#[derive(Clone, Debug, Default)]
pub struct Tokens {
    entries: Vec<TokenEntry>,
}

impl Tokens {
    pub fn load(path: &Path) -> Result<Tokens> {
        let text = std::fs::read_to_string(path).with_context(|| {
            format!(
                "reading the tokens file {} (auth.tokens_file; `firl token create` prints its lines)",
                path.display()
            )
        })?;
        Tokens::parse(&text).with_context(|| format!("in the tokens file {}", path.display()))
    }

    pub fn parse(text: &str) -> Result<Tokens> {
        let mut entries: Vec<TokenEntry> = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let n = i + 1;
            let fields: Vec<&str> = line.split_whitespace().collect();
            let [role, hash, label] = fields[..] else {
                bail!("line {n}: expected `<role> <hex sha256> <label>`");
            };
            let role = Role::parse(role).with_context(|| {
                format!("line {n}: role {role:?} is not reader, instructor or operator")
            })?;
            let mut sha256 = [0u8; 32];
            hex::decode_to_slice(hash, &mut sha256).map_err(|_| {
                anyhow::anyhow!("line {n}: the hash must be 64 hex digits (SHA-256 of the token)")
            })?;
            check_label(label).with_context(|| format!("line {n}"))?;
            if let Some(e) = entries.iter().find(|e| e.sha256 == sha256) {
                bail!("line {n}: the same token as {:?}", e.label);
            }
            if entries.iter().any(|e| e.label == label) {
                bail!("line {n}: label {label:?} is used twice");
            }
            entries.push(TokenEntry {
                role,
                sha256,
                label: label.to_string(),
            });
        }
        if entries.is_empty() {
            bail!("no tokens: add lines from `firl token create --role R`");
        }
        Ok(Tokens { entries })
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The entry whose hash is the presented token's. Every entry is compared, each in
    /// constant time.
    pub fn find(&self, token: &str) -> Option<&TokenEntry> {
        let digest: [u8; 32] = Sha256::digest(token.as_bytes()).into();
        let mut found = None;
        for e in &self.entries {
            if bool::from(e.sha256.ct_eq(&digest)) {
                found = Some(e);
            }
        }
        found
    }
}

/// A label is one word of letters, digits and `._@-`, at most 64 characters.
fn check_label(label: &str) -> Result<()> {
    let ok = |c: char| c.is_ascii_alphanumeric() || "._@-".contains(c);
    if label.is_empty() || label.len() > 64 || !label.chars().all(ok) {
        bail!("label {label:?}: use 1-64 letters, digits or . _ @ -");
    }
    Ok(())
}

/// A new random token and its tokens-file entry. The label defaults to `token-` and the
/// first 8 hex digits of the hash.
pub fn create(role: Role, label: Option<&str>) -> Result<(String, TokenEntry)> {
    let mut secret = [0u8; 32];
    getrandom::fill(&mut secret).map_err(|e| anyhow::anyhow!("reading OS randomness: {e}"))?;
    let token = format!("{TOKEN_PREFIX}{}", hex::encode(secret));
    let sha256: [u8; 32] = Sha256::digest(token.as_bytes()).into();
    let label = match label {
        Some(l) => l.to_string(),
        None => format!("token-{}", &hex::encode(sha256)[..8]),
    };
    check_label(&label)?;
    Ok((
        token,
        TokenEntry {
            role,
            sha256,
            label,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn created_tokens_parse_back_and_only_their_own_token_matches() {
        let (t1, e1) = create(Role::Reader, Some("ci-reader")).unwrap();
        let (t2, e2) = create(Role::Operator, None).unwrap();
        assert!(t1.starts_with(TOKEN_PREFIX) && t1.len() == TOKEN_PREFIX.len() + 64);
        assert_ne!(t1, t2);
        assert!(e2.label.starts_with("token-"));
        let file = format!("# firl tokens\n\n{}\n{}\n", e1.line(), e2.line());
        assert!(
            !file.contains(&t1[TOKEN_PREFIX.len()..]),
            "the file holds hashes only"
        );
        let tokens = Tokens::parse(&file).unwrap();
        assert_eq!(tokens.len(), 2);
        assert_eq!(tokens.find(&t1), Some(&e1));
        assert_eq!(tokens.find(&t2), Some(&e2));
        assert_eq!(tokens.find(&t1[..t1.len() - 1]), None);
        assert_eq!(tokens.find(""), None);
    }

    #[test]
    fn bad_lines_are_refused_naming_the_line() {
        let (_, e) = create(Role::Instructor, Some("a")).unwrap();
        let hash = hex::encode(e.sha256);
        for (text, needle) in [
            ("admin 00 x".to_string(), "line 1: role \"admin\""),
            (
                "reader abc x".to_string(),
                "line 1: the hash must be 64 hex",
            ),
            (format!("reader {hash}"), "line 1: expected"),
            (format!("reader {hash} bad/label"), "line 1"),
            (
                format!("reader {hash} a\n# c\noperator {hash} b"),
                "line 3: the same token",
            ),
            ("# only comments\n".to_string(), "no tokens"),
        ] {
            let err = format!("{:#}", Tokens::parse(&text).unwrap_err());
            assert!(err.contains(needle), "{text:?}: {err}");
        }
    }
}
