//! The policy runtime: a model folder (ONNX + model card) loaded with tract, its card
//! checked against this build's task contract, its batch fixed to the swarm size.

use std::path::{Path, PathBuf};

use serde::Deserialize;
use swarmpilot_sitl::task::{TASK_VERSION, TaskConfig};
use tract_onnx::prelude::*;

/// Why a model folder cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// The model card is missing or malformed.
    #[error("{path}: {problem}")]
    Card {
        /// The card.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// The card names another task contract version.
    #[error(
        "{path}: the model was trained on task contract v{card}, this build speaks v{code}; retrain or use a matching build"
    )]
    Version {
        /// The card.
        path: PathBuf,
        /// Version in the card.
        card: u32,
        /// Version of this build.
        code: u32,
    },
    /// The ONNX file does not load or run, or its shapes do not fit the contract.
    #[error("{path}: {problem}")]
    Model {
        /// The model file.
        path: PathBuf,
        /// What went wrong.
        problem: String,
    },
}

/// What the runtime needs from a model card (other keys are for people).
#[derive(Debug, Clone, Deserialize)]
pub struct ModelCard {
    /// Model name.
    pub name: String,
    /// Algorithm (`dtppo`, `mappo`, ...).
    pub algo: String,
    /// Task contract version it was trained on.
    pub task_version: u32,
    /// Inputs and outputs.
    pub io: CardIo,
}

/// The model's interface as the card states it.
#[derive(Debug, Clone, Deserialize)]
pub struct CardIo {
    /// Input names: `obs`, `step_mask`.
    pub inputs: Vec<String>,
    /// `[-1, L, 1 + n, D]`.
    pub obs_shape: Vec<i64>,
    /// Output names: `action`, `value`.
    pub outputs: Vec<String>,
}

/// A loaded, optimised policy for a fixed batch.
pub struct Policy {
    /// Its card.
    pub card: ModelCard,
    batch: usize,
    window: [usize; 3],
    plan: std::sync::Arc<TypedSimplePlan>,
    path: PathBuf,
}

impl std::fmt::Debug for Policy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Policy")
            .field("card", &self.card.name)
            .field("batch", &self.batch)
            .finish()
    }
}

impl Policy {
    /// Loads `dir/model.toml` and `dir/model.onnx` for `batch` agents.
    pub fn load(dir: &Path, batch: usize) -> Result<Self, PolicyError> {
        let card_path = dir.join("model.toml");
        let text = std::fs::read_to_string(&card_path).map_err(|e| PolicyError::Card {
            path: card_path.clone(),
            problem: format!("cannot read: {e}"),
        })?;
        let card: ModelCard = toml::from_str(&text).map_err(|e| PolicyError::Card {
            path: card_path.clone(),
            problem: e.to_string(),
        })?;
        if card.task_version != TASK_VERSION {
            return Err(PolicyError::Version {
                path: card_path,
                card: card.task_version,
                code: TASK_VERSION,
            });
        }
        let task = TaskConfig::default();
        let expect = [
            task.history as i64,
            task.tokens() as i64,
            task.layout().width() as i64,
        ];
        if card.io.obs_shape.len() != 4 || card.io.obs_shape[1..] != expect {
            return Err(PolicyError::Card {
                path: card_path,
                problem: format!(
                    "io.obs_shape {:?} does not match the task contract [-1, {}, {}, {}]",
                    card.io.obs_shape, expect[0], expect[1], expect[2]
                ),
            });
        }
        let window = [expect[0] as usize, expect[1] as usize, expect[2] as usize];
        let path = dir.join("model.onnx");
        let fail = |e: TractError| PolicyError::Model {
            path: path.clone(),
            problem: format!("{e:#}"),
        };
        let plan = tract_onnx::onnx()
            .model_for_path(&path)
            .map_err(fail)?
            .with_input_fact(
                0,
                f32::fact([batch, window[0], window[1], window[2]]).into(),
            )
            .map_err(fail)?
            .with_input_fact(1, f32::fact([batch, window[0]]).into())
            .map_err(fail)?
            .into_optimized()
            .map_err(fail)?
            .into_runnable()
            .map_err(fail)?;
        Ok(Self {
            card,
            batch,
            window,
            plan,
            path,
        })
    }

    /// The batch the plan was fixed to.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Runs one batch: `obs` is `[B][L][1 + n][D]` raw tokens, `mask` `[B][L]`; returns
    /// `([B][3] actions in [-1, 1], [B] values)`.
    pub fn run(&self, obs: &[f32], mask: &[f32]) -> Result<(Vec<f32>, Vec<f32>), PolicyError> {
        let [l, t, d] = self.window;
        let fail = |e: TractError| PolicyError::Model {
            path: self.path.clone(),
            problem: format!("{e:#}"),
        };
        let obs = Tensor::from_shape(&[self.batch, l, t, d], obs).map_err(fail)?;
        let mask = Tensor::from_shape(&[self.batch, l], mask).map_err(fail)?;
        let out = self
            .plan
            .run(tvec!(obs.into(), mask.into()))
            .map_err(fail)?;
        let action = out[0]
            .to_plain_array_view::<f32>()
            .map_err(fail)?
            .iter()
            .copied()
            .collect();
        let value = out[1]
            .to_plain_array_view::<f32>()
            .map_err(fail)?
            .iter()
            .copied()
            .collect();
        Ok((action, value))
    }
}
