//! The run's configuration as Foxglove parameters (read-only).
//!
//! `config.SECTION.KEY` holds every key of the config file as given (the TOML the log
//! attaches), `resolved.*` a few values the run derived from it (the cycle period, the
//! force and slew limits in use). Nothing here can be written: the listener refuses every
//! set request.

use foxglove::websocket::{Parameter, ParameterValue};

use crate::config::BenchConfig;

/// A TOML value as a parameter value (dates as their text).
fn value_of(v: &toml::Value) -> ParameterValue {
    match v {
        toml::Value::String(s) => ParameterValue::String(s.clone()),
        toml::Value::Integer(i) => ParameterValue::Integer(*i),
        toml::Value::Float(f) => ParameterValue::Float64(*f),
        toml::Value::Boolean(b) => ParameterValue::Bool(*b),
        toml::Value::Datetime(d) => ParameterValue::String(d.to_string()),
        toml::Value::Array(a) => ParameterValue::Array(a.iter().map(value_of).collect()),
        toml::Value::Table(t) => {
            ParameterValue::Dict(t.iter().map(|(k, v)| (k.clone(), value_of(v))).collect())
        }
    }
}

/// Flattens tables into `prefix.key` parameters; arrays stay one parameter.
fn flatten(prefix: &str, table: &toml::Table, out: &mut Vec<Parameter>) {
    for (k, v) in table {
        let name = format!("{prefix}.{k}");
        match v {
            toml::Value::Table(t) => flatten(&name, t, out),
            other => out.push(Parameter {
                name,
                r#type: None,
                value: Some(value_of(other)),
            }),
        }
    }
}

/// Every parameter the live view serves.
pub(super) fn config_parameters(cfg: &BenchConfig) -> Vec<Parameter> {
    let mut out = Vec::new();
    if let Ok(table) = cfg.source_text.parse::<toml::Table>() {
        flatten("config", &table, &mut out);
    }
    let float = |name: &str, v: f64| Parameter {
        name: format!("resolved.{name}"),
        r#type: None,
        value: Some(ParameterValue::Float64(v)),
    };
    out.push(float("period_us", cfg.run.period_us as f64));
    out.push(float("dt_s", cfg.dt_s()));
    out.push(float("max_force_n", cfg.actuator.max_force_n));
    out.push(float("duration_s", cfg.run.duration_s));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_config_file_becomes_dotted_parameters() {
        let mut cfg = BenchConfig::paper_default();
        cfg.source_text = "[run]\nduration_s = 2.5\n[controller.pid]\nkp = 3\n".into();
        let params = config_parameters(&cfg);
        let get = |n: &str| {
            params
                .iter()
                .find(|p| p.name == n)
                .and_then(|p| p.value.clone())
        };
        assert_eq!(
            get("config.run.duration_s"),
            Some(ParameterValue::Float64(2.5))
        );
        assert_eq!(
            get("config.controller.pid.kp"),
            Some(ParameterValue::Integer(3))
        );
        assert_eq!(
            get("resolved.max_force_n"),
            Some(ParameterValue::Float64(cfg.actuator.max_force_n))
        );
    }
}
