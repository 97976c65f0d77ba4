//! The replay configuration: tables by name, and the log.
//!
//! Why this exists: DESIGN.md section 8 wants TOML configs typed with serde, unknown fields
//! refused and every default written once; this file is the one place replay's defaults live.
//! `ReplayConfig::from_toml_str("")` is the default configuration.
//!
//! ```toml
//! [log]
//! dir = "replay-log"
//! segment_bytes = 268435456
//! fsync = "before_ack"         # or { lossy_every_n = 64 }, "lossy_os_writeback"
//!
//! [tables.train]
//! max_steps = 1000000
//! samples_per_insert = 512.0
//! tolerance = 10240.0
//! min_size = 1024
//! seq_len = 64
//! batch_size = 16
//! # proprio_size = 24         # optional: fixed sizes; otherwise the first chunk decides
//! # action_size = 6
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::log::{FsyncPolicy, MIN_SEGMENT_BYTES};

/// The whole replay service's configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplayConfig {
    pub log: LogConfig,
    /// Tables by name; the name is also the table's log subdirectory.
    pub tables: BTreeMap<String, TableConfig>,
}

/// The durable segment log (see `log.rs`). Each table logs to `dir/<table name>/`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LogConfig {
    pub dir: PathBuf,
    /// A segment is closed once a record would take it past this many bytes. Eviction drops
    /// whole segments, so this is also how much evicted data the log may keep.
    pub segment_bytes: u64,
    pub fsync: FsyncPolicy,
}

/// One table: a uniform sampler, a FIFO remover and a samples-per-insert rate limiter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TableConfig {
    /// FIFO capacity in steps.
    pub max_steps: u64,
    /// Sampled steps per inserted step (the train ratio).
    pub samples_per_insert: f64,
    /// How far, in sampled steps, sampling may run ahead of or behind the ratio (Reverb's
    /// error buffer). Must be at least `batch_size x seq_len / 2`.
    pub tolerance: f64,
    /// Stored steps before the first sample is allowed.
    pub min_size: u64,
    /// Steps per sampled sequence (T).
    pub seq_len: usize,
    /// Sequences per batch (B).
    pub batch_size: usize,
    /// If set, chunks with another proprio size are refused; if not, the first chunk decides.
    pub proprio_size: Option<usize>,
    /// If set, chunks with another action size are refused; if not, the first chunk decides.
    pub action_size: Option<usize>,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            log: LogConfig::default(),
            tables: BTreeMap::from([("train".to_string(), TableConfig::default())]),
        }
    }
}

impl Default for LogConfig {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("replay-log"),
            segment_bytes: 256 << 20,
            fsync: FsyncPolicy::BeforeAck,
        }
    }
}

impl Default for TableConfig {
    fn default() -> Self {
        Self {
            max_steps: 1_000_000,
            samples_per_insert: 512.0,
            tolerance: 10.0 * 16.0 * 64.0,
            min_size: 1024,
            seq_len: 64,
            batch_size: 16,
            proprio_size: None,
            action_size: None,
        }
    }
}

/// A configuration that cannot be used; names the field and the fix.
#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("cannot read replay config {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("replay config does not parse: {message}")]
    Toml { message: String },
    #[error("replay config: {field} = {value} is invalid: {reason}")]
    BadValue {
        field: String,
        value: String,
        reason: String,
    },
}

impl ReplayConfig {
    /// Parses and validates TOML; missing fields take the defaults above.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let config: ReplayConfig = toml::from_str(text).map_err(|e| ConfigError::Toml {
            message: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text)
    }

    /// Checks every value that would otherwise fail later or deadlock.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |field: String, value: String, reason: &str| {
            Err(ConfigError::BadValue {
                field,
                value,
                reason: reason.into(),
            })
        };
        if self.log.segment_bytes < MIN_SEGMENT_BYTES {
            return bad(
                "log.segment_bytes".into(),
                self.log.segment_bytes.to_string(),
                &format!("must be at least {MIN_SEGMENT_BYTES}"),
            );
        }
        if self.log.fsync == FsyncPolicy::LossyEveryN(0) {
            return bad(
                "log.fsync".into(),
                "{ lossy_every_n = 0 }".into(),
                "lossy_every_n must be at least 1 (or use \"before_ack\" / \"lossy_os_writeback\")",
            );
        }
        if self.tables.is_empty() {
            return bad(
                "tables".into(),
                "{}".into(),
                "configure at least one table, e.g. [tables.train]",
            );
        }
        for (name, table) in &self.tables {
            let field = |f: &str| format!("tables.{name}.{f}");
            if name.is_empty()
                || !name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            {
                return bad(format!("tables.{name:?}"), name.clone(), "table names are non-empty and use only letters, digits, '_' and '-' (they name log directories)");
            }
            if table.max_steps == 0 {
                return bad(field("max_steps"), "0".into(), "must be at least 1");
            }
            if !(table.samples_per_insert.is_finite() && table.samples_per_insert > 0.0) {
                return bad(
                    field("samples_per_insert"),
                    table.samples_per_insert.to_string(),
                    "must be a finite number above 0",
                );
            }
            if !(table.tolerance.is_finite() && table.tolerance >= 0.0) {
                return bad(
                    field("tolerance"),
                    table.tolerance.to_string(),
                    "must be a finite number, 0 or more",
                );
            }
            if table.min_size > table.max_steps {
                return bad(
                    field("min_size"),
                    table.min_size.to_string(),
                    &format!(
                        "must not exceed max_steps ({}), or sampling never starts",
                        table.max_steps
                    ),
                );
            }
            if table.seq_len == 0 || table.seq_len as u64 > table.max_steps {
                return bad(
                    field("seq_len"),
                    table.seq_len.to_string(),
                    &format!("must be 1 to max_steps ({})", table.max_steps),
                );
            }
            if table.batch_size == 0 {
                return bad(field("batch_size"), "0".into(), "must be at least 1");
            }
            let batch_steps = (table.batch_size * table.seq_len) as f64;
            if batch_steps > 2.0 * table.tolerance {
                return bad(
                    field("tolerance"),
                    table.tolerance.to_string(),
                    &format!(
                        "must be at least batch_size x seq_len / 2 = {}, or a batch can never be sampled",
                        batch_steps / 2.0
                    ),
                );
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_toml_is_the_default_config_and_it_is_valid() {
        let config = ReplayConfig::from_toml_str("").unwrap();
        assert_eq!(config, ReplayConfig::default());
        assert_eq!(config.tables["train"].samples_per_insert, 512.0);
        assert_eq!(config.log.fsync, FsyncPolicy::BeforeAck);
    }

    #[test]
    fn fsync_policies_parse_from_toml() {
        for (text, policy) in [
            ("\"before_ack\"", FsyncPolicy::BeforeAck),
            ("\"lossy_os_writeback\"", FsyncPolicy::LossyOsWriteback),
            ("{ lossy_every_n = 8 }", FsyncPolicy::LossyEveryN(8)),
        ] {
            let config = ReplayConfig::from_toml_str(&format!("[log]\nfsync = {text}\n")).unwrap();
            assert_eq!(config.log.fsync, policy);
        }
        // The names before the durable default said when, not what a crash may lose: refused,
        // and the error lists the names there are now.
        for old in ["\"always\"", "\"never\"", "{ every_n = 8 }"] {
            let err = ReplayConfig::from_toml_str(&format!("[log]\nfsync = {old}\n")).unwrap_err();
            let text = err.to_string();
            assert!(
                text.contains("before_ack") && text.contains("lossy_os_writeback"),
                "{old}: {text}"
            );
        }
    }

    #[test]
    fn tables_override_defaults_field_by_field() {
        let config =
            ReplayConfig::from_toml_str("[tables.walker]\nmax_steps = 5000\nmin_size = 100\n")
                .unwrap();
        assert_eq!(
            config.tables.len(),
            1,
            "naming tables replaces the default table"
        );
        let walker = &config.tables["walker"];
        assert_eq!((walker.max_steps, walker.min_size), (5000, 100));
        assert_eq!(walker.seq_len, TableConfig::default().seq_len);
    }

    #[test]
    fn unknown_fields_are_refused_with_their_name() {
        let err = ReplayConfig::from_toml_str("[tables.train]\nmax_step = 5\n").unwrap_err();
        assert!(err.to_string().contains("max_step"), "{err}");
        let err = ReplayConfig::from_toml_str("[logs]\n").unwrap_err();
        assert!(err.to_string().contains("logs"), "{err}");
    }

    #[test]
    fn values_that_would_deadlock_or_fail_later_are_refused_by_field() {
        let cases = [
            (
                "[tables.train]\ntolerance = 100.0\n",
                "tables.train.tolerance",
            ),
            (
                "[tables.train]\nmin_size = 2000000\n",
                "tables.train.min_size",
            ),
            (
                "[tables.train]\nsamples_per_insert = 0.0\n",
                "tables.train.samples_per_insert",
            ),
            ("[tables.\"a/b\"]\n", "a/b"),
            ("[log]\nsegment_bytes = 10\n", "log.segment_bytes"),
            ("[log]\nfsync = { lossy_every_n = 0 }\n", "log.fsync"),
        ];
        for (text, field) in cases {
            let err = ReplayConfig::from_toml_str(text).unwrap_err();
            assert!(matches!(err, ConfigError::BadValue { .. }), "{text}: {err}");
            assert!(err.to_string().contains(field), "{text}: {err}");
        }
    }
}
