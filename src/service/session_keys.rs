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
//! A shared (etcd) library keeps the same text in the library, so every replica seals and
//! opens with the same keys. A rotation there reaches the replicas as it happens: each reloads
//! the keys when its watch reports the change, and a replica handed a state sealed with a key
//! it does not hold yet reloads them before it answers.
//!
//! Sealed layout: `[2] [key id: u32 BE] [controller version: u32 BE] [postcard record]
//! [tag: 32 bytes]`, the tag over a domain label, the task name and every byte before it.

use super::error::{ServiceResult, invalid};
use super::session::EpisodeRecord;
use anyhow::{Context, Result, bail};
use hmac::{Hmac, Mac};
use sha2::Sha256;
use std::path::Path;
use std::sync::{Mutex, RwLock};
use std::time::{Duration, Instant};

pub const FILE: &str = "session-keys";
const FORMAT: u8 = 2;
const TAG_BYTES: usize = 32;
const HEADER_BYTES: usize = 1 + 4 + 4;
/// Encoded states are a few hundred bytes; anything far larger is not one of ours.
const MAX_STATE_BYTES: usize = 8 * 1024;
const DOMAIN: &[u8] = b"firl.v1 session_state\0";
/// A replica handed states sealed with keys it does not hold reloads the shared keys at most
/// this often, so made-up key ids cannot turn requests into store reads.
const RELOAD_AT_MOST_EVERY: Duration = Duration::from_secs(1);

/// (id, key) pairs, the current one first.
type Keys = Vec<(u32, [u8; 32])>;

pub struct SessionKeys {
    /// Replaced whole when a shared library's keys are reloaded.
    keys: RwLock<Keys>,
    /// When the shared keys were last reloaded for a state sealed with an unknown key.
    reloaded_for_unknown: Mutex<Option<Instant>>,
}

impl std::fmt::Debug for SessionKeys {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SessionKeys")
            .field("ids", &self.ids())
            .finish()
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

/// Puts a new key first and keeps the current one as the previous; returns the new id.
fn rotated(keys: &mut Keys) -> Result<u32> {
    let id = keys.iter().map(|(id, _)| *id).max().unwrap_or(0) + 1;
    keys.truncate(1);
    keys.insert(0, (id, fresh_key()?));
    Ok(id)
}

fn shared_keys(store: &crate::store::Store) -> Result<Keys> {
    let text = store
        .shared_session_keys()?
        .context("the library's session keys vanished")?;
    parse_keys(
        &String::from_utf8_lossy(&text),
        "the library's session keys",
    )
}

/// The id of the key a sealed state names, if it has our layout's header.
fn sealed_key_id(state: &[u8]) -> Option<u32> {
    match state {
        [FORMAT, id @ ..]
            if state.len() >= HEADER_BYTES + TAG_BYTES && state.len() <= MAX_STATE_BYTES =>
        {
            Some(u32::from_be_bytes(id[..4].try_into().expect("4 bytes")))
        }
        _ => None,
    }
}

impl SessionKeys {
    /// The data directory's keys, creating the file with one new key when there is none.
    pub fn load_or_create(dir: &Path) -> Result<SessionKeys> {
        if let Some(keys) = read_keys(dir)? {
            return Ok(Self::holding(keys));
        }
        let keys = vec![(1, fresh_key()?)];
        write_keys(dir, &keys)?;
        Ok(Self::holding(keys))
    }

    fn holding(keys: Keys) -> SessionKeys {
        SessionKeys {
            keys: RwLock::new(keys),
            reloaded_for_unknown: Mutex::new(None),
        }
    }

    /// The ids of the keys held, the current one first.
    pub fn ids(&self) -> Vec<u32> {
        self.keys
            .read()
            .expect("lock")
            .iter()
            .map(|(id, _)| *id)
            .collect()
    }

    /// The keys every replica of a shared library seals with (so any replica opens what
    /// another sealed), kept in the library itself; the first replica creates them.
    pub fn load_or_create_shared(store: &crate::store::Store) -> Result<SessionKeys> {
        if store.shared_session_keys()?.is_none() {
            let text = keys_text(&[(1, fresh_key()?)]);
            // Another replica may create them first; theirs are the keys then.
            store.create_shared_session_keys(text.into_bytes())?;
        }
        Ok(Self::holding(shared_keys(store)?))
    }

    /// Reads a shared library's keys again (a rotation); returns whether they changed.
    pub fn reload_shared(&self, store: &crate::store::Store) -> Result<bool> {
        let keys = shared_keys(store)?;
        let mut held = self.keys.write().expect("lock");
        let changed = *held != keys;
        *held = keys;
        Ok(changed)
    }

    /// Whether `state` (a client's session_state) was sealed with a key this server does not
    /// hold and may find by reloading a shared library's keys: true at most once every
    /// [`RELOAD_AT_MOST_EVERY`], so the caller reloads then.
    pub fn should_reload_for(&self, state: &[u8]) -> bool {
        let Some(id) = sealed_key_id(state) else {
            return false;
        };
        if self
            .keys
            .read()
            .expect("lock")
            .iter()
            .any(|(k, _)| *k == id)
        {
            return false;
        }
        let mut last = self.reloaded_for_unknown.lock().expect("lock");
        if last.is_some_and(|t| t.elapsed() < RELOAD_AT_MOST_EVERY) {
            return false;
        }
        *last = Some(Instant::now());
        true
    }

    /// Puts a new key first in a shared library's keys and keeps the current one as the
    /// previous (`firl admin rotate-session-key --store`); returns the new key's id. Each
    /// replica reloads them when its watch reports the change.
    pub fn rotate_shared(store: &crate::store::Store) -> Result<u32> {
        loop {
            let old = store.shared_session_keys()?.context(
                "the library holds no session keys yet: a replica creates them at its first start",
            )?;
            let mut keys =
                parse_keys(&String::from_utf8_lossy(&old), "the library's session keys")?;
            let id = rotated(&mut keys)?;
            // Another rotation in between: do it again on top of that one.
            if store.replace_shared_session_keys(&old, keys_text(&keys).into_bytes())? {
                return Ok(id);
            }
        }
    }

    /// Puts a new key first and keeps the current one as the previous (`firl admin
    /// rotate-session-key`); returns the new key's id. A running server keeps its keys until
    /// it restarts.
    pub fn rotate(dir: &Path) -> Result<u32> {
        let mut keys = read_keys(dir)?.unwrap_or_default();
        let id = rotated(&mut keys)?;
        write_keys(dir, &keys)?;
        Ok(id)
    }

    /// Keys made here for a server without a data directory of its own (tests, benches).
    pub fn ephemeral() -> Result<SessionKeys> {
        Ok(Self::holding(vec![(1, fresh_key()?)]))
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
        let (id, key) = self.keys.read().expect("lock")[0];
        let mut out = vec![FORMAT];
        out.extend(id.to_be_bytes());
        out.extend(version.to_be_bytes());
        out.extend(postcard::to_stdvec(record).expect("an episode record always encodes"));
        let tag = Self::mac(&key, task, &out).finalize().into_bytes();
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
        let key = self
            .keys
            .read()
            .expect("lock")
            .iter()
            .find(|(k, _)| *k == id)
            .map(|(_, key)| *key);
        let Some(key) = key else {
            return Err(bad(&format!(
                "sealed with key {id}, which this server does not hold (keys rotated twice since, or not sealed by this library)"
            )));
        };
        // verify_slice compares in constant time.
        if Self::mac(&key, task, body).verify_slice(tag).is_err() {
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
        assert!(err.contains("does not hold"), "{err}");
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

    /// A shared library's keys (here on the sled backend, which stores the shared key text as
    /// etcd does): a rotation is picked up by a reload, a replica handed a state sealed with a
    /// key it does not hold asks to reload (at most once a second), and two rotations drop the
    /// key before.
    #[test]
    fn shared_keys_rotate_and_replicas_reload_for_unknown_keys() {
        let dir = tempfile::tempdir().unwrap();
        let store = crate::store::Store::open(dir.path()).unwrap();
        let (a, b) = (
            SessionKeys::load_or_create_shared(&store).unwrap(),
            SessionKeys::load_or_create_shared(&store).unwrap(),
        );
        assert_eq!((a.ids(), b.ids()), (vec![1], vec![1]), "one set of keys");
        let record = EpisodeRecord::start(0).unwrap();
        let old = a.seal("t", 1, &record);
        assert!(!b.should_reload_for(&old), "key 1 is held");

        assert_eq!(SessionKeys::rotate_shared(&store).unwrap(), 2);
        assert!(
            a.reload_shared(&store).unwrap(),
            "the rotation changed the keys"
        );
        assert!(!a.reload_shared(&store).unwrap(), "nothing changed since");
        assert_eq!(a.ids(), vec![2, 1]);
        let newer = a.seal("t", 1, &record);
        assert_eq!(sealed_key_id(&newer), Some(2));
        // B has not reloaded: it refuses until it does, and asks to.
        assert!(b.open("t", &newer).is_err());
        assert!(b.should_reload_for(&newer));
        b.reload_shared(&store).unwrap();
        assert!(b.open("t", &newer).is_ok() && b.open("t", &old).is_ok());
        // Made-up key ids: a reload at most once a second, and none for what is not a state.
        let mut made_up = newer.clone();
        made_up[1..5].copy_from_slice(&77u32.to_be_bytes());
        assert!(
            !b.should_reload_for(&made_up),
            "reloaded under a second ago"
        );
        assert!(!a.should_reload_for(&[9, 9, 9]));
        assert!(
            a.should_reload_for(&made_up),
            "A has not reloaded for a state yet"
        );

        assert_eq!(SessionKeys::rotate_shared(&store).unwrap(), 3);
        b.reload_shared(&store).unwrap();
        assert_eq!(b.ids(), vec![3, 2]);
        assert!(b.open("t", &newer).is_ok());
        let err = b.open("t", &old).unwrap_err().to_string();
        assert!(
            err.contains("key 1, which this server does not hold"),
            "{err}"
        );
    }
}
