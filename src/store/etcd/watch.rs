//! Changes other replicas make, as they happen: one etcd watch over the library's trees.
//! A watch that breaks (etcd restarted, the connection lost) is opened again from the
//! revision after the last one seen, so no change is missed; if etcd has compacted that
//! revision away, the watcher is told to [`Change::Resync`] (drop every cache) instead.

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

impl EtcdBackend {
    /// Every change to the library's trees from now on (this process's own included), until
    /// the receiver is dropped.
    pub fn watch(&self) -> mpsc::UnboundedReceiver<Change> {
        let (tx, rx) = mpsc::unbounded_channel();
        let (client, root) = (self.client(), self.inner.root.clone());
        self.runtime().spawn(async move {
            // From the revision after the one current now: what a cache holds was read at or
            // after it.
            let mut from = 0i64;
            loop {
                if tx.is_closed() {
                    return;
                }
                let mut c = client.clone();
                if from == 0 {
                    match c
                        .get(root.clone(), Some(GetOptions::new().with_count_only()))
                        .await
                    {
                        Ok(r) => from = r.header().map_or(1, |h| h.revision()) + 1,
                        Err(_) => {
                            tokio::time::sleep(Duration::from_millis(500)).await;
                            continue;
                        }
                    }
                }
                let options = WatchOptions::new().with_prefix().with_start_revision(from);
                let mut stream = match c.watch(root.clone(), Some(options)).await {
                    Ok(s) => s,
                    Err(_) => {
                        tokio::time::sleep(Duration::from_millis(500)).await;
                        continue;
                    }
                };
                loop {
                    let answer = tokio::select! {
                        a = stream.message() => a,
                        _ = tx.closed() => return,
                    };
                    let response = match answer {
                        Ok(Some(r)) => r,
                        // The stream ended or broke: open it again from `from`.
                        _ => break,
                    };
                    if response.canceled() {
                        if response.compact_revision() > 0 {
                            tracing::warn!(
                                from,
                                compacted = response.compact_revision(),
                                "etcd compacted past the watch's revision; dropping every cache"
                            );
                            if tx.send(Change::Resync).is_err() {
                                return;
                            }
                            from = 0;
                        }
                        break;
                    }
                    for event in response.events() {
                        let Some(kv) = event.kv() else { continue };
                        from = from.max(kv.mod_revision() + 1);
                        if let Some((tree, key)) = split(&root, kv.key())
                            && tx.send(Change::Key { tree, key }).is_err()
                        {
                            return;
                        }
                    }
                }
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        });
        rx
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
