//! Fitting a calibration file from a session (SPEC §15): resolve the session's sections
//! (labels, or automatic detection), check the session against the protocol — every
//! problem at once, nothing fitted when there is one — fit with the protocol's module, and
//! write the result as a §4 calibration file with provenance, named residuals per section
//! and per-parameter standard errors.
//!
//! The residuals are computed from the file as written (by [`super::convert`]), not from the
//! fit's internals, so they describe what the file does to the session.

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use super::convert::convert_segment;
use super::file::{CALIBRATION_FORMAT_VERSION, CalibrationFile, CalibrationUnits, ImuCalibration, Provenance};
use super::session::{Detection, Part, ROTATION_LABELS, Section, Session, SessionSettings, detect_sections};
use crate::trial::manifest::{AccelerationUnit, AngularRateUnit};
use crate::trial::{Problem, Problems};

/// The calibration protocols of SPEC §15.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    Ferraris,
    Turntable,
    Multipose,
    Temperature,
}

impl Protocol {
    pub const ALL: [Protocol; 4] =
        [Protocol::Ferraris, Protocol::Turntable, Protocol::Multipose, Protocol::Temperature];

    pub fn name(self) -> &'static str {
        match self {
            Protocol::Ferraris => "ferraris",
            Protocol::Turntable => "turntable",
            Protocol::Multipose => "multipose",
            Protocol::Temperature => "temperature",
        }
    }

    pub fn parse(s: &str) -> Option<Protocol> {
        Protocol::ALL.into_iter().find(|p| p.name() == s)
    }

    fn allows(self, part: &Part) -> bool {
        match self {
            Protocol::Ferraris | Protocol::Temperature => matches!(part, Part::Pose { .. } | Part::Rotation { .. }),
            Protocol::Turntable => matches!(part, Part::Pose { .. } | Part::Stage { .. }),
            Protocol::Multipose => matches!(part, Part::Pose { .. } | Part::Static | Part::Motion),
        }
    }

    fn labels_in_words(self) -> &'static str {
        match self {
            Protocol::Ferraris | Protocol::Temperature => "x_p, x_a, y_p, y_a, z_p, z_a, x_rot, y_rot, z_rot",
            Protocol::Turntable => "x_p, x_a, y_p, y_a, z_p, z_a and stages like x_+100, x_-100",
            Protocol::Multipose => "static, motion (or pose labels for static parts)",
        }
    }
}

/// The form of the turntable's velocity-dependent correction `r`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum RateForm {
    /// A per-axis scale table at the stage rates, interpolated linearly.
    Table,
    /// A per-axis odd polynomial `c₁ω′ + c₃ω′³ + …` up to this odd degree.
    OddPolynomial { degree: usize },
}

/// Everything a fit needs besides the session.
#[derive(Clone, Debug, PartialEq)]
pub struct FitOptions {
    /// The IMU's name in the file.
    pub imu: String,
    /// The file's `protocol` group label (the statistics pool by it); the protocol's name
    /// when `None`.
    pub group: Option<String>,
    /// Stated angle of each `*_rot` rotation, degrees, signed as the gyro reads it.
    pub rotation_angle_deg: f64,
    pub gravity_m_s2: f64,
    pub reference_temperature_c: f64,
    /// |counts| at or beyond this are saturated.
    pub full_scale_counts: f64,
    pub rate_form: RateForm,
    pub detection: Detection,
    /// Largest drift of the gravity direction inside a static part, degrees.
    pub max_static_motion_deg: f64,
    /// A `*_rot` whose counts per degree differ from the median of the three by more than
    /// this fraction is reported as short (or long) of its stated angle.
    pub rotation_tolerance: f64,
    pub fitted_by: String,
    pub fitted_at: String,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            imu: "imu".into(),
            group: None,
            rotation_angle_deg: -360.0,
            gravity_m_s2: 9.81,
            reference_temperature_c: 25.0,
            full_scale_counts: 32767.0,
            rate_form: RateForm::Table,
            detection: Detection::default(),
            max_static_motion_deg: 2.0,
            rotation_tolerance: 0.1,
            fitted_by: "kftune calibrate".into(),
            fitted_at: String::new(),
        }
    }
}

impl FitOptions {
    /// These options with every setting `s` states replacing the default.
    pub fn with_settings(mut self, s: &SessionSettings) -> Self {
        if let Some(v) = &s.imu {
            self.imu = v.clone();
        }
        if let Some(v) = s.rotation_angle_deg {
            self.rotation_angle_deg = v;
        }
        if let Some(v) = s.gravity_m_s2 {
            self.gravity_m_s2 = v;
        }
        if let Some(v) = s.reference_temperature_c {
            self.reference_temperature_c = v;
        }
        if let Some(v) = s.full_scale_counts {
            self.full_scale_counts = v;
        }
        self
    }
}

impl SessionSettings {
    /// Field by field: `self` where it states a value, otherwise `other`.
    pub fn or(self, other: &SessionSettings) -> SessionSettings {
        SessionSettings {
            imu: self.imu.or_else(|| other.imu.clone()),
            rotation_angle_deg: self.rotation_angle_deg.or(other.rotation_angle_deg),
            gravity_m_s2: self.gravity_m_s2.or(other.gravity_m_s2),
            reference_temperature_c: self.reference_temperature_c.or(other.reference_temperature_c),
            full_scale_counts: self.full_scale_counts.or(other.full_scale_counts),
        }
    }
}

/// A fitted calibration and its residuals per section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Fit {
    pub file: CalibrationFile,
    pub sections: Vec<SectionResidual>,
}

/// The residuals of one section under the fitted file, in the units their names state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SectionResidual {
    pub label: String,
    /// `static`, `rotation`, `stage` or `motion`.
    pub kind: String,
    pub start: usize,
    pub end: usize,
    pub residuals: BTreeMap<String, f64>,
}

/// A session's sections with their meaning.
#[derive(Clone, Debug, PartialEq)]
pub struct Parts {
    pub items: Vec<(Part, Section)>,
}

impl Parts {
    /// Every sample of every section with `pred`, concatenated in order.
    pub fn ranges(&self, pred: impl Fn(&Part) -> bool) -> Vec<std::ops::Range<usize>> {
        self.items.iter().filter(|(p, _)| pred(p)).map(|(_, s)| s.range()).collect()
    }
}

/// What a protocol module returns.
pub struct ImuFit {
    pub model: ImuCalibration,
    /// Parameter path (relative to the IMU's entry) → standard error.
    pub standard_errors: Vec<(String, f64)>,
    /// Fit-specific summary residuals (e.g. the final cost of a least-squares fit).
    pub residuals: BTreeMap<String, f64>,
    /// How it was fitted, in words.
    pub method: String,
}

/// Fit `protocol` to `session`. Every problem with the session is returned together, and
/// nothing is fitted when there is one.
pub fn fit_session(session: &Session, protocol: Protocol, options: &FitOptions) -> Result<Fit, Vec<Problem>> {
    let mut problems = Problems::new();
    check_options(session, protocol, options, &mut problems);
    if !problems.is_empty() {
        return Err(problems.into_vec());
    }
    let parts = resolve_parts(session, protocol, options, &mut problems);
    check_session(session, protocol, options, &parts, &mut problems);
    if !problems.is_empty() {
        return Err(problems.into_vec());
    }
    let fitted = match protocol {
        Protocol::Ferraris => super::ferraris::fit(session, &parts, options),
        Protocol::Turntable => super::turntable::fit(session, &parts, options),
        Protocol::Multipose => super::multipose::fit(session, &parts, options),
        Protocol::Temperature => super::temperature::fit(session, &parts, options),
    };
    let fitted = fitted.map_err(|message| {
        let mut p = Problems::new();
        p.file(&session.name, message);
        p.into_vec()
    })?;
    let mut file = CalibrationFile {
        format_version: CALIBRATION_FORMAT_VERSION,
        protocol: options.group.clone().unwrap_or_else(|| protocol.name().to_string()),
        units: fitted_units(),
        provenance: Provenance {
            fitted_by: options.fitted_by.clone(),
            fitted_at: options.fitted_at.clone(),
            method: fitted.method,
            residuals: BTreeMap::new(),
            notes: None,
            session: Some(session.name.clone()),
            standard_errors: fitted
                .standard_errors
                .into_iter()
                .map(|(k, v)| (format!("imus.{}.{k}", options.imu), v))
                .collect(),
        },
        imus: BTreeMap::from([(options.imu.clone(), fitted.model)]),
    };
    if let Some((field, message)) = file.check().into_iter().next() {
        let mut p = Problems::new();
        p.field(&session.name, &field, format!("the fitted calibration is unusable: {message}"));
        return Err(p.into_vec());
    }
    let sections = section_residuals(session, &file, &parts, options);
    let mut residuals = summarise(&sections);
    residuals.extend(fitted.residuals);
    for s in &sections {
        for (k, v) in &s.residuals {
            residuals.insert(format!("{}@{}.{k}", s.label, s.start), *v);
        }
    }
    file.provenance.residuals = residuals;
    Ok(Fit { file, sections })
}

/// Combine a fit with the temperature terms of a `temperature` fit of the same IMU (the
/// temperature protocol's b₁ and M₁ added to another protocol's model, e.g. a turntable's).
/// The base session's temperature `base_temperature_c` (its mean, or T₀ when it has none) moves
/// its b and M to T₀ along those terms: `M₀ = M(T_s) − M₁ (T_s − T₀)`, likewise b.
pub fn with_temperature_terms(base: &mut Fit, temperature: &Fit, base_temperature_c: Option<f64>) {
    let Some(t) = temperature.file.imus.values().next().cloned() else { return };
    let t0 = t.reference_temperature;
    let shift = base_temperature_c.map_or(0.0, |ts| ts - t0);
    for imu in base.file.imus.values_mut() {
        imu.reference_temperature = t0;
        let (a, ta) = (&mut imu.accelerometer, &t.accelerometer);
        let (g, tg) = (&mut imu.gyroscope, &t.gyroscope);
        for i in 0..3 {
            a.bias[i] -= ta.bias_per_degc[i] * shift;
            g.bias[i] -= tg.bias_per_degc[i] * shift;
            for j in 0..3 {
                a.gain[i][j] -= ta.gain_per_degc[i][j] * shift;
                g.gain[i][j] -= tg.gain_per_degc[i][j] * shift;
            }
        }
        a.bias_per_degc = ta.bias_per_degc;
        a.gain_per_degc = ta.gain_per_degc;
        g.bias_per_degc = tg.bias_per_degc;
        g.gain_per_degc = tg.gain_per_degc;
    }
    let p = &mut base.file.provenance;
    p.method = format!(
        "{} Temperature terms (b₁, M₁) from a second session: {}",
        p.method, temperature.file.provenance.method
    );
    for (k, v) in &temperature.file.provenance.standard_errors {
        if k.contains("_per_degc") {
            let name = base.file.imus.keys().next().cloned().unwrap_or_default();
            let rest = k.split_once('.').and_then(|(_, r)| r.split_once('.')).map_or(k.as_str(), |(_, r)| r);
            p.standard_errors.insert(format!("imus.{name}.{rest}"), *v);
        }
    }
    if let Some(s) = &temperature.file.provenance.session {
        p.notes = Some(format!("temperature terms from session {s}"));
    }
}

/// The units every fitted file is written in.
pub fn fitted_units() -> CalibrationUnits {
    use super::file::{RawUnit, TemperatureUnit};
    CalibrationUnits {
        raw: RawUnit::Counts,
        accelerometer: AccelerationUnit::MetresPerSecondSquared,
        gyroscope: AngularRateUnit::DegreesPerSecond,
        temperature: TemperatureUnit::Celsius,
    }
}

fn check_options(session: &Session, protocol: Protocol, o: &FitOptions, problems: &mut Problems) {
    let f = &session.name;
    if !(o.gravity_m_s2.is_finite() && o.gravity_m_s2 > 0.0) {
        problems.field(f, "gravity_m_s2", format!("expected a positive number, found {}", o.gravity_m_s2));
    }
    if matches!(protocol, Protocol::Ferraris | Protocol::Temperature)
        && !(o.rotation_angle_deg.is_finite() && o.rotation_angle_deg.abs() >= 10.0)
    {
        problems.field(
            f,
            "rotation_angle_deg",
            format!("expected a signed angle of at least 10° in magnitude, found {}", o.rotation_angle_deg),
        );
    }
    if !o.reference_temperature_c.is_finite() {
        problems.field(f, "reference_temperature_c", "expected a finite number");
    }
    if !(o.full_scale_counts > 0.0) {
        problems.field(f, "full_scale_counts", "expected a positive number");
    }
    if let RateForm::OddPolynomial { degree } = o.rate_form
        && !(degree % 2 == 1 && (1..=9).contains(&degree))
    {
        problems.field(f, "rate_correction", format!("the polynomial degree must be odd, 1…9, found {degree}"));
    }
    if o.imu.is_empty() {
        problems.field(f, "imu", "expected a non-empty IMU name");
    }
}

/// The session's sections with their meaning: the labels when there are any, otherwise
/// the detected sections named by the protocol's rules.
fn resolve_parts(session: &Session, protocol: Protocol, o: &FitOptions, problems: &mut Problems) -> Parts {
    let f = &session.data_file;
    let Some(labelled) = &session.labelled else {
        return auto_parts(session, protocol, o, problems);
    };
    let mut items = Vec::new();
    // Unknown and foreign labels, folded by label: (first rows, count of runs).
    let mut unknown: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    let mut foreign: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for s in labelled {
        match Part::parse(&s.label) {
            None => unknown.entry(&s.label).or_default().push(session.row_of(s.start)),
            Some(p) if !protocol.allows(&p) => foreign.entry(&s.label).or_default().push(session.row_of(s.start)),
            Some(p) => items.push((p, s.clone())),
        }
    }
    for (label, rows) in unknown {
        problems.push(
            crate::trial::Location {
                file: f.clone(),
                column: Some("part".into()),
                rows: rows.clone(),
                ..Default::default()
            },
            format!(
                "unknown label {label:?} (the {} protocol's labels: {})",
                protocol.name(),
                protocol.labels_in_words()
            ),
        );
    }
    for (label, rows) in foreign {
        problems.push(
            crate::trial::Location { file: f.clone(), column: Some("part".into()), rows, ..Default::default() },
            format!(
                "label {label:?} is not part of the {} protocol (its labels: {})",
                protocol.name(),
                protocol.labels_in_words()
            ),
        );
    }
    Parts { items }
}

/// Name detected sections: static stretches by their gravity axis (or `static`), the motion
/// between them as a rotation about its dominant axis (or `motion`).
fn auto_parts(session: &Session, protocol: Protocol, o: &FitOptions, problems: &mut Problems) -> Parts {
    if protocol == Protocol::Turntable {
        problems.file(
            &session.name,
            "a turntable session needs labels (a `part` column or the manifest's sections): the stage rates cannot \
             be told from raw counts",
        );
        return Parts { items: Vec::new() };
    }
    let detected = detect_sections(session, &o.detection);
    if detected.is_empty() {
        problems.file(&session.name, "no static stretch found, and the session has no labels");
        return Parts { items: Vec::new() };
    }
    let zero = static_gyro_zero(session, &detected);
    let mut items = Vec::new();
    let mut rotations: Vec<(usize, f64, Section)> = Vec::new();
    for s in detected {
        if s.label == "static" {
            let part = if protocol == Protocol::Multipose {
                Part::Static
            } else {
                let (acc, _) = session.means(s.range());
                let axis = dominant(&acc);
                Part::Pose { axis, positive: acc[axis] > 0.0 }
            };
            let label = match part {
                Part::Pose { axis, positive } => Part::pose_label(axis, positive).to_string(),
                _ => "static".to_string(),
            };
            items.push((part, Section { label, ..s }));
        } else if protocol == Protocol::Multipose {
            items.push((Part::Motion, s));
        } else {
            let (_, gyr) = session.means(s.range());
            let turn: [f64; 3] = std::array::from_fn(|a| (gyr[a] - zero[a]) * s.len() as f64);
            let axis = dominant(&turn);
            let off = (0..3).filter(|&a| a != axis).map(|a| turn[a] * turn[a]).sum::<f64>().sqrt();
            if off <= 0.25 * turn[axis].abs() {
                rotations.push((axis, turn[axis].abs(), Section { label: ROTATION_LABELS[axis].into(), ..s }));
            }
        }
    }
    // Per axis the largest single-axis motion is the rotation (pose changes are smaller or
    // about several axes); the temperature protocol keeps every one at least half as large.
    for axis in 0..3 {
        let mine: Vec<&(usize, f64, Section)> = rotations.iter().filter(|r| r.0 == axis).collect();
        let Some(max) = mine.iter().map(|r| r.1).reduce(f64::max) else { continue };
        for r in mine {
            let keep = if protocol == Protocol::Temperature { r.1 >= 0.5 * max } else { r.1 == max };
            if keep {
                items.push((Part::Rotation { axis }, r.2.clone()));
            }
        }
    }
    items.sort_by_key(|(_, s)| s.start);
    Parts { items }
}

fn dominant(v: &[f64; 3]) -> usize {
    (0..3).max_by(|&a, &b| v[a].abs().total_cmp(&v[b].abs())).expect("three axes")
}

/// The mean gyro counts over every static section: the zero-rate output.
fn static_gyro_zero(session: &Session, sections: &[Section]) -> [f64; 3] {
    let mut sum = [0.0; 3];
    let mut n = 0usize;
    for s in sections.iter().filter(|s| s.label == "static" || Part::parse(&s.label).is_some_and(|p| p.is_static())) {
        for a in 0..3 {
            sum[a] += session.gyr[a][s.range()].iter().sum::<f64>();
        }
        n += s.len();
    }
    sum.map(|x| x / n.max(1) as f64)
}

/// Every problem that keeps the session from being fitted by `protocol`.
fn check_session(session: &Session, protocol: Protocol, o: &FitOptions, parts: &Parts, problems: &mut Problems) {
    let f = session.data_file.as_str();
    let name = session.name.as_str();
    let present = |pred: &dyn Fn(&Part) -> bool| parts.items.iter().any(|(p, _)| pred(p));
    // Missing parts.
    if protocol != Protocol::Multipose {
        for axis in 0..3 {
            for positive in [true, false] {
                if !present(&|p| *p == Part::Pose { axis, positive }) {
                    problems.file(
                        name,
                        format!(
                            "missing pose {}: the {} protocol needs all six static poses (±x, ±y, ±z along gravity)",
                            Part::pose_label(axis, positive),
                            protocol.name()
                        ),
                    );
                }
            }
        }
    }
    match protocol {
        Protocol::Ferraris | Protocol::Temperature => {
            for axis in 0..3 {
                if !present(&|p| *p == Part::Rotation { axis }) {
                    problems.file(
                        name,
                        format!(
                            "missing rotation {}: the {} protocol needs a rotation of the stated angle about each axis",
                            ROTATION_LABELS[axis],
                            protocol.name()
                        ),
                    );
                }
            }
        }
        Protocol::Turntable => {
            for axis in 0..3 {
                for sign in [1.0, -1.0] {
                    if !present(
                        &|p| matches!(p, Part::Stage { axis: a, rate_deg_s } if *a == axis && rate_deg_s * sign > 0.0),
                    ) {
                        problems.file(
                            name,
                            format!(
                                "missing turntable stage about {} in the {} direction (labels like {}_{}100)",
                                ["x", "y", "z"][axis],
                                if sign > 0.0 { "positive" } else { "negative" },
                                ["x", "y", "z"][axis],
                                if sign > 0.0 { "+" } else { "-" },
                            ),
                        );
                    }
                }
            }
            if let RateForm::OddPolynomial { degree } = o.rate_form {
                for axis in 0..3 {
                    let mut rates: Vec<f64> = parts
                        .items
                        .iter()
                        .filter_map(|(p, _)| match p {
                            Part::Stage { axis: a, rate_deg_s } if *a == axis => Some(rate_deg_s.abs()),
                            _ => None,
                        })
                        .collect();
                    rates.sort_by(f64::total_cmp);
                    rates.dedup();
                    let needed = degree.div_ceil(2);
                    if !rates.is_empty() && rates.len() < needed {
                        problems.file(
                            name,
                            format!(
                                "an odd polynomial of degree {degree} needs stages at {needed} different rates about {}, found {}",
                                ["x", "y", "z"][axis],
                                rates.len()
                            ),
                        );
                    }
                }
            }
        }
        Protocol::Multipose => {
            let statics = parts.items.iter().filter(|(p, _)| p.is_static()).count();
            if statics < 9 {
                problems.file(name, format!("the multipose protocol needs at least 9 static poses, found {statics}"));
            }
            // Between consecutive static poses there must be exactly one motion.
            for w in parts.items.windows(2) {
                if w[0].0.is_static() && w[1].0.is_static() {
                    problems.row(
                        f,
                        session.row_of(w[1].1.start),
                        format!(
                            "static part {:?} follows static part {:?} with no motion between them (label the rotation `motion`)",
                            w[1].1.label, w[0].1.label
                        ),
                    );
                }
                if w[0].0 == Part::Motion && w[1].0 == Part::Motion {
                    problems.row(
                        f,
                        session.row_of(w[1].1.start),
                        "two motions follow each other with no static pose between",
                    );
                }
            }
        }
    }
    if protocol == Protocol::Temperature {
        match &session.temperature_c {
            None => problems.column(
                f,
                "temperature_c",
                "is missing: the temperature protocol needs the sensor's temperature",
            ),
            Some(_) => {
                for axis in 0..3 {
                    for positive in [true, false] {
                        let temps: Vec<f64> = parts
                            .items
                            .iter()
                            .filter(|(p, _)| *p == Part::Pose { axis, positive })
                            .filter_map(|(_, s)| session.mean_temperature(s.range()))
                            .collect();
                        let span = temps.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
                            - temps.iter().cloned().fold(f64::INFINITY, f64::min);
                        if !temps.is_empty() && !(span >= 2.0) {
                            problems.file(
                                name,
                                format!(
                                    "pose {} is recorded at one temperature only (spread {:.1} °C): the temperature \
                                     protocol needs each pose at temperatures at least 2 °C apart",
                                    Part::pose_label(axis, positive),
                                    span.max(0.0)
                                ),
                            );
                        }
                    }
                }
            }
        }
    }
    // Per section: saturation, motion in static parts, labels that contradict the data.
    let w = ((o.detection.window_s * session.sample_rate_hz).round() as usize).max(2);
    for (part, s) in &parts.items {
        if s.len() < 2 {
            problems.row(f, session.row_of(s.start), format!("section {:?} has fewer than two samples", s.label));
            continue;
        }
        let mut saturated = Vec::new();
        for k in s.range() {
            if (0..3).any(|a| {
                session.acc[a][k].abs() >= o.full_scale_counts || session.gyr[a][k].abs() >= o.full_scale_counts
            }) {
                saturated.push(k);
            }
        }
        if let Some(&first) = saturated.first() {
            problems.row(
                f,
                session.row_of(first),
                format!(
                    "saturation in {:?}: {} sample(s) at the full scale of ±{} counts (the sensor clipped; record it again with less motion or a larger range)",
                    s.label,
                    saturated.len(),
                    o.full_scale_counts
                ),
            );
        }
        if part.is_static() {
            let (mean, _) = session.means(s.range());
            let mean = Vector3::from(mean);
            let mut worst = (0.0f64, s.start);
            let mut k = s.start;
            while k + w <= s.end {
                let (m, _) = session.means(k..k + w);
                let angle = Vector3::from(m).angle(&mean).to_degrees();
                if angle > worst.0 {
                    worst = (angle, k);
                }
                k += w;
            }
            if worst.0 > o.max_static_motion_deg {
                problems.row(
                    f,
                    session.row_of(worst.1),
                    format!(
                        "motion during static part {:?}: the gravity direction moves {:.1}° from its mean (at most {}° allowed)",
                        s.label, worst.0, o.max_static_motion_deg
                    ),
                );
            }
            if let Part::Pose { axis, positive } = part {
                let d = dominant(&[mean[0], mean[1], mean[2]]);
                let pos = mean[d] > 0.0;
                if d != *axis || pos != *positive {
                    problems.row(
                        f,
                        session.row_of(s.start),
                        format!(
                            "pose {:?} reads gravity along {}{} rather than {}{} (is the label right?)",
                            s.label,
                            if pos { "+" } else { "−" },
                            ["x", "y", "z"][d],
                            if *positive { "+" } else { "−" },
                            ["x", "y", "z"][*axis]
                        ),
                    );
                }
            }
        }
    }
    // Rotations short of (or beyond) their stated angle: compared with the other axes.
    if matches!(protocol, Protocol::Ferraris | Protocol::Temperature) {
        let zero = static_gyro_zero(session, &parts.items.iter().map(|(_, s)| s.clone()).collect::<Vec<_>>());
        let mut per_axis: Vec<(usize, f64, &Section)> = Vec::new();
        for (part, s) in &parts.items {
            if let Part::Rotation { axis } = part {
                let (_, g) = session.means(s.range());
                let turn = Vector3::from_fn(|a, _| (g[a] - zero[a]) * s.len() as f64 / session.sample_rate_hz);
                let d = dominant(&[turn[0], turn[1], turn[2]]);
                if d != *axis {
                    problems.row(
                        f,
                        session.row_of(s.start),
                        format!(
                            "rotation {:?} turns mostly about {} rather than {}",
                            s.label,
                            ["x", "y", "z"][d],
                            ["x", "y", "z"][*axis]
                        ),
                    );
                }
                per_axis.push((*axis, turn.norm() / o.rotation_angle_deg.abs(), s));
            }
        }
        let mut sens: Vec<f64> = per_axis.iter().map(|r| r.1).collect();
        sens.sort_by(f64::total_cmp);
        if sens.len() >= 3 {
            let median = sens[sens.len() / 2];
            for (_, c, s) in &per_axis {
                let ratio = c / median;
                if (ratio - 1.0).abs() > o.rotation_tolerance {
                    problems.row(
                        f,
                        session.row_of(s.start),
                        format!(
                            "rotation {:?} is {} its stated angle: it turned about {:.0}° if its axis is as sensitive as the others' (stated {}°, tolerance {:.0}%)",
                            s.label,
                            if ratio < 1.0 { "short of" } else { "beyond" },
                            ratio * o.rotation_angle_deg.abs(),
                            o.rotation_angle_deg,
                            100.0 * o.rotation_tolerance
                        ),
                    );
                }
            }
        }
    }
    // Poses must span the axes (multipose: arbitrary orientations).
    if protocol == Protocol::Multipose {
        let dirs: Vec<Vector3<f64>> = parts
            .items
            .iter()
            .filter(|(p, _)| p.is_static())
            .map(|(_, s)| Vector3::from(session.means(s.range()).0).normalize())
            .collect();
        if dirs.len() >= 3 {
            let scatter: Matrix3<f64> =
                dirs.iter().map(|d| d * d.transpose()).sum::<Matrix3<f64>>() / dirs.len() as f64;
            let min = scatter.symmetric_eigenvalues().min();
            if min < 0.05 {
                problems.file(
                    name,
                    format!(
                        "the static poses do not span the axes: gravity directions lie near a plane or a line \
                         (smallest eigenvalue of their scatter {min:.3}, at least 0.05 needed; vary the \
                         orientation about all three axes)"
                    ),
                );
            }
        }
    }
}

/// The residuals of every section under `file`.
fn section_residuals(session: &Session, file: &CalibrationFile, parts: &Parts, o: &FitOptions) -> Vec<SectionResidual> {
    let imu = &file.imus[&o.imu];
    let temps = if imu.needs_temperature() { session.temperature_c.as_deref() } else { None };
    let convert = |r: std::ops::Range<usize>| {
        let acc: [Vec<f64>; 3] = std::array::from_fn(|a| session.acc[a][r.clone()].to_vec());
        let gyr: [Vec<f64>; 3] = std::array::from_fn(|a| session.gyr[a][r.clone()].to_vec());
        convert_segment(file, imu, &acc, &gyr, temps.map(|t| &t[r.clone()]))
    };
    let g = o.gravity_m_s2;
    let mut out = Vec::new();
    let mut last_static_gravity: Option<Vector3<f64>> = None;
    for (i, (part, s)) in parts.items.iter().enumerate() {
        let phys = convert(s.range());
        let n = s.len() as f64;
        let mean = |v: &Vec<f64>| v.iter().sum::<f64>() / n;
        let acc = Vector3::from_fn(|a, _| mean(&phys.acc[a]));
        let gyr = Vector3::from_fn(|a, _| mean(&phys.gyr[a]));
        let mut r = BTreeMap::new();
        let kind = match part {
            Part::Pose { .. } | Part::Static => {
                r.insert("gravity_norm_error_m_s2".into(), acc.norm() - g);
                r.insert("gyro_rate_deg_s".into(), gyr.norm());
                if let Part::Pose { axis, positive } = part {
                    let want = Vector3::from_fn(|a, _| if a == *axis { if *positive { g } else { -g } } else { 0.0 });
                    r.insert("accel_error_m_s2".into(), (acc - want).norm());
                }
                last_static_gravity = Some(acc);
                "static"
            }
            Part::Rotation { axis } => {
                let turn = gyr * n / session.sample_rate_hz;
                r.insert("angle_deg".into(), turn[*axis]);
                r.insert("angle_error_deg".into(), turn[*axis] - o.rotation_angle_deg);
                r.insert("cross_axis_angle_deg".into(), (turn.norm_squared() - turn[*axis].powi(2)).max(0.0).sqrt());
                "rotation"
            }
            Part::Stage { axis, rate_deg_s } => {
                r.insert("rate_deg_s".into(), gyr[*axis]);
                r.insert("rate_error_deg_s".into(), gyr[*axis] - rate_deg_s);
                r.insert("cross_axis_rate_deg_s".into(), (gyr.norm_squared() - gyr[*axis].powi(2)).max(0.0).sqrt());
                "stage"
            }
            Part::Motion => {
                // Predicted gravity after the motion against the next static pose's.
                let next = parts.items.get(i + 1).filter(|(p, _)| p.is_static());
                if let (Some(before), Some((_, after))) = (last_static_gravity, next) {
                    let phys_after = convert(after.range());
                    let m = after.len() as f64;
                    let measured = Vector3::from_fn(|a, _| phys_after.acc[a].iter().sum::<f64>() / m);
                    let rot = integrate_rotation(&phys.gyr, 0..s.len(), session.sample_rate_hz);
                    let predicted = rot.inverse() * before;
                    r.insert("gravity_direction_error_deg".into(), predicted.angle(&measured).to_degrees());
                    r.insert("rotation_angle_deg".into(), rot.angle().to_degrees());
                }
                "motion"
            }
        };
        out.push(SectionResidual {
            label: s.label.clone(),
            kind: kind.into(),
            start: s.start,
            end: s.end,
            residuals: r,
        });
    }
    out
}

/// The body rotation (end frame → start frame) over `range` of a rate signal in deg/s,
/// one exact step per sample (zero-order hold).
pub(crate) fn integrate_rotation(
    gyr: &[Vec<f64>; 3],
    range: std::ops::Range<usize>,
    sample_rate_hz: f64,
) -> nalgebra::UnitQuaternion<f64> {
    let dt = 1.0 / sample_rate_hz;
    let mut q = nalgebra::UnitQuaternion::identity();
    for k in range {
        let w = Vector3::new(gyr[0][k], gyr[1][k], gyr[2][k]).map(f64::to_radians);
        q *= nalgebra::UnitQuaternion::from_scaled_axis(w * dt);
    }
    q
}

/// Every numeric parameter of an IMU model with its path in the file (relative to the IMU's
/// entry), in a fixed order: the names the standard errors are reported under.
pub(crate) fn flatten(imu: &ImuCalibration) -> Vec<(String, f64)> {
    let mut out = Vec::new();
    let mat = |out: &mut Vec<(String, f64)>, name: &str, m: &[[f64; 3]; 3]| {
        for i in 0..3 {
            for j in 0..3 {
                out.push((format!("{name}[{i}][{j}]"), m[i][j]));
            }
        }
    };
    let a = &imu.accelerometer;
    let g = &imu.gyroscope;
    mat(&mut out, "accelerometer.gain", &a.gain);
    mat(&mut out, "accelerometer.gain_per_degc", &a.gain_per_degc);
    mat(&mut out, "gyroscope.gain", &g.gain);
    mat(&mut out, "gyroscope.gain_per_degc", &g.gain_per_degc);
    mat(&mut out, "gyroscope.g_sensitivity", &g.g_sensitivity);
    for (name, v) in [
        ("accelerometer.bias", &a.bias),
        ("accelerometer.bias_per_degc", &a.bias_per_degc),
        ("gyroscope.bias", &g.bias),
        ("gyroscope.bias_per_degc", &g.bias_per_degc),
    ] {
        for i in 0..3 {
            out.push((format!("{name}[{i}]"), v[i]));
        }
    }
    match &g.rate_correction {
        super::RateCorrection::Table { scales, .. } => {
            for (axis, s) in scales.iter().enumerate() {
                for (k, v) in s.iter().enumerate() {
                    out.push((format!("gyroscope.rate_correction.scales[{axis}][{k}]"), *v));
                }
            }
        }
        super::RateCorrection::OddPolynomial { coefficients, .. } => {
            for (axis, c) in coefficients.iter().enumerate() {
                for (k, v) in c.iter().enumerate() {
                    out.push((format!("gyroscope.rate_correction.coefficients[{axis}][{k}]"), *v));
                }
            }
        }
        _ => {}
    }
    out
}

/// Standard errors of every parameter of the model `solve` makes from inputs `x` with
/// independent errors `sd`; parameters that do not move (fixed or not fitted) are left out.
pub(crate) fn model_standard_errors(
    solve: impl Fn(&[f64]) -> Option<ImuCalibration>,
    x: &[f64],
    sd: &[f64],
) -> Vec<(String, f64)> {
    let Some(names) = solve(x).map(|m| flatten(&m)) else { return Vec::new() };
    let values = |x: &[f64]| solve(x).map(|m| flatten(&m).into_iter().map(|(_, v)| v).collect::<Vec<f64>>());
    let Some(errors) = propagate(values, x, sd) else { return Vec::new() };
    names.into_iter().map(|(k, _)| k).zip(errors).filter(|(_, e)| *e > 0.0).collect()
}

/// RMS of each residual name over sections of each kind: `<kind>.<name>_rms`.
fn summarise(sections: &[SectionResidual]) -> BTreeMap<String, f64> {
    let mut acc: BTreeMap<String, (f64, usize)> = BTreeMap::new();
    for s in sections {
        for (k, v) in &s.residuals {
            if k == "angle_deg" || k == "rate_deg_s" || k == "rotation_angle_deg" {
                continue;
            }
            let e = acc.entry(format!("{}.{k}_rms", s.kind)).or_default();
            e.0 += v * v;
            e.1 += 1;
        }
    }
    acc.into_iter().map(|(k, (s, n))| (k, (s / n as f64).sqrt())).collect()
}

/// Standard errors of `f(x)` for inputs with independent errors `sd`, by the delta method
/// with central differences (step a thousandth of each input's error).
pub(crate) fn propagate(f: impl Fn(&[f64]) -> Option<Vec<f64>>, x: &[f64], sd: &[f64]) -> Option<Vec<f64>> {
    let y0 = f(x)?;
    let mut var = vec![0.0; y0.len()];
    let mut xp = x.to_vec();
    for i in 0..x.len() {
        if !(sd[i] > 0.0) {
            continue;
        }
        let h = 1e-3 * sd[i];
        xp[i] = x[i] + h;
        let up = f(&xp)?;
        xp[i] = x[i] - h;
        let down = f(&xp)?;
        xp[i] = x[i];
        for j in 0..y0.len() {
            let d = (up[j] - down[j]) / (2.0 * h) * sd[i];
            var[j] += d * d;
        }
    }
    Some(var.into_iter().map(f64::sqrt).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn propagation_matches_the_closed_form_of_a_linear_map() {
        // y = [2a − b, a·b]: sd(y0) = √(4σa² + σb²), sd(y1) = √(b²σa² + a²σb²).
        let f = |x: &[f64]| Some(vec![2.0 * x[0] - x[1], x[0] * x[1]]);
        let sd = propagate(f, &[3.0, 5.0], &[0.1, 0.2]).unwrap();
        assert!((sd[0] - (4.0f64 * 0.01 + 0.04).sqrt()).abs() < 1e-9);
        assert!((sd[1] - (25.0f64 * 0.01 + 9.0 * 0.04).sqrt()).abs() < 1e-6);
    }

    #[test]
    fn protocols_have_names_both_ways() {
        for p in Protocol::ALL {
            assert_eq!(Protocol::parse(p.name()), Some(p));
        }
        assert_eq!(Protocol::parse("wheel"), None);
    }
}
