fn main() {
    for r in svaf_calib::pattern::bench::run(30) {
        println!("{:?}", r);
    }
}
