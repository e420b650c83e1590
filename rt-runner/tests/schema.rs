//! The JSON Schemas shipped in `bench-configs/` (issue 23, "Conventions users expect"):
//! - they are exactly what `rt-runner schema` generates from the config types, so they
//!   cannot drift from what the runner parses;
//! - every shipped config names its schema on line 1 (taplo's `#:schema` directive, the
//!   path relative to the file) and passes it, checked by an independent validator (the
//!   `jsonschema` crate on the TOML converted to JSON);
//! - the schema and the runner's serde types agree on the shape of a config: the bad
//!   configs whose error is an unknown key, an unknown variant or a wrong type fail the
//!   schema, and so does every shipped config with an unknown key added to any of its
//!   tables or any value replaced by one of the wrong type.
//!
//! Study files (`bench-configs/studies/`) have another shape (`base`, `design`,
//! `[[factor]]`, read by `rt_runner::study`) and no schema yet; they are left out, and so
//! are test plans (`bench-configs/plans/`, `[plan]` and `[[step]]`, `rt_runner::plan`).

use std::path::{Path, PathBuf};
use std::process::Command;

use rt_runner::config::BenchConfig;
use serde_json::Value;

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

/// The two shipped schemas: (path in the repo, `rt-runner schema` argument).
const SCHEMAS: [(&str, &str); 2] = [
    ("bench-configs/bench-config.schema.json", "bench"),
    ("bench-configs/vehicles/vehicle.schema.json", "vehicle"),
];

fn load_json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{} is not JSON: {e}", path.display()))
}

fn validator(schema_path: &Path) -> jsonschema::Validator {
    jsonschema::draft7::new(&load_json(schema_path))
        .unwrap_or_else(|e| panic!("{} is not a draft-07 schema: {e}", schema_path.display()))
}

/// A TOML text as the JSON instance an editor's language server checks.
fn toml_to_json(text: &str) -> Value {
    let table: toml::Table = text.parse().unwrap_or_else(|e| panic!("not TOML: {e}"));
    serde_json::to_value(table).expect("TOML converts to JSON")
}

fn schema_errors(v: &jsonschema::Validator, instance: &Value) -> Vec<String> {
    v.iter_errors(instance)
        .map(|e| format!("{} at `{}`", e, e.instance_path))
        .collect()
}

fn toml_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            toml_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "toml") {
            out.push(p);
        }
    }
}

/// Every shipped TOML file with the schema it must name: the vehicle schema in
/// `vehicles/`, none in `studies/`, the bench-config schema everywhere else.
fn shipped() -> Vec<(PathBuf, Option<PathBuf>)> {
    let root = repo("bench-configs");
    let mut files = Vec::new();
    toml_files(&root, &mut files);
    // Not a bench config: the tolerances of `rt-runner compare`.
    files.retain(|f| !f.ends_with("compare-tol.toml"));
    files.sort();
    assert!(
        files.len() >= 20,
        "only {} configs under bench-configs",
        files.len()
    );
    files
        .into_iter()
        .map(|f| {
            let rel = f.strip_prefix(&root).unwrap();
            let schema = match rel.components().next().and_then(|c| c.as_os_str().to_str()) {
                // Test plans (`rt-runner test`): `[plan]` and `[[step]]`, no schema yet.
                Some("studies") | Some("plans") => None,
                Some("vehicles") => Some(repo(SCHEMAS[1].0)),
                _ => Some(repo(SCHEMAS[0].0)),
            };
            (f, schema)
        })
        .collect()
}

#[test]
fn the_shipped_schemas_are_the_generated_ones() {
    for (path, kind) in SCHEMAS {
        let out = Command::new(env!("CARGO_BIN_EXE_rt-runner"))
            .args(["schema", kind])
            .output()
            .expect("spawn rt-runner");
        assert!(out.status.success(), "rt-runner schema {kind}: {out:?}");
        let generated = String::from_utf8(out.stdout).unwrap();
        let shipped = std::fs::read_to_string(repo(path)).unwrap_or_default();
        assert!(
            generated == shipped,
            "{path} is not what the config types generate; regenerate it with\n  \
             cargo run -p rt-runner -- schema {kind} > {path}"
        );
        // Draft-07 (what taplo reads), with a title an editor shows.
        let json: Value = serde_json::from_str(&generated).unwrap();
        assert_eq!(json["$schema"], "http://json-schema.org/draft-07/schema#");
        assert!(json["title"]
            .as_str()
            .is_some_and(|t| t.contains("halfcar-hil")));
    }
}

#[test]
fn every_shipped_config_names_its_schema_on_line_1_and_passes_it() {
    let mut failures = Vec::new();
    for (file, schema) in shipped() {
        let text = std::fs::read_to_string(&file).unwrap();
        let first = text.lines().next().unwrap_or("");
        let Some(schema) = schema else {
            // A study file: its own shape, no schema (see the header).
            assert!(
                !first.starts_with("#:schema"),
                "{}: a study has no schema",
                file.display()
            );
            assert!(
                text.contains("[[factor]]") || text.contains("[[step]]"),
                "{} is neither a study nor a test plan",
                file.display()
            );
            continue;
        };
        let named = first
            .strip_prefix("#:schema ")
            .map(|r| file.parent().unwrap().join(r));
        let resolves = named.as_ref().and_then(|p| p.canonicalize().ok());
        if resolves != schema.canonicalize().ok() {
            failures.push(format!(
                "{}: line 1 is `{first}`; expected `#:schema <path of {} relative to the file>`",
                file.display(),
                schema.display()
            ));
            continue;
        }
        let errors = schema_errors(&validator(&schema), &toml_to_json(&text));
        if !errors.is_empty() {
            failures.push(format!("{}: {}", file.display(), errors.join("; ")));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn bad_configs_with_unknown_keys_variants_or_types_fail_the_schema() {
    let v = validator(&repo(SCHEMAS[0].0));
    let dir = repo("tests/data/bad-configs");
    let mut checked = Vec::new();
    for e in std::fs::read_dir(&dir).unwrap() {
        let path = e.unwrap().path();
        let text = std::fs::read_to_string(&path).unwrap();
        let expect = text.lines().next().unwrap_or("");
        let shape_error = ["unknown field", "unknown variant", "invalid type"]
            .iter()
            .any(|s| expect.contains(s));
        if !shape_error {
            continue;
        }
        assert!(
            !v.is_valid(&toml_to_json(&text)),
            "{} ({expect}) passes the schema",
            path.display()
        );
        checked.push(path);
    }
    assert!(
        checked.len() >= 6,
        "only {} bad configs checked: {checked:?}",
        checked.len()
    );
}

/// Every table of `value` by its dotted path ("" is the top level).
fn tables(value: &toml::Table, prefix: &str, out: &mut Vec<String>) {
    out.push(prefix.to_string());
    for (k, v) in value {
        if let toml::Value::Table(t) = v {
            let path = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            tables(t, &path, out);
        }
    }
}

fn table_at<'a>(root: &'a mut toml::Table, path: &str) -> &'a mut toml::Table {
    path.split('.')
        .filter(|s| !s.is_empty())
        .fold(root, |t, k| match t.get_mut(k) {
            Some(toml::Value::Table(inner)) => inner,
            _ => panic!("no table {path}"),
        })
}

/// A value of another type than `v`'s: a string for anything but a string, an integer
/// for a string.
fn wrong_type(v: &toml::Value) -> toml::Value {
    match v {
        toml::Value::String(_) => toml::Value::Integer(7),
        _ => toml::Value::String("seven".into()),
    }
}

/// The mutants of one config: an unknown key in each table, and each leaf (outside
/// `road.profile`, whose `kind` selects the shape) replaced by a value of the wrong type.
fn mutants(base: &toml::Table) -> Vec<(String, toml::Table)> {
    let mut paths = Vec::new();
    tables(base, "", &mut paths);
    let mut out = Vec::new();
    for path in &paths {
        let mut m = base.clone();
        table_at(&mut m, path).insert("not_a_key".into(), toml::Value::Integer(1));
        out.push((format!("{path}.not_a_key added"), m));
        let leaves: Vec<(String, toml::Value)> = table_at(&mut base.clone(), path)
            .iter()
            .filter(|(_, v)| !v.is_table())
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        for (k, v) in leaves {
            let mut m = base.clone();
            table_at(&mut m, path).insert(k.clone(), wrong_type(&v));
            out.push((format!("{path}.{k} = {} (wrong type)", wrong_type(&v)), m));
        }
    }
    out
}

#[test]
fn the_schema_refuses_what_the_runner_refuses_in_every_table_of_every_shipped_config() {
    let v = validator(&repo(SCHEMAS[0].0));
    let mut checked = 0;
    let mut failures = Vec::new();
    for (file, schema) in shipped() {
        if schema.as_deref() != Some(repo(SCHEMAS[0].0).as_path()) {
            continue;
        }
        let base: toml::Table = std::fs::read_to_string(&file).unwrap().parse().unwrap();
        for (what, m) in mutants(&base) {
            // The serde layer alone (no range checks, no file I/O): what the schema mirrors.
            let runner_refuses = toml::Value::Table(m.clone())
                .try_into::<BenchConfig>()
                .is_err();
            let json = serde_json::to_value(&m).unwrap();
            if !runner_refuses {
                // A mutant that is not one: the check below would prove nothing.
                failures.push(format!("{}: {what}: the runner accepts it", file.display()));
            } else if v.is_valid(&json) {
                failures.push(format!(
                    "{}: {what}: the runner refuses it, the schema passes it",
                    file.display()
                ));
            }
            checked += 1;
        }
    }
    assert!(checked >= 500, "only {checked} mutants");
    assert!(
        failures.is_empty(),
        "{} of {checked}:\n{}",
        failures.len(),
        failures.join("\n")
    );
}
