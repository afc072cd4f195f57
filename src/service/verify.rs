//! `firl admin verify`: every blob hashes to its name, every record decodes, and every blob
//! or skill version a record points to is there and intact.

use super::records::*;
use crate::demo::DemoStep;
use crate::store::blobs::BlobState;
use crate::store::{Store, key2};
use anyhow::Result;
use serde::de::DeserializeOwned;
use std::fmt;

/// One thing found wrong.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Problem {
    /// What holds it: "blob" or the record's tree ("skill version", "task", ...).
    pub what: &'static str,
    /// The blob's digest or the record's key (name and number).
    pub key: String,
    pub problem: String,
}

#[derive(Debug, Default)]
pub struct Report {
    pub blobs: usize,
    /// Records checked per tree, in check order.
    pub records: Vec<(&'static str, usize)>,
    pub problems: Vec<Problem>,
}

/// Checks the whole store; only reads.
pub fn verify(store: &Store) -> Result<Report> {
    let mut r = Report::default();
    let names = store.blobs.list()?;
    r.blobs = names.len();
    for name in names {
        let problem = match store.blobs.check(&name) {
            Ok(BlobState::Good) => continue,
            Ok(BlobState::Corrupt { actual }) => format!("corrupt: its content hashes to {actual}"),
            Ok(BlobState::Missing) => "vanished while checking".into(),
            Err(e) => format!("{e:#}"),
        };
        r.problems.push(Problem {
            what: "blob",
            key: name,
            problem,
        });
    }
    r.check::<SkillHead>(&store.skills, "skill", |key, h| {
        let mut out = Vec::new();
        if key != h.name.as_bytes() {
            out.push(format!("the record names skill {:?}", h.name));
        }
        if let Some(p) = skill_missing(store, &h.name, h.latest) {
            out.push(format!("latest: {p}"));
        }
        out
    })?;
    r.check::<SkillVersionRecord>(&store.versions, "skill version", |_, v| {
        blob_problem(store, "weights", &v.weights_sha256)
            .into_iter()
            .collect()
    })?;
    r.check::<TaskRecord>(&store.tasks, "task", |_, t| {
        t.pool
            .iter()
            .enumerate()
            .filter_map(|(i, s)| {
                skill_missing(store, &s.name, s.version).map(|p| format!("pool[{i}]: {p}"))
            })
            .collect()
    })?;
    r.check::<DemoRecord>(&store.demos, "demonstration", |_, d| {
        match (&d.steps, &d.steps_blob) {
            (Some(_), _) => vec![],
            (None, Some(blob)) => match blob_problem(store, "steps", blob) {
                Some(p) => vec![p],
                None => match store
                    .blobs
                    .get(blob)
                    .map(|b| serde_json::from_slice::<Vec<DemoStep>>(&b))
                {
                    Ok(Ok(_)) => vec![],
                    Ok(Err(e)) => vec![format!("steps blob {blob} does not decode: {e}")],
                    Err(e) => vec![format!("{e:#}")],
                },
            },
            (None, None) => vec!["no steps, inline or in a blob".into()],
        }
    })?;
    r.check::<ControllerRecord>(&store.controllers, "controller", |_, c| {
        c.skills
            .iter()
            .enumerate()
            .filter_map(|(i, s)| {
                skill_missing(store, &s.name, s.version).map(|p| format!("skills[{i}]: {p}"))
            })
            .collect()
    })?;
    r.check::<JobRecord>(&store.jobs, "job", |_, _| vec![])?;
    Ok(r)
}

impl Report {
    /// Decodes every record of `tree` and runs `refs` (what the record points to) on it.
    fn check<T: DeserializeOwned>(
        &mut self,
        tree: &sled::Tree,
        what: &'static str,
        refs: impl Fn(&[u8], &T) -> Vec<String>,
    ) -> Result<()> {
        let entries = Store::entries(tree)?;
        self.records.push((what, entries.len()));
        for (k, v) in entries {
            let key = key_label(&k);
            let problems = match serde_json::from_slice::<T>(&v) {
                Ok(record) => refs(&k, &record),
                Err(e) => vec![format!("does not decode: {e}")],
            };
            self.problems
                .extend(problems.into_iter().map(|problem| Problem {
                    what,
                    key: key.clone(),
                    problem,
                }));
        }
        Ok(())
    }
}

fn blob_problem(store: &Store, role: &str, digest: &str) -> Option<String> {
    match store.blobs.check(digest) {
        Ok(BlobState::Good) => None,
        Ok(BlobState::Missing) => Some(format!("{role} blob {digest} is missing")),
        Ok(BlobState::Corrupt { .. }) => Some(format!("{role} blob {digest} is corrupt")),
        Err(e) => Some(format!("{role} blob: {e:#}")),
    }
}

/// Why a reference to skill `name` version `version` (0: any) does not resolve, if it does not.
fn skill_missing(store: &Store, name: &str, version: u32) -> Option<String> {
    let found = if version == 0 {
        store.skills.contains_key(name.as_bytes())
    } else {
        store.versions.contains_key(key2(name, version.into(), 4))
    };
    match found {
        Ok(true) => None,
        Ok(false) if version == 0 => Some(format!("no skill named {name:?}")),
        Ok(false) => Some(format!("skill {name:?} has no version {version}")),
        Err(e) => Some(e.to_string()),
    }
}

/// A record key as people read it: `name` for name keys, `name/N` for `name 0x00 N` keys.
fn key_label(key: &[u8]) -> String {
    let show = |b: &[u8]| String::from_utf8_lossy(b).escape_debug().to_string();
    match key.iter().position(|&b| b == 0) {
        Some(i) if key.len() - i - 1 <= 8 && key.len() - i > 1 => {
            let n = key[i + 1..]
                .iter()
                .fold(0u64, |n, &b| n << 8 | u64::from(b));
            format!("{}/{n}", show(&key[..i]))
        }
        None if key.len() == 8 => u64::from_be_bytes(key.try_into().expect("8 bytes")).to_string(),
        _ => show(key),
    }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let records: usize = self.records.iter().map(|(_, n)| n).sum();
        let per_tree: Vec<String> = self
            .records
            .iter()
            .map(|(w, n)| format!("{w} {n}"))
            .collect();
        writeln!(
            f,
            "checked {} blobs and {records} records ({})",
            self.blobs,
            per_tree.join(", ")
        )?;
        if self.problems.is_empty() {
            return writeln!(f, "no problems found");
        }
        let w0 = self
            .problems
            .iter()
            .map(|p| p.what.len())
            .max()
            .unwrap_or(0)
            .max(4);
        let w1 = self
            .problems
            .iter()
            .map(|p| p.key.chars().count())
            .max()
            .unwrap_or(0)
            .max(3);
        writeln!(f, "{:w0$}  {:w1$}  problem", "what", "key")?;
        for p in &self.problems {
            writeln!(f, "{:w0$}  {:w1$}  {}", p.what, p.key, p.problem)?;
        }
        writeln!(f, "{} problem(s) found", self.problems.len())
    }
}
