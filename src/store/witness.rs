//! A durable witness of what was acknowledged, kept beside the database so that a damaged
//! database cannot lose acknowledged writes silently.
//!
//! sled recovers a damaged log by truncating it at the first message whose checksum fails, as
//! it would a torn tail: a flipped byte in the middle of `db/db` made `firl serve` start with
//! no tasks and `firl admin verify` report nothing. So every [`super::Store::durable`] call
//! first counts itself in the database (`meta/acknowledged_writes`, written after the writes
//! it acknowledges, so sled's prefix recovery keeps that count only if it keeps them too),
//! then flushes, then appends the count to `witness.log` and fsyncs it before the caller
//! acknowledges. On open, a database whose count is below the witness's lost acknowledged
//! writes, and it is refused, naming the writes the witness remembers as lost.
//!
//! `witness.log` lines: `<count> <unix ms> <crc32 hex> <labels>`; the CRC covers the rest of
//! the line, so a torn last line is ignored (its write was never acknowledged). The file is
//! compacted to its last [`KEEP`] lines when it grows past [`MAX_LINES`] (written to a temp
//! file, fsynced and renamed over it).

use anyhow::{Context, Result, bail};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

pub const FILE: &str = "witness.log";
/// The meta key counting acknowledged writes (u64 big-endian).
pub const COUNT_KEY: &[u8] = b"acknowledged_writes";
const MAX_LINES: usize = 4096;
const KEEP: usize = 1024;
/// Record labels named per line, so a line stays short.
const MAX_LABELS: usize = 8;

/// One acknowledged `durable` call as the witness remembers it.
#[derive(Clone, Debug, PartialEq)]
pub struct Acknowledged {
    pub count: u64,
    pub unix_ms: u64,
    /// What was written since the call before ("task t3", "demo t3/2"...), as far as the
    /// store's operations said.
    pub labels: String,
}

/// The witness file of a data directory, open for appending.
pub struct Witness {
    path: PathBuf,
    state: Mutex<State>,
}

struct State {
    file: std::fs::File,
    /// The highest count written, and lines in the file.
    written: u64,
    lines: usize,
}

/// What `dir`'s witness says, read without changing it: `None` when there is no witness file.
pub fn read(dir: &Path) -> Result<Option<Vec<Acknowledged>>> {
    let path = dir.join(FILE);
    let text = match std::fs::read(&path) {
        Ok(bytes) => bytes,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    Ok(Some(
        text.split(|&b| b == b'\n')
            .filter_map(|line| parse(std::str::from_utf8(line).ok()?))
            .collect(),
    ))
}

fn parse(line: &str) -> Option<Acknowledged> {
    let mut parts = line.splitn(4, ' ');
    let (count, ms, crc) = (parts.next()?, parts.next()?, parts.next()?);
    let labels = parts.next().unwrap_or("");
    let body = format!("{count} {ms} {labels}");
    if u32::from_str_radix(crc, 16).ok()? != crc32fast::hash(body.as_bytes()) {
        return None;
    }
    Some(Acknowledged {
        count: count.parse().ok()?,
        unix_ms: ms.parse().ok()?,
        labels: labels.to_string(),
    })
}

fn line(a: &Acknowledged) -> String {
    let body = format!("{} {} {}", a.count, a.unix_ms, a.labels);
    format!(
        "{} {} {:08x} {}\n",
        a.count,
        a.unix_ms,
        crc32fast::hash(body.as_bytes()),
        a.labels
    )
}

/// Why a database does not hold what its witness says was acknowledged.
pub fn loss_report(dir: &Path, in_db: u64, seen: &[Acknowledged]) -> String {
    let acknowledged = seen.iter().map(|a| a.count).max().unwrap_or(0);
    let lost: Vec<&Acknowledged> = seen.iter().filter(|a| a.count > in_db).collect();
    let mut named: Vec<&str> = lost
        .iter()
        .flat_map(|a| a.labels.split(", "))
        .filter(|l| !l.is_empty())
        .collect();
    named.dedup();
    let first = lost.iter().map(|a| a.unix_ms).min().unwrap_or(0);
    let mut text = format!(
        "the database in {} lost acknowledged writes: it holds {in_db} acknowledged write(s), its witness ({FILE}) recorded {acknowledged}; {} acknowledgement(s) since {} are missing",
        dir.display(),
        acknowledged - in_db.min(acknowledged),
        format_ms(first),
    );
    if !named.is_empty() {
        let shown = named.len().min(20);
        text += &format!(", among them: {}", named[..shown].join(", "));
        if named.len() > shown {
            text += &format!(" and {} more", named.len() - shown);
        }
    }
    text += ". Restore the last backup (`firl admin restore`), or accept the database as it is with `firl admin accept-database`";
    text
}

fn format_ms(ms: u64) -> String {
    format!("unix time {}.{:03} s", ms / 1000, ms % 1000)
}

fn now_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

impl Witness {
    /// Opens `dir`'s witness for appending, creating it (fsynced, with its directory) when
    /// there is none, with one line recording `count`.
    pub fn open(dir: &Path, count: u64) -> Result<Witness> {
        let path = dir.join(FILE);
        let seen = read(dir)?;
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .with_context(|| format!("opening {}", path.display()))?;
        let witness = Witness {
            state: Mutex::new(State {
                file,
                written: seen.iter().flatten().map(|a| a.count).max().unwrap_or(0),
                lines: seen.as_ref().map_or(0, Vec::len),
            }),
            path,
        };
        if seen.is_none() {
            witness.record(count, "opened")?;
            std::fs::File::open(dir)
                .and_then(|d| d.sync_all())
                .with_context(|| format!("syncing {}", dir.display()))?;
        }
        Ok(witness)
    }

    /// Records that writes up to `count` are durable; returns once that is on disk.
    pub fn record(&self, count: u64, labels: &str) -> Result<()> {
        let mut state = self.state.lock().expect("witness lock");
        if count <= state.written && state.lines > 0 {
            return Ok(());
        }
        let entry = Acknowledged {
            count,
            unix_ms: now_ms(),
            labels: labels.to_string(),
        };
        let what = || format!("writing {}", self.path.display());
        state
            .file
            .write_all(line(&entry).as_bytes())
            .with_context(what)?;
        state.file.sync_data().with_context(what)?;
        state.written = count;
        state.lines += 1;
        if state.lines > MAX_LINES {
            self.compact(&mut state)?;
        }
        Ok(())
    }

    /// Keeps the last [`KEEP`] lines: written beside, fsynced, renamed over the file.
    fn compact(&self, state: &mut State) -> Result<()> {
        let dir = self.path.parent().unwrap_or(Path::new("."));
        let seen = read(dir)?.unwrap_or_default();
        let keep = &seen[seen.len().saturating_sub(KEEP)..];
        let tmp = self.path.with_extension("log.tmp");
        let mut out = std::fs::File::create(&tmp)?;
        for a in keep {
            out.write_all(line(a).as_bytes())?;
        }
        out.sync_all()?;
        std::fs::rename(&tmp, &self.path)?;
        std::fs::File::open(dir)?.sync_all()?;
        state.file = std::fs::OpenOptions::new().append(true).open(&self.path)?;
        state.lines = keep.len();
        Ok(())
    }
}

/// The labels of what was written since the last acknowledgement, for the next line.
pub fn summarize(labels: Vec<String>) -> String {
    let mut labels = labels;
    labels.dedup();
    let more = labels.len().saturating_sub(MAX_LABELS);
    labels.truncate(MAX_LABELS);
    let mut text = labels.join(", ").replace('\n', " ");
    if more > 0 {
        text += &format!(", and {more} more");
    }
    text
}

/// Checks a database's count against its directory's witness before it is used: refuses a
/// database that lost acknowledged writes, a witness without its database, and a database
/// with acknowledged writes whose witness is gone. A directory with neither (a new one), or a
/// database from before the witness (count 0) without one, passes.
pub fn check(dir: &Path, db_existed: bool, in_db: u64) -> Result<()> {
    let seen = read(dir)?;
    match (db_existed, seen) {
        (false, Some(seen)) if seen.iter().any(|a| a.count > 0) => bail!(
            "{}: the database (db/) is missing, but its witness ({FILE}) recorded acknowledged writes; restore the last backup (`firl admin restore`) or move the directory aside",
            dir.display()
        ),
        (true, None) if in_db > 0 => bail!(
            "{}: the witness of acknowledged writes ({FILE}) is missing beside a database that acknowledged {in_db}; it cannot be checked for lost writes. Restore it, or accept the database as it is with `firl admin accept-database`",
            dir.display()
        ),
        (_, Some(seen)) if seen.iter().any(|a| a.count > in_db) => {
            bail!("{}", loss_report(dir, in_db, &seen))
        }
        _ => Ok(()),
    }
}

/// Replaces the witness with one line recording `count` (`firl admin accept-database`,
/// and a restored directory).
pub fn reset(dir: &Path, count: u64, why: &str) -> Result<()> {
    let path = dir.join(FILE);
    let tmp = path.with_extension("log.tmp");
    let entry = Acknowledged {
        count,
        unix_ms: now_ms(),
        labels: why.to_string(),
    };
    let mut out =
        std::fs::File::create(&tmp).with_context(|| format!("writing {}", tmp.display()))?;
    out.write_all(line(&entry).as_bytes())?;
    out.sync_all()?;
    std::fs::rename(&tmp, &path)?;
    std::fs::File::open(dir)?.sync_all()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_round_trip_and_a_torn_or_flipped_line_is_ignored() {
        let dir = tempfile::tempdir().unwrap();
        let w = Witness::open(dir.path(), 0).unwrap();
        w.record(1, "task a").unwrap();
        w.record(2, "task b, demo b/1").unwrap();
        w.record(2, "again").unwrap();
        let seen = read(dir.path()).unwrap().unwrap();
        assert_eq!(seen.iter().map(|a| a.count).collect::<Vec<_>>(), [0, 1, 2]);
        assert_eq!(seen[2].labels, "task b, demo b/1");
        let path = dir.path().join(FILE);
        let mut bytes = std::fs::read(&path).unwrap();
        let n = bytes.len();
        bytes[n - 3] ^= 1;
        bytes.extend_from_slice(b"3 17");
        std::fs::write(&path, &bytes).unwrap();
        let seen = read(dir.path()).unwrap().unwrap();
        assert_eq!(seen.iter().map(|a| a.count).collect::<Vec<_>>(), [0, 1]);
    }

    #[test]
    fn check_refuses_lost_writes_and_missing_files() {
        let dir = tempfile::tempdir().unwrap();
        check(dir.path(), false, 0).unwrap();
        let w = Witness::open(dir.path(), 0).unwrap();
        w.record(5, "task t4").unwrap();
        check(dir.path(), true, 5).unwrap();
        check(dir.path(), true, 6).unwrap();
        let err = check(dir.path(), true, 3).unwrap_err().to_string();
        assert!(
            err.contains("lost acknowledged writes") && err.contains("task t4"),
            "{err}"
        );
        let err = check(dir.path(), false, 0).unwrap_err().to_string();
        assert!(err.contains("db/) is missing"), "{err}");
        std::fs::remove_file(dir.path().join(FILE)).unwrap();
        check(dir.path(), true, 0).unwrap();
        let err = check(dir.path(), true, 5).unwrap_err().to_string();
        assert!(err.contains("is missing beside a database"), "{err}");
    }

    #[test]
    fn the_file_is_compacted_to_its_last_lines() {
        let dir = tempfile::tempdir().unwrap();
        let w = Witness::open(dir.path(), 0).unwrap();
        for n in 1..=(MAX_LINES as u64 + 10) {
            w.record(n, "x").unwrap();
        }
        let seen = read(dir.path()).unwrap().unwrap();
        assert!(seen.len() <= KEEP + 10, "{}", seen.len());
        assert_eq!(seen.last().unwrap().count, MAX_LINES as u64 + 10);
    }
}
