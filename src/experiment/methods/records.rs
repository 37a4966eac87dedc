//! What a model run records beyond its metrics, for `mbns plot`: each transferred individual's
//! predicted and real descriptor with the ensemble's disagreement (`transfers.npz`), and the
//! holdout loss per epoch of each training (`training.jsonl`).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::data::npz::{Array, Npz};
use crate::model::{EnsembleModel, Propagator};
use crate::policy::Trajectories;
use crate::{Error, Result};

/// What the model predicted for each transferred individual and what the real system gave, in
/// transfer order (`transfers.npz`: `iteration (T,)`, `predicted_bd (T, d)`, `bd (T, d)`,
/// `disagreement (T,)`).
#[derive(Debug, Clone, Default)]
pub(crate) struct TransferLog {
    pub(crate) iteration: Vec<i64>,
    pub(crate) predicted_bd: Vec<f64>,
    pub(crate) bd: Vec<f64>,
    pub(crate) disagreement: Vec<f64>,
}

impl TransferLog {
    pub(crate) fn arrays(&self, d: usize) -> Vec<(&'static str, Array)> {
        let n = self.iteration.len();
        vec![
            ("iteration", Array::i64(&[n], self.iteration.clone())),
            ("predicted_bd", Array::f64(&[n, d], self.predicted_bd.clone())),
            ("bd", Array::f64(&[n, d], self.bd.clone())),
            ("disagreement", Array::f64(&[n], self.disagreement.clone())),
        ]
    }

    /// Reads `transfers.npz` of a checkpoint; a checkpoint written before it existed gives an
    /// empty log.
    pub(crate) fn read(path: &Path, d: usize) -> Result<Self> {
        if !path.exists() {
            return Ok(Self::default());
        }
        let f = Npz::read(path)?;
        let (_, iteration) = f.ints("iteration")?;
        let (sp, predicted_bd) = f.floats("predicted_bd")?;
        let (sb, bd) = f.floats("bd")?;
        let (_, disagreement) = f.floats("disagreement")?;
        let n = iteration.len();
        if sp != [n, d] || sb != [n, d] || disagreement.len() != n {
            return Err(Error::bad_file(path, "arrays of different lengths"));
        }
        Ok(Self {
            iteration,
            predicted_bd,
            bd,
            disagreement,
        })
    }
}

/// One line of `training.jsonl`: the holdout loss after each epoch of one training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct TrainingLog {
    /// The iteration whose search used the model (0: the bootstrap model).
    pub(crate) iteration: usize,
    #[serde(with = "nullable_vec")]
    pub(crate) holdout_loss: Vec<f64>,
}

/// Non-finite losses as `null`, like the metrics.
mod nullable_vec {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
        let o: Vec<Option<f64>> = v.iter().map(|x| x.is_finite().then_some(*x)).collect();
        o.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        let o: Vec<Option<f64>> = Vec::deserialize(d)?;
        Ok(o.into_iter().map(|x| x.unwrap_or(f64::NAN)).collect())
    }
}

pub(crate) fn jsonl<T: Serialize>(items: &[T]) -> String {
    items
        .iter()
        .map(|m| serde_json::to_string(m).unwrap_or_default() + "\n")
        .collect()
}

pub(crate) fn read_training(path: &Path) -> Result<Vec<TrainingLog>> {
    if !path.exists() {
        return Ok(vec![]);
    }
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    text.lines()
        .map(|l| serde_json::from_str(l).map_err(|e| Error::bad_file(path, e.to_string())))
        .collect()
}

/// Mean ensemble disagreement over every step of `tr`, and over each trajectory's steps.
pub(crate) fn mean_disagreement(model: &EnsembleModel, tr: &Trajectories) -> (f64, Vec<f64>) {
    if tr.n == 0 || model.members() < 2 {
        return (0.0, vec![0.0; tr.n]);
    }
    let (o, a) = (tr.obs_dim, tr.act_dim);
    let history = model.norm.history;
    let (mut obs, mut act, mut ps, mut pa) = (vec![], vec![], vec![], vec![]);
    for i in 0..tr.n {
        let s = tr.states_of(i);
        let ac = tr.actions_of(i);
        for t in 0..tr.lengths[i] {
            obs.extend_from_slice(&s[t * o..(t + 1) * o]);
            act.extend_from_slice(&ac[t * a..(t + 1) * a]);
            if history {
                let p = t.saturating_sub(1);
                ps.extend_from_slice(&s[p * o..(p + 1) * o]);
                if t == 0 {
                    pa.extend(std::iter::repeat_n(0.0, a));
                } else {
                    pa.extend_from_slice(&ac[p * a..(p + 1) * a]);
                }
            }
        }
    }
    let n = obs.len() / o;
    if n == 0 {
        return (0.0, vec![0.0; tr.n]);
    }
    let mut prop = Propagator::new(model, n, crate::model::Propagation::Mean);
    let mut d = vec![0.0; n];
    prop.disagreement(&obs, &act, history.then_some((&ps[..], &pa[..])), &mut d);
    let mut each = Vec::with_capacity(tr.n);
    let mut at = 0;
    for &len in &tr.lengths {
        let part = &d[at..at + len];
        each.push(if len > 0 {
            part.iter().sum::<f64>() / len as f64
        } else {
            0.0
        });
        at += len;
    }
    (d.iter().sum::<f64>() / n as f64, each)
}
