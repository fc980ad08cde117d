//! Write the shipped moving-scene sample (the format of `svaf_autofocus::sequence`): a 256x192
//! textured square (64 px, 3 D) moving right by 6 px per frame over a textured background at
//! 1 D (`pdaf::moving_square`, seed 7), 6 frames. Regenerates byte-identically:
//! `cargo run --release -p svaf-autofocus --example make_sequence -- measurements/sequence_moving_square`
//! (the folder must not exist).
use svaf_autofocus::pdaf::moving_square;
use svaf_autofocus::sequence::write_sequence;

fn main() {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "measurements/sequence_moving_square".into());
    let frames: Vec<_> = (0..6)
        .map(|t| moving_square(256, 192, t, 64, 40.0, 6.0, 1.0, 3.0, 7))
        .collect();
    if let Err(e) = write_sequence(std::path::Path::new(&out), &frames) {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
    println!("wrote {} frames to {out}", frames.len());
}
