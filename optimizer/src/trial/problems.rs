//! Problems found in a trial or calibration, each saying where and what was expected.
//!
//! Import collects every problem instead of stopping at the first, the way a compiler's
//! parser returns a tree and all its errors. Repeated problems of one kind in one column are
//! folded into one entry that lists the first few rows and counts the rest, so a column of
//! text does not produce thousands of lines.

use std::collections::BTreeMap;
use std::fmt;

use serde::{Deserialize, Serialize};

/// Where a problem is: a file, and optionally a row (1-based, counting the header as row 1
/// as a spreadsheet does), a column, or a manifest/calibration field path.
#[derive(Clone, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Location {
    pub file: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub column: Option<String>,
    /// Rows the problem occurs on (the first few) — empty when it is not about rows.
    #[serde(skip_serializing_if = "Vec::is_empty", default)]
    pub rows: Vec<usize>,
    /// How many further rows have the same problem.
    #[serde(skip_serializing_if = "is_zero", default)]
    pub more_rows: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// One problem: where, and what was found versus expected.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Problem {
    #[serde(flatten)]
    pub location: Location,
    pub message: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let l = &self.location;
        write!(f, "{}", l.file)?;
        if let Some(field) = &l.field {
            write!(f, ", field {field}")?;
        }
        match l.rows.as_slice() {
            [] => {}
            [r] if l.more_rows == 0 => write!(f, ", row {r}")?,
            rows => {
                let list: Vec<String> = rows.iter().map(|r| r.to_string()).collect();
                write!(f, ", rows {}", list.join(", "))?;
                if l.more_rows > 0 {
                    write!(f, " and {} more", l.more_rows)?;
                }
            }
        }
        if let Some(c) = &l.column {
            write!(f, ", column {c:?}")?;
        }
        write!(f, ": {}", self.message)
    }
}

/// How many rows of one repeated problem are listed before the rest are only counted.
const LISTED_ROWS: usize = 5;

/// An accumulator of problems, folding per-row repeats.
#[derive(Debug, Default)]
pub struct Problems {
    items: Vec<Problem>,
    /// (file, column, message) → index into `items`, for folding row problems.
    row_index: BTreeMap<(String, String, String), usize>,
}

impl Problems {
    pub fn new() -> Self {
        Self::default()
    }

    /// A problem about a whole file.
    pub fn file(&mut self, file: &str, message: impl Into<String>) {
        self.push(Location { file: file.into(), ..Default::default() }, message);
    }

    /// A problem about a field of a manifest or calibration file.
    pub fn field(&mut self, file: &str, field: &str, message: impl Into<String>) {
        self.push(Location { file: file.into(), field: Some(field.into()), ..Default::default() }, message);
    }

    /// A problem about a whole column.
    pub fn column(&mut self, file: &str, column: &str, message: impl Into<String>) {
        self.push(Location { file: file.into(), column: Some(column.into()), ..Default::default() }, message);
    }

    /// A problem in a row (1-based, header = row 1) of a column; repeats are folded. Messages
    /// that differ only in what was found (`expected a number, found "x"` / `… "y"`) fold
    /// together, keeping the first message.
    pub fn cell(&mut self, file: &str, column: &str, row: usize, message: impl Into<String>) {
        let message = message.into();
        let kind = message.split(", found").next().unwrap_or(&message).to_string();
        let key = (file.to_string(), column.to_string(), kind);
        if let Some(&i) = self.row_index.get(&key) {
            let loc = &mut self.items[i].location;
            if loc.rows.len() < LISTED_ROWS {
                loc.rows.push(row);
            } else {
                loc.more_rows += 1;
            }
            return;
        }
        self.row_index.insert(key, self.items.len());
        self.items.push(Problem {
            location: Location {
                file: file.into(),
                column: Some(column.into()),
                rows: vec![row],
                ..Default::default()
            },
            message,
        });
    }

    /// A problem in a row that is not about one column.
    pub fn row(&mut self, file: &str, row: usize, message: impl Into<String>) {
        let message = message.into();
        let key = (file.to_string(), String::new(), message.clone());
        if let Some(&i) = self.row_index.get(&key) {
            let loc = &mut self.items[i].location;
            if loc.rows.len() < LISTED_ROWS {
                loc.rows.push(row);
            } else {
                loc.more_rows += 1;
            }
            return;
        }
        self.row_index.insert(key, self.items.len());
        self.items
            .push(Problem { location: Location { file: file.into(), rows: vec![row], ..Default::default() }, message });
    }

    pub fn push(&mut self, location: Location, message: impl Into<String>) {
        self.items.push(Problem { location, message: message.into() });
    }

    pub fn extend(&mut self, other: impl IntoIterator<Item = Problem>) {
        self.items.extend(other);
    }

    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    pub fn len(&self) -> usize {
        self.items.len()
    }

    pub fn into_vec(self) -> Vec<Problem> {
        self.items
    }
}

/// The error import returns: every problem found.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, thiserror::Error)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[error("the trial has {} problem(s); first: {}", problems.len(), problems.first().map(|p| p.to_string()).unwrap_or_default())]
pub struct InvalidTrial {
    pub problems: Vec<Problem>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repeated_cell_problems_fold() {
        let mut p = Problems::new();
        for row in 2..20 {
            p.cell("imu.csv", "trunk_acc_x", row, "expected a number, found text");
        }
        p.cell("imu.csv", "trunk_acc_y", 4, "expected a number, found text");
        let v = p.into_vec();
        assert_eq!(v.len(), 2);
        assert_eq!(v[0].location.rows, vec![2, 3, 4, 5, 6]);
        assert_eq!(v[0].location.more_rows, 13);
        assert_eq!(
            v[0].to_string(),
            "imu.csv, rows 2, 3, 4, 5, 6 and 13 more, column \"trunk_acc_x\": expected a number, found text"
        );
        assert_eq!(v[1].to_string(), "imu.csv, row 4, column \"trunk_acc_y\": expected a number, found text");
    }
}
