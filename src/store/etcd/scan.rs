//! Range reads in pages, all at the revision of the first page, so a scan sees one moment of
//! the library however long it is (sled's scans read live data; a snapshot is stronger).

use super::EtcdBackend;
use crate::store::kv::Entry;
use anyhow::Result;
use etcd_client::GetOptions;
use std::collections::VecDeque;

/// Keys per page: large enough that a scan of a few thousand records takes a few round
/// trips, small enough that a page of inline values (≤ 512 KiB each) stays a bounded reply.
const PAGE: i64 = 64;

/// An ordered scan of one tree's keys in `[next, end)`.
pub struct Scan {
    backend: EtcdBackend,
    /// The tree's root, stripped from the keys handed out.
    root_len: usize,
    next: Vec<u8>,
    end: Vec<u8>,
    /// The revision every page is read at (0 until the first page answers).
    revision: i64,
    page: VecDeque<(Vec<u8>, Vec<u8>)>,
    done: bool,
    /// Keys only: each entry's value is left empty (etcd sends none).
    keys_only: bool,
}

impl Scan {
    pub(super) fn new(backend: EtcdBackend, root: Vec<u8>, start: Vec<u8>, end: Vec<u8>) -> Scan {
        Scan {
            backend,
            root_len: root.len(),
            next: start,
            end,
            revision: 0,
            page: VecDeque::new(),
            done: false,
            keys_only: false,
        }
    }

    /// The same scan of the keys alone (for ranges of large values, e.g. blob chunks).
    pub(super) fn keys(backend: EtcdBackend, root: Vec<u8>, start: Vec<u8>, end: Vec<u8>) -> Scan {
        Scan {
            keys_only: true,
            ..Scan::new(backend, root, start, end)
        }
    }

    fn fetch(&mut self) -> Result<()> {
        let (start, end, revision) = (self.next.clone(), self.end.clone(), self.revision);
        let keys_only = self.keys_only;
        let (kvs, more, at) = self.backend.call(|c| {
            let (end, start) = (end.clone(), start.clone());
            async move {
                let mut options = GetOptions::new().with_range(end).with_limit(PAGE);
                if revision > 0 {
                    options = options.with_revision(revision);
                }
                if keys_only {
                    options = options.with_keys_only();
                }
                let mut r = super::kv(&c).get(start, Some(options)).await?;
                let at = r.header().map_or(0, |h| h.revision());
                let more = r.more();
                let kvs: Vec<(Vec<u8>, Vec<u8>)> = r
                    .take_kvs()
                    .into_iter()
                    .map(|kv| (kv.key().to_vec(), kv.value().to_vec()))
                    .collect();
                Ok((kvs, more, at))
            }
        })?;
        if self.revision == 0 {
            self.revision = at;
        }
        match kvs.last() {
            Some((k, _)) => {
                // The next page starts just after this page's last key.
                self.next = k.clone();
                self.next.push(0);
            }
            None => self.done = true,
        }
        if !more {
            self.done = true;
        }
        self.page.extend(kvs);
        Ok(())
    }
}

impl Iterator for Scan {
    type Item = Result<Entry>;

    fn next(&mut self) -> Option<Result<Entry>> {
        if self.page.is_empty()
            && !self.done
            && let Err(e) = self.fetch()
        {
            self.done = true;
            return Some(Err(e));
        }
        let (key, stored) = self.page.pop_front()?;
        if self.keys_only {
            return Some(Ok((key[self.root_len..].to_vec(), Vec::new())));
        }
        Some(
            self.backend
                .resolve(stored)
                .map(|value| (key[self.root_len..].to_vec(), value)),
        )
    }
}
