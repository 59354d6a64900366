//! The `scaredc` binary: parse, run, map the result to an exit code.

fn main() -> std::process::ExitCode {
    scaredc::cli::main()
}
