use clap::Parser;

fn main() -> std::process::ExitCode {
    // `firl … | head`: once the reader is gone, end quietly as Unix tools do instead of
    // panicking in println!. Rust ignores SIGPIPE by default; restore the default action for
    // every command but `serve`, which must outlive a closed stderr (its sockets never raise
    // SIGPIPE: the standard library sends with MSG_NOSIGNAL).
    #[cfg(unix)]
    set_sigpipe(libc::SIG_DFL);
    let cli = firl::cli::Cli::parse();
    #[cfg(unix)]
    if matches!(cli.command, firl::cli::Command::Serve(_)) {
        set_sigpipe(libc::SIG_IGN);
    }
    match firl::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            // 1 refused or failed, 2 usage, 3 unreachable, 4 a watched fit did not succeed
            // (src/cli/output.rs).
            std::process::ExitCode::from(firl::cli::output::exit_code(&err))
        }
    }
}

#[cfg(unix)]
fn set_sigpipe(action: libc::sighandler_t) {
    // SAFETY: called while the process has one thread, with a valid disposition.
    unsafe {
        libc::signal(libc::SIGPIPE, action);
    }
}
