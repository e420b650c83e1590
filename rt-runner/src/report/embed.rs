//! What a run embeds in its log so that a later report derives everything from the log,
//! never from files that may have changed since (issue 23 item 7):
//!
//! * `resolved.toml`: the config as it ran. The source config's table with `[vehicle]`
//!   replaced by every resolved parameter inline (a vehicle file's values merged with the
//!   inline ones), the run length and period after command-line overrides, and a CSV
//!   road pointing at the `road.csv` attachment. A comment header names the files it was
//!   resolved from, with their SHA-256.
//! * `road.csv`: the CSV road's bytes as they were read, for a CSV road only.
//!
//! [`resolved_config`] is the report's side: the config rebuilt from those attachments
//! alone.

use std::path::{Path, PathBuf};

use crate::config::{
    read_input_bytes, BenchConfig, ConfigError, ModelSetup, ProfileSpec, MAX_CSV_BYTES,
};
use std::fmt::Write as _;

use crate::log::mcap::LogAttachment;
use crate::log::metadata::sha256_hex;

/// The resolved config's attachment name.
pub const RESOLVED_ATTACHMENT_NAME: &str = "resolved.toml";
/// The CSV road's attachment name.
pub const ROAD_CSV_ATTACHMENT_NAME: &str = "road.csv";

/// The attachments `run` writes after `config.toml` (see the [module docs](self)).
pub fn resolved_attachments(cfg: &BenchConfig) -> Result<Vec<LogAttachment>, ConfigError> {
    let mut table: toml::Table = cfg.source_text.parse().unwrap_or_default();
    let mut header = String::from(
        "# The config as rt-runner run resolved it: every vehicle parameter inline, the\n\
         # run length after command-line overrides, a CSV road from the road.csv attachment.\n",
    );
    let (p, name) = cfg.vehicle()?;
    if let Some(f) = &cfg.vehicle.file {
        let path = cfg.base_dir.join(f);
        let sha = read_input_bytes(&path, MAX_CSV_BYTES, "vehicle file")
            .map(|b| sha256_hex(&b))
            .unwrap_or_else(|e| format!("unreadable now: {e}"));
        let _ = writeln!(header, "# vehicle file: {} (sha256 {sha})", path.display());
    }
    let mut vehicle = toml::Table::new();
    vehicle.insert("name".into(), name.into());
    let tyre = match cfg.tyre_model() {
        plant::TyreModel::Linear => "linear",
        plant::TyreModel::Unilateral => "unilateral",
    };
    vehicle.insert("tyre".into(), tyre.into());
    for (k, v) in [
        ("sprung_mass_kg", p.sprung_mass_kg),
        ("pitch_inertia_kgm2", p.pitch_inertia_kgm2),
        ("front_unsprung_mass_kg", p.front_unsprung_mass_kg),
        ("rear_unsprung_mass_kg", p.rear_unsprung_mass_kg),
        ("cg_to_front_axle_m", p.cg_to_front_axle_m),
        ("cg_to_rear_axle_m", p.cg_to_rear_axle_m),
        ("front_spring_n_per_m", p.front_spring_n_per_m),
        ("rear_spring_n_per_m", p.rear_spring_n_per_m),
        ("front_tyre_n_per_m", p.front_tyre_n_per_m),
        ("rear_tyre_n_per_m", p.rear_tyre_n_per_m),
        ("front_damper_ns_per_m", p.front_damper_ns_per_m),
        ("rear_damper_ns_per_m", p.rear_damper_ns_per_m),
        ("wheelbase_m", p.wheelbase_m),
    ] {
        vehicle.insert(k.into(), v.into());
    }
    table.insert("vehicle".into(), vehicle.into());
    let run = table
        .entry("run")
        .or_insert_with(|| toml::Table::new().into());
    if let Some(run) = run.as_table_mut() {
        run.insert("duration_s".into(), cfg.run.duration_s.into());
        run.insert("period_us".into(), (cfg.run.period_us as i64).into());
    }
    let mut out = Vec::new();
    if let ProfileSpec::Csv { file } = &cfg.road.profile {
        let path = cfg.base_dir.join(file);
        let bytes = read_input_bytes(&path, MAX_CSV_BYTES, "CSV road")
            .map_err(|e| ConfigError::new("road.profile.file", e.to_string()))?;
        let _ = writeln!(
            header,
            "# CSV road: {} (sha256 {}, {} bytes), embedded as {ROAD_CSV_ATTACHMENT_NAME}",
            path.display(),
            sha256_hex(&bytes),
            bytes.len()
        );
        if let Some(profile) = table
            .get_mut("road")
            .and_then(|r| r.get_mut("profile"))
            .and_then(toml::Value::as_table_mut)
        {
            profile.insert("file".into(), ROAD_CSV_ATTACHMENT_NAME.into());
        }
        out.push(LogAttachment {
            name: ROAD_CSV_ATTACHMENT_NAME.into(),
            media_type: "text/csv".into(),
            data: bytes,
        });
    }
    let text = format!("{header}{}", toml::to_string(&table).unwrap_or_default());
    out.insert(
        0,
        LogAttachment {
            name: RESOLVED_ATTACHMENT_NAME.into(),
            media_type: "application/toml".into(),
            data: text.into_bytes(),
        },
    );
    Ok(out)
}

/// The config and its model set-up rebuilt from a log's `resolved.toml` (and `road.csv`)
/// attachments alone, reading no file the run read. A CSV road is handed to the config
/// loader through a private temporary directory, removed before this returns (the model
/// set-up has read it by then).
pub fn resolved_config(
    resolved: &[u8],
    road_csv: Option<&[u8]>,
) -> Result<(BenchConfig, ModelSetup), ConfigError> {
    let text = std::str::from_utf8(resolved)
        .map_err(|e| ConfigError::new("", format!("{RESOLVED_ATTACHMENT_NAME}: {e}")))?;
    let with_setup = |c: BenchConfig| c.model_setup().map(|s| (c, s));
    let Some(csv) = road_csv else {
        // No file is referenced: the vehicle is inline, the road is not a CSV.
        return BenchConfig::from_toml(text, Path::new("/nonexistent-resolved-config-dir"))
            .and_then(with_setup);
    };
    let dir = private_dir().map_err(|e| ConfigError::new("", e))?;
    let result = std::fs::write(dir.join(ROAD_CSV_ATTACHMENT_NAME), csv)
        .map_err(|e| ConfigError::new("", format!("{}: {e}", dir.display())))
        .and_then(|()| BenchConfig::from_toml(text, &dir))
        // The CSV is read when the model is set up: do it while the file exists.
        .and_then(with_setup);
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn private_dir() -> Result<PathBuf, String> {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let dir = std::env::temp_dir().join(format!(
        "halfcar-report-road-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir(&dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    Ok(dir)
}
