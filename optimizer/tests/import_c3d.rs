//! The optical reference from a C3D file (SPEC §3): files written with the c3dio crate from
//! markers placed at known angles; import must give back those angles on the IMU clock —
//! from marker pairs, marker triples and an angle channel — and leave an occluded stretch
//! unscored.

#[path = "common/export.rs"]
mod export;

use std::path::Path;

use c3dio::{C3d, MarkerPoint};
use export::{Faults, TWO_SEGMENTS_AT_100_HZ, theta, write_export};
use optimizer::trial::import::{ImportOptions, document_from_dir, import_dir, import_document};

const RATE_HZ: f64 = 120.0;
const START_S: f64 = -0.2;
const DURATION_S: f64 = 40.0;

fn manifest(reference: &str) -> String {
    format!(
        r#"format_version = 1
name = "c3d-walk"

{TWO_SEGMENTS_AT_100_HZ}[reference]
file = "walk.c3d"
time_offset_s = {START_S}
{reference}
"#
    )
}

/// The markers of one frame at time `t`: the knee moves about; the hip is 0.4 m from it at
/// the thigh's angle (plane x forward, z up, y lateral), the ankle markers ±4 cm lateral of
/// a centre 0.4 m from the knee at the shank's angle (minus `shank_offset_deg`), and an
/// angle channel holds −θ_thigh in its y component.
fn frame(t: f64, shank_offset_deg: f64) -> Vec<(&'static str, [f64; 3])> {
    let knee = [0.3 + 0.1 * t.sin(), 0.1, 0.5 + 0.02 * (3.0 * t).cos()];
    let along = |deg: f64, from: [f64; 3], len: f64| {
        let r = deg.to_radians();
        [from[0] + len * r.sin(), from[1] + 0.01, from[2] + len * r.cos()]
    };
    let hip = along(theta(0, t), knee, 0.4);
    // The shank points down from the knee: the ankle centre is where "up" from it is the knee.
    let centre = along(theta(1, t) - shank_offset_deg + 180.0, knee, 0.4);
    let lateral = [centre[0], centre[1] + 0.04, centre[2]];
    let medial = [centre[0], centre[1] - 0.04, centre[2]];
    vec![("HIP", hip), ("KNE", knee), ("ANK_L", lateral), ("ANK_M", medial), ("RThighAngles", [0.0, -theta(0, t), 0.0])]
}

/// Write `walk.c3d` with the c3dio writer; frames in `occluded` mark the knee invalid.
fn write_c3d(path: &Path, shank_offset_deg: f64, occluded: std::ops::Range<usize>) {
    let frames = ((DURATION_S - START_S + 0.2) * RATE_HZ) as usize;
    let mut c3d = C3d::new();
    // c3dio's writer looks these groups up by name.
    for group in ["POINT", "ANALOG", "FORCE_PLATFORM", "EVENT", "EVENT_CONTEXT", "MANUFACTURER", "SEG"] {
        c3d.parameters.insert_group(group, String::new());
    }
    c3d.points.labels = frame(0.0, 0.0).iter().map(|(l, _)| l.to_string()).collect();
    c3d.points.frame_rate = RATE_HZ as f32;
    c3d.points.scale_factor = 1.0;
    c3d.points.first_frame = 1;
    c3d.points.last_frame = frames as u16;
    c3d.points.units = ['m', ' ', ' ', ' '];
    for f in 0..frames {
        let t = START_S + f as f64 / RATE_HZ;
        let row: Vec<MarkerPoint> = frame(t, shank_offset_deg)
            .iter()
            .map(|(label, p)| {
                let mut m = MarkerPoint::new(p[0] as f32, p[1] as f32, p[2] as f32);
                if *label == "KNE" && occluded.contains(&f) {
                    m.residual = -1.0;
                }
                m
            })
            .collect();
        c3d.points.push_row(row);
    }
    c3d.write_path(path.to_path_buf()).expect("c3dio writes the file");
}

/// Import, and check each segment's reference against the closed form (gaps excepted).
fn check(reference: &str, shank_offset_deg: f64, occluded: std::ops::Range<usize>) -> optimizer::trial::Trial {
    let tmp = tempfile::tempdir().unwrap();
    write_export(tmp.path(), &manifest(reference), DURATION_S, &Faults::NONE);
    write_c3d(&tmp.path().join("walk.c3d"), shank_offset_deg, occluded);
    let trial = import_dir(tmp.path(), &ImportOptions::default()).unwrap_or_else(|e| panic!("{:#?}", e.problems));
    for (i, s) in trial.segments.iter().enumerate() {
        for (k, &t) in trial.time_s.iter().enumerate() {
            let r = s.reference_deg[k];
            if !r.is_nan() {
                // f32 coordinates and a 120 Hz spline: far below a hundredth of a degree.
                assert!((r - theta(i, t)).abs() < 2e-3, "{} t={t}: {r} vs {}", s.name, theta(i, t));
            }
        }
    }
    // The JSON document form carries the angles the C3D gave and imports to the same trial.
    let doc = document_from_dir(tmp.path()).unwrap();
    let from_doc = import_document(&doc, &ImportOptions::default()).unwrap();
    assert_eq!(serde_json::to_value(&from_doc).unwrap(), serde_json::to_value(&trial).unwrap());
    trial
}

#[test]
fn marker_pairs_and_triples_give_the_sagittal_angles() {
    let reference = r#"[reference.c3d]
plane = ["+x", "+z"]
segments = { thigh = { markers = ["HIP", "KNE"] }, shank = { markers = ["KNE", "ANK_L", "ANK_M"] } }"#;
    let t = check(reference, 0.0, 0..0);
    assert!(t.segments.iter().all(|s| s.reference_deg.iter().all(|r| r.is_finite())));
    assert!(t.repairs.is_empty());
}

#[test]
fn an_angle_channel_and_an_offset() {
    let reference = r#"[reference.c3d]
plane = ["+x", "+z"]
segments = { thigh = { angle = "RThighAngles", component = "-y" }, shank = { markers = ["KNE", "ANK_L", "ANK_M"], offset_deg = 5.0 } }"#;
    check(reference, 5.0, 0..0);
}

#[test]
fn an_occluded_marker_is_a_gap_left_unscored_when_allowed() {
    let reference = r#"allow_gaps = true

[reference.c3d]
plane = ["+x", "+z"]
segments = { thigh = { markers = ["HIP", "KNE"] }, shank = { markers = ["KNE", "ANK_L", "ANK_M"] } }"#;
    // 60 frames at 120 Hz: half a second without the knee, for both segments.
    let t = check(reference, 0.0, 2400..2460);
    assert_eq!(t.repairs.len(), 2, "{:#?}", t.repairs);
    for s in &t.segments {
        let gaps = s.reference_deg.iter().filter(|r| r.is_nan()).count();
        assert!((50..=53).contains(&gaps), "{}: {gaps}", s.name);
    }
    // Without allow_gaps, the same file is refused with the way out named.
    let tmp = tempfile::tempdir().unwrap();
    let strict = reference.replacen("allow_gaps = true\n", "", 1);
    write_export(tmp.path(), &manifest(&strict), DURATION_S, &Faults::NONE);
    write_c3d(&tmp.path().join("walk.c3d"), 0.0, 2400..2460);
    let p = import_dir(tmp.path(), &ImportOptions::default()).unwrap_err().problems;
    let text: Vec<String> = p.iter().map(|x| x.to_string()).collect();
    assert!(text.iter().any(|x| x.contains("walk.c3d") && x.contains("reference.allow_gaps")), "{text:#?}");
}

#[test]
fn c3d_manifest_problems_name_the_key() {
    let tmp = tempfile::tempdir().unwrap();
    let bad = r#"time_column = "t"

[reference.c3d]
plane = ["+x", "+x"]
segments = { thigh = { markers = ["HIP"] }, shank = { markers = ["KNE", "NOPE"] } }"#;
    write_export(tmp.path(), &manifest(bad), DURATION_S, &Faults::NONE);
    write_c3d(&tmp.path().join("walk.c3d"), 0.0, 0..0);
    let p = import_dir(tmp.path(), &ImportOptions::default()).unwrap_err().problems;
    let text: Vec<String> = p.iter().map(|x| x.to_string()).collect();
    for needles in [
        ["reference.time_column", "would be ignored"],
        ["reference.c3d.plane", "two different axes"],
        ["reference.c3d.segments.thigh.markers", "two or three"],
    ] {
        assert!(text.iter().any(|x| needles.iter().all(|n| x.contains(n))), "{needles:?} in {text:#?}");
    }
}
