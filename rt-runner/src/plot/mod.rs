//! A small, font-free SVG plotter for `rt-runner report`: axes with "nice" ticks,
//! polylines (decimated min/max per pixel column, so a one-sample peak is never lost),
//! horizontal limit lines, vertical markers, histogram bars on a log axis and a legend.
//!
//! Text is left to the viewer's default sans-serif font; nothing is embedded or fetched.

use std::fmt::Write as _;

/// One line on a chart.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text.
    pub label: String,
    /// X values (ascending).
    pub x: Vec<f64>,
    /// Y values, as many as `x` (non-finite values break the line).
    pub y: Vec<f64>,
    /// CSS colour.
    pub color: &'static str,
    /// Drawn dashed (the `--against` run).
    pub dashed: bool,
}

/// A horizontal reference line (a limit, a threshold).
#[derive(Debug, Clone)]
pub struct HLine {
    /// Legend text.
    pub label: String,
    /// Y value.
    pub y: f64,
    /// CSS colour.
    pub color: &'static str,
}

/// A vertical marker (an event, a percentile).
#[derive(Debug, Clone)]
pub struct VLine {
    /// Text next to the marker.
    pub label: String,
    /// X value.
    pub x: f64,
    /// CSS colour.
    pub color: &'static str,
}

/// Histogram bars: `[lo, hi)` bins with a count each.
#[derive(Debug, Clone, Default)]
pub struct Bars {
    /// Bin edges, one more than `counts`.
    pub edges: Vec<f64>,
    /// Count per bin.
    pub counts: Vec<u64>,
    /// CSS colour.
    pub color: &'static str,
}

/// One figure.
#[derive(Debug, Clone, Default)]
pub struct Chart {
    /// File stem of the standalone SVG and the element id.
    pub id: String,
    /// Title above the plot.
    pub title: String,
    /// X axis label.
    pub x_label: String,
    /// Y axis label.
    pub y_label: String,
    /// Lines.
    pub series: Vec<Series>,
    /// Horizontal reference lines.
    pub hlines: Vec<HLine>,
    /// Vertical markers.
    pub vlines: Vec<VLine>,
    /// Histogram bars (drawn under the lines).
    pub bars: Option<Bars>,
    /// Logarithmic y axis (for histogram counts; values ≤ 0 sit on the axis).
    pub log_y: bool,
    /// Fixed x range (shared time axes); `None`: the data's range.
    pub x_range: Option<(f64, f64)>,
    /// Points drawn as markers rather than a line (overruns).
    pub points: Vec<Series>,
    /// Text written into the SVG's `<metadata>` element (escaped), e.g. a digest of the
    /// exact data series that a staleness test compares.
    pub metadata: Option<String>,
}

/// Plot size in pixels.
pub const WIDTH: f64 = 900.0;
/// Plot height in pixels.
pub const HEIGHT: f64 = 300.0;
const LEFT: f64 = 70.0;
const RIGHT: f64 = 20.0;
const TOP: f64 = 28.0;
const BOTTOM: f64 = 42.0;

/// Min/max decimation: of the samples that fall into each of `columns` equal x columns,
/// keeps the first, the minimum, the maximum and the last (in their original order), so a
/// peak of a single sample survives however many samples share its pixel column.
pub fn decimate(x: &[f64], y: &[f64], x0: f64, x1: f64, columns: usize) -> (Vec<f64>, Vec<f64>) {
    let n = x.len().min(y.len());
    if n <= 4 * columns || columns == 0 || x1 <= x0 {
        return (x[..n].to_vec(), y[..n].to_vec());
    }
    let (mut ox, mut oy) = (
        Vec::with_capacity(4 * columns),
        Vec::with_capacity(4 * columns),
    );
    let scale = columns as f64 / (x1 - x0);
    let mut i = 0;
    while i < n {
        let col = ((x[i] - x0) * scale).floor();
        let start = i;
        let (mut lo, mut hi) = (i, i);
        while i < n && ((x[i] - x0) * scale).floor() == col {
            if y[i] < y[lo] || y[lo].is_nan() {
                lo = i;
            }
            if y[i] > y[hi] || y[hi].is_nan() {
                hi = i;
            }
            i += 1;
        }
        let end = i - 1;
        let mut keep = [start, lo, hi, end];
        keep.sort_unstable();
        let mut last = usize::MAX;
        for k in keep {
            if k != last {
                ox.push(x[k]);
                oy.push(y[k]);
                last = k;
            }
        }
    }
    (ox, oy)
}

/// Ticks at 1, 2 or 5 × 10^k covering `[lo, hi]`, about `target` of them.
pub fn nice_ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        return vec![lo];
    }
    let raw = (hi - lo) / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

fn fmt_tick(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{v:.0e}")
    } else {
        let s = format!("{v:.4}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        s.to_string()
    }
}

/// Escapes text for SVG/HTML.
pub fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

struct Frame {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    log_y: bool,
}

impl Frame {
    fn px(&self, x: f64) -> f64 {
        LEFT + (x - self.x0) / (self.x1 - self.x0) * (WIDTH - LEFT - RIGHT)
    }
    fn yv(&self, y: f64) -> f64 {
        if self.log_y {
            if y > 0.0 {
                y.log10()
            } else {
                self.y0
            }
        } else {
            y
        }
    }
    fn py(&self, y: f64) -> f64 {
        let v = self.yv(y).clamp(self.y0, self.y1);
        HEIGHT - BOTTOM - (v - self.y0) / (self.y1 - self.y0) * (HEIGHT - TOP - BOTTOM)
    }
}

fn pad(lo: f64, hi: f64) -> (f64, f64) {
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    if hi - lo <= f64::EPSILON * hi.abs().max(1.0) {
        let d = lo.abs().max(1.0) * 0.05;
        return (lo - d, hi + d);
    }
    let d = (hi - lo) * 0.05;
    (lo - d, hi + d)
}

impl Chart {
    fn frame(&self) -> Frame {
        let (mut xmin, mut xmax) = (f64::INFINITY, f64::NEG_INFINITY);
        let (mut ymin, mut ymax) = (f64::INFINITY, f64::NEG_INFINITY);
        let log_y = self.log_y;
        let mut y_of = |v: f64| {
            let v = if log_y {
                if v > 0.0 {
                    v.log10()
                } else {
                    return;
                }
            } else {
                v
            };
            if v.is_finite() {
                ymin = ymin.min(v);
                ymax = ymax.max(v);
            }
        };
        for s in self.series.iter().chain(&self.points) {
            for (&x, &y) in s.x.iter().zip(&s.y) {
                if x.is_finite() && y.is_finite() {
                    xmin = xmin.min(x);
                    xmax = xmax.max(x);
                    y_of(y);
                }
            }
        }
        for h in &self.hlines {
            y_of(h.y);
        }
        if let Some(b) = &self.bars {
            if let (Some(f), Some(l)) = (b.edges.first(), b.edges.last()) {
                xmin = xmin.min(*f);
                xmax = xmax.max(*l);
            }
            for &c in &b.counts {
                y_of(c as f64);
            }
        }
        for v in &self.vlines {
            xmin = xmin.min(v.x);
            xmax = xmax.max(v.x);
        }
        let (x0, x1) = match self.x_range {
            Some(r) => r,
            None => pad(xmin, xmax),
        };
        let (y0, y1) = if log_y {
            // Below 10^0, so a bin holding a single sample (often the max) still shows.
            (-0.3, ymax.max(1.0).ceil().max(1.0))
        } else {
            pad(ymin, ymax)
        };
        Frame {
            x0,
            x1,
            y0,
            y1,
            log_y,
        }
    }

    /// The chart as a standalone SVG document.
    pub fn to_svg(&self) -> String {
        let f = self.frame();
        let mut s = String::with_capacity(64 * 1024);
        self.svg_head(&mut s);
        self.svg_axes(&mut s, &f);
        self.svg_data(&mut s, &f);
        s.push_str("</g>");
        self.svg_markers(&mut s, &f);
        self.svg_legend(&mut s);
        s.push_str("</svg>");
        s
    }

    /// The `<svg>` element, the background, the title and the metadata.
    fn svg_head(&self, s: &mut String) {
        let _ = write!(
            s,
            r##"<svg xmlns="http://www.w3.org/2000/svg" id="fig-{id}" class="figure" viewBox="0 0 {WIDTH} {HEIGHT}" width="{WIDTH}" height="{HEIGHT}" font-family="sans-serif" font-size="11">"##,
            id = esc(&self.id)
        );
        let _ = write!(
            s,
            r##"<rect width="{WIDTH}" height="{HEIGHT}" fill="#fff"/><text x="{LEFT}" y="18" font-size="13" font-weight="bold">{}</text>"##,
            esc(&self.title)
        );
        if let Some(m) = &self.metadata {
            let _ = write!(s, "<metadata>{}</metadata>", esc(m));
        }
    }

    /// Grid, ticks, the plot frame, the axis labels, and the clipped group the data goes in.
    fn svg_axes(&self, s: &mut String, f: &Frame) {
        let (pl, pr, pt, pb) = (LEFT, WIDTH - RIGHT, TOP, HEIGHT - BOTTOM);
        // Grid and ticks.
        for t in nice_ticks(f.x0, f.x1, 10) {
            let x = f.px(t);
            let _ = write!(
                s,
                r##"<line x1="{x:.1}" y1="{pt}" x2="{x:.1}" y2="{pb}" stroke="#eee"/><text x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
                pb + 14.0,
                fmt_tick(t)
            );
        }
        let yticks: Vec<f64> = if f.log_y {
            (0..=f.y1 as i64).map(|k| k as f64).collect()
        } else {
            nice_ticks(f.y0, f.y1, 6)
        };
        for t in yticks {
            let v = if f.log_y { 10f64.powf(t) } else { t };
            let y = f.py(v);
            let _ = write!(
                s,
                r##"<line x1="{pl}" y1="{y:.1}" x2="{pr}" y2="{y:.1}" stroke="#eee"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
                pl - 4.0,
                y + 4.0,
                fmt_tick(v)
            );
        }
        let _ = write!(
            s,
            r##"<rect x="{pl}" y="{pt}" width="{:.1}" height="{:.1}" fill="none" stroke="#888"/><text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text><text transform="translate(14 {:.1}) rotate(-90)" text-anchor="middle">{}</text>"##,
            pr - pl,
            pb - pt,
            (pl + pr) / 2.0,
            HEIGHT - 6.0,
            esc(&self.x_label),
            (pt + pb) / 2.0,
            esc(&self.y_label)
        );
        let _ = write!(
            s,
            r##"<clipPath id="clip-{id}"><rect x="{pl}" y="{pt}" width="{:.1}" height="{:.1}"/></clipPath><g clip-path="url(#clip-{id})">"##,
            pr - pl,
            pb - pt,
            id = esc(&self.id)
        );
    }

    /// Bars, limit lines, series (decimated per pixel column) and points.
    fn svg_data(&self, s: &mut String, f: &Frame) {
        let (pl, pr, pb) = (LEFT, WIDTH - RIGHT, HEIGHT - BOTTOM);
        if let Some(b) = &self.bars {
            let mut d = String::new();
            for (i, &c) in b.counts.iter().enumerate() {
                if c == 0 {
                    continue;
                }
                let (xa, xb) = (f.px(b.edges[i]), f.px(b.edges[i + 1]));
                let y = f.py(c as f64);
                let _ = write!(
                    d,
                    "M{xa:.1} {pb:.1}V{y:.1}H{:.1}V{pb:.1}Z",
                    xb.max(xa + 0.6)
                );
            }
            let _ = write!(
                s,
                r##"<path class="data" d="{d}" fill="{}" fill-opacity="0.7" stroke="none"/>"##,
                b.color
            );
        }
        for h in &self.hlines {
            let y = f.py(h.y);
            let _ = write!(
                s,
                r##"<line class="limit" x1="{pl}" y1="{y:.1}" x2="{pr}" y2="{y:.1}" stroke="{}" stroke-dasharray="6 3"/>"##,
                h.color
            );
        }
        let columns = (pr - pl) as usize;
        for ser in &self.series {
            let (x, y) = decimate(&ser.x, &ser.y, f.x0, f.x1, columns);
            let mut d = String::with_capacity(x.len() * 14);
            let mut pen_up = true;
            for (&xv, &yv) in x.iter().zip(&y) {
                if !(xv.is_finite() && yv.is_finite()) {
                    pen_up = true;
                    continue;
                }
                let _ = write!(
                    d,
                    "{}{:.1} {:.1}",
                    if pen_up { 'M' } else { 'L' },
                    f.px(xv),
                    f.py(yv)
                );
                pen_up = false;
            }
            let _ = write!(
                s,
                r##"<path class="data" d="{d}" fill="none" stroke="{}" stroke-width="1.2"{}/>"##,
                ser.color,
                if ser.dashed {
                    r#" stroke-dasharray="5 3""#
                } else {
                    ""
                }
            );
        }
        for ser in &self.points {
            let mut d = String::new();
            for (&xv, &yv) in ser.x.iter().zip(&ser.y) {
                if xv.is_finite() && yv.is_finite() {
                    let _ = write!(d, "M{:.1} {:.1}h0.01", f.px(xv), f.py(yv));
                }
            }
            if !d.is_empty() {
                let _ = write!(
                    s,
                    r##"<path class="data points" d="{d}" stroke="{}" stroke-width="6" stroke-linecap="round"/>"##,
                    ser.color
                );
            }
        }
    }

    /// Vertical markers with their labels, outside the clip so labels show.
    fn svg_markers(&self, s: &mut String, f: &Frame) {
        let (pt, pb) = (TOP, HEIGHT - BOTTOM);
        for (i, v) in self.vlines.iter().enumerate() {
            let x = f.px(v.x);
            // Labels right of the marker, or left of it near the right edge.
            let (tx, anchor) = if x > LEFT + 0.75 * (WIDTH - LEFT - RIGHT) {
                (x - 3.0, "end")
            } else {
                (x + 3.0, "start")
            };
            let _ = write!(
                s,
                r##"<line class="marker" x1="{x:.1}" y1="{pt}" x2="{x:.1}" y2="{pb}" stroke="{c}" stroke-dasharray="3 2"/><text x="{:.1}" y="{:.1}" fill="{c}" text-anchor="{anchor}">{}</text>"##,
                tx,
                pt + 12.0 + 12.0 * i as f64,
                esc(&v.label),
                c = v.color
            );
        }
    }

    /// The legend, top right: each label once.
    fn svg_legend(&self, s: &mut String) {
        let (pr, pt) = (WIDTH - RIGHT, TOP);
        // Legend, top right.
        let entries: Vec<(&str, &str, bool)> = self
            .series
            .iter()
            .map(|x| (x.label.as_str(), x.color, x.dashed))
            .chain(
                self.points
                    .iter()
                    .map(|x| (x.label.as_str(), x.color, false)),
            )
            .chain(
                self.hlines
                    .iter()
                    .map(|h| (h.label.as_str(), h.color, true)),
            )
            .filter(|e| !e.0.is_empty())
            .collect();
        let mut seen = Vec::new();
        let mut row = 0.0;
        let rows = entries.len();
        if rows > 0 {
            let _ = write!(
                s,
                r##"<rect x="{:.1}" y="{:.1}" width="225" height="{:.1}" fill="#fff" fill-opacity="0.85"/>"##,
                pr - 235.0,
                pt + 2.0,
                14.0 * rows as f64 + 2.0
            );
        }
        for (label, color, dashed) in entries {
            if seen.contains(&label) {
                continue;
            }
            seen.push(label);
            let y = pt + 12.0 + 14.0 * row;
            let x = pr - 230.0;
            let _ = write!(
                s,
                r##"<line x1="{x:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{color}" stroke-width="2"{}/><text x="{:.1}" y="{:.1}">{}</text>"##,
                y - 4.0,
                x + 22.0,
                y - 4.0,
                if dashed {
                    r#" stroke-dasharray="5 3""#
                } else {
                    ""
                },
                x + 27.0,
                y,
                esc(label)
            );
            row += 1.0;
        }
    }
}

/// `count` equal bins over `[lo, hi]` of `values`.
pub fn histogram(values: &[f64], lo: f64, hi: f64, count: usize) -> Bars {
    let count = count.max(1);
    let (lo, hi) = if hi > lo { (lo, hi) } else { (lo, lo + 1.0) };
    let w = (hi - lo) / count as f64;
    let mut counts = vec![0u64; count];
    for &v in values {
        if v.is_finite() {
            let i = (((v - lo) / w) as isize).clamp(0, count as isize - 1) as usize;
            counts[i] += 1;
        }
    }
    Bars {
        edges: (0..=count).map(|i| lo + w * i as f64).collect(),
        counts,
        color: "#4477aa",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_single_sample_spike_survives_decimation() {
        let n = 60_000;
        let x: Vec<f64> = (0..n).map(|i| i as f64 * 1e-3).collect();
        let mut y = vec![0.0; n];
        y[31_337] = 42.0;
        y[12_345] = -7.0;
        let (dx, dy) = decimate(&x, &y, 0.0, 60.0, 800);
        assert!(dx.len() <= 4 * 800 + 4, "{} points", dx.len());
        assert!(dy.contains(&42.0) && dy.contains(&-7.0));
        let i = dy.iter().position(|&v| v == 42.0).unwrap();
        assert_eq!(dx[i], x[31_337]);
        assert!(dx.windows(2).all(|w| w[0] <= w[1]), "order kept");
    }

    #[test]
    fn ticks_are_round_numbers_inside_the_range() {
        assert_eq!(
            nice_ticks(0.0, 10.0, 5),
            vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]
        );
        let t = nice_ticks(-0.013, 0.031, 6);
        assert!(t.iter().all(|v| (-0.013..=0.031).contains(v)));
        assert!(t.len() >= 4);
    }

    #[test]
    fn the_svg_has_a_data_path_per_series() {
        let c = Chart {
            id: "t".into(),
            title: "a <b>".into(),
            series: vec![Series {
                label: "s".into(),
                x: vec![0.0, 1.0, 2.0],
                y: vec![0.0, 1.0, f64::NAN],
                color: "#000",
                dashed: false,
            }],
            bars: Some(histogram(&[1.0, 2.0, 2.5], 0.0, 3.0, 3)),
            log_y: false,
            ..Default::default()
        };
        let svg = c.to_svg();
        assert_eq!(svg.matches(r#"class="data""#).count(), 2);
        assert!(svg.contains("a &lt;b&gt;"));
        assert!(svg.contains(r#"class="data" d="M"#));
    }
}
