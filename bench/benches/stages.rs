//! The preprocessing stages on the reference frame, each alone on exactly
//! the inputs the service gives it (captured from one real run through
//! `wysiwyd_bench::capture`): decode, frustum, split (+ IFST input), mesh,
//! unproject. `cargo bench -p wysiwyd-bench --bench stages`; under
//! `cargo test --all-targets` each runs once.

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use std::time::Instant;
use wysiwyd_core::config::{CoreConfig, Limits};
use wysiwyd_core::contract::{Caps, IFST_BINS, KDE_BANDWIDTH_M};
use wysiwyd_core::pipeline::grid::lattice;
use wysiwyd_core::pipeline::{frustum, ifst_input, mesh, split, unproject};

fn stages(c: &mut Criterion) {
    let source = wysiwyd::client::reference();
    let request = source.to_request(wysiwyd_proto::Options::default());
    let frame = source.to_frame(wysiwyd_core::frame::Options::default()).unwrap();
    let inputs = wysiwyd_bench::inputs::stage_inputs(&source, CoreConfig::default()).unwrap();
    let limits = Limits::default();
    let masks: Vec<_> = frame.instances.iter().map(|i| &i.mask).collect();
    let (w, h) = (frame.image_width, frame.image_height);
    let frustums = frustum::gather(&frame.points, &frame.calib, w, h, &masks);

    let mut g = c.benchmark_group("reference_frame");
    g.sample_size(20);
    g.bench_function("decode", |b| {
        b.iter(|| {
            wysiwyd_server::decode::decode_request(
                black_box(request.clone()),
                &limits,
                Caps::DEFAULT.mdc_vertices,
                Instant::now(),
            )
        })
    });
    g.bench_function("frustum", |b| b.iter(|| frustum::gather(&frame.points, &frame.calib, w, h, black_box(&masks))));
    g.bench_function("split", |b| {
        b.iter(|| {
            for (f, inst) in frustums.iter().zip(&frame.instances).filter(|(f, _)| !f.is_empty()) {
                let s = split::split(&f.depths(), KDE_BANDWIDTH_M, IFST_BINS);
                black_box(ifst_input::build(f, &s, &inst.mask, Caps::DEFAULT.ifst_points, (w, h)));
            }
        })
    });
    g.bench_function("mesh", |b| {
        b.iter(|| {
            for a in &inputs.mesh_args {
                let mask = &frame.instances[a.instance].mask;
                black_box(mesh::build(mask, &lattice(mask), &a.kept_pixel, &a.kept_depth, &a.kept_kde));
            }
        })
    });
    g.bench_function("unproject", |b| {
        b.iter(|| {
            for pd in &inputs.pixels_depth {
                black_box(unproject::unproject(&frame.calib, pd, 0.0));
            }
        })
    });
    g.finish();
}

criterion_group!(benches, stages);
criterion_main!(benches);
