#![forbid(unsafe_code)]

fn main() -> std::process::ExitCode {
    match wysiwyd::cli::main() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
