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
//! newer than any it holds (another replica's watch was faster) reloads them before it
//! answers: one reload at a time, at most one a second, the requests over that waiting for the
//! next rather than refused, so made-up key ids cost store reads at that pace and never refuse
//! another client's valid state. Key ids only grow, so a reload never installs older keys.
//!
//! Sealed layout: `[2] [key id: u32 BE] [controller version: u32 BE] [postcard record]
//! [tag: 32 bytes]`, the tag over a domain label, the task name and every byte before it.

use super::error::{ServiceResult, invalid};
use super::session::EpisodeRecord;
use anyhow::{Context, Result, bail};
use hmac::{Hmac, Mac};
use sha2::Sha256;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, RwLock};
use std::time::{Duration, Instant};

pub const FILE: &str = "session-keys";
const FORMAT: u8 = 2;
const TAG_BYTES: usize = 32;
const HEADER_BYTES: usize = 1 + 4 + 4;
/// Encoded states are a few hundred bytes; anything far larger is not one of ours.
const MAX_STATE_BYTES: usize = 8 * 1024;
const DOMAIN: &[u8] = b"firl.v1 session_state\0";
/// A replica handed states sealed with keys newer than it holds reloads the shared keys at
/// most this often, so made-up key ids cannot turn every request into a store read.
const RELOAD_AT_MOST_EVERY: Duration = Duration::from_secs(1);

/// (id, key) pairs, the current one first.
type Keys = Vec<(u32, [u8; 32])>;

pub struct SessionKeys {
    /// Replaced whole when a shared library's keys are reloaded.
    keys: RwLock<Keys>,
    /// Held by the request reloading a shared library's keys for a state sealed with a newer
    /// key: when the last such reload started.
    request_reload: tokio::sync::Mutex<Option<Instant>>,
    /// How many reloads requests made.
    request_reloads: AtomicU64,
}

/// What a rotation did: the new key's id and the one kept as the previous.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rotation {
    pub current: u32,
    pub previous: Option<u32>,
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

/// Puts a new key first and keeps the current one as the previous.
fn rotated(keys: &mut Keys) -> Result<Rotation> {
    let current = keys.iter().map(|(id, _)| *id).max().unwrap_or(0) + 1;
    let previous = keys.first().map(|(id, _)| *id);
    keys.truncate(1);
    keys.insert(0, (current, fresh_key()?));
    Ok(Rotation { current, previous })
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
            request_reload: tokio::sync::Mutex::new(None),
            request_reloads: AtomicU64::new(0),
        }
    }

    /// How many reloads requests have made (states sealed with keys newer than held).
    pub fn request_reloads(&self) -> u64 {
        self.request_reloads.load(Ordering::Relaxed)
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

    /// Reads a shared library's keys again (a rotation); returns whether they changed. Keys
    /// older than those held (a reload that read before another that already installed) are
    /// not installed: ids only grow.
    pub fn reload_shared(&self, store: &crate::store::Store) -> Result<bool> {
        let keys = shared_keys(store)?;
        let mut held = self.keys.write().expect("lock");
        if keys[0].0 < held[0].0 || *held == keys {
            return Ok(false);
        }
        *held = keys;
        Ok(true)
    }

    /// [`SessionKeys::reload_shared`] for a replica following its library: a change is
    /// logged with the ids now held, a failure logged and the keys held kept.
    pub fn follow_shared(&self, store: &crate::store::Store) {
        match self.reload_shared(store) {
            Ok(true) => tracing::info!(keys = ?self.ids(), "session keys reloaded"),
            Ok(false) => {}
            Err(e) => tracing::warn!(error = %format!("{e:#}"), "reloading the session keys"),
        }
    }

    /// The id of the key `state` was sealed with when it is newer than every key held: only
    /// such a key can be found by reloading (ids only grow).
    fn newer_key_in(&self, state: &[u8]) -> Option<u32> {
        let id = sealed_key_id(state)?;
        let newest = self.keys.read().expect("lock")[0].0;
        (id > newest).then_some(id)
    }

    /// [`SessionKeys::open`] on a shared library: a state sealed with a key newer than any held
    /// reloads the keys first (one reload at a time, at most one every
    /// [`RELOAD_AT_MOST_EVERY`]; a request skips its own when one started after it arrived).
    pub async fn open_shared(
        self: &Arc<Self>,
        store: &crate::store::Store,
        task: &str,
        state: &[u8],
    ) -> ServiceResult<(u32, EpisodeRecord)> {
        if self.newer_key_in(state).is_some() {
            let arrived = Instant::now();
            let mut last = self.request_reload.lock().await;
            let read_since = last.is_some_and(|started| started >= arrived);
            if !read_since && self.newer_key_in(state).is_some() {
                if let Some(started) = *last {
                    tokio::time::sleep(RELOAD_AT_MOST_EVERY.saturating_sub(started.elapsed()))
                        .await;
                }
                *last = Some(Instant::now());
                self.request_reloads.fetch_add(1, Ordering::Relaxed);
                let (keys, store) = (self.clone(), store.clone());
                if let Err(e) =
                    tokio::task::spawn_blocking(move || keys.follow_shared(&store)).await
                {
                    tracing::warn!(error = %e, "reloading the session keys");
                }
            }
        }
        self.open(task, state)
    }

    /// Puts a new key first in a shared library's keys and keeps the current one as the
    /// previous (`firl admin rotate-session-key --store`). Each replica reloads them when its
    /// watch reports the change.
    pub fn rotate_shared(store: &crate::store::Store) -> Result<Rotation> {
        loop {
            let old = store.shared_session_keys()?.context(
                "the library holds no session keys yet: a replica creates them at its first start",
            )?;
            let mut keys =
                parse_keys(&String::from_utf8_lossy(&old), "the library's session keys")?;
            let rotation = rotated(&mut keys)?;
            // Another rotation in between: do it again on top of that one.
            if store.replace_shared_session_keys(&old, keys_text(&keys).into_bytes())? {
                return Ok(rotation);
            }
        }
    }

    /// Puts a new key first and keeps the current one as the previous (`firl admin
    /// rotate-session-key`). A running server keeps its keys until it restarts.
    pub fn rotate(dir: &Path) -> Result<Rotation> {
        let mut keys = read_keys(dir)?.unwrap_or_default();
        let rotation = rotated(&mut keys)?;
        write_keys(dir, &keys)?;
        Ok(rotation)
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
        let rotation = SessionKeys::rotate(dir.path()).unwrap();
        assert_eq!(
            rotation,
            Rotation {
                current: 2,
                previous: Some(1)
            }
        );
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
    /// etcd does): a rotation is picked up by a reload, never undone by an older read; a
    /// replica handed a state sealed with a newer key than it holds reloads before it answers
    /// (no watch runs here, so only that reload can find the key); states of dropped keys and
    /// made-up ids cost at most one reload a second and refuse nobody else.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn shared_keys_rotate_and_requests_reload_for_newer_keys() {
        let dir = tempfile::tempdir().unwrap();
        let store = crate::store::Store::open(dir.path()).unwrap();
        let (a, b) = (
            Arc::new(SessionKeys::load_or_create_shared(&store).unwrap()),
            Arc::new(SessionKeys::load_or_create_shared(&store).unwrap()),
        );
        assert_eq!((a.ids(), b.ids()), (vec![1], vec![1]), "one set of keys");
        let record = EpisodeRecord::start(0).unwrap();
        let old = a.seal("t", 1, &record);

        let rotation = SessionKeys::rotate_shared(&store).unwrap();
        assert_eq!((rotation.current, rotation.previous), (2, Some(1)));
        let before = store.shared_session_keys().unwrap().unwrap();
        assert!(
            a.reload_shared(&store).unwrap(),
            "the rotation changed the keys"
        );
        assert!(!a.reload_shared(&store).unwrap(), "nothing changed since");
        assert_eq!(a.ids(), vec![2, 1]);
        let newer = a.seal("t", 1, &record);
        assert_eq!(sealed_key_id(&newer), Some(2));

        // B has not reloaded: open refuses, open_shared reloads first, once.
        assert!(b.open("t", &newer).is_err());
        assert!(b.open_shared(&store, "t", &newer).await.is_ok());
        assert_eq!((b.ids(), b.request_reloads()), (vec![2, 1], 1));
        assert!(b.open_shared(&store, "t", &old).await.is_ok());
        assert_eq!(b.request_reloads(), 1, "key 1 is held: no reload");

        // Made-up newer ids from 20 requests at once: all refused, two reloads at most (each
        // request skips its own when one started after it arrived), and a valid state sent
        // meanwhile opens.
        let mut made_up = newer.clone();
        made_up[1..5].copy_from_slice(&77u32.to_be_bytes());
        let started = Instant::now();
        let floods: Vec<_> = (0..20)
            .map(|_| {
                let (b, store, made_up) = (b.clone(), store.clone(), made_up.clone());
                tokio::spawn(async move { b.open_shared(&store, "t", &made_up).await })
            })
            .collect();
        assert!(b.open_shared(&store, "t", &newer).await.is_ok());
        for flood in floods {
            let err = flood.await.unwrap().unwrap_err().to_string();
            assert!(err.contains("sealed with key 77"), "{err}");
        }
        let reloads = b.request_reloads() - 1;
        println!(
            "20 made-up ids: {reloads} reload(s) in {:?}",
            started.elapsed()
        );
        assert!((1..=2).contains(&reloads), "{reloads} reloads");
        assert!(b.open_shared(&store, "t", &[9, 9, 9]).await.is_err());
        assert_eq!(b.request_reloads() - 1, reloads, "not a state: no reload");

        // A second rotation drops key 1; its states are refused without a reload.
        assert_eq!(SessionKeys::rotate_shared(&store).unwrap().current, 3);
        b.reload_shared(&store).unwrap();
        assert_eq!(b.ids(), vec![3, 2]);
        let at = b.request_reloads();
        let err = b
            .open_shared(&store, "t", &old)
            .await
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("key 1, which this server does not hold"),
            "{err}"
        );
        assert!(b.open_shared(&store, "t", &newer).await.is_ok());
        assert_eq!(
            b.request_reloads(),
            at,
            "older keys are never found by a reload"
        );

        // A read older than what is held (keys 2 and 1) is not installed.
        let now = store.shared_session_keys().unwrap().unwrap();
        assert!(store.replace_shared_session_keys(&now, before).unwrap());
        assert!(!b.reload_shared(&store).unwrap());
        assert_eq!(b.ids(), vec![3, 2]);
    }
}
