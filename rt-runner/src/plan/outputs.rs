//! What a plan writes in its directory: `plan.json` (every step, every criterion with
//! its measured value and bound, every step's report), `junit.xml` (one test suite per
//! step, one test case per criterion; not-run steps skipped) and `index.html` (a summary
//! linking each step's MCAP and HTML report). Each is written atomically.

use std::fmt::Write as _;
use std::path::Path;

use serde_json::json;

use super::criteria::Value;
use super::execute::{PlanResult, StepStatus};
use super::model::Plan;
use crate::plot::esc;

fn value_json(v: &Result<Value, String>) -> serde_json::Value {
    match v {
        Ok(Value::Num(x)) => json!(x),
        Ok(Value::Str(s)) => json!(s),
        Ok(Value::Bool(b)) => json!(b),
        Ok(Value::List(n)) => json!({ "list_len": n }),
        Ok(Value::Null) => serde_json::Value::Null,
        Err(e) => json!({ "error": e }),
    }
}

/// A path as written in the outputs: relative to the plan's directory when inside it.
fn rel(plan: &Plan, p: &Path) -> String {
    p.strip_prefix(&plan.out_dir)
        .unwrap_or(p)
        .display()
        .to_string()
}

/// `plan.json`.
pub fn plan_json(plan: &Plan, r: &PlanResult, exit: u8) -> serde_json::Value {
    let steps: Vec<serde_json::Value> = r
        .steps
        .iter()
        .map(|s| {
            json!({
                "number": s.number,
                "name": s.name,
                "kind": s.kind.as_str(),
                "status": s.status.as_str(),
                "error": s.error,
                "fault": s.fault,
                "elapsed_s": s.elapsed_s,
                "mcap": s.mcap.as_deref().map(|p| rel(plan, p)),
                "html_report": s.html_report.as_deref().map(|p| rel(plan, p)),
                "criteria": if s.status == StepStatus::NotRun || s.status == StepStatus::Error {
                    s.criteria_text.iter().map(|t| json!({ "criterion": t, "verdict": "not-run" })).collect::<Vec<_>>()
                } else {
                    s.criteria.iter().map(|c| json!({
                        "criterion": c.text,
                        "verdict": if c.pass { "pass" } else { "fail" },
                        "comparisons": c.comparisons.iter().map(|j| json!({
                            "comparison": j.text,
                            "measured": value_json(&j.measured),
                            "bound": value_json(&j.bound),
                            "pass": j.pass,
                        })).collect::<Vec<_>>(),
                    })).collect()
                },
                "report": s.report,
            })
        })
        .collect();
    json!({
        "plan": { "name": plan.name, "description": plan.description, "file": plan.path },
        "status": if r.pass() { "pass" } else if r.interrupted { "interrupted" } else { "fail" },
        "exit_code": exit,
        "elapsed_s": r.elapsed_s,
        "steps": steps,
    })
}

/// `junit.xml`: suite `NN-name` per step, a test case per criterion (classname
/// `plan.NN-name`), plus `no fault` for a run step; not-run steps' cases skipped.
pub fn junit_xml(plan: &Plan, r: &PlanResult) -> String {
    let mut suites = String::new();
    let (mut tests, mut failures, mut errors, mut skipped) = (0, 0, 0, 0);
    for s in &r.steps {
        let class = format!("{}.{}", esc(&plan.name), esc(&s.stem));
        let mut cases = String::new();
        let (mut t, mut f, mut e, mut k) = (0, 0, 0, 0);
        let mut case = |name: &str, body: Option<String>| {
            t += 1;
            let _ = write!(
                cases,
                r#"    <testcase classname="{class}" name="{}" time="0">"#,
                esc(name)
            );
            match body {
                None => cases.push_str("</testcase>\n"),
                Some(b) => {
                    let _ = write!(cases, "\n      {b}\n    </testcase>\n");
                }
            }
        };
        match s.status {
            StepStatus::NotRun | StepStatus::Error => {
                let why = s.error.clone().unwrap_or_default();
                let names: Vec<String> = if s.criteria_text.is_empty() {
                    vec![s.kind.as_str().to_string()]
                } else {
                    s.criteria_text.clone()
                };
                for n in &names {
                    if s.status == StepStatus::NotRun {
                        k += 1;
                        case(n, Some(format!(r#"<skipped message="{}"/>"#, esc(&why))));
                    } else {
                        e += 1;
                        case(
                            n,
                            Some(format!(
                                r#"<error message="{}" type="StepError"/>"#,
                                esc(&why)
                            )),
                        );
                    }
                }
            }
            StepStatus::Pass | StepStatus::Fail => {
                if s.mcap.is_some() {
                    match &s.fault {
                        None => case("no fault", None),
                        Some(why) => {
                            f += 1;
                            case(
                                "no fault",
                                Some(format!(r#"<failure message="{}" type="Fault"/>"#, esc(why))),
                            );
                        }
                    }
                }
                for c in &s.criteria {
                    if c.pass {
                        case(&c.text, None);
                    } else {
                        f += 1;
                        case(
                            &c.text,
                            Some(format!(
                                r#"<failure message="{}" type="CriterionFailed"/>"#,
                                esc(&c.message())
                            )),
                        );
                    }
                }
                if s.criteria.is_empty() && s.mcap.is_none() {
                    case(s.kind.as_str(), None);
                }
            }
        }
        let _ = write!(
            suites,
            "  <testsuite name=\"{}\" tests=\"{t}\" failures=\"{f}\" errors=\"{e}\" skipped=\"{k}\" time=\"{:.3}\">\n{cases}  </testsuite>\n",
            esc(&s.stem),
            s.elapsed_s
        );
        tests += t;
        failures += f;
        errors += e;
        skipped += k;
    }
    format!(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<testsuites name=\"{}\" tests=\"{tests}\" failures=\"{failures}\" errors=\"{errors}\" skipped=\"{skipped}\" time=\"{:.3}\">\n{suites}</testsuites>\n",
        esc(&plan.name),
        r.elapsed_s
    )
}

/// `index.html`: the plan's verdict and a row per step, linking its MCAP and report.
pub fn index_html(plan: &Plan, r: &PlanResult) -> String {
    let mut rows = String::new();
    for s in &r.steps {
        let link = |p: Option<String>, label: &str| match p {
            Some(p) => format!(r#"<a href="{}">{label}</a>"#, esc(&p)),
            None => "-".into(),
        };
        let detail = match (&s.error, &s.fault) {
            (Some(e), _) => esc(e),
            (None, Some(f)) => esc(f),
            _ => s
                .criteria
                .iter()
                .map(|c| {
                    if c.pass {
                        format!("PASS <code>{}</code>", esc(&c.text))
                    } else {
                        format!("<b>FAIL</b> {}", esc(&c.message()))
                    }
                })
                .collect::<Vec<_>>()
                .join("<br>"),
        };
        let _ = writeln!(
            rows,
            "<tr class=\"{}\"><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{:.1} s</td><td>{}</td><td>{}</td><td>{detail}</td></tr>",
            s.status.as_str(),
            s.number,
            esc(&s.name),
            s.kind.as_str(),
            s.status.as_str().to_uppercase(),
            s.elapsed_s,
            link(s.mcap.as_deref().map(|p| rel(plan, p)), "MCAP"),
            link(s.html_report.as_deref().map(|p| rel(plan, p)), "report"),
        );
    }
    format!(
        "<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{name}: {verdict}</title><style>\
body{{font-family:sans-serif;margin:1.5em;max-width:1100px;color:#222}}table{{border-collapse:collapse;font-size:13px}}\
th,td{{border:1px solid #ccc;padding:3px 8px;text-align:left;vertical-align:top}}tr.pass td:nth-child(4){{color:#070}}\
tr.fail td:nth-child(4),tr.error td:nth-child(4){{color:#b00;font-weight:bold}}tr.not-run{{color:#888}}</style></head><body>\n\
<h1>{name}: {verdict}</h1>\n<p>{desc}</p>\n<p>{n} steps in {t:.1} s; <a href=\"plan.json\">plan.json</a>, <a href=\"junit.xml\">junit.xml</a></p>\n\
<table><tr><th>#</th><th>step</th><th>kind</th><th>status</th><th>time</th><th>log</th><th>report</th><th>criteria</th></tr>\n{rows}</table>\n</body></html>\n",
        name = esc(&plan.name),
        verdict = if r.pass() { "PASS" } else { "FAIL" },
        desc = esc(&plan.description),
        n = r.steps.len(),
        t = r.elapsed_s,
    )
}

/// Writes `plan.json`, `junit.xml` and `index.html` into the plan's directory.
pub fn write_all(plan: &Plan, r: &PlanResult, exit: u8) -> Result<(), crate::output::OutputError> {
    let dir = &plan.out_dir;
    let json = serde_json::to_string_pretty(&plan_json(plan, r, exit)).unwrap_or_default();
    crate::output::write_file(&dir.join("plan.json"), format!("{json}\n"))?;
    crate::output::write_file(&dir.join("junit.xml"), junit_xml(plan, r))?;
    crate::output::write_file(&dir.join("index.html"), index_html(plan, r))?;
    Ok(())
}
