//! A checkpoint's identity and integrity (`digest.json`): the resolved configuration, the mbns
//! version and the environment's revision it was made with, and a CRC-32 of each of its files.
//! `--resume` refuses a checkpoint of another configuration, mbns or environment revision, and
//! falls back from a damaged one to the previous one, which is kept until the next is complete.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::env::Env;
use crate::{Error, Result};

/// What a checkpoint was made with: the resolved configuration, the mbns version and the
/// environment's revision. Resuming needs all three unchanged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct CkptIdentity {
    config: String,
    mbns: String,
    env_revision: u32,
}

impl CkptIdentity {
    pub(crate) fn of(c: &crate::experiment::config::RunConfig, env: &dyn Env) -> Self {
        Self {
            config: c.to_toml(),
            mbns: env!("CARGO_PKG_VERSION").to_string(),
            env_revision: env.revision(),
        }
    }
}

/// `digest.json` of a checkpoint: its identity and the CRC-32 of each of its files, written
/// last, so a checkpoint without one is incomplete.
#[derive(Serialize, Deserialize)]
struct CkptDigest {
    identity: CkptIdentity,
    files: std::collections::BTreeMap<String, String>,
}

fn file_crc(path: &Path) -> Result<String> {
    let bytes = crate::limits::read_file(path)?;
    Ok(format!("{:08x}", crc32fast::hash(&bytes)))
}

/// The configuration keys (dotted) whose values differ between two TOML texts.
fn changed_keys(a: &str, b: &str) -> Vec<String> {
    fn flat(prefix: &str, v: &toml::Value, out: &mut std::collections::BTreeMap<String, String>) {
        match v {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    flat(&key, v, out);
                }
            }
            v => {
                out.insert(prefix.to_string(), v.to_string());
            }
        }
    }
    let parse = |s: &str| {
        let mut m = std::collections::BTreeMap::new();
        if let Ok(v) = s.parse::<toml::Table>() {
            flat("", &toml::Value::Table(v), &mut m);
        }
        m
    };
    let (a, b) = (parse(a), parse(b));
    let mut keys: Vec<String> = a
        .keys()
        .chain(b.keys())
        .filter(|k| a.get(*k) != b.get(*k))
        .cloned()
        .collect();
    keys.sort();
    keys.dedup();
    keys
}

/// Why a checkpoint cannot be resumed.
pub(crate) enum CkptProblem {
    /// Made with another configuration, mbns or environment: no older checkpoint helps.
    Identity(String),
    /// Incomplete or corrupted: an older checkpoint may be intact.
    Damaged(Error),
}

pub(crate) fn verify_checkpoint(dir: &Path, identity: &CkptIdentity) -> std::result::Result<(), CkptProblem> {
    let dp = dir.join("digest.json");
    let damaged = |msg: String| CkptProblem::Damaged(Error::bad_file(&dp, msg));
    let text = std::fs::read_to_string(&dp)
        .map_err(|e| damaged(format!("unreadable ({e}): incomplete checkpoint")))?;
    let d: CkptDigest = serde_json::from_str(&text).map_err(|e| damaged(format!("malformed: {e}")))?;
    let what = dir.display();
    if d.identity.mbns != identity.mbns {
        return Err(CkptProblem::Identity(format!(
            "{what}: written by mbns {}, this is {}",
            d.identity.mbns, identity.mbns
        )));
    }
    if d.identity.env_revision != identity.env_revision {
        return Err(CkptProblem::Identity(format!(
            "{what}: made with revision {} of the environment, which is now at {}",
            d.identity.env_revision, identity.env_revision
        )));
    }
    if d.identity.config != identity.config {
        return Err(CkptProblem::Identity(format!(
            "{what}: the run's config.toml changed since this checkpoint (keys: {}); resuming needs the configuration it was made with",
            changed_keys(&d.identity.config, &identity.config).join(", ")
        )));
    }
    for (name, crc) in &d.files {
        let p = dir.join(name);
        match file_crc(&p) {
            Ok(c) if c == *crc => {}
            Ok(_) => {
                return Err(CkptProblem::Damaged(Error::bad_file(
                    &p,
                    "changed or corrupted since the checkpoint was written",
                )));
            }
            Err(e) => return Err(CkptProblem::Damaged(e)),
        }
    }
    Ok(())
}

/// Writes `digest.json` into the finished checkpoint folder `dir`: every file in it, by CRC-32.
pub(crate) fn write_digest(dir: &Path, identity: &CkptIdentity) -> Result<()> {
    let mut files = std::collections::BTreeMap::new();
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    for e in rd {
        let e = e.map_err(|e| Error::io(dir, e))?;
        let name = e.file_name().to_string_lossy().into_owned();
        if name != "digest.json" && e.path().is_file() {
            files.insert(name, file_crc(&e.path())?);
        }
    }
    let digest = CkptDigest {
        identity: identity.clone(),
        files,
    };
    let p = dir.join("digest.json");
    let text = serde_json::to_string_pretty(&digest).map_err(|e| Error::json(&p, e))?;
    std::fs::write(&p, text).map_err(|e| Error::io(&p, e))
}
