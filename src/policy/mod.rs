//! The policy runtime: a model folder (ONNX + model card) loaded with tract, its card
//! checked against this build's task contract, its batch fixed to the swarm size.
//!
//! A model whose card has a `[split]` section (DTPPO and its ablations) runs as its two
//! halves: the per-step spatial encoder and the temporal transformer + heads. Each step's
//! code is kept and reused while it stays in an agent's window, so a tick encodes one step
//! per agent instead of L. Reuse is exact: a code is reused only for a window step whose
//! raw tokens equal those it was computed from. Where the card says `[split] brake =
//! "runtime"`, the heads' action then passes the braking layer here ([`PolicyBrake`]).

use std::path::{Path, PathBuf};

mod brake;
pub use brake::PolicyBrake;

use serde::Deserialize;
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
    /// The two halves, when the model has them.
    pub split: Option<CardSplit>,
    /// The braking layer's constants, when the policy was trained through it.
    pub brake: Option<CardBrake>,
}

/// `[brake]`: the constants of the braking layer (tools/trainer/brake.py) the policy was
/// trained through; tests/models.rs checks them against the daemon's braking rule.
#[derive(Debug, Clone, Deserialize)]
pub struct CardBrake {
    /// Keep-out distance from a surface (m).
    pub keep: f32,
    /// Deceleration (m/s^2).
    pub accel: f32,
    /// Reaction time (s).
    pub reaction: f32,
    /// The autopilot's velocity time constant (s).
    pub response: f32,
    /// Back out of the keep-out at depth / horizon (s).
    pub horizon: f32,
    /// Floor and ceiling of the altitude band (m).
    pub floor: f32,
    /// See `floor`.
    pub ceiling: f32,
    /// Drone keep-out, centre to centre (m), when the layer keeps drones apart.
    pub separation: Option<f32>,
    /// The lead the separation is judged from (s).
    pub lead: Option<f32>,
    /// The task's speed limits the action maps to (m/s); needed where the runtime applies
    /// the layer.
    pub max_speed_h: Option<f32>,
    /// See `max_speed_h`.
    pub max_speed_v: Option<f32>,
}

impl ModelCard {
    /// Reads and parses `dir/model.toml` (no contract check: see [`Policy::load`]).
    pub fn read(dir: &Path) -> Result<Self, PolicyError> {
        let path = dir.join("model.toml");
        let text = std::fs::read_to_string(&path).map_err(|e| PolicyError::Card {
            path: path.clone(),
            problem: format!("cannot read: {e}"),
        })?;
        toml::from_str(&text).map_err(|e| PolicyError::Card {
            path,
            problem: e.to_string(),
        })
    }
}

/// `[split]`: the model's per-step encoder and per-window heads as files of their own.
#[derive(Debug, Clone, Deserialize)]
pub struct CardSplit {
    /// `step [B, 1 + n, D] -> code [B, code_width]`: the spatial code, then the heads'
    /// terms that depend on that step alone (the card's `code_parts`).
    pub encoder: String,
    /// `codes [B, L, code_width], step_mask [B, L] -> action [B, 3], value [B]` (heads
    /// exported before the ego's terms moved into the encoder also take `ego [B, D]`; those
    /// exported while they held a braking layer with separation, `neighbours [B, n, D]`).
    pub heads: String,
    /// Width of one step's encoder output, which the runtime keeps per step.
    pub code_width: usize,
    /// `"runtime"` where the heads end before the braking layer and the runtime applies
    /// `[brake]` to their action ([`PolicyBrake`]); absent where the heads hold the layer
    /// (or the policy has none).
    pub brake: Option<String>,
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
    engine: Engine,
    path: PathBuf,
}

/// Each plan's run state is kept between calls: a fresh one per call (`plan.run`) costs a
/// quarter to a third of a tick for graphs this small.
enum Engine {
    /// One graph over the whole window, and its input names in order.
    Full(Box<TypedSimpleState>, Vec<String>),
    /// Encoder + heads with the codes kept between calls.
    Split(Box<Split>),
}

struct Split {
    encoder: TypedSimpleState,
    heads: TypedSimpleState,
    /// The heads' input names in order (older exports also take `ego`, or `neighbours`:
    /// [`CardSplit::heads`]).
    heads_inputs: Vec<String>,
    width: usize,
    /// The previous call's windows `[B][L][T * D]`, whose codes `[B, L, W]` are kept: the
    /// heads' input as it was fed (shared, not copied).
    last_obs: Vec<f32>,
    codes: TValue,
    /// Whether `codes` holds a real step's code at `[b][j]`.
    known: Vec<bool>,
    /// The call before last's buffers, reused for the next call (no allocation per tick);
    /// `None` while tract still holds that tensor.
    spare_codes: Option<Tensor>,
    spare_known: Vec<bool>,
    /// Steps encoded so far (for tests and benchmarks).
    encoded: u64,
    /// The braking layer the runtime applies to the heads' action.
    brake: Option<PolicyBrake>,
}

impl std::fmt::Debug for Policy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Policy")
            .field("card", &self.card.name)
            .field("batch", &self.batch)
            .field("split", &matches!(self.engine, Engine::Split(_)))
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
            return Err(PolicyError::Card {
                path: card_path,
                problem: format!(
                    "io.obs_shape {:?} does not match the task contract [-1, {}, {}, {}]",
                    card.io.obs_shape, expect[0], expect[1], expect[2]
                ),
            });
        }
        let window = [expect[0] as usize, expect[1] as usize, expect[2] as usize];
        let [l, t, d] = window;
        let (engine, path) = match card.split.clone().filter(|_| split) {
            Some(sp) => {
                let brake = match sp.brake.as_deref() {
                    None => None,
                    Some("runtime") => {
                        let layer = card
                            .brake
                            .as_ref()
                            .ok_or_else(|| {
                                "[split] brake = \"runtime\" but the card has no [brake]"
                                    .to_string()
                            })
                            .and_then(|b| PolicyBrake::new(b, task.layout().rays()));
                        Some(layer.map_err(|problem| PolicyError::Card {
                            path: card_path.clone(),
                            problem,
                        })?)
                    }
                    Some(other) => {
                        return Err(PolicyError::Card {
                            path: card_path,
                            problem: format!(
                                "[split] brake = {other:?}: only \"runtime\" is known"
                            ),
                        });
                    }
                };
                let enc_path = dir.join(&sp.encoder);
                let (encoder, _) = plan(&enc_path, &[("step", vec![batch, t, d])], true)?;
                let heads_path = dir.join(&sp.heads);
                let (heads, heads_inputs) = plan(
                    &heads_path,
                    &[
                        ("codes", vec![batch, l, sp.code_width]),
                        ("step_mask", vec![batch, l]),
                        ("ego", vec![batch, d]),
                        ("neighbours", vec![batch, t - 1, d]),
                    ],
                    values,
                )?;
                let engine = Engine::Split(Box::new(Split {
                    encoder,
                    heads,
                    heads_inputs,
                    width: sp.code_width,
                    last_obs: vec![0.0; batch * l * t * d],
                    codes: Tensor::zero::<f32>(&[batch, l, sp.code_width])
                        .map_err(|e| PolicyError::Model {
                            path: heads_path.clone(),
                            problem: format!("{e:#}"),
                        })?
                        .into_tvalue(),
                    known: vec![false; batch * l],
                    spare_codes: None,
                    spare_known: Vec::new(),
                    encoded: 0,
                    brake,
                }));
                (engine, heads_path)
            }
            None => {
                let path = dir.join("model.onnx");
                let (full, names) = plan(
                    &path,
                    &[("obs", vec![batch, l, t, d]), ("step_mask", vec![batch, l])],
                    values,
                )?;
                (Engine::Full(Box::new(full), names), path)
            }
        };
        Ok(Self {
            card,
            batch,
            window,
            engine,
            path,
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

    /// Steps the split encoder has encoded so far (0 for a one-graph model).
    pub fn encoded_steps(&self) -> u64 {
        match &self.engine {
            Engine::Split(s) => s.encoded,
            Engine::Full(..) => 0,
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
        let out = match &mut self.engine {
            Engine::Full(plan, names) => {
                let obs = Tensor::from_shape(&[b, l, t, d], obs).map_err(fail)?;
                let mask = Tensor::from_shape(&[b, l], mask).map_err(fail)?;
                plan.run(feed(
                    names,
                    vec![("obs", obs.into()), ("step_mask", mask.into())],
                ))
                .map_err(fail)?
            }
            Engine::Split(sp) => {
                sp.refresh(obs, mask, [b, l, t, d]).map_err(fail)?;
                let codes = sp.codes.clone();
                let mask = Tensor::from_shape(&[b, l], mask).map_err(fail)?;
                // The current step's tokens of window i: the ego's, then the neighbours'.
                let step = t * d;
                let current = |i: usize, tokens: std::ops::Range<usize>| {
                    let at = (i * l + l - 1) * step;
                    obs[at + tokens.start * d..at + tokens.end * d]
                        .iter()
                        .copied()
                };
                let mut inputs = vec![("codes", codes), ("step_mask", mask.into())];
                // Heads exported before the ego's terms moved into the encoder read `ego`.
                if sp.heads_inputs.iter().any(|n| n == "ego") {
                    let ego: Vec<f32> = (0..b).flat_map(|i| current(i, 0..1)).collect();
                    let ego = Tensor::from_shape(&[b, d], &ego).map_err(fail)?;
                    inputs.push(("ego", ego.into()));
                }
                if sp.heads_inputs.iter().any(|n| n == "neighbours") {
                    let others: Vec<f32> = (0..b).flat_map(|i| current(i, 1..t)).collect();
                    let others = Tensor::from_shape(&[b, t - 1, d], &others).map_err(fail)?;
                    inputs.push(("neighbours", others.into()));
                }
                sp.heads.run(feed(&sp.heads_inputs, inputs)).map_err(fail)?
            }
        };
        let flat = |i: usize| -> Result<Vec<f32>, PolicyError> {
            Ok(out[i]
                .to_plain_array_view::<f32>()
                .map_err(fail)?
                .iter()
                .copied()
                .collect())
        };
        let mut action = flat(0)?;
        if let Engine::Split(sp) = &self.engine
            && let Some(brake) = &sp.brake
        {
            let step = t * d;
            for (i, a) in action.chunks_exact_mut(3).enumerate() {
                let at = (i * l + l - 1) * step;
                let braked = brake.apply([a[0], a[1], a[2]], &obs[at..at + step], d);
                a.copy_from_slice(&braked);
            }
        }
        let values = if out.len() > 1 { Some(flat(1)?) } else { None };
        Ok((action, values))
    }
}

impl Split {
    /// Brings `codes` up to date for the windows `obs`: a real step whose raw tokens equal
    /// the previous call's next-newer step takes that step's code; every other real step
    /// is encoded, `B` at a time. Padding steps get zeros (the heads ignore them).
    fn refresh(&mut self, obs: &[f32], mask: &[f32], [b, l, t, d]: [usize; 4]) -> TractResult<()> {
        let (step, w) = (t * d, self.width);
        let mut codes = match self.spare_codes.take() {
            Some(c) => c,
            None => Tensor::zero::<f32>(&[b, l, w])?,
        };
        let mut known = std::mem::take(&mut self.spare_known);
        known.clear();
        known.resize(b * l, false);
        let mut missing = Vec::new();
        {
            let prev = self.codes.try_as_plain_ram()?.as_slice::<f32>()?;
            let mut view = codes.try_as_plain_ram_mut()?;
            let out = view.as_slice_mut::<f32>()?;
            for i in 0..b {
                for j in 0..l {
                    let slot = i * l + j;
                    let row = slot * w..(slot + 1) * w;
                    if mask[slot] < 0.5 {
                        out[row].fill(0.0);
                        continue;
                    }
                    let raw = &obs[slot * step..(slot + 1) * step];
                    let prev_slot = slot + 1;
                    if j + 1 < l
                        && self.known[prev_slot]
                        && self.last_obs[prev_slot * step..(prev_slot + 1) * step] == *raw
                    {
                        out[row].copy_from_slice(&prev[prev_slot * w..(prev_slot + 1) * w]);
                        known[slot] = true;
                    } else {
                        missing.push(slot);
                    }
                }
            }
            for chunk in missing.chunks(b) {
                let mut input = vec![0.0f32; b * step];
                for (r, &slot) in chunk.iter().enumerate() {
                    input[r * step..(r + 1) * step]
                        .copy_from_slice(&obs[slot * step..(slot + 1) * step]);
                }
                let got = self
                    .encoder
                    .run(tvec!(Tensor::from_shape(&[b, t, d], &input)?.into()))?;
                let got = got[0].try_as_plain_ram()?.as_slice::<f32>()?;
                for (r, &slot) in chunk.iter().enumerate() {
                    out[slot * w..(slot + 1) * w].copy_from_slice(&got[r * w..(r + 1) * w]);
                    known[slot] = true;
                }
                self.encoded += chunk.len() as u64;
            }
        }
        let old = std::mem::replace(&mut self.codes, codes.into_tvalue());
        // Free again once the heads have dropped it (they did, by the end of their run).
        self.spare_codes = Arc::try_unwrap(old.into_arc_tensor()).ok();
        self.spare_known = std::mem::replace(&mut self.known, known);
        self.last_obs.copy_from_slice(obs);
        Ok(())
    }
}

/// A run state of the tract plan for the ONNX file at `path`, each input fixed to the shape
/// `inputs` gives for its name, and the model's input names in its order. An exporter drops inputs a graph
/// does not use (older heads read `ego`, newer ones do not), so inputs are matched
/// by name; one the runtime does not know is refused. Without `all_outputs` the plan
/// computes the `action` output alone (the first, if none is so named) and tract drops the
/// nodes only the others need.
fn plan(
    path: &Path,
    inputs: &[(&str, Vec<usize>)],
    all_outputs: bool,
) -> Result<(TypedSimpleState, Vec<String>), PolicyError> {
    let fail = |e: TractError| PolicyError::Model {
        path: path.to_path_buf(),
        problem: format!("{e:#}"),
    };
    let mut model = tract_onnx::onnx().model_for_path(path).map_err(fail)?;
    let names: Vec<String> = model
        .input_outlets()
        .map_err(fail)?
        .iter()
        .map(|o| model.node(o.node).name.clone())
        .collect();
    for (i, name) in names.iter().enumerate() {
        let Some((_, shape)) = inputs.iter().find(|(n, _)| n == name) else {
            return Err(PolicyError::Model {
                path: path.to_path_buf(),
                problem: format!(
                    "input `{name}` is not one of {:?}",
                    inputs.iter().map(|(n, _)| *n).collect::<Vec<_>>()
                ),
            });
        };
        model = model
            .with_input_fact(i, f32::fact(shape.as_slice()).into())
            .map_err(fail)?;
    }
    if !all_outputs {
        let outputs = model.output_outlets().map_err(fail)?;
        let action = model
            .find_outlet_label("action")
            .filter(|o| outputs.contains(o))
            .or(outputs.first().copied());
        if let Some(action) = action {
            model.select_output_outlets(&[action]).map_err(fail)?;
        }
    }
    let plan = model
        .into_optimized()
        .map_err(fail)?
        .into_runnable()
        .map_err(fail)?;
    Ok((TypedSimpleState::new(&plan).map_err(fail)?, names))
}

/// The tensors in `by_name` that the model takes, in its input order.
fn feed(names: &[String], by_name: Vec<(&str, TValue)>) -> TVec<TValue> {
    let mut by_name = by_name;
    names
        .iter()
        .filter_map(|n| {
            let i = by_name.iter().position(|(m, _)| m == n)?;
            Some(by_name.swap_remove(i).1)
        })
        .collect()
}
