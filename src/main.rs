use clap::Parser;

fn main() -> std::process::ExitCode {
    #[cfg(unix)]
    sigpipe::install();
    // `--json` asks for JSON errors too, whichever command carries the flag.
    let json = std::env::args()
        .take_while(|a| a != "--")
        .any(|a| a == "--json");
    let cli = firl::cli::Cli::parse();
    // `serve` must outlive a closed stderr: it ignores SIGPIPE whatever raised it.
    #[cfg(unix)]
    if matches!(cli.command, firl::cli::Command::Serve(_)) {
        // SAFETY: called while the process has one thread, with a valid disposition.
        unsafe {
            libc::signal(libc::SIGPIPE, libc::SIG_IGN);
        }
    }
    match firl::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            firl::cli::output::print_error(&err, json);
            // 1 refused or failed, 2 usage, 3 unreachable, 4 a watched fit did not succeed
            // (src/cli/output.rs).
            std::process::ExitCode::from(firl::cli::output::exit_code(&err))
        }
    }
}

/// SIGPIPE ends the process only when it comes from a closed stdout or stderr.
///
/// `firl … | head`: once the reader is gone, end quietly as Unix tools do instead of panicking
/// in println!. A socket must never end it: h2 writes with writev, which (unlike send with
/// MSG_NOSIGNAL) raises SIGPIPE when the peer has gone, and a client that is refused mid-TLS
/// handshake must print its error, not die of a signal. The handler asks poll(2) whether fd 1
/// or 2 is a pipe without a reader (POLLERR) and only then restores the default action and
/// re-raises; otherwise the write fails with EPIPE and is handled as an error.
#[cfg(unix)]
mod sigpipe {
    pub fn install() {
        // SAFETY: sigaction with a zeroed struct, a handler that only calls async-signal-safe
        // functions (poll, signal, raise), and an empty mask.
        unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = handler as *const () as libc::sighandler_t;
            libc::sigemptyset(&mut action.sa_mask);
            action.sa_flags = libc::SA_RESTART;
            libc::sigaction(libc::SIGPIPE, &action, std::ptr::null_mut());
        }
    }

    extern "C" fn handler(_signal: libc::c_int) {
        let mut fds = [
            libc::pollfd {
                fd: 1,
                events: libc::POLLOUT,
                revents: 0,
            },
            libc::pollfd {
                fd: 2,
                events: libc::POLLOUT,
                revents: 0,
            },
        ];
        // SAFETY: poll, signal and raise are async-signal-safe; fds is a valid array.
        unsafe {
            if libc::poll(fds.as_mut_ptr(), 2, 0) > 0
                && fds.iter().any(|fd| fd.revents & libc::POLLERR != 0)
            {
                libc::signal(libc::SIGPIPE, libc::SIG_DFL);
                libc::raise(libc::SIGPIPE);
            }
        }
    }
}
