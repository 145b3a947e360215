//! Reading a long-format CSV table (one row per observation) into an [`RmDesign`].
//!
//! The caller names the columns: one holds the subject label, one per within-subjects factor
//! holds that factor's level, one holds the measured value; other columns are ignored.
//! Subjects and each factor's levels are ordered by their first appearance in the file, so
//! the output follows the table rather than an alphabetical sort.
//!
//! The whole table is checked before it is rejected, and every problem is reported with its
//! row (the file's line, the header being line 1) and column.

use std::collections::HashMap;
use std::io::Read;
use std::path::Path;

use super::design::{BadValues, LongEntry, RmDesign, build_from_entries};
use super::error::{InvalidTable, TableProblem};

/// Which columns of a long-format table hold what.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LongColumns {
    pub subject: String,
    pub factors: Vec<String>,
    pub value: String,
}

/// Read a long-format CSV file (see [`read_long_csv`]).
pub fn read_long_csv_path(path: &Path, columns: &LongColumns) -> Result<RmDesign, InvalidTable> {
    let file = std::fs::File::open(path)
        .map_err(|e| TableProblem::Unreadable { message: format!("cannot open {}: {e}", path.display()) })?;
    read_long_csv(file, columns)
}

/// Read a long-format CSV table with a header row. Fields are trimmed of surrounding spaces.
pub fn read_long_csv<R: Read>(reader: R, columns: &LongColumns) -> Result<RmDesign, InvalidTable> {
    let mut problems = role_conflicts(columns);
    if columns.factors.is_empty() {
        problems.push(TableProblem::NoFactors);
    }
    let mut csv_reader = csv::ReaderBuilder::new().trim(csv::Trim::All).from_reader(reader);
    let header = match csv_reader.headers() {
        Ok(h) => h.clone(),
        Err(e) => {
            problems.push(TableProblem::Unreadable { message: e.to_string() });
            return Err(InvalidTable { problems });
        }
    };

    let header_list = if header.is_empty() {
        "no columns".to_string()
    } else {
        header.iter().map(|h| format!("{h:?}")).collect::<Vec<_>>().join(", ")
    };
    let wanted = std::iter::once((&columns.subject, "the subject column"))
        .chain(columns.factors.iter().map(|f| (f, "a factor column")))
        .chain(std::iter::once((&columns.value, "the value column")));
    let mut positions: HashMap<&str, usize> = HashMap::new();
    let mut any_missing = false;
    for (name, role) in wanted {
        let mut found = header.iter().enumerate().filter(|(_, h)| h == name).map(|(i, _)| i);
        match (found.next(), found.next()) {
            (None, _) => {
                any_missing = true;
                problems.push(TableProblem::MissingColumn {
                    column: name.clone(),
                    role: role.to_string(),
                    header: header_list.clone(),
                });
            }
            (Some(i), second) => {
                if second.is_some() && !positions.contains_key(name.as_str()) {
                    problems.push(TableProblem::DuplicateHeader { column: name.clone() });
                }
                positions.insert(name.as_str(), i);
            }
        }
    }
    if any_missing || !problems.is_empty() {
        return Err(InvalidTable { problems });
    }

    let subject_at = positions[columns.subject.as_str()];
    let factor_at: Vec<usize> = columns.factors.iter().map(|f| positions[f.as_str()]).collect();
    let value_at = positions[columns.value.as_str()];

    // (row, subject, levels, value) of every readable record.
    let mut records: Vec<(usize, String, Vec<String>, Option<f64>)> = Vec::new();
    let mut not_numbers = BadValues::default();
    let mut not_finite = BadValues::default();
    for (i, result) in csv_reader.records().enumerate() {
        let record = match result {
            Ok(r) => r,
            Err(e) => {
                // Records are numbered from the line after the header when the reader gives no position.
                let row = e.position().map_or(i + 2, |p| p.line() as usize);
                problems.push(TableProblem::MalformedRow { row, message: e.to_string() });
                continue;
            }
        };
        let row = record.position().map_or(i + 2, |p| p.line() as usize);
        let field = |at: usize| record.get(at).unwrap_or("").to_string();
        let text = field(value_at);
        let value = match text.parse::<f64>() {
            Ok(v) if v.is_finite() => Some(v),
            Ok(_) => {
                not_finite.add(row, text);
                None
            }
            Err(_) => {
                not_numbers.add(row, text);
                None
            }
        };
        records.push((row, field(subject_at), factor_at.iter().map(|&at| field(at)).collect(), value));
    }
    problems.extend(not_numbers.into_problem(&columns.value, false));
    problems.extend(not_finite.into_problem(&columns.value, true));

    let entries: Vec<LongEntry<'_>> = records
        .iter()
        .map(|(row, subject, levels, value)| LongEntry { row: *row, subject, levels, value: *value })
        .collect();
    build_from_entries(&columns.factors, &entries, &columns.subject, problems)
}

/// Problems of a column being asked to play two roles (subject and factor, a factor twice…).
fn role_conflicts(columns: &LongColumns) -> Vec<TableProblem> {
    let mut roles: Vec<(&str, Vec<&str>)> = Vec::new();
    let named = std::iter::once((columns.subject.as_str(), "subject"))
        .chain(columns.factors.iter().map(|f| (f.as_str(), "factor")))
        .chain(std::iter::once((columns.value.as_str(), "value")));
    for (name, role) in named {
        match roles.iter_mut().find(|(n, _)| *n == name) {
            Some((_, r)) => r.push(role),
            None => roles.push((name, vec![role])),
        }
    }
    roles
        .into_iter()
        .filter(|(_, r)| r.len() > 1)
        .map(|(name, r)| TableProblem::ColumnRoleConflict { column: name.to_string(), roles: r.join(", ") })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn columns(factors: &[&str]) -> LongColumns {
        LongColumns {
            subject: "subject".into(),
            factors: factors.iter().map(|f| f.to_string()).collect(),
            value: "rmse".into(),
        }
    }

    #[test]
    fn reads_a_table_in_first_appearance_order() {
        let csv = "subject,filter,rmse,comment\n\
                   s1,matricial,1.5,x\n\
                   s1,local,2.0,\n\
                   s2,local,2.5,\n\
                   s2, matricial ,1.0,\n";
        let d = read_long_csv(csv.as_bytes(), &columns(&["filter"])).unwrap();
        assert_eq!(d.factors()[0].levels, ["matricial", "local"]);
        assert_eq!(d.subjects(), ["s1", "s2"]);
        assert_eq!(d.data().as_slice(), &[1.5, 1.0, 2.0, 2.5]); // column-major
    }

    #[test]
    fn reports_missing_columns_and_conflicts() {
        let csv = "subject,filter,value\ns1,a,1\n";
        let err = read_long_csv(csv.as_bytes(), &columns(&["filter", "segment"])).unwrap_err();
        let text = err.to_string();
        assert!(text.contains("column \"segment\" (a factor column) is not in the header"), "{text}");
        assert!(text.contains("column \"rmse\" (the value column)"), "{text}");
        let mut c = columns(&["subject"]);
        c.value = "filter".into();
        let err = read_long_csv(csv.as_bytes(), &c).unwrap_err();
        assert!(err.to_string().contains("column \"subject\" is named for more than one role (subject, factor)"));
    }

    #[test]
    fn reports_bad_values_by_row_and_column() {
        let csv = "subject,filter,rmse\ns1,a,1\ns1,b,abc\ns2,a,inf\ns2,b,\ns3,a,1\n";
        let err = read_long_csv(csv.as_bytes(), &columns(&["filter"])).unwrap_err();
        let text = err.to_string();
        assert!(text.contains("column \"rmse\": value is not a number: row 3 \"abc\", row 5 \"\""), "{text}");
        assert!(text.contains("column \"rmse\": value is not finite: row 4 \"inf\""), "{text}");
        assert!(text.contains("subject \"s3\" lacks 1 of 2 cells: (filter=b)"), "{text}");
        assert_eq!(err.problems.len(), 3, "{text}");
    }

    #[test]
    fn reports_malformed_rows() {
        let csv = "subject,filter,rmse\ns1,a,1\ns1,b\ns2,a,1\ns2,b,2\n";
        let err = read_long_csv(csv.as_bytes(), &columns(&["filter"])).unwrap_err();
        assert!(err.to_string().starts_with("row 3:"), "{err}");
    }
}
