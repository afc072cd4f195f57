//! What the operator commands print and how they end: tables for people, `--json` for
//! scripts, and exit codes that tell the kinds of failure apart.
//!
//! Exit codes: 0 success; 1 the server refused the request (its gRPC code and message are
//! printed) or another failure; 2 usage: a bad flag or input file (nothing was sent); 3 the
//! server could not be reached (or dropped the connection: `UNAVAILABLE`); 4 a fit that was
//! watched to its end did not succeed (`FAILED` or `CANCELLED`).

use comfy_table::{CellAlignment, ContentArrangement, Table, presets};
use serde::Serialize;
use std::fmt::Display;

/// A failure whose kind decides the exit code (see the module's documentation).
#[derive(Debug, thiserror::Error)]
pub enum Failure {
    /// The server answered with an error status.
    #[error("{what}: {}: {message}", code_name(*code))]
    Refused {
        what: String,
        code: tonic::Code,
        message: String,
    },
    /// Bad command-line input, found before anything was sent.
    #[error("{0}")]
    Usage(String),
    /// No connection, or it broke.
    #[error("{0}")]
    Unreachable(String),
    /// A watched fit ended in another state than `SUCCEEDED`.
    #[error("fit job {id} of task {task:?} ended {state}{}", reason(error))]
    JobDidNotSucceed {
        id: String,
        task: String,
        state: String,
        error: String,
    },
}

fn reason(error: &str) -> String {
    if error.is_empty() {
        String::new()
    } else {
        format!(": {error}")
    }
}

impl Failure {
    pub fn exit_code(&self) -> u8 {
        match self {
            Failure::Refused { .. } => 1,
            Failure::Usage(_) => 2,
            Failure::Unreachable(_) => 3,
            Failure::JobDidNotSucceed { .. } => 4,
        }
    }

    /// A call's error status: `UNAVAILABLE` (no server, a broken connection, a server going
    /// down) is unreachable, every other code a refusal.
    pub fn from_status(what: impl Display, status: tonic::Status) -> Failure {
        if status.code() == tonic::Code::Unavailable {
            return Failure::Unreachable(format!(
                "{what}: UNAVAILABLE: {}",
                status_message(&status)
            ));
        }
        Failure::Refused {
            what: what.to_string(),
            code: status.code(),
            message: status.message().to_string(),
        }
    }
}

/// The message of a status, or for one made by the client's transport its cause.
fn status_message(status: &tonic::Status) -> String {
    let mut message = status.message().to_string();
    let mut source = std::error::Error::source(status);
    while let Some(e) = source {
        let text = e.to_string();
        if !message.contains(&text) {
            message = format!("{message}: {text}");
        }
        source = e.source();
    }
    message
}

/// The process exit code for an error from any command: a [`Failure`]'s own code; a gRPC
/// status or transport error met by a command that does not classify its errors (e.g.
/// `quickstart`) read the same way; otherwise 1.
pub fn exit_code(err: &anyhow::Error) -> u8 {
    for cause in err.chain() {
        if let Some(f) = cause.downcast_ref::<Failure>() {
            return f.exit_code();
        }
        if let Some(s) = cause.downcast_ref::<tonic::Status>() {
            return if s.code() == tonic::Code::Unavailable {
                3
            } else {
                1
            };
        }
        if cause.downcast_ref::<tonic::transport::Error>().is_some() {
            return 3;
        }
    }
    1
}

/// An error from any command as it is printed: its causes joined by ": ", a gRPC status
/// among them as `CODE: message` (the operator commands' form, also for commands such as
/// `quickstart` that pass a status up unclassified), with the status's gRPC code.
pub fn error_text(err: &anyhow::Error) -> (Option<&'static str>, String) {
    let mut parts: Vec<String> = Vec::new();
    let mut code = None;
    for cause in err.chain() {
        if let Some(s) = cause.downcast_ref::<tonic::Status>() {
            code = Some(code_name(s.code()));
            parts.push(format!("{}: {}", code_name(s.code()), status_message(s)));
            break;
        }
        if let Some(Failure::Refused { code: c, .. }) = cause.downcast_ref::<Failure>() {
            code = Some(code_name(*c));
        }
        let text = cause.to_string();
        // A cause whose text its parent already quoted adds nothing.
        if !parts.last().is_some_and(|p| p.ends_with(&text)) {
            parts.push(text);
        }
    }
    (code, parts.join(": "))
}

/// Prints an error on stderr: `error: …` for people, or with `--json` one JSON object
/// `{"error": {"code": "NOT_FOUND" or null, "message": "…", "exit_code": 1}}`.
pub fn print_error(err: &anyhow::Error, json: bool) {
    let (code, message) = error_text(err);
    if json {
        let value = serde_json::json!({
            "error": {"code": code, "message": message, "exit_code": exit_code(err)}
        });
        eprintln!("{value}");
    } else {
        eprintln!("error: {message}");
    }
}

pub use crate::api::code_name;

/// Awaits one call, naming it (`what`) in the error it may become.
pub async fn call<T>(
    what: impl Display,
    reply: impl Future<Output = Result<tonic::Response<T>, tonic::Status>>,
) -> anyhow::Result<T> {
    match reply.await {
        Ok(r) => Ok(r.into_inner()),
        Err(status) => Err(Failure::from_status(what, status).into()),
    }
}

/// Where a command's result goes: a table on stdout, or one JSON document with `--json`.
#[derive(Clone, Copy, Debug)]
pub struct Printer {
    pub json: bool,
}

impl Printer {
    /// Prints `value` as JSON, or else the table `table` builds from it.
    pub fn show<T: Serialize + ?Sized>(
        &self,
        value: &T,
        table: impl FnOnce(&T) -> Table,
    ) -> anyhow::Result<()> {
        if self.json {
            println!("{}", serde_json::to_string_pretty(value)?);
        } else {
            println!("{}", table(value).trim_fmt());
        }
        Ok(())
    }

    /// One line of JSON (the JSON Lines of streaming commands), or `text` for people.
    pub fn line<T: Serialize>(
        &self,
        value: &T,
        text: impl FnOnce() -> String,
    ) -> anyhow::Result<()> {
        if self.json {
            println!("{}", serde_json::to_string(value)?);
        } else {
            println!("{}", text());
        }
        Ok(())
    }
}

/// A table of rows under upper-case headers, with no borders (columns cut with `awk` or read by
/// eye), as kubectl and docker print lists. Columns named in `right` are right-aligned.
pub fn rows_table(headers: &[&str], right: &[&str], rows: Vec<Vec<String>>) -> Table {
    let mut t = Table::new();
    t.load_style(presets::NOTHING)
        .set_content_arrangement(ContentArrangement::Disabled)
        .set_header(headers.iter().map(|h| {
            let cell = comfy_table::Cell::new(h.to_uppercase());
            if right.contains(h) {
                cell.set_alignment(CellAlignment::Right)
            } else {
                cell
            }
        }));
    for row in rows {
        t.add_row(row);
    }
    for (i, h) in headers.iter().enumerate() {
        if right.contains(h)
            && let Some(c) = t.column_mut(i)
        {
            c.set_cell_alignment(CellAlignment::Right);
        }
    }
    tight(t)
}

/// Two spaces between columns and none before the first (comfy-table pads both sides).
fn tight(mut t: Table) -> Table {
    for c in t.column_iter_mut() {
        c.set_padding((0, 2));
    }
    t
}

/// A two-column table of one record's fields.
pub fn fields_table(fields: Vec<(&str, String)>) -> Table {
    let mut t = Table::new();
    t.load_style(presets::NOTHING)
        .set_content_arrangement(ContentArrangement::Disabled);
    for (k, v) in fields {
        t.add_row(vec![format!("{k}:"), v]);
    }
    tight(t)
}

/// A progress bar on stderr for people (hidden with `--json`, and by indicatif when stderr is
/// not a terminal).
pub fn progress_bar(printer: Printer, len: u64, template: &str) -> indicatif::ProgressBar {
    if printer.json {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(len);
    bar.set_style(indicatif::ProgressStyle::with_template(template).expect("a valid template"));
    bar
}

/// An RFC 3339 time, or "-" when the server sent none.
pub fn time(t: Option<&prost_types::Timestamp>) -> Option<String> {
    t.map(ToString::to_string)
}

pub fn or_dash(s: Option<String>) -> String {
    s.filter(|s| !s.is_empty()).unwrap_or_else(|| "-".into())
}
