//! Result tables, and the one driver every world's reproduction runs through: each table is
//! printed as it is done and saved as CSV, per-seed data beside it, and `results.md` gathers
//! them with the configuration and the wall time.

use anyhow::{Context, Result};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug)]
pub struct Table {
    pub title: String,
    pub headers: Vec<String>,
    pub rows: Vec<Vec<String>>,
    /// Free text under the table (what the columns mean, caveats).
    pub notes: Vec<String>,
}

impl Table {
    pub fn new(title: &str, headers: &[&str]) -> Table {
        Table {
            title: title.into(),
            headers: headers.iter().map(|h| h.to_string()).collect(),
            rows: Vec::new(),
            notes: Vec::new(),
        }
    }

    pub fn row(&mut self, cells: Vec<String>) {
        debug_assert_eq!(cells.len(), self.headers.len());
        self.rows.push(cells);
    }

    pub fn markdown(&self) -> String {
        let mut s = format!("### {}\n\n| {} |\n|", self.title, self.headers.join(" | "));
        for _ in &self.headers {
            s.push_str("---|");
        }
        s.push('\n');
        for r in &self.rows {
            let _ = writeln!(s, "| {} |", r.join(" | "));
        }
        for n in &self.notes {
            let _ = write!(s, "\n{n}\n");
        }
        s
    }

    pub fn csv(&self) -> String {
        let quote = |c: &str| {
            if c.contains([',', '"', '\n']) {
                format!("\"{}\"", c.replace('"', "\"\""))
            } else {
                c.to_string()
            }
        };
        let mut s = String::new();
        for line in std::iter::once(&self.headers).chain(&self.rows) {
            let cells: Vec<String> = line.iter().map(|c| quote(c)).collect();
            let _ = writeln!(s, "{}", cells.join(","));
        }
        s
    }

    pub fn save_csv(&self, dir: &Path, stem: &str) -> std::io::Result<()> {
        std::fs::write(dir.join(format!("{stem}.csv")), self.csv())
    }
}

/// Everything a reproduction produced, for the caller to print.
pub struct Reproduction {
    pub tables: Vec<Table>,
    pub wall_seconds: f64,
}

/// Where a reproduction's experiments hand their results.
pub struct Results<'a> {
    out: PathBuf,
    tables: Vec<Table>,
    on_table: &'a mut dyn FnMut(&Table),
}

impl Results<'_> {
    /// The folder results are written to (for an experiment's own files, e.g. plots).
    pub fn out(&self) -> &Path {
        &self.out
    }

    /// A finished table: saved as `<stem>.csv`, shown, and kept for `results.md`.
    pub fn table(&mut self, stem: &str, table: Table) -> Result<()> {
        table
            .save_csv(&self.out, stem)
            .with_context(|| format!("writing {stem}.csv"))?;
        (self.on_table)(&table);
        self.tables.push(table);
        Ok(())
    }

    /// Raw data behind a table (one row per seed, say), saved as `file`.
    pub fn data(&mut self, file: &str, csv: &str) -> Result<()> {
        std::fs::write(self.out.join(file), csv).with_context(|| format!("writing {file}"))
    }
}

/// Runs `experiments` into `out`: each table they hand over is saved and passed to `on_table`
/// at once; then `results.md` holds `title`, the `configuration`, the wall time and every
/// table in order.
pub fn reproduce(
    out: &Path,
    title: &str,
    configuration: &str,
    on_table: &mut dyn FnMut(&Table),
    experiments: impl FnOnce(&mut Results) -> Result<()>,
) -> Result<Reproduction> {
    let started = std::time::Instant::now();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut results = Results {
        out: out.to_path_buf(),
        tables: Vec::new(),
        on_table,
    };
    experiments(&mut results)?;
    let wall_seconds = started.elapsed().as_secs_f64();
    let mut md = format!(
        "# {title}\n\nConfiguration: `{configuration}`\n\nWall time: {wall_seconds:.0} s\n\n"
    );
    for t in &results.tables {
        md.push_str(&t.markdown());
        md.push('\n');
    }
    std::fs::write(out.join("results.md"), md).context("writing results.md")?;
    Ok(Reproduction {
        tables: results.tables,
        wall_seconds,
    })
}

/// `mean ± std` (population std) of some values.
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len().max(1) as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

pub fn pm(values: &[f64]) -> String {
    let (m, s) = mean_std(values);
    format!("{m:.3} ± {s:.3}")
}

pub fn pct(values: &[f64]) -> String {
    let (m, s) = mean_std(values);
    format!("{:.1} ± {:.1}", 100.0 * m, 100.0 * s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markdown_and_csv() {
        let mut t = Table::new("T", &["a", "b"]);
        t.row(vec!["1".into(), "x, y".into()]);
        assert_eq!(t.csv(), "a,b\n1,\"x, y\"\n");
        assert!(t.markdown().contains("| a | b |\n|---|---|\n| 1 | x, y |"));
        assert_eq!(pm(&[1.0, 3.0]), "2.000 ± 1.000");
    }
}
