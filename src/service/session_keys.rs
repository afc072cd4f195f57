//! Authenticated `session_state`: unary Act hands a client its episode record and takes it
//! back on the next step, so the server seals it with a keyed MAC (HMAC-SHA256) bound to the
//! task and the controller version that acted, and opens only what it sealed.
//!
//! Keys live in the data directory's `session-keys` file (mode 0600): one `<id> <64 hex>`
//! line per key, the current one first, at most one previous one after it (states sealed
//! with it still open, so a rotation does not cut running episodes). A server creates the file
//! on first start; `firl admin rotate-session-key` puts a new key first and keeps the one
//! before, and a server reads the file at start.
//!
//! Sealed layout: `[2] [key id: u32 BE] [controller version: u32 BE] [postcard record]
//! [tag: 32 bytes]`, the tag over a domain label, the task name and every byte before it.

use super::error::{ServiceResult, invalid};
use super::session::EpisodeRecord;
use anyhow::{Context, Result, bail};
use hmac::{Hmac, Mac};
use sha2::Sha256;
use std::path::Path;

pub const FILE: &str = "session-keys";
const FORMAT: u8 = 2;
const TAG_BYTES: usize = 32;
const HEADER_BYTES: usize = 1 + 4 + 4;
/// Encoded states are a few hundred bytes; anything far larger is not one of ours.
const MAX_STATE_BYTES: usize = 8 * 1024;
const DOMAIN: &[u8] = b"firl.v1 session_state\0";

/// (id, key) pairs, the current one first.
type Keys = Vec<(u32, [u8; 32])>;

#[derive(Clone)]
pub struct SessionKeys {
    keys: Keys,
}

impl std::fmt::Debug for SessionKeys {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let ids: Vec<u32> = self.keys.iter().map(|(id, _)| *id).collect();
        f.debug_struct("SessionKeys").field("ids", &ids).finish()
    }
}

fn fresh_key() -> Result<[u8; 32]> {
    let mut key = [0u8; 32];
    getrandom::fill(&mut key).map_err(|e| anyhow::anyhow!("the OS random source: {e}"))?;
    Ok(key)
}

fn write_keys(dir: &Path, keys: &[(u32, [u8; 32])]) -> Result<()> {
    use std::io::Write;
    let path = dir.join(FILE);
    let tmp = dir.join(format!("{FILE}.tmp"));
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create(true).truncate(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.mode(0o600);
    }
    let mut out = options
        .open(&tmp)
        .with_context(|| format!("writing {}", tmp.display()))?;
    out.write_all(keys_text(keys).as_bytes())?;
    out.sync_all()?;
    std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))?;
    std::fs::File::open(dir)?.sync_all()?;
    Ok(())
}

fn read_keys(dir: &Path) -> Result<Option<Keys>> {
    let path = dir.join(FILE);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    parse_keys(&text, &path.display().to_string()).map(Some)
}

/// The keys file's text: `<id> <64 hex digits>` a line, the current key first.
fn keys_text(keys: &[(u32, [u8; 32])]) -> String {
    keys.iter()
        .map(|(id, key)| format!("{id} {}\n", hex::encode(key)))
        .collect()
}

fn parse_keys(text: &str, source: &str) -> Result<Keys> {
    let mut keys = Vec::new();
    for (n, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let bad = || format!("{source} line {}: expected `<id> <64 hex digits>`", n + 1);
        let (id, key) = line.trim().split_once(' ').with_context(bad)?;
        let id: u32 = id.parse().ok().with_context(bad)?;
        let key: [u8; 32] = hex::decode(key)
            .ok()
            .and_then(|k| k.try_into().ok())
            .with_context(bad)?;
        keys.push((id, key));
    }
    if keys.is_empty() {
        bail!("{source} holds no key");
    }
    Ok(keys)
}

impl SessionKeys {
    /// The data directory's keys, creating the file with one new key when there is none.
    pub fn load_or_create(dir: &Path) -> Result<SessionKeys> {
        if let Some(keys) = read_keys(dir)? {
            return Ok(SessionKeys { keys });
        }
        let keys = vec![(1, fresh_key()?)];
        write_keys(dir, &keys)?;
        Ok(SessionKeys { keys })
    }

    /// The keys every replica of a shared library seals with (so any replica opens what
    /// another sealed), kept in the library itself; the first replica creates them.
    pub fn load_or_create_shared(store: &crate::store::Store) -> Result<SessionKeys> {
        if store.shared_session_keys()?.is_none() {
            let text = keys_text(&[(1, fresh_key()?)]);
            // Another replica may create them first; theirs are the keys then.
            store.create_shared_session_keys(text.into_bytes())?;
        }
        let text = store
            .shared_session_keys()?
            .context("the library's session keys vanished")?;
        let keys = parse_keys(
            &String::from_utf8_lossy(&text),
            "the library's session keys",
        )?;
        Ok(SessionKeys { keys })
    }

    /// Puts a new key first and keeps the current one as the previous (`firl admin
    /// rotate-session-key`); returns the new key's id. A running server keeps its keys until
    /// it restarts.
    pub fn rotate(dir: &Path) -> Result<u32> {
        let mut keys = read_keys(dir)?.unwrap_or_default();
        let id = keys.iter().map(|(id, _)| *id).max().unwrap_or(0) + 1;
        keys.truncate(1);
        keys.insert(0, (id, fresh_key()?));
        write_keys(dir, &keys)?;
        Ok(id)
    }

    /// Keys made here for a server without a data directory of its own (tests, benches).
    pub fn ephemeral() -> Result<SessionKeys> {
        Ok(SessionKeys {
            keys: vec![(1, fresh_key()?)],
        })
    }

    fn mac(key: &[u8; 32], task: &str, body: &[u8]) -> Hmac<Sha256> {
        let mut mac = Hmac::<Sha256>::new_from_slice(key).expect("HMAC takes any key length");
        mac.update(DOMAIN);
        mac.update(task.as_bytes());
        mac.update(&[0]);
        mac.update(body);
        mac
    }

    /// `record` sealed for `task` as acted on by controller `version`.
    pub fn seal(&self, task: &str, version: u32, record: &EpisodeRecord) -> Vec<u8> {
        let (id, key) = &self.keys[0];
        let mut out = vec![FORMAT];
        out.extend(id.to_be_bytes());
        out.extend(version.to_be_bytes());
        out.extend(postcard::to_stdvec(record).expect("an episode record always encodes"));
        let tag = Self::mac(key, task, &out).finalize().into_bytes();
        out.extend(tag);
        out
    }

    /// Opens a state a client sent back for `task`: the controller version it was sealed
    /// for and the record. Anything this server did not seal for this task is refused.
    pub fn open(&self, task: &str, bytes: &[u8]) -> ServiceResult<(u32, EpisodeRecord)> {
        let bad = |why: &str| {
            invalid(format!(
                "session_state: {why}; send the bytes the previous ActResponse returned, or none to start an episode"
            ))
        };
        if bytes.len() > MAX_STATE_BYTES {
            return Err(bad(&format!("{} bytes", bytes.len())));
        }
        match bytes.first() {
            None => return Err(bad("empty")),
            Some(&FORMAT) => {}
            Some(v) => return Err(bad(&format!("format {v} is not {FORMAT}"))),
        }
        if bytes.len() < HEADER_BYTES + TAG_BYTES {
            return Err(bad("too short to be a session state"));
        }
        let (body, tag) = bytes.split_at(bytes.len() - TAG_BYTES);
        let id = u32::from_be_bytes(body[1..5].try_into().expect("4 bytes"));
        let Some((_, key)) = self.keys.iter().find(|(k, _)| *k == id) else {
            return Err(bad(&format!(
                "sealed with key {id}, which this server no longer holds (keys rotated twice since)"
            )));
        };
        // verify_slice compares in constant time.
        if Self::mac(key, task, body).verify_slice(tag).is_err() {
            return Err(bad(&format!(
                "not sealed by this server for task {task:?} (tampered, or from another task or server)"
            )));
        }
        let version = u32::from_be_bytes(body[5..9].try_into().expect("4 bytes"));
        let record = EpisodeRecord::from_sealed(&body[HEADER_BYTES..]).map_err(|e| bad(&e))?;
        Ok((version, record))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_single_bit_flip_is_refused_and_states_are_bound_to_their_task() {
        let keys = SessionKeys::ephemeral().unwrap();
        let record = EpisodeRecord::start(0).unwrap();
        let sealed = keys.seal("doors", 3, &record);
        assert_eq!(keys.open("doors", &sealed).unwrap(), (3, record));
        for bit in 0..sealed.len() * 8 {
            let mut flipped = sealed.clone();
            flipped[bit / 8] ^= 1 << (bit % 8);
            assert!(keys.open("doors", &flipped).is_err(), "bit {bit} accepted");
        }
        assert!(keys.open("other", &sealed).is_err());
        let other = SessionKeys::ephemeral().unwrap();
        assert!(other.open("doors", &sealed).is_err());
    }

    #[test]
    fn a_rotation_keeps_the_previous_key_and_drops_the_one_before() {
        let dir = tempfile::tempdir().unwrap();
        let first = SessionKeys::load_or_create(dir.path()).unwrap();
        let record = EpisodeRecord::start(0).unwrap();
        let old = first.seal("t", 1, &record);
        assert_eq!(SessionKeys::rotate(dir.path()).unwrap(), 2);
        let second = SessionKeys::load_or_create(dir.path()).unwrap();
        assert!(
            second.open("t", &old).is_ok(),
            "the previous key still opens"
        );
        let newer = second.seal("t", 1, &record);
        SessionKeys::rotate(dir.path()).unwrap();
        let third = SessionKeys::load_or_create(dir.path()).unwrap();
        assert!(third.open("t", &newer).is_ok());
        let err = third.open("t", &old).unwrap_err().to_string();
        assert!(err.contains("no longer holds"), "{err}");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(dir.path().join(FILE))
                .unwrap()
                .permissions()
                .mode();
            assert_eq!(mode & 0o777, 0o600);
        }
    }
}
