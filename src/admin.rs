//! `firl admin …`: operator commands on a data directory (the server must not be running:
//! the database allows one process at a time).

use anyhow::{Result, bail};
use clap::Subcommand;
use std::path::PathBuf;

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
}

pub fn run(cmd: AdminCommand) -> Result<()> {
    match cmd {
        AdminCommand::Verify { data_dir } => {
            let store = crate::store::Store::open_existing(&data_dir)?;
            let report = crate::service::verify::verify(&store)?;
            println!("firl admin verify {}", data_dir.display());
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
    }
}
