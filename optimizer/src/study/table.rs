//! Table 1 (SPEC §7): rows = segments, mean, accelerometer use; columns = method ×
//! calibration; cells = mean over the validations (SD kept beside).

use serde::{Deserialize, Serialize};

use super::result::ResultRow;
use crate::filters::FilterKind;

/// One column: a filter or baseline under one calibration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Column {
    pub method: String,
    pub calibration: String,
    /// The calibration's protocol group.
    pub group: String,
}

/// One cell: mean and SD over the evaluations.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Cell {
    pub mean: f64,
    pub sd: f64,
    /// The mean fraction of samples scored (those with a reference); 1 and left out of JSON
    /// without reference gaps.
    #[serde(default = "crate::metrics::one", skip_serializing_if = "crate::metrics::is_one")]
    pub scored_fraction: f64,
}

impl Cell {
    const MISSING: Cell = Cell { mean: f64::NAN, sd: f64::NAN, scored_fraction: 1.0 };
}

/// One row: a segment, `mean`, or `accel use`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Row {
    pub label: String,
    pub cells: Vec<Cell>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Table1 {
    pub columns: Vec<Column>,
    /// RMSE rows (degrees): segments then `mean`; the last row is `accel use` (fraction).
    pub rows: Vec<Row>,
}

impl Table1 {
    /// Build from the aggregated results: the study's filters first, then the baselines.
    pub fn from_results(
        results: &[ResultRow],
        segments: &[String],
        calibrations: &[String],
        filters: &[FilterKind],
        groups: &[(String, String)],
    ) -> Self {
        let mut methods: Vec<String> = filters.iter().map(|f| f.name().to_string()).collect();
        methods.extend(crate::filters::Baseline::ALL.iter().map(|b| b.name().to_string()));
        let group_of = |c: &str| groups.iter().find(|(n, _)| n == c).map(|(_, g)| g.clone()).unwrap_or_default();
        let columns: Vec<Column> = methods
            .iter()
            .flat_map(|m| calibrations.iter().map(move |c| (m.clone(), c.clone())))
            .map(|(method, calibration)| Column { group: group_of(&calibration), method, calibration })
            .collect();
        let find = |col: &Column, seg: &str| {
            results.iter().find(|r| r.filter == col.method && r.calibration == col.calibration && r.segment == seg)
        };
        let mut rows: Vec<Row> = segments
            .iter()
            .map(String::as_str)
            .chain(std::iter::once("mean"))
            .map(|seg| Row {
                label: seg.to_string(),
                cells: columns
                    .iter()
                    .map(|col| {
                        find(col, seg).map_or(Cell::MISSING, |r| Cell {
                            mean: r.rmse_deg_mean,
                            sd: r.rmse_deg_sd,
                            scored_fraction: r.scored_fraction_mean,
                        })
                    })
                    .collect(),
            })
            .collect();
        rows.push(Row {
            label: "accel use".into(),
            cells: columns
                .iter()
                .map(|col| {
                    find(col, "mean").map_or(Cell::MISSING, |r| Cell {
                        mean: r.accel_fraction_mean,
                        sd: 0.0,
                        scored_fraction: 1.0,
                    })
                })
                .collect(),
        });
        Self { columns, rows }
    }

    /// A plain-text rendering, one block per group of methods so lines stay readable.
    pub fn to_text(&self) -> String {
        let mut out = String::new();
        let methods: Vec<&str> = {
            let mut m: Vec<&str> = Vec::new();
            for c in &self.columns {
                if !m.contains(&c.method.as_str()) {
                    m.push(&c.method);
                }
            }
            m
        };
        let kalman: Vec<&str> = methods
            .iter()
            .copied()
            .filter(|m| {
                [
                    "local",
                    "matricial",
                    "markovian",
                    "soft",
                    "lp-local",
                    "local-rts",
                    "matricial-rts",
                    "soft-rts",
                    "lp-local-rts",
                ]
                .contains(m)
            })
            .collect();
        let peers: Vec<&str> = methods.iter().copied().filter(|m| !kalman.contains(m)).collect();
        for (title, block) in [("Kalman filters", kalman), ("Peer and baselines", peers)] {
            if block.is_empty() {
                continue;
            }
            let cols: Vec<usize> =
                (0..self.columns.len()).filter(|&i| block.contains(&self.columns[i].method.as_str())).collect();
            out.push_str(&format!(
                "{title} — RMSE (deg), mean over validations; last row: fraction of steps using the accelerometer\n"
            ));
            let width = 8;
            let label_w = self.rows.iter().map(|r| r.label.len()).max().unwrap_or(5).max(9);
            // Header line 1: method names, spanning their calibrations.
            let mut h1 = format!("{:label_w$}", "");
            let mut h2 = format!("{:label_w$}", "");
            let mut i = 0;
            while i < cols.len() {
                let m = &self.columns[cols[i]].method;
                let span = cols[i..].iter().take_while(|&&c| &self.columns[c].method == m).count();
                h1.push_str(&format!(" {:^w$}", m, w = span * (width + 1) - 1));
                i += span;
            }
            for &c in &cols {
                h2.push_str(&format!(" {:>width$}", self.columns[c].calibration));
            }
            out.push_str(&h1);
            out.push('\n');
            out.push_str(&h2);
            out.push('\n');
            for row in &self.rows {
                let mut line = format!("{:label_w$}", row.label);
                for &c in &cols {
                    let v = row.cells[c].mean;
                    line.push_str(&format!(
                        " {:>width$}",
                        if v.is_nan() { "-".to_string() } else { format!("{v:.2}") }
                    ));
                }
                out.push_str(&line);
                out.push('\n');
            }
            out.push('\n');
        }
        // Reference gaps: say how much of each segment was scored (the same for every column,
        // since it depends on the reference and the windows only).
        let partial: Vec<String> = self
            .rows
            .iter()
            .filter_map(|r| r.cells.first().filter(|c| c.scored_fraction < 1.0).map(|c| (r, c)))
            .map(|(r, c)| format!("{} {:.1}%", r.label, 100.0 * c.scored_fraction))
            .collect();
        if !partial.is_empty() {
            out.push_str(&format!(
                "Reference gaps: RMSE over the samples with a reference only; scored: {}\n",
                partial.join(", ")
            ));
        }
        out
    }
}
