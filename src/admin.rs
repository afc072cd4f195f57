//! `firl admin …`: operator commands on a data directory (the server must not be running:
//! the database allows one process at a time, and a command that opens it refuses to run
//! beside a server) or, for verify, backup and rotate-session-key, on an etcd store
//! (replicas may keep serving).

use anyhow::{Result, bail};
use clap::Subcommand;
use std::path::{Path, PathBuf};

#[derive(Subcommand, Debug)]
pub enum AdminCommand {
    /// Check a data directory: every blob hashes to its name, every record decodes, and every
    /// blob or skill version a record points to is present and intact. Prints a summary and a
    /// table of the problems; exits non-zero when there is any. Lists blob writes that never
    /// finished (a crash's temp files, etcd chunks without a manifest), which only take space.
    /// Changes nothing.
    Verify {
        #[command(flatten)]
        library: Library,
    },
    /// Write a data directory (every database tree and every blob) to one gzip'd tar file with
    /// a manifest of SHA-256 checksums. Stop the server first. The directory is verified first
    /// (as `verify` does); a directory with problems is not backed up.
    Backup {
        #[command(flatten)]
        library: Library,
        /// The backup file to write (must not exist).
        #[arg(long)]
        out: PathBuf,
    },
    /// Accept a database that lost acknowledged writes (`serve` and `verify` refuse it, naming
    /// what the witness remembers as lost) as it is now: its witness is rewritten to what the
    /// database holds. Prefer restoring the last backup; this keeps whatever survived.
    AcceptDatabase {
        /// The data directory (`firl serve --data-dir`).
        #[arg(long)]
        data_dir: PathBuf,
    },
    /// Put a new session key first, keeping the current one as the previous: unary Act's
    /// session_state sealed with either still opens; with the one before, it is refused. A
    /// data directory's server reads its session-keys file at start: restart it to use the new
    /// key. An etcd store's replicas reload the keys as the rotation happens, each at its
    /// watch's next change, and keep serving.
    RotateSessionKey {
        #[command(flatten)]
        library: Library,
    },
    /// Copy a sled library (a stopped server's data directory, checked first) into a new,
    /// empty etcd prefix, where replicas share it: every blob, every record as its bytes and
    /// the session keys, then the schema version last, so a copy cut short is refused at
    /// open; the copy is read back and compared entry by entry, then verified.
    Migrate {
        /// The data directory to copy from.
        #[arg(long)]
        from: PathBuf,
        /// The etcd store to copy to: etcd://host:port[,host:port…][/prefix] (an empty prefix).
        #[arg(long)]
        to: String,
    },
    /// Restore a backup into a new data directory (absent or empty). Every entry is checked
    /// against the manifest before anything is written; the restored directory is verified.
    Restore {
        /// The backup file (`firl admin backup --out`).
        #[arg(long)]
        from: PathBuf,
        /// The data directory to create.
        #[arg(long)]
        data_dir: PathBuf,
    },
}

/// Which library a command reads: a data directory (sled) or an etcd store.
#[derive(clap::Args, Debug)]
#[group(required = true, multiple = false)]
pub struct Library {
    /// The data directory (`firl serve --data-dir`).
    #[arg(long)]
    data_dir: Option<PathBuf>,
    /// The etcd store (`firl serve --store etcd://host:port[,host:port…][/prefix]`); replicas
    /// may keep serving meanwhile.
    #[arg(long)]
    store: Option<String>,
}

impl Library {
    fn name(&self) -> String {
        match (&self.data_dir, &self.store) {
            (Some(d), _) => d.display().to_string(),
            (None, Some(s)) => s.clone(),
            (None, None) => unreachable!("clap requires one"),
        }
    }

    /// Opens it to be checked: an existing library at this binary's schema version.
    fn open(&self) -> Result<crate::store::Store> {
        match (&self.data_dir, &self.store) {
            (Some(d), _) => crate::store::Store::open_existing(d),
            (None, Some(url)) => {
                let options = crate::store::etcd::EtcdOptions::from_url(url)?;
                // What stays per process (nothing, for these commands) goes to a temp dir.
                let scratch = tempfile::tempdir()?;
                crate::store::Store::open_etcd_to_inspect(scratch.path(), &options)
            }
            (None, None) => unreachable!("clap requires one"),
        }
    }
}

pub fn run(cmd: AdminCommand) -> Result<()> {
    match cmd {
        AdminCommand::Verify { library } => {
            println!("firl admin verify {}", library.name());
            verify_store(&library.open()?, &library.name())
        }
        AdminCommand::Backup { library, out } => {
            let store = library.open()?;
            let report = crate::service::verify::verify(&store)?;
            if !report.problems.is_empty() {
                print!("{report}");
                bail!(
                    "{} problem(s) in {}; not backed up (`firl admin verify` lists them)",
                    report.problems.len(),
                    library.name()
                );
            }
            let summary = crate::store::backup::backup(&store, &out)?;
            println!("firl admin backup {} → {}", library.name(), out.display());
            print!("{summary}");
            Ok(())
        }
        AdminCommand::Migrate { from, to } => {
            let options = crate::store::etcd::EtcdOptions::from_url(&to)?;
            let source = crate::store::Store::open_existing(&from)?;
            let report = crate::service::verify::verify(&source)?;
            if !report.problems.is_empty() {
                print!("{report}");
                bail!(
                    "{} problem(s) in {}; not migrated (`firl admin verify` lists them)",
                    report.problems.len(),
                    from.display()
                );
            }
            // The shared library keeps the directory's session keys as they are, so unary
            // episodes in flight go on across the move.
            let keys_file = from.join(crate::service::session_keys::FILE);
            let session_keys = match std::fs::read(&keys_file) {
                Ok(b) => Some(b),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
                Err(e) => {
                    return Err(
                        anyhow::Error::from(e).context(format!("reading {}", keys_file.display()))
                    );
                }
            };
            let copied = crate::store::transfer::sled_to_etcd(&source, session_keys, &options)?;
            println!("firl admin migrate {} → {to}", from.display());
            print!("{copied}");
            let scratch = tempfile::tempdir()?;
            let target = crate::store::Store::open_etcd_to_inspect(scratch.path(), &options)?;
            verify_store(&target, &to)
        }
        AdminCommand::AcceptDatabase { data_dir } => {
            let count = crate::store::Store::accept(&data_dir)?;
            println!(
                "firl admin accept-database {}: the witness now records the {count} acknowledged write(s) the database holds",
                data_dir.display()
            );
            verify(&data_dir)
        }
        AdminCommand::RotateSessionKey { library } => rotate_session_key(&library),
        AdminCommand::Restore { from, data_dir } => {
            let summary = crate::store::backup::restore(&from, &data_dir)?;
            println!(
                "firl admin restore {} → {}",
                from.display(),
                data_dir.display()
            );
            print!("{summary}");
            verify(&data_dir)
        }
    }
}

fn rotate_session_key(library: &Library) -> Result<()> {
    use crate::service::session_keys::SessionKeys;
    let (rotation, after) = match &library.data_dir {
        Some(dir) => {
            if !dir.is_dir() {
                bail!("--data-dir: {} is not a directory", dir.display());
            }
            (SessionKeys::rotate(dir)?, "restart the server to use it")
        }
        None => (
            SessionKeys::rotate_shared(&library.open()?)?,
            "the replicas reload the keys as their watches report the change",
        ),
    };
    let previous = match rotation.previous {
        None => "there was no key before it".to_string(),
        Some(id) => format!("states sealed with key {id} still open"),
    };
    println!(
        "firl admin rotate-session-key {}: key {} is current; {previous}; {after}",
        library.name(),
        rotation.current
    );
    Ok(())
}

fn verify(data_dir: &Path) -> Result<()> {
    let store = crate::store::Store::open_existing(data_dir)?;
    verify_store(&store, &data_dir.display().to_string())
}

fn verify_store(store: &crate::store::Store, name: &str) -> Result<()> {
    let report = crate::service::verify::verify(store)?;
    print!("{report}");
    if !report.problems.is_empty() {
        bail!("{} problem(s) in {name}", report.problems.len());
    }
    Ok(())
}
