//! Deserializing a manifest so that *every* schema problem is reported at once.
//!
//! serde stops at the first error. To report them all, [`deserialize_reporting_all`] records
//! the error, takes the offending value out of the JSON (or, for a missing field, puts a
//! placeholder in its place so the rest of its table is still checked) and tries again,
//! a bounded number of times. Problems that only follow from an earlier repair (a field
//! inside a placeholder, the "missing" field that was just removed) are not reported twice.

use std::collections::BTreeSet;

use serde::de::DeserializeOwned;
use serde_json::Value;
use serde_path_to_error::Segment;

use super::problems::Problems;

/// At most this many rounds of "report, repair, retry" per manifest.
const MAX_ROUNDS: usize = 200;

/// One step of a path into a JSON value.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Step {
    Key(String),
    Index(usize),
}

fn render(path: &[Step]) -> String {
    let mut out = String::new();
    for s in path {
        match s {
            Step::Key(k) if out.is_empty() => out.push_str(k),
            Step::Key(k) => {
                out.push('.');
                out.push_str(k);
            }
            Step::Index(i) => out.push_str(&format!("[{i}]")),
        }
    }
    out
}

/// The field name in serde's "missing field `x`" / "unknown field `x`, expected …" messages.
fn quoted_field<'m>(message: &'m str, prefix: &str) -> Option<&'m str> {
    let rest = message.strip_prefix(prefix)?;
    let end = rest.find('`')?;
    Some(&rest[..end])
}

fn get_mut<'v>(value: &'v mut Value, path: &[Step]) -> Option<&'v mut Value> {
    let mut cur = value;
    for s in path {
        cur = match s {
            Step::Key(k) => cur.as_object_mut()?.get_mut(k)?,
            Step::Index(i) => cur.as_array_mut()?.get_mut(*i)?,
        };
    }
    Some(cur)
}

/// Values tried, in order, in place of a missing required field: one of them has the type
/// of every required field the manifest has (names, numbers, axis strings, column triples,
/// the IMU format, tables, lists).
fn placeholders() -> [Value; 7] {
    [
        Value::String("x".into()),
        serde_json::json!(1.0),
        serde_json::json!(["x", "y", "z"]),
        Value::String("raw".into()),
        serde_json::json!({}),
        serde_json::json!([]),
        Value::Bool(true),
    ]
}

/// Deserialize `value` as `T`, reporting every schema problem (field path prefixed with
/// `prefix`, which may be empty) into `problems`. Returns `T` only when there were none.
pub(crate) fn deserialize_reporting_all<T: DeserializeOwned>(
    file: &str,
    prefix: &str,
    mut value: Value,
    problems: &mut Problems,
) -> Option<T> {
    // Paths already reported (or replaced by a placeholder): errors at or below them follow
    // from an earlier problem.
    let mut settled: BTreeSet<Vec<Step>> = BTreeSet::new();
    let mut failed = false;
    let full = |path: &[Step]| {
        let p = render(path);
        match (prefix.is_empty(), p.is_empty()) {
            (true, _) => p,
            (false, true) => prefix.to_string(),
            (false, false) if p.starts_with('[') => format!("{prefix}{p}"),
            (false, false) => format!("{prefix}.{p}"),
        }
    };
    for _ in 0..MAX_ROUNDS {
        let error = match serde_path_to_error::deserialize::<_, T>(value.clone()) {
            Ok(t) => return (!failed).then_some(t),
            Err(e) => e,
        };
        failed = true;
        let mut path = Vec::new();
        for s in error.path().iter() {
            match s {
                Segment::Map { key } => path.push(Step::Key(key.clone())),
                Segment::Seq { index } => path.push(Step::Index(*index)),
                Segment::Enum { .. } | Segment::Unknown => {}
            }
        }
        let message = error.inner().to_string();
        let follows = |p: &[Step], settled: &BTreeSet<Vec<Step>>| (0..=p.len()).any(|n| settled.contains(&p[..n]));
        if let Some(missing) = quoted_field(&message, "missing field `") {
            let mut at = path.clone();
            at.push(Step::Key(missing.to_string()));
            if !follows(&at, &settled) {
                problems.field(file, &full(&at), "missing required field");
            }
            settled.insert(at.clone());
            if !fill_placeholder::<T>(&mut value, &path, missing) {
                return None;
            }
            continue;
        }
        // An unknown key or a value of the wrong type: take it out and go on.
        let mut at = path.clone();
        let mut shown = message.clone();
        if let Some(unknown) = quoted_field(&message, "unknown field `") {
            if at.last() != Some(&Step::Key(unknown.to_string())) {
                at.push(Step::Key(unknown.to_string()));
            }
            shown = message.replacen(&format!("unknown field `{unknown}`"), "unknown field", 1);
        }
        if !follows(&at, &settled) {
            problems.field(file, &full(&at), shown);
        }
        // Only a table entry can be taken out without renumbering a list.
        while matches!(at.last(), Some(Step::Index(_))) {
            at.pop();
        }
        let Some(Step::Key(key)) = at.pop() else {
            return None;
        };
        get_mut(&mut value, &at).and_then(Value::as_object_mut).and_then(|obj| obj.remove(&key))?;
        at.push(Step::Key(key));
        settled.insert(at);
    }
    None
}

/// Put a placeholder for the missing field `name` into the table at `path`: the first
/// candidate after which the error is no longer about that field.
fn fill_placeholder<T: DeserializeOwned>(value: &mut Value, path: &[Step], name: &str) -> bool {
    for candidate in placeholders() {
        let Some(obj) = get_mut(value, path).and_then(Value::as_object_mut) else {
            return false;
        };
        obj.insert(name.to_string(), candidate);
        let still_about_it = match serde_path_to_error::deserialize::<_, T>(value.clone()) {
            Ok(_) => false,
            Err(e) => {
                let p: Vec<Step> = e
                    .path()
                    .iter()
                    .filter_map(|s| match s {
                        Segment::Map { key } => Some(Step::Key(key.clone())),
                        Segment::Seq { index } => Some(Step::Index(*index)),
                        _ => None,
                    })
                    .collect();
                let msg = e.inner().to_string();
                let mut at = path.to_vec();
                at.push(Step::Key(name.to_string()));
                (p == path && quoted_field(&msg, "missing field `") == Some(name)) || p == at
            }
        };
        if !still_about_it {
            return true;
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Inner {
        a: f64,
        b: String,
        #[serde(default)]
        c: Option<u32>,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Outer {
        name: String,
        inner: Inner,
        list: Vec<Inner>,
    }

    #[test]
    fn every_problem_of_every_table_is_reported_once() {
        let v = serde_json::json!({
            "name": 3,
            "inner": {"a": "no", "c": -1, "typo": 1},
            "list": [{"a": 1.0, "b": "ok"}, {"a": 1.0, "b": 2}],
            "extra": true,
        });
        let mut problems = Problems::new();
        let parsed: Option<Outer> = deserialize_reporting_all("m.toml", "", v, &mut problems);
        assert!(parsed.is_none());
        let mut got: Vec<(String, String)> = problems
            .into_vec()
            .into_iter()
            .map(|p| (p.location.field.unwrap_or_default(), p.message.split(',').next().unwrap().to_string()))
            .collect();
        got.sort();
        let want = [
            ("extra", "unknown field"),
            ("inner.a", "invalid type: string \"no\""),
            ("inner.b", "missing required field"),
            ("inner.c", "invalid value: integer `-1`"),
            ("inner.typo", "unknown field"),
            ("list[1].b", "invalid type: integer `2`"),
            ("name", "invalid type: integer `3`"),
        ];
        assert_eq!(got, want.map(|(a, b)| (a.to_string(), b.to_string())));
    }

    #[test]
    fn a_missing_table_is_one_problem() {
        let v = serde_json::json!({"name": "n", "list": []});
        let mut problems = Problems::new();
        let parsed: Option<Outer> = deserialize_reporting_all("m.toml", "", v, &mut problems);
        assert!(parsed.is_none());
        let v = problems.into_vec();
        assert_eq!(v.len(), 1, "{v:?}");
        assert_eq!(v[0].location.field.as_deref(), Some("inner"));
        assert_eq!(v[0].message, "missing required field");
    }

    #[test]
    fn a_valid_value_deserializes() {
        let v = serde_json::json!({"name": "n", "inner": {"a": 1.0, "b": "x"}, "list": []});
        let mut problems = Problems::new();
        let parsed: Option<Outer> = deserialize_reporting_all("m.toml", "", v, &mut problems);
        assert!(parsed.is_some() && problems.is_empty());
    }
}
