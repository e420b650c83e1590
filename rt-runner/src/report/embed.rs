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

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::config::{
    read_input_bytes, BenchConfig, ConfigError, ModelSetup, ProfileSpec, MAX_CSV_BYTES,
};
use crate::log::mcap::LogAttachment;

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

/// SHA-256 of `data` as 64 lowercase hex digits (FIPS 180-4; no dependency for one hash
/// per run).
pub fn sha256_hex(data: &[u8]) -> String {
    const K: [u32; 64] = [
        0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4,
        0xab1c5ed5, 0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe,
        0x9bdc06a7, 0xc19bf174, 0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f,
        0x4a7484aa, 0x5cb0a9dc, 0x76f988da, 0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7,
        0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967, 0x27b70a85, 0x2e1b2138, 0x4d2c6dfc,
        0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85, 0xa2bfe8a1, 0xa81a664b,
        0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070, 0x19a4c116,
        0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
        0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7,
        0xc67178f2,
    ];
    let mut h: [u32; 8] = [
        0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a, 0x510e527f, 0x9b05688c, 0x1f83d9ab,
        0x5be0cd19,
    ];
    let mut msg = data.to_vec();
    msg.push(0x80);
    while msg.len() % 64 != 56 {
        msg.push(0);
    }
    msg.extend_from_slice(&((data.len() as u64).wrapping_mul(8)).to_be_bytes());
    for block in msg.chunks_exact(64) {
        let mut w = [0u32; 64];
        for (i, word) in block.chunks_exact(4).enumerate() {
            w[i] = u32::from_be_bytes([word[0], word[1], word[2], word[3]]);
        }
        for i in 16..64 {
            let s0 = w[i - 15].rotate_right(7) ^ w[i - 15].rotate_right(18) ^ (w[i - 15] >> 3);
            let s1 = w[i - 2].rotate_right(17) ^ w[i - 2].rotate_right(19) ^ (w[i - 2] >> 10);
            w[i] = w[i - 16]
                .wrapping_add(s0)
                .wrapping_add(w[i - 7])
                .wrapping_add(s1);
        }
        let mut v = h;
        for i in 0..64 {
            let s1 = v[4].rotate_right(6) ^ v[4].rotate_right(11) ^ v[4].rotate_right(25);
            let ch = (v[4] & v[5]) ^ (!v[4] & v[6]);
            let t1 = v[7]
                .wrapping_add(s1)
                .wrapping_add(ch)
                .wrapping_add(K[i])
                .wrapping_add(w[i]);
            let s0 = v[0].rotate_right(2) ^ v[0].rotate_right(13) ^ v[0].rotate_right(22);
            let maj = (v[0] & v[1]) ^ (v[0] & v[2]) ^ (v[1] & v[2]);
            let t2 = s0.wrapping_add(maj);
            v = [
                t1.wrapping_add(t2),
                v[0],
                v[1],
                v[2],
                v[3].wrapping_add(t1),
                v[4],
                v[5],
                v[6],
            ];
        }
        for (a, b) in h.iter_mut().zip(v) {
            *a = a.wrapping_add(b);
        }
    }
    h.iter().fold(String::with_capacity(64), |mut s, x| {
        let _ = write!(s, "{x:08x}");
        s
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sha256_matches_the_fips_vectors() {
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert_eq!(
            sha256_hex(b""),
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
        );
        // Two blocks (56 bytes of message).
        assert_eq!(
            sha256_hex(b"abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq"),
            "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1"
        );
    }
}
