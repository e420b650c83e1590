//! `identify.svg` (a Bode plot: magnitude, phase and coherence against log frequency, the
//! measured response per axle, its fit, and the paper's nominal model) and
//! `identify.html` (the figure inline and the table of the fits).

use plant::ident::ActuatorFit;

use super::AxleIdent;
use crate::plot::{esc, Chart, HLine, Series};

/// Colours: front, rear, nominal.
const COLORS: [&str; 3] = ["#1f77b4", "#d62728", "#555555"];

/// The paper's nominal model: `[actuator].bandwidth_hz` first-order lag, unit gain, the
/// nominal half cycle of the hold as its delay.
pub fn nominal_model(bandwidth_hz: f64, dt_s: f64) -> ActuatorFit {
    ActuatorFit {
        gain: 1.0,
        order: 1,
        bandwidth_hz,
        damping_ratio: None,
        delay_s: 0.5 * dt_s,
        residual: 0.0,
        points: 0,
    }
}

/// Phases (radians, each in (−π, π]) in degrees, unwrapped along the frequency axis.
fn unwrapped_deg(phase_rad: &[f64]) -> Vec<f64> {
    let mut out = Vec::with_capacity(phase_rad.len());
    let mut prev: Option<f64> = None;
    let mut offset = 0.0;
    for &p in phase_rad {
        let p = p.to_degrees();
        if let Some(q) = prev {
            while p + offset - q > 180.0 {
                offset -= 360.0;
            }
            while p + offset - q < -180.0 {
                offset += 360.0;
            }
        }
        prev = Some(p + offset);
        out.push(p + offset);
    }
    out
}

/// A model's magnitude and phase on `f`, dashed, into the first two charts.
fn model_series(
    charts: &mut [Chart; 3],
    label: String,
    fit: &ActuatorFit,
    f: &[f64],
    color: &'static str,
) {
    let h: Vec<_> = f.iter().map(|&f| fit.response(f)).collect();
    let x: Vec<f64> = f.iter().map(|v| v.log10()).collect();
    charts[0].series.push(Series {
        label: label.clone(),
        x: x.clone(),
        y: h.iter().map(|z| 20.0 * z.norm().log10()).collect(),
        color,
        dashed: true,
    });
    charts[1].series.push(Series {
        label,
        x,
        y: unwrapped_deg(&h.iter().map(|z| z.arg()).collect::<Vec<_>>()),
        color,
        dashed: true,
    });
}

/// The Bode figure as one SVG of three stacked charts.
pub fn bode_svg(axles: &[AxleIdent; 2], band_hz: (f64, f64), nominal: &ActuatorFit) -> String {
    let in_band = |f: f64| f >= band_hz.0 - 1e-9 && f <= band_hz.1 + 1e-9;
    let log_x = |f: &[f64]| f.iter().map(|v| v.log10()).collect::<Vec<_>>();
    let mut charts = [
        ("magnitude", "|H|, dB"),
        ("phase", "phase, deg"),
        ("coherence", "coherence γ²"),
    ]
    .map(|(id, y)| Chart {
        id: format!("identify-{id}"),
        title: format!("{id}: measured force over commanded force"),
        x_label: "frequency, log₁₀ Hz (0: 1 Hz, 1: 10 Hz, 2: 100 Hz)".into(),
        y_label: y.into(),
        x_range: Some((band_hz.0.log10(), band_hz.1.log10())),
        ..Chart::default()
    });
    let grid: Vec<f64> = (0..=200)
        .map(|i| band_hz.0 * (band_hz.1 / band_hz.0).powf(i as f64 / 200.0))
        .collect();
    for (a, color) in axles.iter().zip(COLORS) {
        let idx: Vec<usize> = (0..a.frf.freq_hz.len())
            .filter(|&k| a.frf.freq_hz[k] > 0.0 && in_band(a.frf.freq_hz[k]))
            .collect();
        let f: Vec<f64> = idx.iter().map(|&k| a.frf.freq_hz[k]).collect();
        let h: Vec<_> = idx.iter().map(|&k| a.frf.h[k]).collect();
        charts[0].series.push(Series {
            label: format!("{} measured", a.axle),
            x: log_x(&f),
            y: h.iter().map(|z| 20.0 * z.norm().log10()).collect(),
            color,
            dashed: false,
        });
        charts[1].series.push(Series {
            label: format!("{} measured", a.axle),
            x: log_x(&f),
            y: unwrapped_deg(&h.iter().map(|z| z.arg()).collect::<Vec<_>>()),
            color,
            dashed: false,
        });
        charts[2].series.push(Series {
            label: a.axle.to_string(),
            x: log_x(&f),
            y: idx.iter().map(|&k| a.frf.coherence[k]).collect(),
            color,
            dashed: false,
        });
        if let Ok(fit) = &a.fit {
            model_series(&mut charts, format!("{} fit", a.axle), fit, &grid, color);
        }
    }
    model_series(
        &mut charts,
        format!(
            "nominal: {:.0} Hz lag, {:.2} ms",
            nominal.bandwidth_hz,
            nominal.delay_s * 1e3
        ),
        nominal,
        &grid,
        COLORS[2],
    );
    charts[2].hlines.push(HLine {
        label: "0.9".into(),
        y: super::MIN_COHERENCE,
        color: "#999999",
    });
    let h = crate::plot::HEIGHT;
    let w = crate::plot::WIDTH;
    let mut s = format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" class="figure" viewBox="0 0 {w} {}" width="{w}" height="{}">"#,
        3.0 * h,
        3.0 * h
    );
    for (i, c) in charts.iter().enumerate() {
        s.push_str(&format!(
            r#"<g transform="translate(0,{})">{}</g>"#,
            i as f64 * h,
            c.to_svg()
        ));
    }
    s.push_str("</svg>");
    s
}

/// One row of the fits' table.
fn fit_row(name: &str, fit: &ActuatorFit, coherent: Option<(f64, f64)>) -> String {
    let (bw, z) = match fit.damping_ratio {
        Some(z) => (format!("ωn {:.2} Hz", fit.bandwidth_hz), format!("{z:.3}")),
        None => (format!("{:.2} Hz", fit.bandwidth_hz), "–".into()),
    };
    let band = coherent.map_or("–".into(), |(a, b)| format!("{a:.2}–{b:.2} Hz"));
    format!(
        "<tr><td>{}</td><td>{}</td><td>{:.4}</td><td>{bw}</td><td>{z}</td><td>{:.3}</td><td>{:.4}</td><td>{band}</td></tr>",
        esc(name),
        fit.order,
        fit.gain,
        fit.delay_s * 1e3,
        fit.residual
    )
}

/// What the HTML report shows besides the figure.
#[derive(Debug, Clone)]
pub struct HtmlParts {
    /// Heading text (config and link).
    pub title: String,
    /// The model written, as TOML (none: not written, with the reason).
    pub model_toml: Result<String, String>,
    /// Notes and warnings, one sentence each.
    pub notes: Vec<String>,
    /// The verdict table as text.
    pub verdicts: String,
}

/// `identify.html`: the table of the fits, the notes, the model, the verdicts, the figure.
pub fn html(axles: &[AxleIdent; 2], nominal: &ActuatorFit, svg: &str, parts: &HtmlParts) -> String {
    let style = "body{font-family:sans-serif;margin:1.5em;max-width:960px;color:#222}\
table{border-collapse:collapse;margin:.5em 0;font-size:13px}th,td{border:1px solid #ccc;padding:2px 8px;text-align:left}\
td{font-variant-numeric:tabular-nums}svg.figure{display:block;margin:.6em 0;border:1px solid #ddd}\
pre{background:#f6f6f6;padding:.6em;font-size:12px;overflow:auto;max-height:24em}";
    let t = esc(&parts.title);
    let mut s = format!(
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>rt-runner identify: {t}</title><style>{style}</style></head><body><h1>rt-runner identify: {t}</h1>"
    );
    s.push_str("<h2>Fits</h2><table><tr><th>axle</th><th>order</th><th>gain</th><th>bandwidth</th><th>ζ</th><th>delay, ms</th><th>residual</th><th>coherence ≥ 0.9</th></tr>");
    for a in axles {
        match &a.fit {
            Ok(f) => s.push_str(&fit_row(a.axle, f, a.coherent_band_hz)),
            Err(e) => s.push_str(&format!(
                "<tr><td>{}</td><td colspan=\"7\">no fit: {}</td></tr>",
                a.axle,
                esc(&e.to_string())
            )),
        }
    }
    s.push_str(&fit_row("nominal ([actuator])", nominal, None));
    s.push_str("</table>");
    if !parts.notes.is_empty() {
        s.push_str("<h2>Notes</h2><ul>");
        for n in &parts.notes {
            s.push_str(&format!("<li>{}</li>", esc(n)));
        }
        s.push_str("</ul>");
    }
    match &parts.model_toml {
        Ok(m) => s.push_str(&format!("<h2>Model written</h2><pre>{}</pre>", esc(m))),
        Err(why) => s.push_str(&format!("<h2>No model written</h2><p>{}</p>", esc(why))),
    }
    s.push_str(&format!(
        "<h2>Criteria</h2><pre>{}</pre><h2>Bode plot</h2>{svg}</body></html>\n",
        esc(&parts.verdicts)
    ));
    s
}
