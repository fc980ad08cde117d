fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(31);
    for r in svaf_calib::pattern::bench::run(n) {
        println!("{:?}", r);
    }
}
