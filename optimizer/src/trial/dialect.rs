//! Reading a CSV file in the lab's own dialect (SPEC §3, real exports): delimiter, decimal
//! separator, comment prefix, preamble lines and header row, as the manifest's `csv` table
//! describes them ([`CsvDialect`]). The csv crate does the splitting and quoting; this
//! module only drops the lines the dialect says are not data and keeps each record's line
//! number in the *original* file, so problems point at the line a user sees in an editor.

use std::collections::BTreeSet;

use super::manifest::CsvDialect;
use super::problems::Problems;

/// A CSV file split into named columns of cells, before any number is parsed.
pub(crate) struct RawCsv {
    pub headers: Vec<String>,
    /// Records of exactly `headers.len()` cells, each with its 1-based line in the file.
    pub records: Vec<(usize, Vec<String>)>,
}

/// Problems with the dialect itself (reported under `field`, e.g. `imu.csv`).
pub(crate) fn check_dialect(manifest_file: &str, field: &str, d: &CsvDialect, problems: &mut Problems) {
    if !d.delimiter.is_ascii() || matches!(d.delimiter, '"' | '\n' | '\r') {
        problems.field(
            manifest_file,
            &format!("{field}.delimiter"),
            format!("expected one ASCII character other than a quote or line break, found {:?}", d.delimiter),
        );
    }
    if !matches!(d.decimal, '.' | ',') {
        problems.field(
            manifest_file,
            &format!("{field}.decimal"),
            format!("expected \".\" or \",\", found {:?}", d.decimal),
        );
    } else if d.decimal == d.delimiter {
        problems.field(
            manifest_file,
            &format!("{field}.decimal"),
            format!("the decimal separator {:?} is also the delimiter; set delimiter (e.g. \";\")", d.decimal),
        );
    }
    if d.comment.as_deref().is_some_and(|c| c.trim().is_empty()) {
        problems.field(
            manifest_file,
            &format!("{field}.comment"),
            "expected a non-empty prefix such as \"//\" or \"#\"",
        );
    }
    match (&d.column_names, d.header) {
        (Some(_), true) => problems.field(
            manifest_file,
            &format!("{field}.column_names"),
            "the file has a header row (header = true) naming its columns, so column_names would be ignored; set header = false or leave column_names out",
        ),
        (None, false) => problems.field(
            manifest_file,
            &format!("{field}.column_names"),
            "a file without a header row (header = false) needs column_names",
        ),
        _ => {}
    }
}

/// Split `bytes` per the dialect. Structural problems (ragged rows, a missing or duplicated
/// header) are reported; `None` when no table could be made.
pub(crate) fn read_csv(file: &str, bytes: &[u8], d: &CsvDialect, problems: &mut Problems) -> Option<RawCsv> {
    let Ok(text) = std::str::from_utf8(bytes) else {
        problems.file(file, "expected UTF-8 text");
        return None;
    };
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    // Keep the data lines and remember where each came from.
    let mut kept = String::with_capacity(text.len());
    let mut origin: Vec<usize> = Vec::new();
    let mut total_lines = 0;
    for (i, line) in text.lines().enumerate() {
        total_lines = i + 1;
        if i < d.skip_lines {
            continue;
        }
        if let Some(prefix) = &d.comment
            && line.trim_start().starts_with(prefix.as_str())
        {
            continue;
        }
        if line.trim().is_empty() {
            continue;
        }
        kept.push_str(line);
        kept.push('\n');
        origin.push(i + 1);
    }
    if d.skip_lines > 0 && d.skip_lines >= total_lines {
        problems.file(file, format!("csv.skip_lines = {} skips the whole file ({total_lines} lines)", d.skip_lines));
        return None;
    }
    let delimiter = if d.delimiter.is_ascii() { d.delimiter as u8 } else { b',' };
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(csv::Trim::All)
        .delimiter(delimiter)
        .from_reader(kept.as_bytes());
    let line_of = |pos: Option<&csv::Position>| {
        pos.and_then(|p| origin.get((p.line() as usize).saturating_sub(1)).copied()).unwrap_or(0)
    };
    let mut records = reader.records();
    let headers: Vec<String> = if d.header {
        match records.next() {
            Some(Ok(h)) => h.iter().map(str::to_string).collect(),
            Some(Err(e)) => {
                problems.file(file, format!("cannot read the CSV header: {e}"));
                return None;
            }
            None => {
                problems.file(file, "expected a header row naming the columns, found no data lines");
                return None;
            }
        }
    } else {
        d.column_names.clone().unwrap_or_default()
    };
    if headers.is_empty() || headers.iter().all(String::is_empty) {
        problems.file(file, "expected a header row naming the columns");
        return None;
    }
    let mut seen = BTreeSet::new();
    let mut bad_header = false;
    for h in &headers {
        if h.is_empty() {
            problems.file(file, "a column has an empty name in the header row");
            bad_header = true;
        } else if !seen.insert(h.clone()) {
            problems.column(file, h, "the column name appears twice in the header row");
            bad_header = true;
        }
    }
    if bad_header {
        return None;
    }
    let mut out = Vec::new();
    for rec in records {
        match rec {
            Ok(r) => {
                let line = line_of(r.position());
                if r.len() != headers.len() {
                    problems.row(
                        file,
                        line,
                        format!("expected {} fields (as in the header), found {}", headers.len(), r.len()),
                    );
                    continue;
                }
                out.push((line, r.iter().map(str::to_string).collect()));
            }
            Err(e) => {
                problems.row(file, line_of(e.position()), format!("cannot read the row: {e}"));
            }
        }
    }
    Some(RawCsv { headers, records: out })
}

/// A cell in the dialect's decimal notation, in Rust's (`1,5` → `1.5` for decimal commas).
pub(crate) fn normalise_decimal<'c>(cell: &'c str, d: &CsvDialect) -> std::borrow::Cow<'c, str> {
    if d.decimal == ',' && cell.contains(',') { cell.replace(',', ".").into() } else { cell.into() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn preamble_comments_semicolons_and_decimal_commas() {
        let d = CsvDialect {
            delimiter: ';',
            decimal: ',',
            comment: Some("//".into()),
            skip_lines: 1,
            ..Default::default()
        };
        let text = "MT Manager export\n// Sample rate: 100 Hz\nt;a\n0,00;1,5\n// note\n0,01;-2,25\n";
        let mut p = Problems::new();
        let csv = read_csv("x.csv", text.as_bytes(), &d, &mut p).unwrap();
        assert!(p.is_empty());
        assert_eq!(csv.headers, ["t", "a"]);
        let lines: Vec<usize> = csv.records.iter().map(|r| r.0).collect();
        assert_eq!(lines, [4, 6]);
        let a: Vec<f64> = csv.records.iter().map(|r| normalise_decimal(&r.1[1], &d).parse().unwrap()).collect();
        assert_eq!(a, [1.5, -2.25]);
    }

    #[test]
    fn a_ragged_row_is_reported_on_its_line_in_the_file() {
        let d = CsvDialect { comment: Some("#".into()), ..Default::default() };
        let text = "# c\nt,a\n0,1\n# c\n1,2,3\n";
        let mut p = Problems::new();
        read_csv("x.csv", text.as_bytes(), &d, &mut p).unwrap();
        let v = p.into_vec();
        assert_eq!(v.len(), 1);
        assert_eq!(v[0].to_string(), "x.csv, row 5: expected 2 fields (as in the header), found 3");
    }

    #[test]
    fn a_file_without_header_takes_the_manifest_names() {
        let d = CsvDialect { header: false, column_names: Some(vec!["t".into(), "a".into()]), ..Default::default() };
        let mut p = Problems::new();
        let csv = read_csv("x.csv", b"0,1\n1,2\n", &d, &mut p).unwrap();
        assert_eq!(csv.headers, ["t", "a"]);
        assert_eq!(csv.records.len(), 2);
    }
}
