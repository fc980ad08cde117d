//! Criterion benchmark of the SLM pattern generator (4000 x 2464 from 1224 x 1024, warp included).
use criterion::{criterion_group, criterion_main, Criterion};
use svaf_calib::pattern::{bench, CameraSteps};

fn pattern(c: &mut Criterion) {
    let gen = bench::prototype_generator();
    let focus = bench::prototype_focus_map();
    let mut out = vec![0u8; gen.geom.width * gen.geom.height];
    let mut scratch = CameraSteps {
        width: 0,
        height: 0,
        steps: Vec::new(),
    };
    c.bench_function("slm_pattern_4000x2464_from_1224x1024", |b| {
        b.iter(|| {
            gen.generate_with(&focus, false, &mut scratch, &mut out)
                .unwrap()
        })
    });
    let src = vec![7u8; out.len()];
    c.bench_function("memcpy_9856000", |b| b.iter(|| out.copy_from_slice(&src)));
}

criterion_group!(benches, pattern);
criterion_main!(benches);
