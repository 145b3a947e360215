//! Lab-export-shaped trial files written from a manifest: whatever the manifest says — its
//! columns, units, axis signs, CSV dialect, time offsets — this writes data that honour it,
//! from closed-form segment angles, and the faults the manifest says it accepts (a dropped
//! IMU sample and jitter with `imu.clock_repair`, an occlusion with `reference.allow_gaps`,
//! a joint dropout with `joints.max_gap_s`). Import must then give back the closed form.

#![allow(dead_code)]

use std::f64::consts::PI;
use std::path::Path;

use optimizer::STANDARD_GRAVITY;
use optimizer::trial::Manifest;
use optimizer::trial::manifest::{AngleUnit, CsvDialect, ImuFormat, TimeUnit};

/// The true angle of segment `i` at time `t`, degrees.
pub fn theta(i: usize, t: f64) -> f64 {
    20.0 * (2.0 * PI * 0.8 * t + i as f64).sin() + 5.0 * i as f64
}

/// dθ/dt of segment `i`, deg/s.
pub fn theta_rate(i: usize, t: f64) -> f64 {
    20.0 * 2.0 * PI * 0.8 * (2.0 * PI * 0.8 * t + i as f64).cos()
}

/// What to write besides clean data.
#[derive(Clone, Debug)]
pub struct Faults {
    /// IMU sample indices left out (dropped samples).
    pub dropped: Vec<usize>,
    /// IMU time-stamp jitter, as a fraction of T, alternating in sign.
    pub jitter_fraction: f64,
    /// Reference samples (indices of the reference stream) written as empty cells.
    pub reference_gap: Option<std::ops::Range<usize>>,
    /// Joint samples (indices of the joint stream) written as `NaN`.
    pub joint_gap: Option<std::ops::Range<usize>>,
}

impl Faults {
    pub const NONE: Faults = Faults { dropped: Vec::new(), jitter_fraction: 0.0, reference_gap: None, joint_gap: None };

    /// The faults a manifest says it accepts.
    pub fn accepted_by(m: &Manifest) -> Faults {
        let mut f = Faults::NONE;
        if let Some(r) = &m.imu.clock_repair {
            f.dropped = (0..r.max_dropped_samples.min(1)).map(|k| 1234 + k).collect();
            f.jitter_fraction = 0.5 * r.max_jitter_fraction;
        }
        if m.reference.allow_gaps {
            f.reference_gap = Some(500..620);
        }
        if let Some(g) = m.joints.as_ref().and_then(|j| j.max_gap_s) {
            // JOINT_RATE_HZ samples: a gap spanning about half the allowed time.
            let n = ((0.5 * g * JOINT_RATE_HZ) as usize).max(1);
            f.joint_gap = Some(3000..3000 + n);
        }
        f
    }
}

/// Rates of the streams other than the IMU (each on its own clock).
pub const REFERENCE_RATE_HZ: f64 = 120.0;
pub const JOINT_RATE_HZ: f64 = 500.0;

/// Write the data files `manifest` names into `dir`, `duration_s` long, with `faults`.
/// The manifest text itself is written as `trial.toml`.
pub fn write_export(dir: &Path, manifest_toml: &str, duration_s: f64, faults: &Faults) -> Manifest {
    let m: Manifest = toml::from_str(manifest_toml).expect("the manifest parses");
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join("trial.toml"), manifest_toml).unwrap();
    assert_eq!(m.imu.format, ImuFormat::Physical, "the writer makes physical data only");
    let fs = m.imu.sample_rate_hz;
    let n = (duration_s * fs) as usize;

    // IMU: every column named by a segment, the ignored ones as zeros.
    let acc_scale = 1.0 / m.imu.acc_unit.unwrap_or_default().to_si();
    let gyr_scale = 1.0 / m.imu.gyr_unit.unwrap_or_default().to_deg_per_s();
    let mut header = vec![m.imu.time_column.clone()];
    for s in &m.segments {
        header.extend(s.acc_columns.iter().cloned());
        header.extend(s.gyr_columns.iter().cloned());
    }
    header.extend(m.imu.ignored_columns.iter().cloned());
    let mut rows = Vec::new();
    for k in (0..n).filter(|k| !faults.dropped.contains(k)) {
        let jitter = if k % 2 == 0 { 1.0 } else { -1.0 } * faults.jitter_fraction / fs;
        let t = k as f64 / fs + jitter;
        let mut row = vec![stamp(t - m.imu.time_offset_s, m.imu.time_unit)];
        for (i, s) in m.segments.iter().enumerate() {
            let th = theta(i, t).to_radians();
            let mut acc = [0.0; 3];
            acc[s.accel_cos_axis.axis] = s.accel_cos_axis.sign() * STANDARD_GRAVITY * th.cos();
            acc[s.accel_sin_axis.axis] = s.accel_sin_axis.sign() * STANDARD_GRAVITY * th.sin();
            let mut gyr = [0.0; 3];
            gyr[s.gyro_axis.axis] = s.gyro_axis.sign() * theta_rate(i, t);
            row.extend(acc.iter().map(|a| a * acc_scale));
            row.extend(gyr.iter().map(|g| g * gyr_scale));
        }
        row.extend(m.imu.ignored_columns.iter().map(|_| 0.0));
        rows.push(row);
    }
    write_table(&dir.join(&m.imu.file), &m.imu.csv, &header, &rows, None);

    // Reference (and truth): on their own clock, covering the IMU span with a margin.
    let angle_rows = |offset_s: f64, unit: AngleUnit, gap: Option<&std::ops::Range<usize>>| {
        let count = ((duration_s + 0.4) * REFERENCE_RATE_HZ) as usize;
        let mut rows = Vec::new();
        let mut gaps = Vec::new();
        for j in 0..count {
            let t = -0.2 + j as f64 / REFERENCE_RATE_HZ;
            let mut row = vec![t - offset_s];
            row.extend((0..m.segments.len()).map(|i| theta(i, t) / unit.to_degrees()));
            if gap.is_some_and(|g| g.contains(&j)) {
                gaps.push(j);
            }
            rows.push(row);
        }
        (rows, gaps)
    };
    let r = &m.reference;
    if let Some(spec) = &r.c3d {
        write_c3d_reference(&dir.join(&r.file), &m, spec, duration_s, faults);
    } else {
        let mut header = vec![r.time_column.clone()];
        header.extend(m.segments.iter().map(|s| r.columns[&s.name].clone()));
        let (rows, gaps) = angle_rows(r.time_offset_s, r.angle_unit, faults.reference_gap.as_ref());
        write_table(&dir.join(&r.file), &r.csv, &header, &rows, Some((&gaps, "")));
    }

    if let Some(j) = &m.joints {
        let count = ((duration_s + 0.4) * JOINT_RATE_HZ) as usize;
        let mut header = vec![j.time_column.clone()];
        header.extend(j.sensors.iter().map(|s| s.column.clone()));
        let index = |name: &str| m.segments.iter().position(|s| s.name == name).unwrap();
        let mut rows = Vec::new();
        let mut gaps = Vec::new();
        for q in 0..count {
            let t = -0.2 + q as f64 / JOINT_RATE_HZ;
            let mut row = vec![stamp(t - j.time_offset_s, j.time_unit)];
            for s in &j.sensors {
                let rel = s.sign * (theta(index(&s.proximal), t) - theta(index(&s.distal), t)) + s.offset_deg;
                row.push(rel / j.angle_unit.to_degrees());
            }
            if faults.joint_gap.as_ref().is_some_and(|g| g.contains(&q)) {
                gaps.push(q);
            }
            rows.push(row);
        }
        write_table(&dir.join(&j.file), &j.csv, &header, &rows, Some((&gaps, "NaN")));
    }
    m
}

fn stamp(t_s: f64, unit: TimeUnit) -> f64 {
    t_s / unit.to_seconds()
}

/// Write rows in `dialect`: preamble, comment lines (one inside the data), header row or not,
/// delimiter and decimal separator. Rows listed in `gaps` get `gap_cell` in every data column.
fn write_table(path: &Path, d: &CsvDialect, header: &[String], rows: &[Vec<f64>], gaps: Option<(&[usize], &str)>) {
    let delim = d.delimiter.to_string();
    let mut out = String::new();
    for i in 0..d.skip_lines {
        out.push_str(&format!("Exported by a lab tool, preamble line {}\n", i + 1));
    }
    if let Some(c) = &d.comment {
        out.push_str(&format!("{c} Sample rate and device settings\n{c} Filter profile: general\n"));
    }
    if d.header {
        out.push_str(&header.join(&delim));
        out.push('\n');
    }
    for (k, row) in rows.iter().enumerate() {
        if k == 7
            && let Some(c) = &d.comment
        {
            out.push_str(&format!("{c} a note in the middle of the data\n"));
        }
        let gap = gaps.is_some_and(|(g, _)| g.contains(&k));
        let cells: Vec<String> = row
            .iter()
            .enumerate()
            .map(|(j, v)| {
                if gap && j > 0 {
                    return gaps.unwrap().1.to_string();
                }
                let s = format!("{v:.9}");
                if d.decimal == ',' { s.replace('.', ",") } else { s }
            })
            .collect();
        out.push_str(&cells.join(&delim));
        out.push('\n');
    }
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).unwrap();
    }
    std::fs::write(path, out).unwrap();
}

/// The IMU table and two segments (thigh, shank) of physical data at 100 Hz that several
/// tests' manifests share.
pub const TWO_SEGMENTS_AT_100_HZ: &str = r#"[imu]
file = "imu.csv"
time_column = "t"
sample_rate_hz = 100.0
format = "physical"

[[segments]]
name = "thigh"
acc_columns = ["ax", "ay", "az"]
gyr_columns = ["gx", "gy", "gz"]
gyro_axis = "+z"
accel_cos_axis = "+x"
accel_sin_axis = "-y"

[[segments]]
name = "shank"
acc_columns = ["bx", "by", "bz"]
gyr_columns = ["hx", "hy", "hz"]
gyro_axis = "+z"
accel_cos_axis = "+x"
accel_sin_axis = "-y"

"#;

/// A C3D reference as `spec` describes it, 120 frames a second from the table's
/// `time_offset_s` (which must be ≤ 0 to cover the IMU span): each segment's markers placed
/// at its closed-form angle (less its `offset_deg`) in the named plane, an angle channel
/// holding it in the table's `angle_unit`; `faults.reference_gap` frames mark every
/// segment's second marker (or its angle channel) invalid.
pub fn write_c3d_reference(
    path: &Path,
    m: &Manifest,
    spec: &optimizer::trial::manifest::C3dAngles,
    duration_s: f64,
    faults: &Faults,
) {
    use c3dio::{C3d, MarkerPoint};
    let offset = m.reference.time_offset_s;
    let frames = ((duration_s - offset + 0.2) * REFERENCE_RATE_HZ) as usize;
    let [forward, up] = spec.plane;
    let lateral = 3 - forward.axis - up.axis;
    let mut labels: Vec<String> = Vec::new();
    for source in spec.segments.values() {
        labels.extend(source.markers.iter().cloned());
        labels.extend(source.angle.iter().cloned());
    }
    let mut c3d = C3d::new();
    // c3dio's writer looks these groups up by name.
    for group in ["POINT", "ANALOG", "FORCE_PLATFORM", "EVENT", "EVENT_CONTEXT", "MANUFACTURER", "SEG"] {
        c3d.parameters.insert_group(group, String::new());
    }
    c3d.points.labels = labels;
    c3d.points.frame_rate = REFERENCE_RATE_HZ as f32;
    c3d.points.scale_factor = 1.0;
    c3d.points.first_frame = 1;
    c3d.points.last_frame = frames as u16;
    c3d.points.units = ['m', ' ', ' ', ' '];
    for f in 0..frames {
        let t = offset + f as f64 / REFERENCE_RATE_HZ;
        let mut row = Vec::new();
        for (name, source) in &spec.segments {
            let i = m.segments.iter().position(|s| &s.name == name).unwrap();
            let angle = (theta(i, t) - source.offset_deg).to_radians();
            let mut base = [0.0; 3];
            base[forward.axis] = 0.3 * i as f64 + 0.05 * t.sin();
            base[up.axis] = 1.0 - 0.4 * i as f64;
            let mut tip = base;
            tip[forward.axis] += forward.sign() * 0.4 * angle.sin();
            tip[up.axis] += up.sign() * 0.4 * angle.cos();
            let mut points = vec![tip];
            match source.markers.len() {
                2 => points.push(base),
                3 => {
                    let (mut b, mut c) = (base, base);
                    b[lateral] += 0.04;
                    c[lateral] -= 0.04;
                    points.extend([b, c]);
                }
                _ if source.component.is_none() => points.push(base), // a malformed spec: any points
                _ => {
                    let c = source.component.unwrap();
                    let mut v = [0.0; 3];
                    v[c.axis] = c.sign() * (theta(i, t) - source.offset_deg) / m.reference.angle_unit.to_degrees();
                    points = vec![v];
                }
            }
            let occluded = faults.reference_gap.as_ref().is_some_and(|g| g.contains(&f));
            for (k, p) in points.iter().enumerate() {
                let mut mp = MarkerPoint::new(p[0] as f32, p[1] as f32, p[2] as f32);
                // The second marker, or an angle channel's only point.
                if occluded && k == points.len().min(2) - 1 {
                    mp.residual = -1.0;
                }
                row.push(mp);
            }
        }
        c3d.points.push_row(row);
    }
    c3d.write_path(path.to_path_buf()).expect("c3dio writes the file");
}
