//! `svaf-calib`: the one binary of the svaf toolkit. Only this crate prints.
use clap::{Parser, Subcommand};

mod cmd;

#[derive(Parser)]
#[command(
    name = "svaf-calib",
    version,
    about = "Split-Lohmann spatially-varying autofocus toolkit"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    // Subcommands are added one per file in `cmd/`.
    /// Spatially-varying autofocus (CDAF) on simulated scenes or replayed captures.
    Autofocus(cmd::autofocus::AutofocusArgs),
}

fn main() {
    let cli = Cli::parse();
    let result: anyhow::Result<()> = match cli.command {
        Command::Autofocus(args) => cmd::autofocus::run(args),
    };
    if let Err(err) = result {
        eprintln!("error: {err}");
        for cause in err.chain().skip(1) {
            eprintln!("  caused by: {cause}");
        }
        std::process::exit(1);
    }
}
