//! The report's figures: the time histories (every run overlaid, with the limits, the
//! road's events and the main run's faults) and the timing figures.

use std::fmt::Write as _;

use super::{Limits, Run, RunLog};
use crate::plot::{histogram, Chart, HLine, Series, VLine};

/// Colours: this run, then the `--against` run.
const COLORS: [[&str; 2]; 2] = [["#1f5fa8", "#c0392b"], ["#7fa7d9", "#e59b91"]];
const LIMIT: &str = "#555";

fn series(label: &str, x: &[f64], y: &[f64], color: &'static str, dashed: bool) -> Series {
    Series {
        label: label.into(),
        x: x.to_vec(),
        y: y.to_vec(),
        color,
        dashed,
    }
}

/// The time-history figures, each with every run overlaid.
pub(super) fn time_figures(runs: &[Run<'_>], lim: &Limits) -> Vec<Chart> {
    let range = time_range(runs);
    let mut figs = motion_figures(runs, range);
    // `motion_figures` ends with the tyre force.
    let tyre = figs.len() - 1;
    mark_lift_off(&mut figs[tyre], &runs[0], lim);
    figs.extend(force_figures(runs, lim, range));
    figs.push(rate_figure(runs, lim, range));
    mark_events_and_faults(&mut figs, &runs[0], lim);
    figs
}

/// The simulated time spanned by all runs, if it is not empty.
fn time_range(runs: &[Run<'_>]) -> Option<(f64, f64)> {
    let (t0, t1) = runs
        .iter()
        .flat_map(|r| [r.sig.t.first().copied(), r.sig.t.last().copied()])
        .flatten()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    (t1 > t0).then_some((t0, t1))
}

/// An empty chart over simulated time.
fn time_chart(id: String, title: String, y_label: &str, range: Option<(f64, f64)>) -> Chart {
    Chart {
        id,
        title,
        x_label: "simulated time, s".into(),
        y_label: y_label.into(),
        x_range: range,
        ..Default::default()
    }
}

/// Body, pitch, wheel, deflection and tyre force (last), one series per run and axle.
fn motion_figures(runs: &[Run<'_>], range: Option<(f64, f64)>) -> Vec<Chart> {
    type Pick = fn(&Run<'_>, usize) -> Vec<f64>;
    let mut figs = Vec::new();
    let mut fig = |id: &str, title: &str, y_label: &str, axles: &[(&str, usize)], pick: Pick| {
        let mut c = time_chart(id.into(), title.into(), y_label, range);
        for (ri, r) in runs.iter().enumerate() {
            for &(label, a) in axles {
                let name = match (runs.len(), label.is_empty()) {
                    (1, true) => r.name.clone(),
                    (1, false) => label.to_string(),
                    (_, true) => r.name.clone(),
                    (_, false) => format!("{label} ({})", r.name),
                };
                c.series
                    .push(series(&name, &r.sig.t, &pick(r, a), COLORS[ri][a], ri > 0));
            }
        }
        figs.push(c);
    };
    let one: &[(&str, usize)] = &[("", 0)];
    let both: &[(&str, usize)] = &[("front", 0), ("rear", 1)];
    fig(
        "body-acceleration",
        "Body acceleration",
        "m/s²",
        one,
        |r, _| r.log.acc.clone(),
    );
    fig(
        "body-displacement",
        "Body displacement",
        "mm",
        one,
        |r, _| r.log.xc.iter().map(|v| v * 1e3).collect(),
    );
    fig("pitch", "Pitch (nose-down positive)", "°", one, |r, _| {
        r.log.pitch.iter().map(|v| v.to_degrees()).collect()
    });
    fig("wheel-hop", "Wheel hop", "mm", both, |r, a| {
        r.log.wheel[a].iter().map(|v| v * 1e3).collect()
    });
    fig(
        "suspension-deflection",
        "Suspension deflection",
        "mm",
        both,
        |r, a| r.sig.defl[a].iter().map(|v| v * 1e3).collect(),
    );
    fig("tyre-force", "Dynamic tyre force", "N", both, |r, a| {
        r.sig.tyre[a].clone()
    });
    figs
}

/// Commanded against measured force, one figure per axle, with ±Fmax.
fn force_figures(runs: &[Run<'_>], lim: &Limits, range: Option<(f64, f64)>) -> Vec<Chart> {
    let mut force = Vec::new();
    for (a, name) in ["front", "rear"].into_iter().enumerate() {
        let mut c = time_chart(
            format!("force-{name}"),
            format!("Actuator force, {name}: commanded vs measured"),
            "N",
            range,
        );
        for (ri, r) in runs.iter().enumerate() {
            let sfx = if runs.len() > 1 {
                format!(" ({})", r.name)
            } else {
                String::new()
            };
            for (k, (what, v)) in [("commanded", &r.log.cmd[a]), ("measured", &r.log.meas[a])]
                .into_iter()
                .enumerate()
            {
                let label = format!("{what}{sfx}");
                c.series
                    .push(series(&label, &r.sig.t, v, COLORS[ri][k], ri > 0));
            }
        }
        for y in [lim.fmax, -lim.fmax] {
            c.hlines.push(HLine {
                label: format!("±Fmax = {:.0} N", lim.fmax),
                y,
                color: LIMIT,
            });
        }
        force.push(c);
    }
    force
}

/// The commanded force rate of both axles, with the slew limit.
fn rate_figure(runs: &[Run<'_>], lim: &Limits, range: Option<(f64, f64)>) -> Chart {
    let scale = |v: &[f64], k: f64| v.iter().map(|x| x * k).collect::<Vec<f64>>();
    let mut rate = time_chart(
        "force-rate".into(),
        "Commanded force rate dF/dt".into(),
        "kN/s",
        range,
    );
    for (ri, r) in runs.iter().enumerate() {
        for (a, name) in ["front", "rear"].into_iter().enumerate() {
            let label = if runs.len() > 1 {
                format!("{name} ({})", r.name)
            } else {
                name.into()
            };
            rate.series.push(series(
                &label,
                &r.sig.t,
                &scale(&r.sig.dfdt[a], 1e-3),
                COLORS[ri][a],
                ri > 0,
            ));
        }
    }
    for y in [lim.slew, -lim.slew] {
        rate.hlines.push(HLine {
            label: format!("±slew limit = {:.0} kN/s", lim.slew * 1e-3),
            y: y * 1e-3,
            color: LIMIT,
        });
    }
    rate
}

/// The lift-off threshold of each axle and the main run's first lift-off.
fn mark_lift_off(tyre: &mut Chart, main: &Run<'_>, lim: &Limits) {
    for (a, name) in ["front", "rear"].into_iter().enumerate() {
        tyre.hlines.push(HLine {
            label: format!("lift-off, {name} (−{:.0} N)", lim.static_load[a]),
            y: -lim.static_load[a],
            color: COLORS[0][a],
        });
        if let Some(i) = main.sig.tyre[a]
            .iter()
            .position(|f| *f < -lim.static_load[a])
        {
            tyre.vlines.push(VLine {
                label: format!("first lift-off {name} t = {:.3} s", main.sig.t[i]),
                x: main.sig.t[i],
                color: COLORS[0][a],
            });
        }
    }
}

/// The road's events (from the main run's config), then the main run's faults and trips,
/// on every time axis.
fn mark_events_and_faults(figs: &mut [Chart], main: &Run<'_>, lim: &Limits) {
    for (label, t) in &lim.events {
        for c in figs.iter_mut() {
            c.vlines.push(VLine {
                label: label.clone(),
                x: *t,
                color: "#2a8a2a",
            });
        }
    }
    for f in &main.log.faults {
        if let Some(&t) = main.sig.t.get(f.cycle as usize) {
            if f.kind.starts_with("trip") || f.kind.contains("fault") || f.kind.contains("lost") {
                for c in figs.iter_mut() {
                    c.vlines.push(VLine {
                        label: f.kind.clone(),
                        x: t,
                        color: "#a0a",
                    });
                }
            }
        }
    }
}

/// The value at quantile `q` of sorted `v`.
fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v[((v.len() - 1) as f64 * q).round() as usize]
}

pub(super) fn timing_figures(log: &RunLog, t: &[f64]) -> (Vec<Chart>, String) {
    let mut lat: Vec<f64> = log.latency_ns.iter().map(|&v| v as f64 * 1e-3).collect();
    lat.sort_by(f64::total_cmp);
    let mut exec: Vec<f64> = log.exec_ns.iter().map(|&v| v as f64 * 1e-3).collect();
    exec.sort_by(f64::total_cmp);
    let stats: Vec<(&str, f64)> = vec![
        ("p50", quantile(&lat, 0.5)),
        ("p99", quantile(&lat, 0.99)),
        ("p99.9", quantile(&lat, 0.999)),
        ("max", lat.last().copied().unwrap_or(f64::NAN)),
    ];
    let hist = |id: &str, title: &str, v: &[f64], marks: &[(&str, f64)]| {
        let lo = v.first().copied().unwrap_or(0.0).min(0.0);
        let hi = v.last().copied().unwrap_or(1.0);
        Chart {
            id: id.into(),
            title: title.into(),
            x_label: "µs".into(),
            y_label: "cycles (log)".into(),
            bars: Some(histogram(v, lo, hi, 200)),
            log_y: true,
            vlines: marks
                .iter()
                .map(|(n, x)| VLine {
                    label: format!("{n} {x:.1} µs"),
                    x: *x,
                    color: "#c0392b",
                })
                .collect(),
            ..Default::default()
        }
    };
    let mut figs = vec![
        hist("latency", "Wake-up latency", &lat, &stats),
        hist(
            "exec-time",
            "Execution time",
            &exec,
            &[
                ("p99", quantile(&exec, 0.99)),
                ("max", exec.last().copied().unwrap_or(f64::NAN)),
            ],
        ),
    ];
    let period: Vec<f64> = log
        .period_ns
        .iter()
        .map(|&p| if p == 0 { f64::NAN } else { p as f64 * 1e-3 })
        .collect();
    let (mut ox, mut oy) = (Vec::new(), Vec::new());
    for (i, &o) in log.overrun.iter().enumerate() {
        if o {
            ox.push(t[i]);
            oy.push(period[i]);
        }
    }
    figs.push(Chart {
        id: "period".into(),
        title: format!("Period over time ({} overruns marked)", ox.len()),
        x_label: "simulated time, s".into(),
        y_label: "µs".into(),
        series: vec![series("period", t, &period, "#1f5fa8", false)],
        points: vec![series("overrun", &ox, &oy, "#c0392b", false)],
        ..Default::default()
    });
    let mut table = String::from("<table><tr><th></th><th>p50</th><th>p99</th><th>p99.9</th><th>max</th></tr><tr><th>wake-up latency, µs</th>");
    for (_, v) in &stats {
        let _ = write!(table, "<td>{v:.1}</td>");
    }
    let _ = write!(
        table,
        "</tr><tr><th>execution time, µs</th><td>{:.1}</td><td>{:.1}</td><td>{:.1}</td><td>{:.1}</td></tr></table>",
        quantile(&exec, 0.5),
        quantile(&exec, 0.99),
        quantile(&exec, 0.999),
        exec.last().copied().unwrap_or(f64::NAN)
    );
    (figs, table)
}
