//! The committed paper figures (docs/figures/, `scripts/regen-figures.sh`) are current: the
//! matrix is run again with today's model and config, and each committed SVG must carry
//! the same data as the figure drawn now. Compared are the data, not pixels: the series
//! digest in each SVG's `<metadata>` (count, extremes, RMS, a 100-bin min/max envelope) and
//! the coordinates of every data path. A changed model or config, or a hand-edited figure,
//! fails here with the figure's name and what differs.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use rt_runner::config::BenchConfig;
use rt_runner::offline::run_matrix_traced;
use rt_runner::paper_figures::{self, PaperFigure};
use rt_runner::progress::Progress;
use serde_json::Value;

/// Relative tolerance on a digest number, of the series' largest magnitude: the digest
/// holds 6 significant digits, so identical arithmetic gives identical text and this only
/// absorbs a last-digit rounding flip.
const DIGEST_REL_TOL: f64 = 2e-5;

/// Tolerance on a path coordinate, px: paths are written to 0.1 px.
const PATH_TOL_PX: f64 = 0.15;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn current() -> (BenchConfig, Vec<PaperFigure>, String) {
    let cfg = BenchConfig::load(&root().join("bench-configs/paper-matrix.toml")).unwrap();
    let (results, traces) = run_matrix_traced(&cfg, None, true, &Progress::hidden()).unwrap();
    let figs = paper_figures::figures(&cfg, &results, &traces).unwrap();
    let html = paper_figures::summary_html(&cfg, &results, &figs);
    (cfg, figs, html)
}

fn unescape(s: &str) -> String {
    s.replace("&quot;", "\"")
        .replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&amp;", "&")
}

fn metadata(svg: &str) -> Result<Value, String> {
    let a = svg
        .find("<metadata>")
        .ok_or("no <metadata> series digest")?;
    let b = svg.find("</metadata>").ok_or("unterminated <metadata>")?;
    serde_json::from_str(&unescape(&svg[a + "<metadata>".len()..b]))
        .map_err(|e| format!("the <metadata> digest is not JSON: {e}"))
}

/// The numbers of every `class="data"` path, path by path.
fn data_paths(svg: &str) -> Vec<Vec<f64>> {
    let mut out = Vec::new();
    let mut rest = svg;
    while let Some(i) = rest.find(r#"class="data"#) {
        rest = &rest[i..];
        let Some(d) = rest.find(" d=\"") else { break };
        let tail = &rest[d + 4..];
        let end = tail.find('"').unwrap_or(tail.len());
        let nums = tail[..end]
            .split(|c: char| c.is_ascii_alphabetic() || c == ' ')
            .filter(|t| !t.is_empty())
            .filter_map(|t| t.parse::<f64>().ok())
            .collect();
        out.push(nums);
        rest = &tail[end..];
    }
    out
}

fn numbers(v: &Value, out: &mut Vec<f64>) {
    match v {
        Value::Number(n) => out.push(n.as_f64().unwrap_or(f64::NAN)),
        Value::Array(a) => a.iter().for_each(|x| numbers(x, out)),
        Value::Null => out.push(f64::NAN),
        _ => {}
    }
}

/// Compares a committed digest with the current one, series by series.
fn compare_digest(committed: &Value, now: &Value) -> Result<(), String> {
    let (a, b) = (&committed["series"], &now["series"]);
    let (a, b) = (
        a.as_array().ok_or("digest without series")?,
        b.as_array().ok_or("current digest without series")?,
    );
    if a.len() != b.len() {
        return Err(format!("{} series committed, {} now", a.len(), b.len()));
    }
    for (sa, sb) in a.iter().zip(b) {
        let label = sb["label"].as_str().unwrap_or("?");
        if sa["label"] != sb["label"] || sa["n"] != sb["n"] {
            return Err(format!(
                "series {label}: committed {} with {} samples, now {} with {}",
                sa["label"], sa["n"], sb["label"], sb["n"]
            ));
        }
        let scale = sb["min"]
            .as_f64()
            .unwrap_or(0.0)
            .abs()
            .max(sb["max"].as_f64().unwrap_or(0.0).abs())
            .max(1e-12);
        for key in ["min", "max", "rms", "envelope"] {
            let (mut va, mut vb) = (Vec::new(), Vec::new());
            numbers(&sa[key], &mut va);
            numbers(&sb[key], &mut vb);
            if va.len() != vb.len() {
                return Err(format!(
                    "series {label} {key}: {} values committed, {} now",
                    va.len(),
                    vb.len()
                ));
            }
            for (i, (x, y)) in va.iter().zip(&vb).enumerate() {
                let same = (x.is_nan() && y.is_nan()) || (x - y).abs() <= DIGEST_REL_TOL * scale;
                if !same {
                    return Err(format!(
                        "series {label} {key}[{i}]: committed {x}, now {y} (tolerance {:.3e})",
                        DIGEST_REL_TOL * scale
                    ));
                }
            }
        }
    }
    Ok(())
}

fn compare_paths(committed: &str, now: &str) -> Result<(), String> {
    let (a, b) = (data_paths(committed), data_paths(now));
    if a.len() != b.len() {
        return Err(format!("{} data paths committed, {} now", a.len(), b.len()));
    }
    for (k, (pa, pb)) in a.iter().zip(&b).enumerate() {
        if pa.len() != pb.len() {
            return Err(format!(
                "data path {k}: {} coordinates committed, {} now",
                pa.len(),
                pb.len()
            ));
        }
        if let Some(i) = (0..pa.len()).find(|&i| (pa[i] - pb[i]).abs() > PATH_TOL_PX) {
            return Err(format!(
                "data path {k} coordinate {i}: committed {}, now {} px",
                pa[i], pb[i]
            ));
        }
    }
    Ok(())
}

fn compare_svg(committed: &str, now: &PaperFigure) -> Result<(), String> {
    let digest = metadata(committed)?;
    let expected = paper_figures::chart_digest(&now.chart);
    compare_digest(&digest, &expected)?;
    compare_paths(committed, &now.chart.to_svg())
}

const STALE: &str = "docs/figures/ is stale: run scripts/regen-figures.sh and commit the result";

#[test]
fn committed_paper_figures_hold_the_current_models_data() {
    let (_, figs, html) = current();
    let dir = root().join("docs/figures");
    let committed: BTreeSet<String> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}; {STALE}", dir.display()))
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".svg"))
        .collect();
    let expected: BTreeSet<String> = figs.iter().map(|f| format!("{}.svg", f.chart.id)).collect();
    assert_eq!(committed, expected, "the set of figures differs; {STALE}");
    assert_eq!(figs.len(), 15, "Figs 14–22 and 23–25 (a) and (b)");
    let mut stale = Vec::new();
    for f in &figs {
        let name = format!("{}.svg", f.chart.id);
        let text = std::fs::read_to_string(dir.join(&name)).unwrap();
        if let Err(e) = compare_svg(&text, f) {
            stale.push(format!("{name}: {e}"));
        }
    }
    assert!(stale.is_empty(), "{STALE}:\n{}", stale.join("\n"));
    let committed_html = std::fs::read_to_string(dir.join("summary.html")).unwrap();
    assert!(
        committed_html == html,
        "docs/figures/summary.html differs from the current tables; {STALE}"
    );
}

#[test]
fn an_edited_figure_or_a_changed_series_is_caught() {
    let (_, figs, _) = current();
    let f = figs
        .iter()
        .find(|f| f.chart.id.starts_with("fig17-"))
        .unwrap();
    let svg = f.chart.to_svg();
    compare_svg(&svg, f).expect("a figure matches itself");

    // The model changed: one sample of one series moves by 1% of the series' range.
    let mut changed = f.clone();
    let s = &mut changed.chart.series[0];
    let (lo, hi) =
        s.y.iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
    let i = s.y.len() / 2;
    s.y[i] += 0.01 * (hi - lo);
    let err = compare_svg(&svg, &changed).unwrap_err();
    assert!(err.contains("envelope") || err.contains("rms"), "{err}");

    // The figure was edited by hand: one coordinate of a data path moved by 2 px.
    let at = svg.find(r#"class="data" d="M"#).unwrap() + r#"class="data" d="M"#.len();
    let end = at + svg[at..].find(' ').unwrap();
    let x: f64 = svg[at..end].parse().unwrap();
    let edited = format!("{}{:.1}{}", &svg[..at], x + 2.0, &svg[end..]);
    let err = compare_svg(&edited, f).unwrap_err();
    assert!(err.contains("data path 0 coordinate 0"), "{err}");

    // The digest was edited (a number in the metadata).
    let m = svg.find("&quot;rms&quot;:").unwrap() + "&quot;rms&quot;:".len();
    let edited = format!("{}9{}", &svg[..m], &svg[m..]);
    assert!(compare_svg(&edited, f).is_err());
}
