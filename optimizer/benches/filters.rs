//! Criterion benchmarks of the filter kernels on the bundled trial: one batch of 8 parameter
//! vectors (GA-style random draws) over a 15 s window, and a single vector, per filter.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use optimizer::filters::{FilterKind, LANES, evaluate, evaluate_many};
use optimizer::numeric::SeededRng;
use optimizer::study::{Study, StudyConfig};
use optimizer::trial::import::{ImportOptions, import_dir};

fn filters(c: &mut Criterion) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/bundled-walk");
    let trial = import_dir(&dir, &ImportOptions::default()).expect("the bundled trial imports");
    let config =
        StudyConfig { calibrations: vec!["cal3".into()], filters: FilterKind::ALL.to_vec(), ..StudyConfig::default() };
    let study = Study::new(vec![trial], config).expect("valid study");
    let data = study.prepared(0, "cal3");
    let run = study.run_of(&study.layout(0).optimisation[0]);
    let conv = study.config.conventions;
    let mut group = c.benchmark_group("evaluate");
    for kind in FilterKind::ALL {
        let space = study.space(kind);
        let mut rng = SeededRng::new(7, 0);
        let params: Vec<_> = (0..LANES)
            .map(|_| space.params(&(0..space.dimension()).map(|_| rng.uniform()).collect::<Vec<_>>()))
            .collect();
        group.throughput(Throughput::Elements(LANES as u64));
        group.bench_with_input(BenchmarkId::new("batch_of_8", kind.name()), &params, |b, p| {
            b.iter(|| evaluate_many(data, p, &conv, run))
        });
        group.throughput(Throughput::Elements(1));
        group.bench_with_input(BenchmarkId::new("single", kind.name()), &params[0], |b, p| {
            b.iter(|| evaluate(data, p, &conv, run))
        });
    }
    group.finish();
}

criterion_group!(benches, filters);
criterion_main!(benches);
