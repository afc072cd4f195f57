use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = firl::cli::Cli::parse();
    match firl::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
