//! The command line's tables, sized to their content (comfy-table).

use comfy_table::presets::UTF8_BORDERS_ONLY;
use comfy_table::{Cell, CellAlignment, ContentArrangement, Table};
use optimizer::study::table::{Block, Table1};

/// A table with the CLI's look: borders only, columns as wide as their content.
pub fn table(header: Vec<Cell>) -> Table {
    let mut t = Table::new();
    t.load_preset(UTF8_BORDERS_ONLY).set_content_arrangement(ContentArrangement::Disabled).set_header(header);
    t
}

/// Table 1: one table per block of methods (Kalman filters; peers and baselines), a column
/// per method × calibration headed by both, a row per segment, the mean, and accelerometer use.
pub fn table1(t: &Table1) -> String {
    let mut out = String::new();
    for (block, columns) in t.blocks() {
        let title = match block {
            Block::Kalman => "Kalman filters",
            Block::Peers => "Peer and baselines",
        };
        out.push_str(&format!(
            "{title} — RMSE (deg), mean over validations; last row: fraction of steps using the accelerometer\n"
        ));
        let header = std::iter::once(Cell::new(""))
            .chain(columns.iter().map(|&c| {
                let col = &t.columns[c];
                Cell::new(format!("{}\n{}", col.method, col.calibration)).set_alignment(CellAlignment::Right)
            }))
            .collect();
        let mut table = table(header);
        for row in &t.rows {
            let cells = std::iter::once(Cell::new(&row.label)).chain(columns.iter().map(|&c| {
                let v = row.cells[c].mean;
                Cell::new(if v.is_nan() { "-".to_string() } else { format!("{v:.2}") })
                    .set_alignment(CellAlignment::Right)
            }));
            table.add_row(cells.collect::<Vec<_>>());
        }
        out.push_str(&table.to_string());
        out.push_str("\n\n");
    }
    let scored = t.scored_fractions();
    if !scored.is_empty() {
        out.push_str(&format!(
            "Reference gaps: RMSE over the samples with a reference only; scored: {}\n",
            scored.join(", ")
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use optimizer::study::table::{Cell as TCell, Column, Row};

    #[test]
    fn columns_fit_their_longest_entry() {
        let columns = vec![
            Column { method: "matricial-rts".into(), calibration: "a-long-calibration-name".into(), group: "g".into() },
            Column { method: "vqf".into(), calibration: "c".into(), group: "g".into() },
        ];
        let cell = |m| TCell { mean: m, sd: 0.0, scored_fraction: 1.0 };
        let rows = vec![
            Row { label: "a-very-long-segment".into(), cells: vec![cell(1.234), cell(f64::NAN)] },
            Row { label: "mean".into(), cells: vec![cell(12.5), cell(3.0)] },
        ];
        let text = table1(&Table1 { columns, rows });
        assert!(text.contains("Kalman filters") && text.contains("Peer and baselines"), "{text}");
        assert!(text.contains("a-long-calibration-name") && text.contains("a-very-long-segment"), "{text}");
        assert!(text.contains("1.23") && text.contains("12.50") && text.contains(" - "), "{text}");
        // Every line of a table is as wide as every other: nothing overflows its column.
        for block in text.split("\n\n").filter(|b| b.contains('│')) {
            let widths: Vec<usize> = block.lines().skip(1).map(|l| l.chars().count()).collect();
            assert!(widths.windows(2).all(|w| w[0] == w[1]), "{block}");
        }
    }
}
