//! Errors of the statistics module: a design that cannot be analysed, or a long-format table
//! with problems.
//!
//! A table is checked completely before it is rejected, so [`InvalidTable`] carries every
//! [`TableProblem`] found, each naming the row, column, subject or cell it is about. Errors
//! about an in-memory design or a query against a result ([`StatsError`]) stop at the first.

use serde::Serialize;

/// Why a design, or a request against it, cannot be computed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum StatsError {
    #[error("a repeated-measures design needs at least one within-subjects factor")]
    NoFactors,
    #[error("factor {factor:?} has {levels} level(s); a within-subjects factor needs at least 2")]
    TooFewLevels { factor: String, levels: usize },
    #[error("factor name {name:?} is used twice")]
    DuplicateFactor { name: String },
    #[error("factor {factor:?} lists level {level:?} twice")]
    DuplicateLevel { factor: String, level: String },
    #[error("{found} subject(s); a repeated-measures ANOVA needs at least 2")]
    TooFewSubjects { found: usize },
    #[error("subject {subject:?} is listed twice")]
    DuplicateSubject { subject: String },
    #[error("{labels} subject label(s) for {rows} data row(s)")]
    SubjectCountMismatch { labels: usize, rows: usize },
    #[error("subject {subject:?} has {found} value(s); the design has {expected} cells")]
    CellCountMismatch { subject: String, expected: usize, found: usize },
    #[error("subject {subject:?}, cell {cell}: value {value} is not finite")]
    NonFiniteValue { subject: String, cell: String, value: f64 },
    #[error("no factor named {name:?}; the design has {known}")]
    UnknownFactor { name: String, known: String },
    #[error("simple comparisons of {factor:?} within levels of itself make no sense; name two different factors")]
    SameFactor { factor: String },
    #[error("confidence level {level} is not strictly between 0 and 1")]
    InvalidConfidenceLevel { level: f64 },
}

/// One problem of a long-format table.
///
/// Rows are 1-based. For a CSV file a row is the file's line, counting the header as line 1
/// (what a spreadsheet shows); for in-memory rows ([`crate::stats::LongRow`]) it is the
/// position in the slice, starting at 1.
#[derive(Clone, Debug, PartialEq, Serialize, thiserror::Error)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum TableProblem {
    #[error("the table cannot be read: {message}")]
    Unreadable { message: String },
    #[error("row {row}: {message}")]
    MalformedRow { row: usize, message: String },
    #[error("column {column:?} ({role}) is not in the header; the header has {header}")]
    MissingColumn { column: String, role: String, header: String },
    #[error("column {column:?} is named for more than one role ({roles})")]
    ColumnRoleConflict { column: String, roles: String },
    #[error("the header names column {column:?} more than once")]
    DuplicateHeader { column: String },
    #[error("no factor column given; name at least one within-subjects factor")]
    NoFactors,
    #[error("row {row}, column {column:?}: {expected} label is empty")]
    EmptyLabel { row: usize, column: String, expected: String },
    #[error("row {row}: {found} factor level(s) for {expected} factor(s)")]
    LevelCountMismatch { row: usize, expected: usize, found: usize },
    #[error("{}", describe_bad_values(.column, .rows, .more_rows, "is not a number"))]
    NotANumber { column: String, rows: Vec<(usize, String)>, more_rows: usize },
    #[error("{}", describe_bad_values(.column, .rows, .more_rows, "is not finite"))]
    NotFinite { column: String, rows: Vec<(usize, String)>, more_rows: usize },
    #[error("subject {subject:?} has cell ({cell}) twice, in rows {first_row} and {row}")]
    DuplicateCell { subject: String, cell: String, first_row: usize, row: usize },
    #[error(
        "unbalanced design: subject {subject:?} lacks {} of {total_cells} cells: {}",
        .missing.len(),
        .missing.iter().map(|c| format!("({c})")).collect::<Vec<_>>().join(", ")
    )]
    MissingCells { subject: String, missing: Vec<String>, total_cells: usize },
    #[error("factor {factor:?} has only level {level:?}; a within-subjects factor needs at least 2")]
    SingleLevel { factor: String, level: String },
    #[error("{found} subject(s) in the table; a repeated-measures ANOVA needs at least 2")]
    TooFewSubjects { found: usize },
}

/// How many offending rows of one column are quoted before the rest are only counted.
pub(crate) const QUOTED_ROWS: usize = 5;

fn describe_bad_values(column: &str, rows: &[(usize, String)], more_rows: &usize, what: &str) -> String {
    let quoted: Vec<String> = rows.iter().map(|(row, text)| format!("row {row} {text:?}")).collect();
    let mut s = format!("column {column:?}: value {what}: {}", quoted.join(", "));
    if *more_rows > 0 {
        s.push_str(&format!(" and {more_rows} more row(s)"));
    }
    s
}

/// A long-format table that cannot be turned into a design, with every problem found.
#[derive(Clone, Debug, PartialEq, Serialize, thiserror::Error)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[error("{}", .problems.iter().map(|p| p.to_string()).collect::<Vec<_>>().join("\n"))]
pub struct InvalidTable {
    pub problems: Vec<TableProblem>,
}

impl From<TableProblem> for InvalidTable {
    fn from(problem: TableProblem) -> Self {
        Self { problems: vec![problem] }
    }
}
