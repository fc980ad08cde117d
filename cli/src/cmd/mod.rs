//! One file per subcommand.
pub mod autofocus;
pub mod bench_af;
