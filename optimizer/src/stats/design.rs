//! The data of a fully within-subjects design: factors with their levels, subjects, and one
//! value per subject and cell.
//!
//! Cells are numbered in C order over the factors (the last factor varies fastest), which is
//! how the data matrix's columns are laid out and how every per-cell list in the results is
//! ordered. A design is built from a wide matrix ([`RmDesign::new`], [`RmDesign::from_wide`])
//! or from long-format rows held in memory ([`RmDesign::from_long`]); the CSV reader in
//! [`super::long_csv`] goes through the same long-format checks.

use std::collections::{BTreeMap, HashMap};

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::error::{InvalidTable, QUOTED_ROWS, StatsError, TableProblem};

/// A within-subjects factor and its level labels, in the order used for cells and output.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Factor {
    pub name: String,
    pub levels: Vec<String>,
}

impl Factor {
    pub fn new(name: impl Into<String>, levels: impl IntoIterator<Item = impl Into<String>>) -> Self {
        Self { name: name.into(), levels: levels.into_iter().map(Into::into).collect() }
    }

    /// A factor whose levels are labelled `1`, `2`, … `count`.
    pub fn numbered(name: impl Into<String>, count: usize) -> Self {
        Self::new(name, (1..=count).map(|i| i.to_string()))
    }
}

/// One observation of a long-format table: which subject, the level of every factor (in the
/// order of the factor names given alongside), and the measured value.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct LongRow {
    pub subject: String,
    pub levels: Vec<String>,
    pub value: f64,
}

impl LongRow {
    pub fn new(subject: impl Into<String>, levels: impl IntoIterator<Item = impl Into<String>>, value: f64) -> Self {
        Self { subject: subject.into(), levels: levels.into_iter().map(Into::into).collect(), value }
    }
}

/// A balanced, fully within-subjects design: every subject has exactly one value in every cell.
#[derive(Clone, Debug, PartialEq)]
pub struct RmDesign {
    factors: Vec<Factor>,
    subjects: Vec<String>,
    /// subjects × cells, cells in C order over `factors`.
    data: DMatrix<f64>,
}

impl RmDesign {
    /// A design from a `subjects × cells` matrix (cells in C order over `factors`).
    pub fn new(factors: Vec<Factor>, subjects: Vec<String>, data: DMatrix<f64>) -> Result<Self, StatsError> {
        check_factors(&factors)?;
        let expected_cells: usize = factors.iter().map(|f| f.levels.len()).product();
        if subjects.len() != data.nrows() {
            return Err(StatsError::SubjectCountMismatch { labels: subjects.len(), rows: data.nrows() });
        }
        let mut seen = HashMap::new();
        for s in &subjects {
            if seen.insert(s.as_str(), ()).is_some() {
                return Err(StatsError::DuplicateSubject { subject: s.clone() });
            }
        }
        if data.nrows() < 2 {
            return Err(StatsError::TooFewSubjects { found: data.nrows() });
        }
        if data.ncols() != expected_cells {
            return Err(StatsError::CellCountMismatch {
                subject: subjects[0].clone(),
                expected: expected_cells,
                found: data.ncols(),
            });
        }
        let design = Self { factors, subjects, data };
        for (i, row) in design.data.row_iter().enumerate() {
            if let Some((cell, &value)) = row.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(StatsError::NonFiniteValue {
                    subject: design.subjects[i].clone(),
                    cell: design.cell_label(cell),
                    value,
                });
            }
        }
        Ok(design)
    }

    /// A design from one row of values per subject (cells in C order over `factors`); the
    /// subjects are labelled `1`, `2`, … in row order.
    pub fn from_wide(factors: Vec<Factor>, rows: &[Vec<f64>]) -> Result<Self, StatsError> {
        check_factors(&factors)?;
        let expected_cells: usize = factors.iter().map(|f| f.levels.len()).product();
        for (i, row) in rows.iter().enumerate() {
            if row.len() != expected_cells {
                return Err(StatsError::CellCountMismatch {
                    subject: (i + 1).to_string(),
                    expected: expected_cells,
                    found: row.len(),
                });
            }
        }
        let subjects = (1..=rows.len()).map(|i| i.to_string()).collect();
        let data = DMatrix::from_fn(rows.len(), expected_cells, |i, j| rows[i][j]);
        Self::new(factors, subjects, data)
    }

    /// A design from long-format rows held in memory: `factor_names[k]` names the factor whose
    /// level each row gives in `levels[k]`.
    ///
    /// Subjects and the levels of each factor are ordered by first appearance in `rows`. Every
    /// problem is reported (see [`TableProblem`]; a row number is the position in `rows`,
    /// starting at 1): missing or duplicate cells, empty labels, non-finite values, factors
    /// with one level, fewer than two subjects.
    pub fn from_long(factor_names: &[impl AsRef<str>], rows: &[LongRow]) -> Result<Self, InvalidTable> {
        let names: Vec<String> = factor_names.iter().map(|n| n.as_ref().to_string()).collect();
        let mut problems = Vec::new();
        let mut seen = BTreeMap::new();
        for name in &names {
            if seen.insert(name.clone(), ()).is_some() {
                problems.push(TableProblem::ColumnRoleConflict {
                    column: name.clone(),
                    roles: "factor, factor".to_string(),
                });
            }
        }
        let mut non_finite = BadValues::default();
        let entries: Vec<LongEntry<'_>> = rows
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let value = if r.value.is_finite() {
                    Some(r.value)
                } else {
                    non_finite.add(i + 1, r.value.to_string());
                    None
                };
                LongEntry { row: i + 1, subject: &r.subject, levels: &r.levels, value }
            })
            .collect();
        if let Some(p) = non_finite.into_problem("value", true) {
            problems.push(p);
        }
        build_from_entries(&names, &entries, "subject", problems)
    }

    pub fn factors(&self) -> &[Factor] {
        &self.factors
    }

    pub fn subjects(&self) -> &[String] {
        &self.subjects
    }

    /// The `subjects × cells` data, cells in C order over the factors.
    pub fn data(&self) -> &DMatrix<f64> {
        &self.data
    }

    pub fn n_subjects(&self) -> usize {
        self.data.nrows()
    }

    pub fn n_cells(&self) -> usize {
        self.data.ncols()
    }

    /// The number of levels of each factor.
    pub fn level_counts(&self) -> Vec<usize> {
        self.factors.iter().map(|f| f.levels.len()).collect()
    }

    /// The position of the factor called `name`.
    pub fn factor_index(&self, name: &str) -> Result<usize, StatsError> {
        self.factors.iter().position(|f| f.name == name).ok_or_else(|| StatsError::UnknownFactor {
            name: name.to_string(),
            known: self.factors.iter().map(|f| format!("{:?}", f.name)).collect::<Vec<_>>().join(", "),
        })
    }

    /// The level index of each factor for cell number `cell`.
    pub fn cell_levels(&self, cell: usize) -> Vec<usize> {
        cell_multi_index(cell, &self.level_counts())
    }

    /// A readable name of a cell, e.g. `filter=local, calibration=cal1`.
    pub fn cell_label(&self, cell: usize) -> String {
        self.cell_levels(cell)
            .iter()
            .zip(&self.factors)
            .map(|(&l, f)| format!("{}={}", f.name, f.levels[l]))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

fn check_factors(factors: &[Factor]) -> Result<(), StatsError> {
    if factors.is_empty() {
        return Err(StatsError::NoFactors);
    }
    let mut names = HashMap::new();
    for f in factors {
        if names.insert(f.name.as_str(), ()).is_some() {
            return Err(StatsError::DuplicateFactor { name: f.name.clone() });
        }
        if f.levels.len() < 2 {
            return Err(StatsError::TooFewLevels { factor: f.name.clone(), levels: f.levels.len() });
        }
        let mut levels = HashMap::new();
        for l in &f.levels {
            if levels.insert(l.as_str(), ()).is_some() {
                return Err(StatsError::DuplicateLevel { factor: f.name.clone(), level: l.clone() });
            }
        }
    }
    Ok(())
}

/// The C-order multi-index (last factor fastest) of cell number `cell`.
pub(crate) fn cell_multi_index(mut cell: usize, level_counts: &[usize]) -> Vec<usize> {
    let mut index = vec![0; level_counts.len()];
    for (slot, &count) in index.iter_mut().zip(level_counts).rev() {
        *slot = cell % count;
        cell /= count;
    }
    index
}

/// The C-order cell number of a multi-index.
pub(crate) fn cell_number(index: &[usize], level_counts: &[usize]) -> usize {
    index.iter().zip(level_counts).fold(0, |acc, (&i, &count)| acc * count + i)
}

/// One long-format row as the builder sees it; `value` is `None` when the reader already
/// reported it as unusable (the cell still counts as present, so it is not also reported
/// as missing).
pub(crate) struct LongEntry<'a> {
    pub row: usize,
    pub subject: &'a str,
    pub levels: &'a [String],
    pub value: Option<f64>,
}

/// Offending values of one column, folded so a column of text gives one problem, not one per row.
#[derive(Default)]
pub(crate) struct BadValues {
    rows: Vec<(usize, String)>,
    more_rows: usize,
}

impl BadValues {
    pub fn add(&mut self, row: usize, text: String) {
        if self.rows.len() < QUOTED_ROWS {
            self.rows.push((row, text));
        } else {
            self.more_rows += 1;
        }
    }

    /// The folded problem, if any value was bad; `non_finite` picks the kind.
    pub fn into_problem(self, column: &str, non_finite: bool) -> Option<TableProblem> {
        if self.rows.is_empty() {
            return None;
        }
        let (column, rows, more_rows) = (column.to_string(), self.rows, self.more_rows);
        Some(if non_finite {
            TableProblem::NotFinite { column, rows, more_rows }
        } else {
            TableProblem::NotANumber { column, rows, more_rows }
        })
    }
}

/// Check long-format entries and build the design; `problems` holds what the caller already
/// found, and everything found here is added before failing.
pub(crate) fn build_from_entries(
    factor_names: &[String],
    entries: &[LongEntry<'_>],
    subject_column: &str,
    mut problems: Vec<TableProblem>,
) -> Result<RmDesign, InvalidTable> {
    if factor_names.is_empty() {
        problems.push(TableProblem::NoFactors);
        return Err(InvalidTable { problems });
    }
    let k = factor_names.len();
    let mut subjects: Vec<String> = Vec::new();
    let mut subject_index: HashMap<&str, usize> = HashMap::new();
    let mut levels: Vec<Vec<String>> = vec![Vec::new(); k];
    let mut level_index: Vec<HashMap<&str, usize>> = vec![HashMap::new(); k];
    // (subject, level indices) → (row, value) of the first row giving that cell.
    let mut cells: HashMap<(usize, Vec<usize>), (usize, Option<f64>)> = HashMap::new();
    let mut duplicates = Vec::new();

    for e in entries {
        if e.levels.len() != k {
            problems.push(TableProblem::LevelCountMismatch { row: e.row, expected: k, found: e.levels.len() });
            continue;
        }
        let mut usable = true;
        if e.subject.is_empty() {
            problems.push(TableProblem::EmptyLabel {
                row: e.row,
                column: subject_column.to_string(),
                expected: "the subject".to_string(),
            });
            usable = false;
        }
        for (name, level) in factor_names.iter().zip(e.levels) {
            if level.is_empty() {
                problems.push(TableProblem::EmptyLabel {
                    row: e.row,
                    column: name.clone(),
                    expected: "the factor level".to_string(),
                });
                usable = false;
            }
        }
        if !usable {
            continue;
        }
        let s = *subject_index.entry(e.subject).or_insert_with(|| {
            subjects.push(e.subject.to_string());
            subjects.len() - 1
        });
        let index: Vec<usize> = e
            .levels
            .iter()
            .enumerate()
            .map(|(f, level)| {
                *level_index[f].entry(level.as_str()).or_insert_with(|| {
                    levels[f].push(level.clone());
                    levels[f].len() - 1
                })
            })
            .collect();
        match cells.get(&(s, index.clone())) {
            Some(&(first_row, _)) => duplicates.push((s, index, first_row, e.row)),
            None => {
                cells.insert((s, index), (e.row, e.value));
            }
        }
    }

    let describe = |index: &[usize]| -> String {
        factor_names
            .iter()
            .zip(index)
            .enumerate()
            .map(|(f, (name, &l))| format!("{name}={}", levels[f][l]))
            .collect::<Vec<_>>()
            .join(", ")
    };
    for (s, index, first_row, row) in duplicates {
        problems.push(TableProblem::DuplicateCell {
            subject: subjects[s].clone(),
            cell: describe(&index),
            first_row,
            row,
        });
    }
    for (name, lv) in factor_names.iter().zip(&levels) {
        if lv.len() == 1 {
            problems.push(TableProblem::SingleLevel { factor: name.clone(), level: lv[0].clone() });
        }
    }
    if subjects.len() < 2 {
        problems.push(TableProblem::TooFewSubjects { found: subjects.len() });
    }
    let level_counts: Vec<usize> = levels.iter().map(Vec::len).collect();
    let total_cells: usize = level_counts.iter().product();
    if total_cells > 0 {
        for (s, subject) in subjects.iter().enumerate() {
            let missing: Vec<String> = (0..total_cells)
                .map(|c| cell_multi_index(c, &level_counts))
                .filter(|index| !cells.contains_key(&(s, index.clone())))
                .map(|index| describe(&index))
                .collect();
            if !missing.is_empty() {
                problems.push(TableProblem::MissingCells { subject: subject.clone(), missing, total_cells });
            }
        }
    }
    if !problems.is_empty() {
        return Err(InvalidTable { problems });
    }

    let mut data = DMatrix::zeros(subjects.len(), total_cells);
    for ((s, index), (_, value)) in &cells {
        // Every value is present here: an unusable one was reported, and we returned above.
        data[(*s, cell_number(index, &level_counts))] = value.unwrap_or(f64::NAN);
    }
    let factors = factor_names.iter().zip(levels).map(|(name, lv)| Factor { name: name.clone(), levels: lv }).collect();
    // The checks above cover everything `new` checks, so this cannot fail; should they ever
    // drift apart, the caller still gets a message rather than a panic.
    RmDesign::new(factors, subjects, data)
        .map_err(|e| InvalidTable { problems: vec![TableProblem::Unreadable { message: e.to_string() }] })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cell_numbering_is_c_order() {
        let counts = [2, 3, 2];
        assert_eq!(cell_multi_index(0, &counts), vec![0, 0, 0]);
        assert_eq!(cell_multi_index(1, &counts), vec![0, 0, 1]);
        assert_eq!(cell_multi_index(2, &counts), vec![0, 1, 0]);
        assert_eq!(cell_multi_index(11, &counts), vec![1, 2, 1]);
        for c in 0..12 {
            assert_eq!(cell_number(&cell_multi_index(c, &counts), &counts), c);
        }
    }

    #[test]
    fn long_rows_keep_first_appearance_order() {
        let rows = vec![
            LongRow::new("s2", ["pre"], 1.0),
            LongRow::new("s2", ["post"], 2.0),
            LongRow::new("s1", ["post"], 4.0),
            LongRow::new("s1", ["pre"], 3.0),
        ];
        let d = RmDesign::from_long(&["time"], &rows).unwrap();
        assert_eq!(d.subjects(), ["s2", "s1"]);
        assert_eq!(d.factors()[0].levels, ["pre", "post"]);
        assert_eq!(d.data()[(1, 0)], 3.0);
        assert_eq!(d.data()[(1, 1)], 4.0);
    }

    #[test]
    fn long_rows_report_every_problem() {
        let rows = vec![
            LongRow::new("s1", ["a", "x"], 1.0),
            LongRow::new("s1", ["a", "x"], 1.5),
            LongRow::new("s1", ["b", "x"], f64::NAN),
            LongRow::new("s2", ["a", "x"], 2.0),
            LongRow::new("", ["b", "x"], 2.0),
        ];
        let err = RmDesign::from_long(&["f", "g"], &rows).unwrap_err();
        let text = err.to_string();
        assert!(text.contains("row 3") && text.contains("not finite"), "{text}");
        assert!(text.contains("cell (f=a, g=x) twice, in rows 1 and 2"), "{text}");
        assert!(text.contains("row 5, column \"subject\""), "{text}");
        assert!(text.contains("factor \"g\" has only level \"x\""), "{text}");
        assert!(text.contains("subject \"s2\" lacks 1 of 2 cells: (f=b, g=x)"), "{text}");
    }

    #[test]
    fn wide_input_is_checked() {
        let f = vec![Factor::numbered("A", 2)];
        assert!(matches!(
            RmDesign::from_wide(f.clone(), &[vec![1.0, 2.0]]),
            Err(StatsError::TooFewSubjects { found: 1 })
        ));
        assert!(matches!(
            RmDesign::from_wide(f.clone(), &[vec![1.0, 2.0], vec![1.0]]),
            Err(StatsError::CellCountMismatch { expected: 2, found: 1, .. })
        ));
        let err = RmDesign::from_wide(f, &[vec![1.0, 2.0], vec![1.0, f64::INFINITY]]).unwrap_err();
        assert_eq!(err.to_string(), "subject \"2\", cell A=2: value inf is not finite");
        assert!(matches!(
            RmDesign::from_wide(vec![Factor::numbered("A", 1)], &[vec![1.0], vec![2.0]]),
            Err(StatsError::TooFewLevels { .. })
        ));
    }
}
