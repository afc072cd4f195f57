//! Tracing setup: `RUST_LOG`-style filtering with noisy transport crates quieted by default.

use std::io::IsTerminal;
use tracing_subscriber::EnvFilter;

const DEFAULT_FILTER: &str = "info,h2=warn,hyper=warn,tower=warn";

/// Installs the global subscriber (once); logs go to stderr so stdout stays machine-readable.
pub fn init_tracing(json: bool) {
    init_tracing_with(json, DEFAULT_FILTER);
}

/// [`init_tracing`] with `default` as the filter where `RUST_LOG` is unset (`firl bench`
/// logs warnings only, so its figures are not buried under its servers' info lines).
pub fn init_tracing_with(json: bool, default: &str) {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        // Colour codes only for a person at a terminal, never in files, pipes or journals.
        .with_ansi(std::io::stderr().is_terminal());
    let _ = if json {
        builder.json().try_init()
    } else {
        builder.try_init()
    };
}
