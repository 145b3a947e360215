//! The optical reference from a C3D file (SPEC §3), read with the maintained `c3dio` crate:
//! each segment's sagittal angle from two or three markers projected on the plane the
//! manifest names, or from an angle channel stored in the file ([`C3dAngles`]).
//!
//! The result is an ordinary table — a time column and one angle column per segment, NaN
//! where a marker was invalid (occluded) — so resampling, time offsets and gap rules are the
//! same as for a CSV reference.

use std::collections::{BTreeMap, BTreeSet};

use super::manifest::{C3dAngles, C3dSegmentAngle};
use super::problems::{Problems, name_list};
use super::tables::Table;

/// The name of the time column of a table made from a C3D file.
pub(crate) const TIME_COLUMN: &str = "time";

/// At most this many frames are read (a C3D header can claim 65,535 × markers).
const MAX_FRAMES: usize = 2_000_000;

/// Problems of the manifest's `c3d` table itself (reported under `field`, e.g. `reference.c3d`).
pub(crate) fn check_spec(
    manifest_file: &str,
    field: &str,
    spec: &C3dAngles,
    segments: &[String],
    problems: &mut Problems,
) {
    if spec.plane[0].axis == spec.plane[1].axis {
        problems.field(manifest_file, &format!("{field}.plane"), "expected two different axes: [forward, up]");
    }
    for s in segments {
        if !spec.segments.contains_key(s) {
            problems.field(manifest_file, &format!("{field}.segments"), format!("expected an entry for segment {s:?}"));
        }
    }
    for (name, source) in &spec.segments {
        let f = format!("{field}.segments.{name}");
        if !segments.contains(name) {
            problems.field(manifest_file, &f, format!("unknown segment {name:?} (segments: {})", segments.join(", ")));
        }
        match (source.markers.len(), &source.angle) {
            (0, None) => problems.field(manifest_file, &f, "expected markers (two or three labels) or angle"),
            (0, Some(_)) if source.component.is_none() => problems.field(
                manifest_file,
                &format!("{f}.component"),
                "an angle channel needs its component, e.g. \"+x\"",
            ),
            (0, Some(_)) => {}
            (_, Some(_)) => problems.field(manifest_file, &f, "give markers or angle, not both"),
            (2 | 3, None) if source.component.is_some() => problems.field(
                manifest_file,
                &format!("{f}.component"),
                "component selects a component of an angle channel; with markers it would be ignored",
            ),
            (2 | 3, None) => {}
            (n, None) => problems.field(
                manifest_file,
                &format!("{f}.markers"),
                format!("expected two or three marker labels, found {n}"),
            ),
        }
        if !source.offset_deg.is_finite() {
            problems.field(manifest_file, &format!("{f}.offset_deg"), "expected a finite number");
        }
    }
}

/// Read `bytes` as C3D and compute each segment's angle per frame in degrees (an angle
/// channel's values are in the table's `angle_unit`, `to_degrees` the factor to degrees).
pub(crate) fn read_angles(
    file: &str,
    bytes: &[u8],
    spec: &C3dAngles,
    to_degrees: f64,
    problems: &mut Problems,
) -> Option<Table> {
    let c3d = match c3dio::C3d::from_bytes(bytes) {
        Ok(c) => c,
        Err(e) => {
            problems.file(file, format!("cannot read the C3D file: {e:?}"));
            return None;
        }
    };
    let points = &c3d.points;
    let rate = f64::from(points.frame_rate);
    if !(rate.is_finite() && rate > 0.0) {
        problems.file(file, format!("expected a positive POINT:RATE, found {rate}"));
        return None;
    }
    let frames = points.rows();
    if frames > MAX_FRAMES {
        problems.file(file, format!("{frames} frames is more than the {MAX_FRAMES} read"));
        return None;
    }
    let labels: Vec<String> = points.labels.iter().map(|l| l.trim().to_string()).collect();
    let index_of = |label: &str| labels.iter().position(|l| l == label);
    let mut columns = BTreeMap::new();
    let mut ok = true;
    for (segment, source) in &spec.segments {
        let wanted: Vec<&String> = source.markers.iter().chain(source.angle.iter()).collect();
        let mut idx = Vec::new();
        for w in wanted {
            match index_of(w) {
                Some(i) if i < points.cols() => idx.push(i),
                _ => {
                    problems.file(
                        file,
                        format!(
                            "segment {segment:?}: no point labelled {w:?} (the file has: {})",
                            name_list(&labels, 20)
                        ),
                    );
                    ok = false;
                }
            }
        }
        if !ok {
            continue;
        }
        let series: Vec<f64> = (0..frames)
            .map(|f| {
                let at = |i: usize| {
                    let p = &points[f][i];
                    let valid = p.residual >= 0.0 && p.point.iter().all(|v| v.is_finite());
                    valid.then(|| p.point.map(f64::from))
                };
                let pts: Option<Vec<[f64; 3]>> = idx.iter().map(|&i| at(i)).collect();
                pts.map_or(f64::NAN, |p| segment_angle(spec, source, &p, to_degrees))
            })
            .collect();
        columns.insert(segment.clone(), unwrap_degrees(series));
    }
    if !ok {
        return None;
    }
    if frames < 4 {
        problems.file(file, format!("expected at least 4 frames, found {frames}"));
        return None;
    }
    columns.insert(TIME_COLUMN.to_string(), (0..frames).map(|f| f as f64 / rate).collect());
    let mut headers = vec![TIME_COLUMN.to_string()];
    headers.extend(spec.segments.keys().cloned());
    Some(Table {
        headers,
        columns,
        bad: BTreeSet::new(),
        used: BTreeSet::new(),
        ignored: BTreeSet::new(),
        rows: (1..=frames).collect(),
    })
}

/// One frame's angle of one segment from its points (markers, or the angle channel).
fn segment_angle(spec: &C3dAngles, source: &C3dSegmentAngle, p: &[[f64; 3]], to_degrees: f64) -> f64 {
    if let (Some(component), true) = (source.component, source.markers.is_empty()) {
        return component.pick(p[0]) * to_degrees + source.offset_deg;
    }
    let from = match p.len() {
        3 => [0, 1, 2].map(|k| 0.5 * (p[1][k] + p[2][k])),
        _ => p[1],
    };
    let v = [0, 1, 2].map(|k| p[0][k] - from[k]);
    let [forward, up] = spec.plane;
    forward.pick(v).atan2(up.pick(v)).to_degrees() + source.offset_deg
}

/// Remove the ±360° jumps atan2 makes when an angle crosses ±180°, across gaps too.
fn unwrap_degrees(mut v: Vec<f64>) -> Vec<f64> {
    let mut last: Option<f64> = None;
    for x in v.iter_mut().filter(|x| !x.is_nan()) {
        if let Some(prev) = last {
            *x -= 360.0 * ((*x - prev) / 360.0).round();
        }
        last = Some(*x);
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_unwrap_across_180_degrees() {
        let v = unwrap_degrees(vec![170.0, 179.0, -179.0, f64::NAN, -170.0]);
        assert_eq!(v[..3], [170.0, 179.0, 181.0]);
        assert!(v[3].is_nan());
        assert_eq!(v[4], 190.0);
    }
}
