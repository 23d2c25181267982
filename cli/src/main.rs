//! `multihit`: see `multihit --help`.

fn main() -> std::process::ExitCode {
    multihit_cli::commands::main()
}
