//! Changes other replicas make, as they happen: etcd watches over the library's trees.
//! A watch that breaks (etcd restarted, the connection lost) is opened again from the
//! revision after the last one seen, so no change is missed; if etcd has compacted that
//! revision away (or a reply could not be read), the watcher is told to [`Change::Resync`]
//! (drop every cache) and the watch goes on from the revision current before it was told.

use super::EtcdBackend;
use crate::store::kv::Tree;
use etcd_client::{GetOptions, WatchOptions};
use std::time::Duration;
use tokio::sync::mpsc;

/// One change to the library.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Change {
    /// `key` of `tree` was written or removed.
    Key { tree: Tree, key: Vec<u8> },
    /// Changes may have been missed: everything cached may be stale.
    Resync,
}

/// The ranges watched: every key under the library's root but blob chunks (up to 1 MiB
/// each, and nothing a cache holds), as two watches on one stream, each with its own id.
fn ranges(root: &[u8]) -> [(i64, Vec<u8>, Vec<u8>); 2] {
    let mut chunks = root.to_vec();
    chunks.extend_from_slice(b"chunks/");
    [
        (1, root.to_vec(), chunks.clone()),
        (2, super::prefix_end(&chunks), super::prefix_end(root)),
    ]
}

impl EtcdBackend {
    /// Every change to the library's trees after this call returns (this process's own
    /// included), until the receiver is dropped: the revision it starts after is read here,
    /// before the caller fills any cache, so nothing written after a cache read is missed.
    /// An error when etcd cannot be reached now.
    pub fn watch(&self) -> anyhow::Result<mpsc::UnboundedReceiver<Change>> {
        let now = self.current_revision()?;
        let (tx, rx) = mpsc::unbounded_channel();
        let (client, root) = (self.client(), self.inner.root.clone());
        self.runtime().spawn(async move {
            // Per watch: the revision after the last one it delivered.
            let mut from = [now + 1; 2];
            loop {
                if tx.is_closed() {
                    return;
                }
                match follow(&client, &root, &mut from, &tx).await {
                    Followed::Closed => return,
                    Followed::Broke => {}
                    Followed::Refused(why) => {
                        // A restarted etcd forgets auth tokens, and an expired one is refused
                        // by cancelling the watch: log in again before reopening it (no-op
                        // without a user), at most once a second.
                        tracing::debug!(%why, "etcd cancelled the library's watch; renewing the auth token");
                        let _ = client.refresh_token().await;
                        tokio::time::sleep(Duration::from_secs(1)).await;
                    }
                    Followed::Lost(why) => {
                        // The revision to go on from is read before caches are dropped: what
                        // they load again is at or after it.
                        let now = loop {
                            match revision(&client, &root).await {
                                Ok(r) => break r,
                                Err(_) => tokio::time::sleep(Duration::from_millis(500)).await,
                            }
                        };
                        tracing::warn!(%why, "the library's watch missed changes; dropping every cache");
                        if tx.send(Change::Resync).is_err() {
                            return;
                        }
                        from = [now + 1; 2];
                    }
                }
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        });
        Ok(rx)
    }

    /// The library's revision now.
    fn current_revision(&self) -> anyhow::Result<i64> {
        let root = self.inner.root.clone();
        self.call(|c| {
            let root = root.clone();
            async move { revision(&c, &root).await }
        })
    }
}

/// The revision of the library under `root` now (a count-only read's header).
async fn revision(client: &etcd_client::Client, root: &[u8]) -> Result<i64, etcd_client::Error> {
    let r = client
        .kv_client()
        .get(root, Some(GetOptions::new().with_count_only()))
        .await?;
    Ok(r.header().map_or(0, |h| h.revision()))
}

/// How one watch stream ended.
enum Followed {
    /// The receiver is gone.
    Closed,
    /// The connection broke: open it again from where each watch was.
    Broke,
    /// etcd cancelled a watch for a reason other than compaction (a refused auth token).
    Refused(String),
    /// Changes were lost (compacted past, or a reply too large to read).
    Lost(String),
}

async fn follow(
    client: &etcd_client::Client,
    root: &[u8],
    from: &mut [i64; 2],
    tx: &mpsc::UnboundedSender<Change>,
) -> Followed {
    let mut watches = client
        .watch_client()
        .max_decoding_message_size(super::MAX_REPLY_BYTES);
    let mut stream = None;
    for (i, (id, start, end)) in ranges(root).into_iter().enumerate() {
        // Replies larger than etcd's request limit come in fragments (each a list of
        // events), so no reply is too large to decode.
        let options = WatchOptions::new()
            .with_range(end)
            .with_start_revision(from[i])
            .with_watch_id(id)
            .with_fragment();
        let opened = match stream.as_mut() {
            None => watches.watch(start, Some(options)).await.map(|s| {
                stream = Some(s);
            }),
            Some(s) => s.watch(start, Some(options)).await,
        };
        if opened.is_err() {
            return Followed::Broke;
        }
    }
    let Some(mut stream) = stream else {
        return Followed::Broke;
    };
    loop {
        let answer = tokio::select! {
            a = stream.message() => a,
            _ = tx.closed() => return Followed::Closed,
        };
        let response = match answer {
            Ok(Some(r)) => r,
            Ok(None) => return Followed::Broke,
            Err(etcd_client::Error::GRpcStatus(s))
                if matches!(
                    s.code(),
                    tonic::Code::OutOfRange | tonic::Code::ResourceExhausted
                ) =>
            {
                return Followed::Lost(format!("a watch reply could not be read: {}", s.message()));
            }
            Err(_) => return Followed::Broke,
        };
        if response.canceled() {
            if response.compact_revision() > 0 {
                return Followed::Lost(format!(
                    "etcd compacted the history to revision {}",
                    response.compact_revision()
                ));
            }
            return Followed::Refused(response.cancel_reason().to_string());
        }
        let Some(at) = usize::try_from(response.watch_id() - 1)
            .ok()
            .filter(|i| *i < from.len())
        else {
            continue;
        };
        for event in response.events() {
            let Some(kv) = event.kv() else { continue };
            from[at] = from[at].max(kv.mod_revision() + 1);
            if let Some((tree, key)) = split(root, kv.key())
                && tx.send(Change::Key { tree, key }).is_err()
            {
                return Followed::Closed;
            }
        }
    }
}

/// The tree and key of a full etcd key (`None`: not a tree's, e.g. a blob chunk or a lock).
fn split(root: &[u8], full: &[u8]) -> Option<(Tree, Vec<u8>)> {
    let rest = full.strip_prefix(root)?;
    let slash = rest.iter().position(|b| *b == b'/')?;
    let name = std::str::from_utf8(&rest[..slash]).ok()?;
    let tree = Tree::ALL.into_iter().find(|t| t.name() == name)?;
    Some((tree, rest[slash + 1..].to_vec()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_key_splits_into_its_tree_and_key() {
        assert_eq!(
            split(b"firl/", b"firl/tasks/doors"),
            Some((Tree::Tasks, b"doors".to_vec()))
        );
        assert_eq!(
            split(b"firl/", b"firl/versions/s\0\0\0\0\x01"),
            Some((Tree::Versions, b"s\0\0\0\0\x01".to_vec()))
        );
        assert_eq!(split(b"firl/", b"firl/chunks/ab/00000000"), None);
        assert_eq!(split(b"firl/", b"other/tasks/doors"), None);
    }
}
