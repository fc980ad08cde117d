//! SLM kernels for `svaf-calib bench` (and `svaf-calib bench-slm`).

use clap::Args;

/// `(kernel, size, median_ms)`: the memcpy floor of the output, the per-frame pattern (focus
/// map -> steps -> warp -> phase -> grey, warp prepared for the homography), the same with the
/// preparation for a new homography, and the render stage alone. Medians over 31 runs.
#[allow(dead_code)] // called by `svaf-calib bench` (its `pattern` rows, `cmd::bench`)
pub fn bench_pattern() -> Vec<(String, String, f64)> {
    svaf_calib::pattern::bench::run(31)
}

#[derive(Args, Debug)]
pub struct BenchSlmArgs {
    /// Runs per kernel, 1 to 10000.
    #[arg(long, default_value_t = 31)]
    pub runs: usize,
}

pub fn run(args: BenchSlmArgs) -> anyhow::Result<()> {
    super::bounds::count_in("--runs", args.runs, 1, 10_000)?;
    println!("{:<28} {:<28} {:>10}", "kernel", "size", "median_ms");
    for (k, s, ms) in svaf_calib::pattern::bench::run(args.runs) {
        println!("{k:<28} {s:<28} {ms:>10.3}");
    }
    Ok(())
}
