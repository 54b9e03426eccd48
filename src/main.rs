//! The `handful` command line: parses and dispatches, nothing more. Every
//! behaviour lives in a library crate, with its tests.

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
