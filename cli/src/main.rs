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
    /// Camera-to-SLM homography from a photographed checkerboard with marker dots.
    Register(cmd::register::RegisterArgs),
    /// Dioptre<->ramp and grey<->phase tables (CSV, JSON, .npy) with provenance.
    Lut(cmd::lut::LutArgs),
    /// The 8-bit SLM pattern for a camera-space focus map.
    Pattern(cmd::pattern::PatternArgs),
    /// Benchmark of the SLM pattern generator.
    BenchSlm(cmd::bench_slm::BenchSlmArgs),
}

fn main() {
    let cli = Cli::parse();
    let result: anyhow::Result<()> = match cli.command {
        Command::Register(a) => cmd::register::run(a),
        Command::Lut(a) => cmd::lut::run(a),
        Command::Pattern(a) => cmd::pattern::run(a),
        Command::BenchSlm(a) => cmd::bench_slm::run(a),
    };
    if let Err(err) = result {
        eprintln!("error: {err}");
        for cause in err.chain().skip(1) {
            eprintln!("  caused by: {cause}");
        }
        std::process::exit(1);
    }
}
