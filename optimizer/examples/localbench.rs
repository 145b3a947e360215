mod common;
use optimizer::filters::*;
use std::time::Instant;
fn main() {
    let inputs = common::synthetic_inputs(1, 4, 3000);
    let data = PreparedInputs::new(inputs.clone());
    let conv = Conventions::default();
    let kind = std::env::args().nth(1).unwrap_or("local".into());
    let m = |i: usize| SegmentModel { sigma2_g: 0.01 + 0.1 * i as f64, sigma2_bg: 0.001, tau_g: 50.0, sigma2_a: 1.0 };
    let params: Vec<FilterParams> = (0..64)
        .map(|j| match kind.as_str() {
            "local" => FilterParams::Local {
                segments: (0..4).map(|i| GatedSegmentModel { model: m(i), zeta: 0.2 + 0.01 * j as f64 }).collect(),
                p_theta: None,
            },
            _ => FilterParams::Markovian {
                segments: (0..4).map(m).collect(),
                sigma2_e: vec![0.5; 3],
                zeta: 0.3 + 0.01 * j as f64,
                p_theta: None,
            },
        })
        .collect();
    let run = Run::cold(500, 1250);
    let t0 = Instant::now();
    let mut evals = 0;
    while t0.elapsed().as_secs_f64() < 3.0 {
        std::hint::black_box(evaluate_many_with(Isa::Avx512, &data, &params, &conv, run).unwrap());
        evals += params.len();
    }
    println!("{kind}: {:.0}/s", evals as f64 / t0.elapsed().as_secs_f64());
}
