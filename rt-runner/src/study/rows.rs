//! A study's rows and their CSV, written and read with the `csv` crate: a field that
//! needs quoting (a comma, a quote, a line break) is quoted, and a shard is read by its
//! header, so its columns may come in any order (`study merge`).
//!
//! Floats are written in Rust's shortest round-trip form (`{}`), not serde's, so the
//! bytes of today's studies, which need no quoting, stay those of the hand-written CSV.

use std::num::{ParseFloatError, ParseIntError};

/// One case's row.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Case index.
    pub case: usize,
    /// Factor values.
    pub values: Vec<f64>,
    /// `ok`, `diverged` (a failure: no figures count), or `invalid: …`.
    pub status: String,
    /// Passive metrics.
    pub passive: Vec<f64>,
    /// Active metrics.
    pub active: Vec<f64>,
}

/// Why a study CSV (a row, or a shard's header) could not be read.
#[derive(Debug, thiserror::Error)]
pub enum CsvError {
    /// A row with another number of fields than the header.
    #[error("{found} columns, expected {want}: {line}")]
    Columns {
        /// Fields in the row.
        found: usize,
        /// Fields the study has.
        want: usize,
        /// The row, its fields joined by commas.
        line: String,
    },
    /// A metric or factor field that is not a number.
    #[error("`{text}`: {source}")]
    Number {
        /// The field.
        text: String,
        /// The parse error.
        source: ParseFloatError,
    },
    /// A `case` field that is not a case index.
    #[error("case `{text}`: {source}")]
    Case {
        /// The field.
        text: String,
        /// The parse error.
        source: ParseIntError,
    },
    /// The header lacks a column of the study.
    #[error("the column header has no `{0}` column")]
    MissingColumn(String),
    /// The header has a column the study does not.
    #[error("the column header has a column `{0}` the study does not have")]
    UnexpectedColumn(String),
    /// The header names a column twice.
    #[error("the column header has `{0}` twice")]
    DuplicateColumn(String),
    /// Malformed CSV (e.g. an unterminated quote), or a read error.
    #[error("{0}")]
    Csv(#[from] csv::Error),
    /// An error in the row at `line` of the file.
    #[error("line {line}: {source}")]
    Line {
        /// Line of the file (from 1).
        line: u64,
        /// What was wrong with it.
        source: Box<CsvError>,
    },
}

/// Where each of a study's columns is in a CSV: `positions[j]` is the field of the
/// study's column `j` (case, factors, status, passive and active metrics,
/// improvement).
#[derive(Debug, Clone)]
struct Layout {
    positions: Vec<usize>,
    factors: usize,
    metrics: usize,
}

impl Layout {
    /// The study's own column order.
    fn in_order(factors: usize, metrics: usize) -> Self {
        Self {
            positions: (0..Self::width(factors, metrics)).collect(),
            factors,
            metrics,
        }
    }

    fn width(factors: usize, metrics: usize) -> usize {
        1 + factors + 1 + 2 * metrics + 1
    }

    /// The layout of a CSV whose header is `header`, for a study whose columns are
    /// `columns`: every column there exactly once, in any order.
    fn from_header(
        columns: &[String],
        factors: usize,
        metrics: usize,
        header: &csv::StringRecord,
    ) -> Result<Self, CsvError> {
        let mut positions = vec![usize::MAX; columns.len()];
        for (at, name) in header.iter().enumerate() {
            let j = columns
                .iter()
                .position(|c| c == name)
                .ok_or_else(|| CsvError::UnexpectedColumn(name.to_string()))?;
            if positions[j] != usize::MAX {
                return Err(CsvError::DuplicateColumn(name.to_string()));
            }
            positions[j] = at;
        }
        if let Some(j) = positions.iter().position(|&p| p == usize::MAX) {
            return Err(CsvError::MissingColumn(columns[j].clone()));
        }
        Ok(Self {
            positions,
            factors,
            metrics,
        })
    }

    /// The row in `rec`.
    fn row(&self, rec: &csv::StringRecord) -> Result<Row, CsvError> {
        let want = self.positions.len();
        if rec.len() != want {
            return Err(CsvError::Columns {
                found: rec.len(),
                want,
                line: rec.iter().collect::<Vec<_>>().join(","),
            });
        }
        let field = |j: usize| &rec[self.positions[j]];
        let nums = |r: std::ops::Range<usize>| {
            r.map(|j| {
                let text = field(j);
                text.parse::<f64>().map_err(|source| CsvError::Number {
                    text: text.to_string(),
                    source,
                })
            })
            .collect::<Result<Vec<_>, _>>()
        };
        let (f, m) = (self.factors, self.metrics);
        Ok(Row {
            case: field(0).parse().map_err(|source| CsvError::Case {
                text: field(0).to_string(),
                source,
            })?,
            values: nums(1..1 + f)?,
            status: field(1 + f).to_string(),
            passive: nums(2 + f..2 + f + m)?,
            active: nums(2 + f + m..2 + f + 2 * m)?,
        })
    }
}

impl Row {
    /// RMS improvement over passive, % (NaN unless ok; needs `rms_acc_mps2` kept first).
    pub fn improvement_pct(&self) -> f64 {
        if self.status != "ok" {
            return f64::NAN;
        }
        (1.0 - self.active[0] / self.passive[0]) * 100.0
    }

    /// The fields, in the study's column order.
    fn fields(&self) -> Vec<String> {
        let mut f = Vec::with_capacity(3 + self.values.len() + 2 * self.passive.len());
        f.push(self.case.to_string());
        f.extend(self.values.iter().map(f64::to_string));
        f.push(self.status.clone());
        f.extend(self.passive.iter().chain(&self.active).map(f64::to_string));
        f.push(self.improvement_pct().to_string());
        f
    }

    /// The CSV line, without its line break.
    pub fn to_csv(&self) -> String {
        let mut w = csv::Writer::from_writer(Vec::new());
        // Writing to memory cannot fail.
        let _ = w.write_record(self.fields());
        let bytes = w.into_inner().unwrap_or_default();
        let mut s = String::from_utf8(bytes).unwrap_or_default();
        s.truncate(s.trim_end_matches('\n').len());
        s
    }

    /// Parses a line written by [`Self::to_csv`] for a study of `factors` factors and
    /// `metrics` kept metrics.
    pub fn from_csv(line: &str, factors: usize, metrics: usize) -> Result<Self, CsvError> {
        let mut r = csv::ReaderBuilder::new()
            .has_headers(false)
            .flexible(true)
            .from_reader(line.as_bytes());
        let rec = r.records().next().transpose()?.unwrap_or_default();
        Layout::in_order(factors, metrics).row(&rec)
    }
}

/// Writes `columns` as the header, then one line per row.
pub fn write_csv(
    w: &mut dyn std::io::Write,
    columns: &[String],
    rows: &[Row],
) -> std::io::Result<()> {
    let mut w = csv::Writer::from_writer(w);
    w.write_record(columns)?;
    for r in rows {
        w.write_record(r.fields())?;
    }
    w.flush()
}

/// Reads the rows of `text`, a CSV with a header line, for a study of `columns`
/// (`factors` factors, `metrics` kept metrics), by the header: the columns may come in
/// any order, and one missing, extra or doubled is refused by name. A row's error is a
/// [`CsvError::Line`] with its line in the file, `text` starting at line
/// `first_line`.
pub fn read_csv(
    text: &str,
    columns: &[String],
    factors: usize,
    metrics: usize,
    first_line: u64,
) -> Result<Vec<Row>, CsvError> {
    let mut r = csv::ReaderBuilder::new()
        .flexible(true)
        .from_reader(text.as_bytes());
    let layout = Layout::from_header(columns, factors, metrics, r.headers()?)?;
    let mut rows = Vec::new();
    for rec in r.records() {
        let at = |line: u64, source: CsvError| CsvError::Line {
            line: line + first_line - 1,
            source: Box::new(source),
        };
        let rec = rec.map_err(|e| {
            let line = e.position().map_or(0, csv::Position::line);
            at(line, e.into())
        })?;
        let line = rec.position().map_or(0, csv::Position::line);
        rows.push(layout.row(&rec).map_err(|e| at(line, e))?);
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(status: &str) -> Row {
        Row {
            case: 3,
            values: [0.1 + 0.2, 740.0].into(),
            status: status.into(),
            passive: vec![0.677_123_456_789_012_3, 1e-17],
            active: vec![0.6, f64::NAN],
        }
    }

    fn columns() -> Vec<String> {
        [
            "case",
            "a.x",
            "b.y",
            "status",
            "passive_m1",
            "passive_m2",
            "active_m1",
            "active_m2",
            "improvement_pct",
        ]
        .map(String::from)
        .into()
    }

    #[test]
    fn rows_round_trip_through_csv_bit_for_bit() {
        let r = row("ok");
        let line = r.to_csv();
        // A row that needs no quoting is its fields joined by commas, as before the
        // `csv` crate wrote them.
        let v = |x: f64| x.to_string();
        let plain = [
            "3".into(),
            v(r.values[0]),
            v(r.values[1]),
            "ok".into(),
            v(r.passive[0]),
            v(r.passive[1]),
            v(r.active[0]),
            v(r.active[1]),
            v(r.improvement_pct()),
        ]
        .join(",");
        assert_eq!(line, plain);
        let back = Row::from_csv(&line, 2, 2).unwrap();
        assert_eq!(back.to_csv(), line);
        assert_eq!(back.passive[0].to_bits(), r.passive[0].to_bits());
    }

    /// A status with a comma, a quote and a line break is quoted, and reads back whole.
    #[test]
    fn a_field_with_a_comma_or_a_quote_round_trips() {
        let r = row("invalid: `x` = \"a, b\"\nsecond line");
        let line = r.to_csv();
        assert!(
            line.contains("\"invalid: `x` = \"\"a, b\"\"\nsecond line\""),
            "{line}"
        );
        assert_eq!(Row::from_csv(&line, 2, 2).unwrap().status, r.status);
        let mut text = Vec::new();
        write_csv(&mut text, &columns(), &[r.clone(), row("ok")]).unwrap();
        let back = read_csv(std::str::from_utf8(&text).unwrap(), &columns(), 2, 2, 1).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[0].status, r.status);
        assert_eq!(back[1].to_csv(), row("ok").to_csv());
    }

    /// Columns are found by name: a shard with its columns in another order reads to
    /// the same rows.
    #[test]
    fn reordered_columns_read_by_header() {
        let cols = columns();
        let mut text = Vec::new();
        write_csv(&mut text, &cols, &[row("ok")]).unwrap();
        let text = String::from_utf8(text).unwrap();
        // Reverse every line's fields (no field here is quoted).
        let reversed: String = text
            .lines()
            .map(|l| l.split(',').rev().collect::<Vec<_>>().join(",") + "\n")
            .collect();
        assert!(
            reversed.starts_with("improvement_pct,active_m2"),
            "{reversed}"
        );
        let back = read_csv(&reversed, &cols, 2, 2, 1).unwrap();
        assert_eq!(back[0].to_csv(), row("ok").to_csv());
    }

    #[test]
    fn a_missing_extra_or_doubled_column_is_refused_by_name() {
        let cols = columns();
        let body = "\n3,0.3,740,ok,1,2,3,4,5\n";
        let missing = "case,a.x,b.y,status,passive_m1,passive_m2,active_m1,improvement_pct";
        let e = read_csv(&format!("{missing}{body}"), &cols, 2, 2, 1).unwrap_err();
        assert!(
            matches!(&e, CsvError::MissingColumn(c) if c == "active_m2"),
            "{e}"
        );
        assert_eq!(e.to_string(), "the column header has no `active_m2` column");
        let extra = format!("{},c.z", cols.join(","));
        let e = read_csv(&format!("{extra}{body}"), &cols, 2, 2, 1).unwrap_err();
        assert!(
            matches!(&e, CsvError::UnexpectedColumn(c) if c == "c.z"),
            "{e}"
        );
        let doubled = cols.join(",").replace("b.y", "a.x");
        let e = read_csv(&format!("{doubled}{body}"), &cols, 2, 2, 1).unwrap_err();
        assert!(
            matches!(&e, CsvError::DuplicateColumn(c) if c == "a.x"),
            "{e}"
        );
    }

    /// A bad row names its line in the file.
    #[test]
    fn a_bad_row_names_its_line() {
        let cols = columns();
        let text = format!(
            "{}\n3,0.3,740,ok,1,2,3,4,5\n4,0.3,x,ok,1,2,3,4,5\n",
            cols.join(",")
        );
        let e = read_csv(&text, &cols, 2, 2, 2).unwrap_err();
        match &e {
            CsvError::Line { line, source } => {
                assert_eq!(*line, 4, "{e}");
                assert!(matches!(**source, CsvError::Number { .. }), "{e}");
            }
            _ => panic!("{e}"),
        }
        let e = read_csv(&format!("{}\n3,0.3\n", cols.join(",")), &cols, 2, 2, 1).unwrap_err();
        assert!(
            e.to_string().contains("2 columns, expected 9: 3,0.3"),
            "{e}"
        );
    }
}
