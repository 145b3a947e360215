//! Look inside one tuned parameter set of a study result: its RMSE and accelerometer use on
//! every optimisation and validation window, and the foot's trace on the first validation
//! window (estimate, reference, accelerometer angle, ρ, update flag every half second).
//!
//! Run: `cargo run --release -p kftune-optimizer --example inspect -- RESULT.json FILTER CALIBRATION START`
//! (RESULT.json from `kftune tune datasets/bundled-walk --json RESULT.json`).

use optimizer::filters::*;
use optimizer::study::*;
use optimizer::trial::import::*;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 5 {
        eprintln!("usage: inspect RESULT.json FILTER CALIBRATION START");
        std::process::exit(2);
    }
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&args[1]).unwrap()).unwrap();
    let (filter, cal, start): (String, String, usize) = (args[2].clone(), args[3].clone(), args[4].parse().unwrap());
    let trial = import_dir(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../datasets/bundled-walk"),
        &ImportOptions::default(),
    )
    .unwrap();
    let config: StudyConfig = serde_json::from_value(json["config"].clone()).unwrap();
    let study = Study::new(
        vec![trial],
        StudyConfig { filters: vec![filter.parse().unwrap()], calibrations: vec![cal.clone()], ..config },
    )
    .unwrap();
    let p = json["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["filter"] == filter && p["calibration"] == cal && p["start"] == start)
        .unwrap();
    let params: FilterParams = serde_json::from_value(p["values"].clone()).unwrap();
    let data = study.prepared(0, &cal);
    for (name, windows) in [("opt", &study.layout(0).optimisation), ("val", &study.layout(0).validation)] {
        for w in windows.iter() {
            let run = study.run_of(w);
            let tr = trace(data, &params, &study.config.conventions, run);
            let e = &tr.evaluation;
            println!(
                "{name} {} init {} rmse {:?} accel {:?}",
                w.start_point,
                run.init,
                e.segments.iter().map(|s| (s.rmse_deg * 100.0).round() / 100.0).collect::<Vec<_>>(),
                e.segments.iter().map(|s| (s.accel_fraction * 100.0).round() / 100.0).collect::<Vec<_>>()
            );
            if name == "val" && w.start_point == 0 {
                let foot = 3;
                let refd = &data.inputs.segments[foot].reference_deg;
                for k in (0..tr.estimate_deg[foot].len()).step_by(25) {
                    let kk = run.init + k;
                    println!(
                        "   t={:.2} est {:.1} ref {:.1} acc {:.1} rho {:.2} used {}",
                        kk as f64 * 0.02,
                        tr.estimate_deg[foot][k],
                        refd[kk],
                        data.inputs.segments[foot].accel_angle_deg[kk],
                        data.inputs.segments[foot].reliability[kk],
                        tr.accel_mask[k] >> foot & 1
                    );
                }
            }
        }
    }
}
