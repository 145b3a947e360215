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

    /// The columns in two blocks, each in column order: the Kalman filters, then the
    /// complementary peers and the baselines (`("kalman", …)`, `("peers", …)`; an empty block
    /// is left out).
    pub fn blocks(&self) -> Vec<(&'static str, Vec<usize>)> {
        let is_kalman = |method: &str| method.parse::<FilterKind>().is_ok_and(FilterKind::is_kalman);
        let (kalman, peers): (Vec<usize>, Vec<usize>) =
            (0..self.columns.len()).partition(|&i| is_kalman(&self.columns[i].method));
        [("kalman", kalman), ("peers", peers)].into_iter().filter(|(_, b)| !b.is_empty()).collect()
    }

    /// With reference gaps, how much of each segment was scored (the same for every column:
    /// it depends on the reference and the windows only), e.g. `thigh 97.5%`.
    pub fn scored_fractions(&self) -> Vec<String> {
        self.rows
            .iter()
            .filter_map(|r| r.cells.first().filter(|c| c.scored_fraction < 1.0).map(|c| (r, c)))
            .map(|(r, c)| format!("{} {:.1}%", r.label, 100.0 * c.scored_fraction))
            .collect()
    }
}
