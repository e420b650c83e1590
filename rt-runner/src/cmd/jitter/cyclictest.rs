//! cyclictest's `-h` histogram as it prints it, and the picture of ours over it.
//!
//! `cyclictest -q -h N` prints one line per microsecond bucket, `BUCKET COUNT…` with one
//! count column per thread (tab separated from the second on), then `# Total:`, `# Min
//! Latencies:`, `# Avg Latencies:`, `# Max Latencies:` and `# Histogram Overflows:`, one
//! column per thread. `# Total` counts the wakes inside the histogram only; the overflows
//! (wakes of N µs or more) come on top. Several threads are summed: our loop is one thread.

use crate::plot::{Chart, Series, VLine};

/// A parsed cyclictest `-h` histogram, threads summed.
#[derive(Debug, Clone, PartialEq)]
pub struct CyclictestHistogram {
    /// Threads (count columns) in the file.
    pub threads: usize,
    /// Wakes per whole microsecond of latency, from 0 µs.
    pub counts: Vec<u64>,
    /// Wakes at or beyond the histogram's range, all threads.
    pub overflows: u64,
    /// Smallest latency of any thread, µs.
    pub min_us: u64,
    /// Largest latency of any thread, µs (exact, also for overflows).
    pub max_us: u64,
}

impl CyclictestHistogram {
    /// Every wake: inside the histogram plus the overflows.
    pub fn cycles(&self) -> u64 {
        self.counts.iter().sum::<u64>() + self.overflows
    }

    /// The latency below which a fraction `q` of the wakes fall, µs, cyclictest's way:
    /// the first bucket where the running count reaches ⌈q·cycles⌉; beyond the histogram,
    /// the max.
    pub fn percentile_us(&self, q: f64) -> u64 {
        percentile(&self.counts, self.cycles(), self.max_us, q)
    }
}

fn percentile(counts: &[u64], cycles: u64, max_us: u64, q: f64) -> u64 {
    let need = (q * cycles as f64).ceil() as u64;
    let mut seen = 0;
    for (us, &c) in counts.iter().enumerate() {
        seen += c;
        if seen >= need.max(1) {
            return us as u64;
        }
    }
    max_us
}

/// Why a cyclictest `-h` output could not be read; the message names the line (from 1)
/// and what was expected there.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CyclictestError {
    /// A summary line (`# Max Latencies:` …) with a cell that is not a whole number.
    #[error("line {line}: `{key}` expected one whole number per thread, got `{got}`")]
    Column {
        /// Line number.
        line: usize,
        /// The summary key, e.g. `# Max Latencies:`.
        key: &'static str,
        /// The cell.
        got: String,
    },
    /// A histogram row that is not `<µs> <count>…`.
    #[error(
        "line {line}: expected a histogram row `<latency µs> <count per thread>…`, got `{got}`"
    )]
    Row {
        /// Line number.
        line: usize,
        /// The row.
        got: String,
    },
    /// A histogram row with another number of count columns than the rows before.
    #[error("line {line}: expected {expected} count column(s) like the rows before, got {got}")]
    RowColumns {
        /// Line number.
        line: usize,
        /// Columns expected.
        expected: usize,
        /// Columns found.
        got: usize,
    },
    /// A bucket out of sequence.
    #[error(
        "line {line}: expected bucket {expected} (buckets are consecutive from 0 µs), got {got}"
    )]
    Bucket {
        /// Line number.
        line: usize,
        /// The next bucket.
        expected: usize,
        /// The bucket found.
        got: usize,
    },
    /// No histogram at all.
    #[error(
        "no histogram: expected cyclictest's `-h N` output (a `# Histogram` line and \
         `<µs> <count>` rows); was it run with -h?"
    )]
    NoHistogram,
    /// A summary line is missing, e.g. `Max Latencies`.
    #[error("no `# {0}:` line (the file is cut short?)")]
    Missing(&'static str),
    /// A summary line with another number of columns than the histogram has threads.
    #[error("`# {what}:` has {got} column(s) for {threads} thread(s) in the histogram")]
    SummaryColumns {
        /// The summary, e.g. `Max Latencies`.
        what: &'static str,
        /// Columns found.
        got: usize,
        /// Threads in the histogram.
        threads: usize,
    },
}

fn columns(line: &str, key: &'static str, lineno: usize) -> Result<Vec<u64>, CyclictestError> {
    line[key.len()..]
        .split_whitespace()
        .map(|t| {
            t.parse::<u64>().map_err(|_| CyclictestError::Column {
                line: lineno,
                key,
                got: t.to_string(),
            })
        })
        .collect()
}

/// Parses cyclictest's `-h` output (its stdout, as printed; the `T:` lines of a run
/// without `-q` are ignored). Errors name the line and what was expected.
pub fn parse(text: &str) -> Result<CyclictestHistogram, CyclictestError> {
    let mut counts: Vec<u64> = Vec::new();
    let mut threads = 0usize;
    let (mut overflows, mut min, mut max, mut saw_hist) = (None, None, None, false);
    for (i, line) in text.lines().enumerate() {
        let lineno = i + 1;
        let line = line.trim_end();
        if let Some(rest) = line.strip_prefix('#') {
            let rest = rest.trim_start();
            let full = format!("# {rest}");
            if rest.starts_with("Histogram Overflows:") {
                overflows = Some(columns(&full, "# Histogram Overflows:", lineno)?);
            } else if rest.starts_with("Min Latencies:") {
                min = Some(columns(&full, "# Min Latencies:", lineno)?);
            } else if rest.starts_with("Max Latencies:") {
                max = Some(columns(&full, "# Max Latencies:", lineno)?);
            } else if rest.starts_with("Histogram") && !rest.contains(':') {
                saw_hist = true;
            }
            continue;
        }
        if line.is_empty() || line.starts_with("T:") || !saw_hist {
            continue;
        }
        let mut it = line.split_whitespace();
        let bucket = it.next().and_then(|t| t.parse::<usize>().ok());
        let cells: Result<Vec<u64>, _> = it.map(str::parse::<u64>).collect();
        let (Some(bucket), Ok(cells)) = (bucket, cells) else {
            return Err(CyclictestError::Row {
                line: lineno,
                got: line.to_string(),
            });
        };
        if cells.is_empty() || (threads != 0 && cells.len() != threads) {
            return Err(CyclictestError::RowColumns {
                line: lineno,
                expected: threads.max(1),
                got: cells.len(),
            });
        }
        threads = cells.len();
        if bucket != counts.len() {
            return Err(CyclictestError::Bucket {
                line: lineno,
                expected: counts.len(),
                got: bucket,
            });
        }
        counts.push(cells.iter().sum());
    }
    if !saw_hist || counts.is_empty() {
        return Err(CyclictestError::NoHistogram);
    }
    let max = max.ok_or(CyclictestError::Missing("Max Latencies"))?;
    let min = min.ok_or(CyclictestError::Missing("Min Latencies"))?;
    let overflows = overflows.ok_or(CyclictestError::Missing("Histogram Overflows"))?;
    for (what, v) in [("Max Latencies", &max), ("Histogram Overflows", &overflows)] {
        if v.len() != threads {
            return Err(CyclictestError::SummaryColumns {
                what,
                got: v.len(),
                threads,
            });
        }
    }
    Ok(CyclictestHistogram {
        threads,
        counts,
        overflows: overflows.iter().sum(),
        min_us: min.iter().copied().min().unwrap_or(0),
        max_us: max.iter().copied().max().unwrap_or(0),
    })
}

/// Our latency samples as cyclictest counts them: whole microseconds, truncated, into
/// `buckets` buckets from 0 µs with the rest as overflows (negative latencies count as 0).
pub fn bucket_ours(hist_us: &[(u64, u64)], buckets: usize) -> (Vec<u64>, u64) {
    let mut counts = vec![0u64; buckets];
    let mut over = 0;
    for &(us, n) in hist_us {
        match counts.get_mut(us as usize) {
            Some(c) => *c += n,
            None => over += n,
        }
    }
    (counts, over)
}

fn steps(counts: &[u64]) -> (Vec<f64>, Vec<f64>) {
    let (mut x, mut y) = (Vec::new(), Vec::new());
    for (i, &c) in counts.iter().enumerate() {
        x.push(i as f64);
        y.push(c as f64);
        x.push(i as f64 + 1.0);
        y.push(c as f64);
    }
    (x, y)
}

/// The overlay: both histograms as steps on a log count axis, each with its p50, p99 and
/// max marked.
pub fn overlay_chart(
    ours: &[u64],
    ours_over: u64,
    ours_max_us: u64,
    ct: &CyclictestHistogram,
) -> Chart {
    let ours_cycles = ours.iter().sum::<u64>() + ours_over;
    let mut c = Chart {
        id: "jitter-vs-cyclictest".into(),
        title: format!(
            "Wake-up latency: rt-runner jitter ({ours_cycles} wakes) vs cyclictest ({} wakes, {} thread(s))",
            ct.cycles(),
            ct.threads
        ),
        x_label: "latency, µs (whole µs, truncated as cyclictest does)".into(),
        y_label: "wakes (log)".into(),
        log_y: true,
        ..Default::default()
    };
    let (x, y) = steps(ours);
    c.series.push(Series {
        label: "rt-runner jitter".into(),
        x,
        y,
        color: "#c0392b",
        dashed: false,
    });
    let (x, y) = steps(&ct.counts);
    c.series.push(Series {
        label: "cyclictest -h".into(),
        x,
        y,
        color: "#1f5fa8",
        dashed: true,
    });
    let range = ct.counts.len() as u64;
    for (who, color, p50, p99, max) in [
        (
            "rt-runner",
            "#c0392b",
            percentile(ours, ours_cycles, ours_max_us, 0.5),
            percentile(ours, ours_cycles, ours_max_us, 0.99),
            ours_max_us,
        ),
        (
            "cyclictest",
            "#1f5fa8",
            ct.percentile_us(0.5),
            ct.percentile_us(0.99),
            ct.max_us,
        ),
    ] {
        for (what, v) in [("p50", p50), ("p99", p99), ("max", max)] {
            // A max beyond the histogram is drawn at its edge, labelled with its value.
            c.vlines.push(VLine {
                label: format!("{who} {what} {v} µs"),
                x: v.min(range) as f64,
                color,
            });
        }
    }
    // Up to the larger max (cyclictest's -h range is often far wider than any wake).
    let upper = ((ours_max_us.max(ct.max_us) as f64) * 1.05 + 1.0).min(range as f64);
    c.x_range = Some((0.0, upper));
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `cyclictest -m -p 80 -i 1000 -l 500 -q -h 60` on this VM (rt-tests 2.40).
    const ONE: &str = include_str!("../../../tests/data/cyclictest-h-1thread.txt");
    /// `cyclictest -m -p 80 -i 1000 -l 200 -q -t 2 -h 30`: tab-separated thread columns,
    /// overflows, and the overflow cycle lists.
    const TWO: &str = include_str!("../../../tests/data/cyclictest-h-2threads.txt");

    #[test]
    fn parses_a_real_one_thread_histogram() {
        let h = parse(ONE).unwrap();
        assert_eq!(h.threads, 1);
        assert_eq!(h.counts.len(), 60);
        assert_eq!(h.cycles(), 500, "# Total 500 plus 0 overflows");
        assert_eq!((h.min_us, h.max_us, h.overflows), (7, 27, 0));
        let first = h.counts.iter().position(|&c| c > 0).unwrap() as u64;
        assert_eq!(first, h.min_us, "the lowest non-empty bucket is the min");
        let p50 = h.percentile_us(0.5);
        assert!((h.min_us..=h.max_us).contains(&p50));
    }

    #[test]
    fn sums_threads_and_counts_overflows_above_every_bucket() {
        let h = parse(TWO).unwrap();
        assert_eq!(h.threads, 2);
        assert_eq!(h.counts.len(), 30);
        // # Total: 197 150 in the histogram, # Histogram Overflows: 3 50.
        assert_eq!(h.counts.iter().sum::<u64>(), 197 + 150);
        assert_eq!(h.overflows, 53);
        assert_eq!(h.cycles(), 400, "-l 200 per thread");
        assert_eq!(h.counts[7], 10 + 16);
        assert_eq!(h.max_us, 508);
        // 53 of 400 wakes are ≥ 30 µs, so p99 is beyond the histogram: the max.
        assert_eq!(h.percentile_us(0.99), 508);
    }

    #[test]
    fn bad_input_names_the_line_and_what_was_expected() {
        let e = parse("# Histogram\n000000 000001\n000002 000001\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 3") && e.contains("bucket 1"), "{e}");
        let e = parse("# Histogram\n000000 abc\n").unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("histogram row"), "{e}");
        let e = parse("T: 0 ( 1) P:80 I:1000 C: 10 Min: 1 Act: 2 Avg: 2 Max: 3\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("-h"), "{e}");
        let cut = &ONE[..ONE.find("# Max").unwrap()];
        assert!(parse(cut)
            .unwrap_err()
            .to_string()
            .contains("no `# Max Latencies:` line"));
    }

    #[test]
    fn the_overlay_draws_both_histograms_and_their_markers() {
        let h = parse(ONE).unwrap();
        let (ours, over) = bucket_ours(&[(5, 10), (6, 80), (9, 9), (75, 1)], h.counts.len());
        assert_eq!((ours[6], over), (80, 1));
        let svg = overlay_chart(&ours, over, 75, &h).to_svg();
        assert_eq!(svg.matches(r#"class="data""#).count(), 2);
        assert!(svg.contains("cyclictest max 27 µs") && svg.contains("rt-runner max 75 µs"));
        assert!(
            svg.contains("rt-runner p50 6 µs"),
            "90 of 100 wakes at or below 6 µs"
        );
    }
}
