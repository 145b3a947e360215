//! Import never panics: arbitrary mutations of a valid trial's CSV bytes and manifest always
//! give either a trial whose streams all have its length, or a non-empty, bounded list of
//! problems (issue 17). The cases are few and small so the test runs in seconds in CI.

#[path = "common/export.rs"]
mod export;

use std::collections::BTreeMap;
use std::sync::OnceLock;

use optimizer::trial::import::{ImportOptions, UploadedFiles, import_with, parse_manifest_text};
use proptest::prelude::*;

/// A small valid trial (two segments, a joint with a gap, a reference with a gap, a repaired
/// clock, semicolons and decimal commas) as uploaded files.
const MANIFEST: &str = r#"format_version = 1
name = "fuzz"

[imu]
file = "imu.csv"
time_column = "t"
sample_rate_hz = 50.0
format = "physical"
acc_unit = "g"

[imu.csv]
delimiter = ";"
decimal = ","
comment = "//"

[imu.clock_repair]
max_dropped_samples = 1
max_jitter_fraction = 0.2

[[segments]]
name = "thigh"
acc_columns = ["a1x", "a1y", "a1z"]
gyr_columns = ["g1x", "g1y", "g1z"]
gyro_axis = "+z"
accel_cos_axis = "+x"
accel_sin_axis = "-y"

[[segments]]
name = "shank"
acc_columns = ["a2x", "a2y", "a2z"]
gyr_columns = ["g2x", "g2y", "g2z"]
gyro_axis = "-z"
accel_cos_axis = "+y"
accel_sin_axis = "+x"

[reference]
file = "ref.csv"
time_column = "t"
allow_gaps = true
columns = { thigh = "thigh", shank = "shank" }

[joints]
file = "knee.csv"
time_column = "t"
max_gap_s = 0.05
sensors = [{ name = "knee", column = "knee", proximal = "thigh", distal = "shank", sign = 1 }]
"#;

fn base_files() -> &'static BTreeMap<String, Vec<u8>> {
    static FILES: OnceLock<BTreeMap<String, Vec<u8>>> = OnceLock::new();
    FILES.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let m: optimizer::trial::Manifest = toml::from_str(MANIFEST).unwrap();
        export::write_export(tmp.path(), MANIFEST, 36.0, &export::Faults::accepted_by(&m));
        ["imu.csv", "ref.csv", "knee.csv"]
            .iter()
            .map(|f| (f.to_string(), std::fs::read(tmp.path().join(f)).unwrap()))
            .collect()
    })
}

/// Import and check the contract: a consistent trial, or bounded problems.
fn import_checks(manifest_text: &str, files: &BTreeMap<String, Vec<u8>>) -> Result<(), TestCaseError> {
    let result = parse_manifest_text("trial.toml", manifest_text)
        .and_then(|v| import_with("trial.toml", v, &UploadedFiles { files }, &ImportOptions::default()));
    match result {
        Ok(trial) => {
            let n = trial.len();
            prop_assert!(n > 0);
            for s in &trial.segments {
                prop_assert!(s.acc.iter().chain(&s.gyr).all(|c| c.len() == n && c.iter().all(|v| v.is_finite())));
                prop_assert_eq!(s.reference_deg.len(), n);
            }
            for j in &trial.joints {
                prop_assert!(j.angle_deg.len() == n && j.angle_deg.iter().all(|v| v.is_finite()));
            }
        }
        Err(e) => {
            prop_assert!(!e.problems.is_empty());
            let bytes = serde_json::to_vec(&e.problems).unwrap().len();
            prop_assert!(bytes < 200_000, "{} bytes of problems", bytes);
        }
    }
    Ok(())
}

/// Bytes that matter to CSV parsing and number syntax.
fn csv_byte() -> impl Strategy<Value = u8> {
    prop::sample::select(b"0123456789,;.-+eE \t\n\r\"/Nna#x\xff".to_vec())
}

#[derive(Clone, Debug)]
enum CsvEdit {
    Replace { at: usize, byte: u8 },
    Delete { at: usize, len: usize },
    Insert { at: usize, bytes: Vec<u8> },
    Truncate { at: usize },
}

fn csv_edit() -> impl Strategy<Value = CsvEdit> {
    prop_oneof![
        4 => (any::<usize>(), csv_byte()).prop_map(|(at, byte)| CsvEdit::Replace { at, byte }),
        2 => (any::<usize>(), 1usize..200).prop_map(|(at, len)| CsvEdit::Delete { at, len }),
        2 => (any::<usize>(), prop::collection::vec(csv_byte(), 1..20)).prop_map(|(at, bytes)| CsvEdit::Insert { at, bytes }),
        1 => any::<usize>().prop_map(|at| CsvEdit::Truncate { at }),
    ]
}

fn apply(bytes: &mut Vec<u8>, edit: &CsvEdit) {
    let n = bytes.len().max(1);
    match edit {
        CsvEdit::Replace { at, byte } => {
            if let Some(b) = bytes.get_mut(at % n) {
                *b = *byte;
            }
        }
        CsvEdit::Delete { at, len } => {
            let a = (at % n).min(bytes.len());
            let b = (a + len).min(bytes.len());
            bytes.drain(a..b);
        }
        CsvEdit::Insert { at, bytes: ins } => {
            let a = (at % n).min(bytes.len());
            bytes.splice(a..a, ins.iter().copied());
        }
        CsvEdit::Truncate { at } => bytes.truncate(at % n),
    }
}

/// A manifest value of any shape.
fn toml_value() -> impl Strategy<Value = toml::Value> {
    prop_oneof![
        any::<i64>().prop_map(toml::Value::Integer),
        prop::num::f64::ANY.prop_map(toml::Value::Float),
        any::<bool>().prop_map(toml::Value::Boolean),
        "[a-z+\\-;,./]{0,6}".prop_map(toml::Value::String),
        Just(toml::Value::Array(vec![])),
        Just(toml::Value::Table(Default::default())),
    ]
}

#[derive(Clone, Debug)]
enum ManifestEdit {
    /// Replace the value at the `pick`-th path (of all paths into the manifest).
    Set {
        pick: usize,
        value: toml::Value,
    },
    Remove {
        pick: usize,
    },
    AddKey {
        pick: usize,
        key: String,
        value: toml::Value,
    },
}

fn manifest_edit() -> impl Strategy<Value = ManifestEdit> {
    prop_oneof![
        3 => (any::<usize>(), toml_value()).prop_map(|(pick, value)| ManifestEdit::Set { pick, value }),
        2 => any::<usize>().prop_map(|pick| ManifestEdit::Remove { pick }),
        1 => (any::<usize>(), "[a-z_]{1,10}", toml_value()).prop_map(|(pick, key, value)| ManifestEdit::AddKey { pick, key, value }),
    ]
}

/// Every path to a value in `v` (keys and indices), depth first.
fn paths(v: &toml::Value, prefix: &mut Vec<String>, out: &mut Vec<Vec<String>>) {
    match v {
        toml::Value::Table(t) => {
            for (k, x) in t {
                prefix.push(k.clone());
                out.push(prefix.clone());
                paths(x, prefix, out);
                prefix.pop();
            }
        }
        toml::Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                prefix.push(i.to_string());
                out.push(prefix.clone());
                paths(x, prefix, out);
                prefix.pop();
            }
        }
        _ => {}
    }
}

fn parent_mut<'v>(v: &'v mut toml::Value, path: &[String]) -> Option<&'v mut toml::Value> {
    let mut cur = v;
    for p in &path[..path.len() - 1] {
        cur = match cur {
            toml::Value::Table(t) => t.get_mut(p)?,
            toml::Value::Array(a) => a.get_mut(p.parse::<usize>().ok()?)?,
            _ => return None,
        };
    }
    Some(cur)
}

fn edit_manifest(v: &mut toml::Value, edit: &ManifestEdit) {
    let mut all = Vec::new();
    paths(v, &mut Vec::new(), &mut all);
    let pick = |p: usize| all[p % all.len()].clone();
    match edit {
        ManifestEdit::Set { pick: p, value } | ManifestEdit::AddKey { pick: p, value, .. } => {
            let path = pick(*p);
            let last = path.last().unwrap().clone();
            let Some(parent) = parent_mut(v, &path) else { return };
            let key = match edit {
                ManifestEdit::AddKey { key, .. } => key.clone(),
                _ => last,
            };
            match parent {
                toml::Value::Table(t) => {
                    t.insert(key, value.clone());
                }
                toml::Value::Array(a) => {
                    if let Some(slot) = key.parse::<usize>().ok().and_then(|i| a.get_mut(i)) {
                        *slot = value.clone();
                    } else {
                        a.push(value.clone());
                    }
                }
                _ => {}
            }
        }
        ManifestEdit::Remove { pick: p } => {
            let path = pick(*p);
            let last = path.last().unwrap().clone();
            match parent_mut(v, &path) {
                Some(toml::Value::Table(t)) => {
                    t.remove(&last);
                }
                Some(toml::Value::Array(a)) => {
                    if let Ok(i) = last.parse::<usize>()
                        && i < a.len()
                    {
                        a.remove(i);
                    }
                }
                _ => {}
            }
        }
    }
}

#[test]
fn the_unmutated_trial_imports() {
    import_checks(MANIFEST, base_files()).unwrap();
    let v = parse_manifest_text("trial.toml", MANIFEST).unwrap();
    let t = import_with("trial.toml", v, &UploadedFiles { files: base_files() }, &ImportOptions::default()).unwrap();
    assert_eq!(t.repairs.len(), 4, "{:#?}", t.repairs); // clock, two reference gaps, one joint gap
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn mutated_csv_files_give_a_trial_or_problems(
        file in prop::sample::select(vec!["imu.csv", "ref.csv", "knee.csv"]),
        edits in prop::collection::vec(csv_edit(), 1..8),
    ) {
        let mut files = base_files().clone();
        let bytes = files.get_mut(file).unwrap();
        for e in &edits {
            apply(bytes, e);
        }
        import_checks(MANIFEST, &files)?;
    }

    #[test]
    fn mutated_manifests_give_a_trial_or_problems(edits in prop::collection::vec(manifest_edit(), 1..6)) {
        let mut v: toml::Value = toml::from_str(MANIFEST).unwrap();
        for e in &edits {
            edit_manifest(&mut v, e);
        }
        let text = toml::to_string(&v).unwrap_or_default();
        import_checks(&text, base_files())?;
    }
}
