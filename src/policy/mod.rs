//! The policy runtime: a model folder (ONNX + model card) loaded with tract, its card
//! checked against this build's task contract, its batch fixed to the swarm size.
//!
//! A model whose card has a `[split]` section (DTPPO and its ablations) runs as its two
//! halves: the per-step spatial encoder and the temporal transformer + heads. Each step's
//! code is kept and reused while it stays in an agent's window, so a tick encodes one step
//! per agent instead of L. Reuse is exact: a code is reused only for a window step whose
//! raw tokens equal those it was computed from. Where the card says `[split] brake =
//! "runtime"`, the heads' action then passes the braking layer here ([`PolicyBrake`]).
//!
//! A model whose card has a `[step]` section (the causal DTPPO) runs its step graph once
//! per new step with each drone's keys and values cached between calls ([`step`]).

use std::path::{Path, PathBuf};

mod brake;
mod card;
mod graph;
mod split;
use graph::{check_outputs, feed, plan};
mod step;
pub use brake::PolicyBrake;
#[cfg(test)]
pub(crate) use brake::trained_card;
pub use card::{CardBrake, CardIo, CardSplit, CardStep, ModelCard, goals_within_band};

use swarmpilot_sitl::task::{RUNS_VERSIONS, TASK_VERSION, TaskConfig};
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

/// A loaded, optimised policy for a fixed batch.
pub struct Policy {
    /// The model card it was loaded from, checked against the graphs.
    pub card: ModelCard,
    batch: usize,
    window: [usize; 3],
    engine: Engine,
    path: PathBuf,
    /// Each batch slot's cruise ceiling (m), held by the runtime braking layer.
    tops: Vec<f32>,
}

/// Each plan's run state is kept between calls: a fresh one per call (`plan.run`) costs a
/// quarter to a third of a tick for graphs this small.
enum Engine {
    /// One graph over the whole window, and its input names in order.
    Full(Box<TypedSimpleState>, Vec<String>),
    /// Encoder + heads with the codes kept between calls.
    Split(Box<split::Split>),
    /// The causal step graph with each drone's cache kept between calls.
    Step(Box<step::Stepper>),
}

impl std::fmt::Debug for Policy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Policy")
            .field("card", &self.card.name)
            .field("batch", &self.batch)
            .field("engine", &self.engine_name())
            .finish()
    }
}

impl Policy {
    /// Loads `dir/model.toml` and the model for `batch` agents, as flight runs it: its split
    /// halves when the card has them, else `dir/model.onnx`; actions only (the plans drop
    /// the value head, which only diagnostics read).
    pub fn load(dir: &Path, batch: usize) -> Result<Self, PolicyError> {
        Self::load_with(dir, batch, true, false)
    }

    /// As [`Policy::load`], always from the one-graph `model.onnx` (for comparisons).
    pub fn load_full(dir: &Path, batch: usize) -> Result<Self, PolicyError> {
        Self::load_with(dir, batch, false, false)
    }

    /// As [`Policy::load`] (`split`) or [`Policy::load_full`], with the value output too:
    /// [`Policy::run`] then returns the values.
    pub fn load_with_values(dir: &Path, batch: usize, split: bool) -> Result<Self, PolicyError> {
        Self::load_with(dir, batch, split, true)
    }

    fn load_with(dir: &Path, batch: usize, split: bool, values: bool) -> Result<Self, PolicyError> {
        let card = ModelCard::read(dir)?;
        let card_path = dir.join("model.toml");
        if !RUNS_VERSIONS.contains(&card.task_version) {
            return Err(PolicyError::Version {
                path: card_path,
                card: card.task_version,
                code: TASK_VERSION,
            });
        }
        if card.task_version != TASK_VERSION {
            tracing::warn!(
                "{}: trained on task contract v{}, run on v{TASK_VERSION} (same layout; see docs/task.md)",
                card_path.display(),
                card.task_version
            );
        }
        let task = TaskConfig::default();
        let expect = [
            task.history as i64,
            task.tokens() as i64,
            task.layout().width() as i64,
        ];
        if card.io.obs_shape.len() != 4 || card.io.obs_shape[1..] != expect {
            return Err(card.refuse(
                "io.obs_shape",
                format!(
                    "{:?} does not match the task contract [-1, {}, {}, {}]",
                    card.io.obs_shape, expect[0], expect[1], expect[2]
                ),
            ));
        }
        let window = [expect[0] as usize, expect[1] as usize, expect[2] as usize];
        let [l, t, d] = window;
        let (engine, path) = match (card.step.clone(), card.split.clone()) {
            (Some(st), _) if split => {
                let brake = runtime_brake(&card, st.brake.as_deref(), "step", &task)?;
                let path = dir.join(&st.graph);
                let stepper = step::load_step(&path, &card, &st, batch, window, values, brake)?;
                (Engine::Step(Box::new(stepper)), path)
            }
            (_, Some(sp)) if split => {
                let brake = runtime_brake(&card, sp.brake.as_deref(), "split", &task)?;
                split::load_split(dir, &sp, batch, window, values, brake)?
            }
            _ => {
                let path = dir.join("model.onnx");
                let keep = if values {
                    None
                } else {
                    Some(["action"].as_slice())
                };
                let (full, names) = plan(
                    &path,
                    &[("obs", vec![batch, l, t, d]), ("step_mask", vec![batch, l])],
                    keep,
                )?;
                check_outputs(&full, &heads_outputs(batch, values), &path)?;
                (Engine::Full(Box::new(full), names), path)
            }
        };
        Ok(Self {
            card,
            batch,
            window,
            engine,
            path,
            tops: vec![f32::INFINITY; batch],
        })
    }

    /// The batch the plan was fixed to.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Whether the model runs as its two halves with codes kept between calls.
    pub fn is_split(&self) -> bool {
        matches!(self.engine, Engine::Split(_))
    }

    /// Whether the model runs its causal step graph with each drone's cache kept.
    pub fn is_stepped(&self) -> bool {
        matches!(self.engine, Engine::Step(_))
    }

    /// `"full"`, `"split"` or `"step"`: how the model runs.
    pub fn engine_name(&self) -> &'static str {
        match &self.engine {
            Engine::Full(..) => "full",
            Engine::Split(_) => "split",
            Engine::Step(_) => "step",
        }
    }

    /// Steps encoded so far: by the split encoder, or by the step graph for a drone (0 for
    /// a one-graph model).
    pub fn encoded_steps(&self) -> u64 {
        match &self.engine {
            Engine::Split(s) => s.encoded,
            Engine::Step(s) => s.stepped,
            Engine::Full(..) => 0,
        }
    }

    /// Holds the drones within altitudes `[lo, hi]` where the runtime applies the braking
    /// layer ([`PolicyBrake::hold_within`]); false when the model has none to set (no
    /// layer, or one inside its graph, whose band is the trained one).
    pub fn hold_within(&mut self, lo: f32, hi: f32) -> bool {
        let brake = match &mut self.engine {
            Engine::Split(sp) => sp.brake.as_mut(),
            Engine::Step(st) => st.brake.as_mut(),
            Engine::Full(..) => None,
        };
        brake.map(|b| b.hold_within(lo, hi)).is_some()
    }

    /// Stops the drone in batch slot i at altitude `tops[i]` (its cruise ceiling) where the
    /// runtime applies the braking layer; false when the model has none to set.
    pub fn cruise_under(&mut self, tops: &[f32]) -> bool {
        for (slot, &top) in self.tops.iter_mut().zip(tops) {
            *slot = top;
        }
        self.brake().is_some()
    }

    /// The braking layer the runtime applies after the model, if it does.
    fn brake(&self) -> Option<&PolicyBrake> {
        match &self.engine {
            Engine::Split(sp) => sp.brake.as_ref(),
            Engine::Step(st) => st.brake.as_ref(),
            Engine::Full(..) => None,
        }
    }

    /// Runs one batch: `obs` is `[B][L][1 + n][D]` raw tokens, `mask` `[B][L]`; returns
    /// `([B][3] actions in [-1, 1], [B] values)`, the values where loaded with them
    /// ([`Policy::load_with_values`]).
    pub fn run(
        &mut self,
        obs: &[f32],
        mask: &[f32],
    ) -> Result<(Vec<f32>, Option<Vec<f32>>), PolicyError> {
        let [l, t, d] = self.window;
        let b = self.batch;
        let path = self.path.clone();
        let fail = |e: TractError| PolicyError::Model {
            path: path.clone(),
            problem: format!("{e:#}"),
        };
        if obs.len() != b * l * t * d || mask.len() != b * l {
            return Err(PolicyError::Model {
                path,
                problem: format!(
                    "{} obs floats and {} mask floats for a batch of {b} windows of [{l}, {t}, {d}]",
                    obs.len(),
                    mask.len()
                ),
            });
        }
        let (mut action, values) = match &mut self.engine {
            Engine::Step(st) => st.run(obs, mask, [b, l, t, d]).map_err(fail)?,
            Engine::Full(plan, names) => {
                let obs = Tensor::from_shape(&[b, l, t, d], obs).map_err(fail)?;
                let mask = Tensor::from_shape(&[b, l], mask).map_err(fail)?;
                let out = plan
                    .run(feed(
                        names,
                        vec![("obs", obs.into()), ("step_mask", mask.into())],
                    ))
                    .map_err(fail)?;
                action_and_values(&out).map_err(fail)?
            }
            Engine::Split(sp) => sp.run(obs, mask, [b, l, t, d]).map_err(fail)?,
        };
        if let Some(brake) = self.brake() {
            let step = t * d;
            for (i, a) in action.chunks_exact_mut(3).enumerate() {
                let at = (i * l + l - 1) * step;
                let braked =
                    brake.apply_under([a[0], a[1], a[2]], &obs[at..at + step], d, self.tops[i]);
                a.copy_from_slice(&braked);
            }
        }
        Ok((action, values))
    }
}

/// A plan's outputs as `(action, value)`: the first, and the second where it was kept.
fn action_and_values(out: &TVec<TValue>) -> TractResult<(Vec<f32>, Option<Vec<f32>>)> {
    let flat = |i: usize| -> TractResult<Vec<f32>> {
        Ok(out[i]
            .to_plain_array_view::<f32>()?
            .iter()
            .copied()
            .collect())
    };
    let values = if out.len() > 1 { Some(flat(1)?) } else { None };
    Ok((flat(0)?, values))
}

/// What a model's action (and, when kept, value) outputs must be, in order.
fn heads_outputs(batch: usize, values: bool) -> Vec<(&'static str, Vec<usize>)> {
    let mut out = vec![("action", vec![batch, 3])];
    if values {
        out.push(("value", vec![batch]));
    }
    out
}

/// The braking layer a `[split]` or `[step]` section leaves to the runtime, if it does. Its
/// speed limits must be the ones `task` maps actions to: with others it would brake a
/// velocity other than the one flown.
fn runtime_brake(
    card: &ModelCard,
    which: Option<&str>,
    section: &str,
    task: &TaskConfig,
) -> Result<Option<PolicyBrake>, PolicyError> {
    let field = format!("{section}.brake");
    match which {
        None => Ok(None),
        Some("runtime") => match &card.brake {
            Some(b) => {
                for (key, card_v, task_v) in [
                    ("brake.max_speed_h", b.max_speed_h, task.max_speed_h),
                    ("brake.max_speed_v", b.max_speed_v, task.max_speed_v),
                ] {
                    if let Some(v) = card_v
                        && (v - task_v).abs() > 1e-6 * task_v
                    {
                        let why = format!("{v}, but the task maps actions to {task_v} m/s");
                        return Err(card.refuse(key, why));
                    }
                }
                PolicyBrake::new(b, task.layout().rays())
                    .map(Some)
                    .map_err(|(key, problem)| card.refuse(&key, problem))
            }
            None => Err(card.refuse(&field, "\"runtime\" but the card has no [brake]")),
        },
        Some(other) => Err(card.refuse(&field, format!("{other:?}: only \"runtime\" is known"))),
    }
}
