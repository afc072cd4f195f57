//! `firl admin verify`: every blob hashes to its name, every record decodes, and every blob
//! or skill version a record points to is there and intact.

use crate::records::*;
use crate::store::blobs::BlobState;
use crate::store::{Record, Store};
use anyhow::Result;
use std::fmt;

/// One thing found wrong.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Problem {
    /// What holds it: "blob" or the record's kind ("skill version", "task", ...).
    pub what: &'static str,
    /// The blob's digest or the record's key (name and number).
    pub key: String,
    pub problem: String,
}

#[derive(Debug, Default)]
pub struct Report {
    pub blobs: usize,
    /// Records checked per kind, in check order.
    pub records: Vec<(&'static str, usize)>,
    pub problems: Vec<Problem>,
    /// Blob writes that never completed (`BlobStore::unfinished`): not problems (nothing reads
    /// them, and on a shared library one may be in progress), but space an operator may want
    /// back.
    pub unfinished: Vec<String>,
}

/// Checks the whole store; only reads.
pub fn verify(store: &Store) -> Result<Report> {
    let mut r = Report::default();
    let names = store.blobs.list()?;
    r.blobs = names.len();
    r.unfinished = store.blobs.unfinished()?;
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
    r.check::<SkillHead>(store, |key, h| {
        let mut out = Vec::new();
        if key != h.name.as_bytes() {
            out.push(format!("the record names skill {:?}", h.name));
        }
        if let Some(p) = skill_missing(store, &h.name, h.latest) {
            out.push(format!("latest: {p}"));
        }
        out
    })?;
    r.check::<SkillVersionRecord>(store, |_, v| {
        blob_problem(store, "weights", &v.weights_sha256)
            .into_iter()
            .collect()
    })?;
    r.check::<TaskRecord>(store, |_, t| {
        t.pool
            .iter()
            .enumerate()
            .filter_map(|(i, s)| {
                skill_missing(store, &s.name, s.version).map(|p| format!("pool[{i}]: {p}"))
            })
            .collect()
    })?;
    r.check::<DemoRecord>(store, |_, d| match (&d.steps, &d.steps_blob) {
        (Some(_), _) => vec![],
        (None, Some(blob)) => match blob_problem(store, "steps", blob) {
            Some(p) => vec![p],
            None => match store.demo_steps(d) {
                Ok(_) => vec![],
                Err(e) => vec![format!("{e:#}")],
            },
        },
        (None, None) => vec!["no steps, inline or in a blob".into()],
    })?;
    r.check::<ControllerRecord>(store, |_, c| {
        c.skills
            .iter()
            .enumerate()
            .filter_map(|(i, s)| {
                skill_missing(store, &s.name, s.version).map(|p| format!("skills[{i}]: {p}"))
            })
            .collect()
    })?;
    r.check::<JobRecord>(store, |_, _| vec![])?;
    r.check::<OutcomeRecord>(store, |_, o| {
        match store.has_controller(&o.task, o.version) {
            Ok(true) => vec![],
            Ok(false) => vec![format!(
                "counts episodes of controller {} of task {:?}, which is not stored",
                o.version, o.task
            )],
            Err(e) => vec![format!("{e:#}")],
        }
    })?;
    Ok(r)
}

impl Report {
    /// Decodes every stored record of `T`'s kind and runs `refs` (what the record points to)
    /// on it.
    fn check<T: Record>(
        &mut self,
        store: &Store,
        refs: impl Fn(&[u8], &T) -> Vec<String>,
    ) -> Result<()> {
        let what = T::KIND.name();
        let entries = store.audit::<T>()?;
        self.records.push((what, entries.len()));
        for entry in entries {
            let problems = match &entry.record {
                Ok(record) => refs(&entry.key, record),
                Err(e) => vec![e.problem.to_string()],
            };
            self.problems
                .extend(problems.into_iter().map(|problem| Problem {
                    what,
                    key: entry.label.clone(),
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
        store.has_skill(name)
    } else {
        store.has_skill_version(name, version)
    };
    match found {
        Ok(true) => None,
        Ok(false) if version == 0 => Some(format!("no skill named {name:?}")),
        Ok(false) => Some(format!("skill {name:?} has no version {version}")),
        Err(e) => Some(format!("{e:#}")),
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
        if !self.unfinished.is_empty() {
            writeln!(
                f,
                "{} unfinished blob write(s), cut short by a crash or a full store (or in progress \
                 now); nothing reads them:",
                self.unfinished.len()
            )?;
            for u in &self.unfinished {
                writeln!(f, "  {u}")?;
            }
        }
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
