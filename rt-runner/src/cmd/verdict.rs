//! PASS/FAIL criteria of the rig verification commands (`slew-verify`,
//! `watchdog-verify`): one [`Criterion`] per check, the text table and the JUnit XML,
//! and the options and the ending the commands share ([`VerifyArgs`]).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::config::BenchConfig;
use crate::output::{self, Inputs};
use crate::process::{self, CmdError, CmdResult, Exit};

/// The options every rig verification shares: its reports (the opt-in for hardware,
/// `--arm`, is in [`crate::cmd::args::CanTargetArgs`]).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct VerifyArgs {
    /// Write the verdicts as JUnit XML.
    #[arg(long, value_name = "FILE")]
    pub junit: Option<PathBuf>,
    /// Print one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

impl VerifyArgs {
    /// Refuses (exit 2) before the rig is touched a `--junit` file that is one of the
    /// files of `cfg` (after symlinks, or a hard link), a directory, or in a directory that
    /// cannot be created or written; creates its directory.
    pub fn check_outputs(&self, cfg: &BenchConfig) -> Result<(), CmdError> {
        if let Some(path) = &self.junit {
            let mut inputs = Inputs::new();
            inputs.extend(output::config_files(cfg));
            inputs.check_file("`--junit`", path)?;
        }
        Ok(())
    }

    /// Writes `junit` to the `--junit` file, prints `text` (or, with `--json`, the
    /// object `json(pass)`), and returns exit 0 if every criterion passed, 1 if not.
    pub fn finish(
        &self,
        criteria: &[Criterion],
        text: &str,
        junit: &str,
        json: impl FnOnce(bool) -> serde_json::Value,
    ) -> CmdResult {
        if let Some(path) = &self.junit {
            write_junit(path, junit)?;
        }
        let pass = criteria.iter().all(|c| c.pass);
        let out = if self.json {
            format!("{}\n", json(pass))
        } else {
            text.to_string()
        };
        process::emit(&out, if pass { Exit::Completed } else { Exit::Fault })
    }
}

/// One PASS/FAIL check.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Criterion {
    /// Check name (e.g. `slew_rate`, `safe_state_time`).
    pub name: &'static str,
    /// What it was measured on: an axle (`front`, `rear`, `both`) or a test case.
    pub axle: &'static str,
    /// Measured value.
    pub value: f64,
    /// Lowest accepted value.
    pub min: f64,
    /// Highest accepted value.
    pub max: f64,
    /// Unit of value/min/max.
    pub unit: &'static str,
    /// Verdict.
    pub pass: bool,
    /// What was compared.
    pub detail: String,
}

impl Criterion {
    /// A check that passes if `value` is finite and within `min..=max`.
    pub fn new(
        name: &'static str,
        axle: &'static str,
        value: f64,
        min: f64,
        max: f64,
        unit: &'static str,
        detail: String,
    ) -> Self {
        Self {
            name,
            axle,
            value,
            min,
            max,
            unit,
            pass: value.is_finite() && value >= min && value <= max,
            detail,
        }
    }
}

/// Escapes text for XML attributes and content.
pub(crate) fn xml_escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            c if (c as u32) < 0x20 && c != '\n' && c != '\t' => {}
            c => o.push(c),
        }
    }
    o
}

/// JUnit XML of the verdicts of `tool` (e.g. `rt-runner slew-verify`): one test case
/// per criterion, classname `suite.axle`.
pub fn junit_xml(
    tool: &str,
    suite: &str,
    criteria: &[Criterion],
    elapsed_s: f64,
    report_text: &str,
) -> String {
    let failures = criteria.iter().filter(|c| !c.pass).count();
    let mut x = String::new();
    let _ = writeln!(x, r#"<?xml version="1.0" encoding="UTF-8"?>"#);
    let _ = writeln!(
        x,
        r#"<testsuites name="{}" tests="{}" failures="{failures}" errors="0" time="{elapsed_s:.3}">"#,
        xml_escape(tool),
        criteria.len()
    );
    let _ = writeln!(
        x,
        r#"  <testsuite name="{}" tests="{}" failures="{failures}" errors="0" skipped="0" time="{elapsed_s:.3}">"#,
        xml_escape(suite),
        criteria.len()
    );
    for c in criteria {
        let _ = write!(
            x,
            r#"    <testcase classname="{}.{}" name="{}" time="0">"#,
            xml_escape(suite),
            c.axle,
            c.name
        );
        if c.pass {
            let _ = writeln!(x, "</testcase>");
        } else {
            let msg = format!(
                "{} {}: {:.3} {} outside [{:.3}, {:.3}]",
                c.name, c.axle, c.value, c.unit, c.min, c.max
            );
            let _ = writeln!(x);
            let _ = writeln!(
                x,
                r#"      <failure message="{}" type="LimitExceeded">{}</failure>"#,
                xml_escape(&msg),
                xml_escape(&c.detail)
            );
            let _ = writeln!(x, "    </testcase>");
        }
    }
    let _ = writeln!(
        x,
        "    <system-out>{}</system-out>",
        xml_escape(report_text)
    );
    let _ = writeln!(x, "  </testsuite>");
    let _ = writeln!(x, "</testsuites>");
    x
}

/// Appends one line per criterion and the closing `PASS:`/`FAIL:` line to `s`.
pub fn write_table(s: &mut String, criteria: &[Criterion]) {
    for c in criteria {
        let _ = writeln!(
            s,
            "  {:<5} {:<15} {:<7} {:>10.3} {:<12} accept [{:.3}, {:.3}]  {}",
            if c.pass { "PASS" } else { "FAIL" },
            c.name,
            c.axle,
            c.value,
            c.unit,
            c.min,
            c.max,
            c.detail
        );
    }
    let failed = criteria.iter().filter(|c| !c.pass).count();
    let _ = writeln!(
        s,
        "{}: {} of {} criteria failed",
        if failed == 0 { "PASS" } else { "FAIL" },
        failed,
        criteria.len()
    );
}

/// Writes `xml` to `path` atomically ([`output::write_file`]); its directory was made
/// ready by [`VerifyArgs::check_outputs`].
fn write_junit(path: &Path, xml: &str) -> Result<(), CmdError> {
    Ok(output::write_file(path, xml)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn junit_is_well_formed_enough() {
        let c = vec![
            Criterion::new(
                "slew_rate",
                "front",
                400.0,
                150.0,
                210.0,
                "kN/s",
                "a <b> & c".into(),
            ),
            Criterion::new(
                "peak_force",
                "front",
                5000.0,
                4900.0,
                5050.0,
                "N",
                String::new(),
            ),
            Criterion::new("never", "both", f64::NAN, 0.0, 1.0, "", String::new()),
        ];
        assert_eq!(
            c.iter().map(|c| c.pass).collect::<Vec<_>>(),
            [false, true, false]
        );
        let x = junit_xml("rt-runner tool", "tool.vcan0", &c, 1.5, "text & more");
        assert!(
            x.contains(r#"<testsuites name="rt-runner tool" tests="3" failures="2""#),
            "{x}"
        );
        assert!(x.contains("a &lt;b&gt; &amp; c"));
        assert_eq!(x.matches("<testcase").count(), 3);
        assert_eq!(x.matches("</testcase>").count(), 3);
        assert!(x.trim_end().ends_with("</testsuites>"));
        let mut t = String::new();
        write_table(&mut t, &c);
        assert!(t.ends_with("FAIL: 2 of 3 criteria failed\n"), "{t}");
        assert_eq!(
            t.lines()
                .filter(|l| l.trim_start().starts_with("PASS"))
                .count(),
            1
        );
    }
}
