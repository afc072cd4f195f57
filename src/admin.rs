//! `firl admin …`: operator commands on a data directory (the server must not be running:
//! the database allows one process at a time, and a command that opens it refuses to run
//! beside a server).

use anyhow::{Result, bail};
use clap::Subcommand;
use std::path::{Path, PathBuf};

#[derive(Subcommand, Debug)]
pub enum AdminCommand {
    /// Check a data directory: every blob hashes to its name, every record decodes, and every
    /// blob or skill version a record points to is present and intact. Prints a summary and a
    /// table of the problems; exits non-zero when there is any. Changes nothing.
    Verify {
        /// The data directory (`firl serve --data-dir`).
        #[arg(long)]
        data_dir: PathBuf,
    },
    /// Write a data directory (every database tree and every blob) to one gzip'd tar file with
    /// a manifest of SHA-256 checksums. Stop the server first. The directory is verified first
    /// (as `verify` does); a directory with problems is not backed up.
    Backup {
        /// The data directory (`firl serve --data-dir`).
        #[arg(long)]
        data_dir: PathBuf,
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
    /// Put a new key first in the data directory's session-keys file, keeping the current one
    /// as the previous: unary Act's session_state sealed with either still opens; with the
    /// one before, it is refused. A server reads the file at start: restart it to use the new
    /// key.
    RotateSessionKey {
        /// The data directory (`firl serve --data-dir`).
        #[arg(long)]
        data_dir: PathBuf,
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

pub fn run(cmd: AdminCommand) -> Result<()> {
    match cmd {
        AdminCommand::Verify { data_dir } => {
            println!("firl admin verify {}", data_dir.display());
            verify(&data_dir)
        }
        AdminCommand::Backup { data_dir, out } => {
            let store = crate::store::Store::open_existing(&data_dir)?;
            let report = crate::service::verify::verify(&store)?;
            if !report.problems.is_empty() {
                print!("{report}");
                bail!(
                    "{} problem(s) in {}; not backed up (`firl admin verify` lists them)",
                    report.problems.len(),
                    data_dir.display()
                );
            }
            let summary = crate::store::backup::backup(&store, &out)?;
            println!(
                "firl admin backup {} → {}",
                data_dir.display(),
                out.display()
            );
            print!("{summary}");
            Ok(())
        }
        AdminCommand::AcceptDatabase { data_dir } => {
            let count = crate::store::Store::accept(&data_dir)?;
            println!(
                "firl admin accept-database {}: the witness now records the {count} acknowledged write(s) the database holds",
                data_dir.display()
            );
            verify(&data_dir)
        }
        AdminCommand::RotateSessionKey { data_dir } => {
            if !data_dir.is_dir() {
                bail!("{} is not a directory", data_dir.display());
            }
            let id = crate::service::session_keys::SessionKeys::rotate(&data_dir)?;
            println!(
                "firl admin rotate-session-key {}: key {id} is current; states sealed with key {} still open; restart the server to use it",
                data_dir.display(),
                id - 1
            );
            Ok(())
        }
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

fn verify(data_dir: &Path) -> Result<()> {
    let store = crate::store::Store::open_existing(data_dir)?;
    let report = crate::service::verify::verify(&store)?;
    print!("{report}");
    if !report.problems.is_empty() {
        bail!(
            "{} problem(s) in {}",
            report.problems.len(),
            data_dir.display()
        );
    }
    Ok(())
}
