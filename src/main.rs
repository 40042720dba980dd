//! `deft`: the DEFT planning service's one binary. `deft --help` lists the subcommands; they live in
//! the `deft-cli` crate (`crates/cli`).

fn main() -> std::process::ExitCode {
    deft_cli::main()
}
