//! Problems found in a trial or calibration, each saying where and what was expected.
//!
//! Import collects every problem instead of stopping at the first, the way a compiler's
//! parser returns a tree and all its errors. Repeated problems of one kind in one column are
//! folded into one entry that lists the first few rows and counts the rest, so a column of
//! text does not produce thousands of lines. The list itself is bounded too: at most
//! [`MAX_LISTED_PROBLEMS`] entries, each with its text and names cut to a few hundred
//! characters, and one last entry counting what was left out — a file with 200,000 bad
//! columns gives a short answer, not tens of megabytes.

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

/// At most this many problems are listed; the rest are counted in a last entry.
pub const MAX_LISTED_PROBLEMS: usize = 100;

/// A message longer than this many characters is cut (it quotes the user's data).
const MAX_MESSAGE_CHARS: usize = 600;

/// A file, field or column name longer than this many characters is cut.
const MAX_NAME_CHARS: usize = 120;

/// `s` cut to `max` characters, with an ellipsis when cut.
pub(crate) fn cut(s: &str, max: usize) -> String {
    if s.chars().count() > max { s.chars().take(max).collect::<String>() + "…" } else { s.to_string() }
}

/// A list of names for a message: the first `shown`, then how many more.
pub(crate) fn name_list(names: &[String], shown: usize) -> String {
    let listed: Vec<String> = names.iter().take(shown).map(|n| cut(n, MAX_NAME_CHARS)).collect();
    match names.len().saturating_sub(shown) {
        0 => listed.join(", "),
        more => format!("{} and {more} more", listed.join(", ")),
    }
}

/// An accumulator of problems, folding per-row repeats.
#[derive(Debug, Default)]
pub struct Problems {
    items: Vec<Problem>,
    /// (file, column, message) → index into `items`, for folding row problems.
    row_index: BTreeMap<(String, String, String), usize>,
    /// Problems found beyond [`MAX_LISTED_PROBLEMS`], only counted.
    unlisted: usize,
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
        if self.items.len() >= MAX_LISTED_PROBLEMS {
            self.unlisted += 1;
            return;
        }
        self.row_index.insert(key, self.items.len());
        self.push(
            Location { file: file.into(), column: Some(column.into()), rows: vec![row], ..Default::default() },
            message,
        );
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
        if self.items.len() >= MAX_LISTED_PROBLEMS {
            self.unlisted += 1;
            return;
        }
        self.row_index.insert(key, self.items.len());
        self.push(Location { file: file.into(), rows: vec![row], ..Default::default() }, message);
    }

    /// Add a problem (names and text cut to a bounded length), or only count it once
    /// [`MAX_LISTED_PROBLEMS`] are listed.
    pub fn push(&mut self, mut location: Location, message: impl Into<String>) {
        if self.items.len() >= MAX_LISTED_PROBLEMS {
            self.unlisted += 1;
            return;
        }
        location.file = cut(&location.file, MAX_NAME_CHARS);
        location.field = location.field.map(|f| cut(&f, MAX_NAME_CHARS));
        location.column = location.column.map(|c| cut(&c, MAX_NAME_CHARS));
        self.items.push(Problem { location, message: cut(&message.into(), MAX_MESSAGE_CHARS) });
    }

    pub fn extend(&mut self, other: impl IntoIterator<Item = Problem>) {
        for p in other {
            self.push(p.location, p.message);
        }
    }

    pub fn is_empty(&self) -> bool {
        self.items.is_empty() && self.unlisted == 0
    }

    /// How many problems were found (listed or not).
    pub fn len(&self) -> usize {
        self.items.len() + self.unlisted
    }

    /// The listed problems, and when some were left out a last one saying how many.
    pub fn into_vec(mut self) -> Vec<Problem> {
        if self.unlisted > 0 {
            self.items.push(Problem {
                location: Location { file: "trial".into(), ..Default::default() },
                message: format!(
                    "{} more problem(s) not listed (at most {MAX_LISTED_PROBLEMS} are); fix the ones above and import again",
                    self.unlisted
                ),
            });
        }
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

    #[test]
    fn the_list_is_bounded_and_counts_what_it_leaves_out() {
        let mut p = Problems::new();
        let long = "c".repeat(10_000);
        for i in 0..5000 {
            p.column("wide.csv", &format!("{long}{i}"), format!("extra column {}", "x".repeat(5000)));
        }
        assert_eq!(p.len(), 5000);
        let v = p.into_vec();
        assert_eq!(v.len(), MAX_LISTED_PROBLEMS + 1);
        assert!(v[0].location.column.as_ref().unwrap().chars().count() <= MAX_NAME_CHARS + 1);
        assert!(v[0].message.chars().count() <= MAX_MESSAGE_CHARS + 1);
        assert_eq!(v[MAX_LISTED_PROBLEMS].message.split(' ').next(), Some("4900"));
        let bytes = serde_json::to_vec(&v).unwrap().len();
        assert!(bytes < 100_000, "{bytes} bytes");
    }
}
