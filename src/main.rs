#![forbid(unsafe_code)]

fn main() -> std::process::ExitCode {
    match wysiwyd::cli::main() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
