//! `svaf-calib`: the one binary of the svaf toolkit. Only this crate prints.
use clap::{Parser, Subcommand};

/// Pipe-safe `println!` for the whole binary: a write error on stdout (a closed pipe, as with
/// `svaf-calib ... | head`) is ignored instead of panicking, so the command still writes its
/// files and exits with its own status. Shadows the standard macro in every module below.
macro_rules! println {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

mod cmd;
mod figures;
mod plot;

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
    /// Throughput, effective f-number and aperture shape over the working range.
    Aperture(cmd::aperture::ApertureArgs),
    /// Render a PSF or a through-focus stack.
    Psf(cmd::psf::PsfArgs),
    /// Time the core kernels; one JSON object per line.
    Bench(cmd::bench::BenchArgs),
    /// Write a simulated measurement folder from known parameters.
    Simulate(cmd::simulate::SimulateArgs),
    /// Write a measurement folder's manifest.toml from a header TOML and a CSV frame table.
    Manifest(cmd::manifest::ManifestArgs),
    /// Calibrate the model from a measured PSF stack.
    Fit(cmd::fit::FitArgs),
    /// Accuracy study: simulate and fit many seeds, compare with truth and the Cramer-Rao bound.
    FitStudy(cmd::fit_study::FitStudyArgs),
    /// Spatially-varying autofocus (CDAF) on simulated scenes or replayed captures.
    Autofocus(cmd::autofocus::AutofocusArgs),
    /// Camera-to-SLM homography from a photographed checkerboard with marker dots.
    Register(cmd::register::RegisterArgs),
    /// Dioptre<->ramp and grey<->phase tables (CSV, JSON, .npy) with provenance.
    Lut(cmd::lut::LutArgs),
    /// The 8-bit SLM pattern for a camera-space focus map.
    Pattern(cmd::pattern::PatternArgs),
    /// Benchmark of the SLM pattern generator.
    BenchSlm(cmd::bench_slm::BenchSlmArgs),
    /// Fixed, seeded evaluation suite: charts, CSVs and report.md.
    Evaluate(cmd::evaluate::EvaluateArgs),
}

/// glibc's allocator, tuned for per-frame image buffers: blocks up to 32 MB come from the heap
/// (not a fresh mapping each), and freed memory is returned to the system only above 512 MB.
/// Why: with the defaults every 5 MB buffer of a PDAF step is mapped and unmapped again, paying
/// page faults and TLB-shootdown interrupts to the other core; the first-frame row of
/// `svaf-calib bench --filter pdaf` pays for it, the tracking row does not
/// (`docs/notes/pdaf-real-time.md`). Same effect as
/// `GLIBC_TUNABLES=glibc.malloc.mmap_threshold=33554432:glibc.malloc.trim_threshold=536870912`.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn tune_allocator() {
    extern "C" {
        fn mallopt(param: i32, value: i32) -> i32;
    }
    // <malloc.h>: M_TRIM_THRESHOLD -1, M_MMAP_THRESHOLD -3.
    const M_TRIM_THRESHOLD: i32 = -1;
    const M_MMAP_THRESHOLD: i32 = -3;
    // SAFETY: mallopt only sets allocator parameters; called before any thread starts. A
    // refused value (return 0) leaves glibc's default, which is correct, only slower.
    unsafe {
        mallopt(M_MMAP_THRESHOLD, 32 << 20);
        mallopt(M_TRIM_THRESHOLD, 512 << 20);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn tune_allocator() {}

/// On SIGINT or SIGTERM: remove every staging and scratch folder (an output set being moved
/// into place is finished or rolled back first), leave earlier outputs as they were, and exit
/// 128 + the signal number (130, 143).
fn handle_interrupts() {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let Ok(mut signals) = signal_hook::iterator::Signals::new([SIGINT, SIGTERM]) else {
        return;
    };
    std::thread::spawn(move || {
        if let Some(sig) = signals.forever().next() {
            let removed = svaf_calib::publish::cleanup::abandon();
            let name = if sig == SIGINT { "SIGINT" } else { "SIGTERM" };
            // Not eprintln!: a closed stderr must not stop the exit.
            use std::io::Write as _;
            let _ = writeln!(
                std::io::stderr(),
                "\ninterrupted ({name}): removed {removed} temporary folder(s); earlier outputs \
                 are as they were"
            );
            std::process::exit(128 + sig);
        }
    });
}

fn main() {
    tune_allocator();
    handle_interrupts();
    let cli = Cli::parse();
    let result: anyhow::Result<()> = match cli.command {
        Command::Aperture(a) => cmd::aperture::run(a),
        Command::Psf(a) => cmd::psf::run(a),
        Command::Bench(a) => cmd::bench::run(a),
        Command::Simulate(a) => cmd::simulate::run(a),
        Command::Manifest(a) => cmd::manifest::run(a),
        Command::Fit(a) => cmd::fit::run(a),
        Command::FitStudy(a) => cmd::fit_study::run(a),
        Command::Autofocus(args) => cmd::autofocus::run(args),
        Command::Register(a) => cmd::register::run(a),
        Command::Lut(a) => cmd::lut::run(a),
        Command::Pattern(a) => cmd::pattern::run(a),
        Command::BenchSlm(a) => cmd::bench_slm::run(a),
        Command::Evaluate(a) => cmd::evaluate::run(a),
    };
    if let Err(err) = result {
        eprintln!("error: {err}");
        for cause in err.chain().skip(1) {
            eprintln!("  caused by: {cause}");
        }
        let code = if err.downcast_ref::<cmd::MeasuredNothing>().is_some() {
            cmd::MeasuredNothing::EXIT_CODE
        } else {
            1
        };
        std::process::exit(code);
    }
}
