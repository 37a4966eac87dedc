//! The model file: self-describing and checked on load.
//!
//! Layout (all integers little-endian):
//! - 8 bytes magic `MBNSMODL`;
//! - u32 format version ([`FORMAT_VERSION`]);
//! - u64 length of the JSON header, then the header (UTF-8): environment, dimensions,
//!   architecture, log-std bounds, normaliser statistics, training config and summary (with the
//!   holdout loss of every training attempt and the kept one's seed), number of weights and the
//!   FNV-1a 64 checksum of the weight bytes;
//! - the weights: `n_params` f32, in the network's member-major layout.
//!
//! Written to a temporary file in the same directory, then renamed, so a crash never leaves a
//! half-written model under the final name.

use std::io::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::EnsembleModel;
use super::network::{Arch, Ensemble, LogStdBounds};
use super::normalizer::Normalizer;
use super::train::{TrainConfig, TrainSummary};
use crate::{Error, Result};

/// Magic bytes at the start of a model file.
pub const MAGIC: &[u8; 8] = b"MBNSMODL";
/// Version of the layout described above.
pub const FORMAT_VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    env: String,
    obs_dim: usize,
    act_dim: usize,
    arch: Arch,
    bounds: LogStdBounds,
    normalizer: Normalizer,
    config: TrainConfig,
    summary: TrainSummary,
    n_params: usize,
    weights_fnv1a64: String,
}

fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// The file's bytes for `model`.
pub fn to_bytes(model: &EnsembleModel) -> Vec<u8> {
    let mut weights = Vec::with_capacity(model.net.params.len() * 4);
    for &w in &model.net.params {
        weights.extend_from_slice(&w.to_le_bytes());
    }
    let header = Header {
        env: model.env.clone(),
        obs_dim: model.obs_dim,
        act_dim: model.act_dim,
        arch: model.net.arch.clone(),
        bounds: model.bounds,
        normalizer: model.norm.clone(),
        config: model.config.clone(),
        summary: model.summary.clone(),
        n_params: model.net.params.len(),
        weights_fnv1a64: format!("{:016x}", fnv1a64(&weights)),
    };
    // Serialising plain data to JSON cannot fail (no maps with non-string keys); NaN losses are
    // written as null by serde_json.
    let json = serde_json::to_vec_pretty(&header).expect("model header serialises");
    let mut out = Vec::with_capacity(20 + json.len() + weights.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    out.extend_from_slice(&weights);
    out
}

/// The JSON header of a model file (magic, version and lengths checked, weights not), for
/// `mbns model info`-style listings.
pub fn header_json(bytes: &[u8]) -> std::result::Result<&str, String> {
    let (json, _) = split(bytes)?;
    std::str::from_utf8(json).map_err(|e| format!("bad header: {e}"))
}

/// Splits a model file into header and weight bytes after checking magic, version and lengths.
fn split(bytes: &[u8]) -> std::result::Result<(&[u8], &[u8]), String> {
    if bytes.len() < 20 || &bytes[..8] != MAGIC {
        return Err("not an mbns model file (bad magic)".into());
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    if version != FORMAT_VERSION {
        return Err(format!(
            "model format version {version}, this build reads version {FORMAT_VERSION}"
        ));
    }
    let hlen = u64::from_le_bytes(bytes[12..20].try_into().expect("8 bytes"));
    let rest = &bytes[20..];
    if hlen > rest.len() as u64 {
        return Err(format!(
            "truncated: header of {hlen} bytes, {} left in the file",
            rest.len()
        ));
    }
    Ok(rest.split_at(hlen as usize))
}

/// Parses and validates a model file's bytes; the message says what is wrong (the caller adds
/// the path).
pub fn from_bytes(bytes: &[u8]) -> std::result::Result<EnsembleModel, String> {
    let (json, weights) = split(bytes)?;
    let h: Header = serde_json::from_slice(json).map_err(|e| format!("bad header: {e}"))?;
    let a = &h.arch;
    let copies = if h.config.history { 2 } else { 1 };
    if h.obs_dim == 0
        || h.act_dim == 0
        || h.obs_dim
            .checked_add(h.act_dim)
            .and_then(|d| d.checked_mul(copies))
            != Some(a.in_dim)
        || h.obs_dim.checked_mul(2) != Some(a.out_dim)
    {
        return Err(
            "header dimensions are inconsistent (in_dim = obs + act, twice that with history; out_dim = 2 obs)".into(),
        );
    }
    if h.config.history != h.normalizer.history {
        return Err("header: the configuration's history and the normaliser's disagree".into());
    }
    if let Some(l) = &h.normalizer.linear
        && (l.w.len() != (a.in_dim + 1) * h.obs_dim || !l.w.iter().all(|v| v.is_finite()))
    {
        return Err("header: the normaliser's linear part needs (in_dim + 1) × obs_dim finite values".into());
    }
    if a.members == 0 || a.hidden.is_empty() || a.hidden.contains(&0) {
        return Err("header architecture needs members > 0 and non-empty hidden layers".into());
    }
    h.normalizer.validate(h.obs_dim, h.act_dim)?;
    let per_member = a.layer_dims().iter().try_fold(0usize, |acc, &(i, o)| {
        acc.checked_add(i.checked_mul(o)?.checked_add(o)?)
    });
    let n_params = per_member
        .and_then(|p| p.checked_mul(a.members))
        .ok_or("architecture too large")?;
    if h.n_params != n_params {
        return Err(format!(
            "header says {} weights, the architecture has {n_params}",
            h.n_params
        ));
    }
    if weights.len() as u128 != 4 * n_params as u128 {
        return Err(format!(
            "truncated or padded: {} weight bytes, expected {}",
            weights.len(),
            4 * n_params as u128
        ));
    }
    if format!("{:016x}", fnv1a64(weights)) != h.weights_fnv1a64 {
        return Err("weights checksum mismatch (corrupted file)".into());
    }
    let params: Vec<f32> = weights
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
        .collect();
    if params.iter().any(|w| !w.is_finite()) {
        return Err("non-finite weights".into());
    }
    let net = Ensemble::from_params(h.arch, params).ok_or("weight count mismatch")?;
    Ok(EnsembleModel {
        env: h.env,
        obs_dim: h.obs_dim,
        act_dim: h.act_dim,
        net,
        norm: h.normalizer,
        bounds: h.bounds,
        config: h.config,
        summary: h.summary,
    })
}

impl EnsembleModel {
    /// Writes the model to `path` (temporary file + rename).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let bytes = to_bytes(self);
        // JSON has no NaN or infinity: a model whose header holds one would be written but never
        // load. Nothing is written unless the bytes read back.
        from_bytes(&bytes).map_err(|m| {
            Error::invalid(
                path.as_ref().display().to_string(),
                format!("the model would not load back ({m}); not written"),
            )
        })?;
        crate::data::npz::write_atomic(path.as_ref(), |w| w.write_all(&bytes))
    }

    /// Reads and validates a model file; any problem is one error naming the file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        // Bounded: `/dev/zero` or a huge file is refused instead of read until memory runs out.
        let bytes = crate::limits::read_file(path)?;
        from_bytes(&bytes).map_err(|m| Error::bad_file(path, m))
    }
}
