//! The `multihit` command-line tool; see `multihit --help`.

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
