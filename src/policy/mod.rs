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
mod step;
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
    /// The step graph, when the model is causal.
    pub step: Option<CardStep>,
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

/// `[step]`: the causal model's step graph (tools/trainer/halves.py `Step`).
#[derive(Debug, Clone, Deserialize)]
pub struct CardStep {
    /// `step [B, 1 + n, D], cache [B, K, 2, L - 1, E], cache_mask [B, L - 1] -> action
    /// [B, 3], value [B], entries [B, K, 2, E]`.
    pub graph: String,
    /// `[-1, K, 2, L - 1, E]`.
    pub cache_shape: Vec<i64>,
    /// As [`CardSplit::brake`].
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
    /// The causal step graph with each drone's cache kept between calls.
    Step(Box<step::Stepper>),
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
        let rays = task.layout().rays();
        let (engine, path) = match (card.step.clone(), card.split.clone()) {
            (Some(st), _) if split => {
                let brake = runtime_brake(&card, st.brake.as_deref(), "step", &card_path, rays)?;
                let path = dir.join(&st.graph);
                let stepper = load_step(&path, &st, batch, window, values, brake)?;
                (Engine::Step(Box::new(stepper)), path)
            }
            (_, Some(sp)) if split => {
                let brake = runtime_brake(&card, sp.brake.as_deref(), "split", &card_path, rays)?;
                load_split(dir, &sp, batch, window, values, brake)?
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
                let out = sp.heads.run(feed(&sp.heads_inputs, inputs)).map_err(fail)?;
                action_and_values(&out).map_err(fail)?
            }
        };
        let brake = match &self.engine {
            Engine::Split(sp) => sp.brake.as_ref(),
            Engine::Step(st) => st.brake.as_ref(),
            Engine::Full(..) => None,
        };
        if let Some(brake) = brake {
            let step = t * d;
            for (i, a) in action.chunks_exact_mut(3).enumerate() {
                let at = (i * l + l - 1) * step;
                let braked = brake.apply([a[0], a[1], a[2]], &obs[at..at + step], d);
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

/// The braking layer a `[split]` or `[step]` section leaves to the runtime, if it does.
fn runtime_brake(
    card: &ModelCard,
    which: Option<&str>,
    section: &str,
    card_path: &Path,
    rays: usize,
) -> Result<Option<PolicyBrake>, PolicyError> {
    let problem = match which {
        None => return Ok(None),
        Some("runtime") => match &card.brake {
            Some(b) => match PolicyBrake::new(b, rays) {
                Ok(layer) => return Ok(Some(layer)),
                Err(problem) => problem,
            },
            None => format!("[{section}] brake = \"runtime\" but the card has no [brake]"),
        },
        Some(other) => format!("[{section}] brake = {other:?}: only \"runtime\" is known"),
    };
    Err(PolicyError::Card {
        path: card_path.to_path_buf(),
        problem,
    })
}

/// The split engine (encoder + heads) and the heads' path.
fn load_split(
    dir: &Path,
    sp: &CardSplit,
    batch: usize,
    [l, t, d]: [usize; 3],
    values: bool,
    brake: Option<PolicyBrake>,
) -> Result<(Engine, PathBuf), PolicyError> {
    let enc_path = dir.join(&sp.encoder);
    let (encoder, _) = plan(&enc_path, &[("step", vec![batch, t, d])], None)?;
    let heads_path = dir.join(&sp.heads);
    let keep = if values {
        None
    } else {
        Some(["action"].as_slice())
    };
    let (heads, heads_inputs) = plan(
        &heads_path,
        &[
            ("codes", vec![batch, l, sp.code_width]),
            ("step_mask", vec![batch, l]),
            ("ego", vec![batch, d]),
            ("neighbours", vec![batch, t - 1, d]),
        ],
        keep,
    )?;
    let codes =
        Tensor::zero::<f32>(&[batch, l, sp.code_width]).map_err(|e| PolicyError::Model {
            path: heads_path.clone(),
            problem: format!("{e:#}"),
        })?;
    let engine = Engine::Split(Box::new(Split {
        encoder,
        heads,
        heads_inputs,
        width: sp.code_width,
        last_obs: vec![0.0; batch * l * t * d],
        codes: codes.into_tvalue(),
        known: vec![false; batch * l],
        spare_codes: None,
        spare_known: Vec::new(),
        encoded: 0,
        brake,
    }));
    Ok((engine, heads_path))
}

/// The step engine for the graph at `path`, its cache shaped as the card says.
fn load_step(
    path: &Path,
    st: &CardStep,
    batch: usize,
    [l, t, d]: [usize; 3],
    values: bool,
    brake: Option<PolicyBrake>,
) -> Result<step::Stepper, PolicyError> {
    let shape = &st.cache_shape;
    let fits = shape.len() == 5
        && shape[2] == 2
        && shape[3] == l as i64 - 1
        && shape[1] > 0
        && shape[4] > 0;
    if !fits {
        return Err(PolicyError::Model {
            path: path.to_path_buf(),
            problem: format!(
                "[step] cache_shape {shape:?} is not [-1, K, 2, {}, E]",
                l - 1
            ),
        });
    }
    let (layers, slots, width) = (shape[1] as usize, l - 1, shape[4] as usize);
    let keep = if values {
        None
    } else {
        Some(["action", "entries"].as_slice())
    };
    let (plan, inputs) = plan(
        path,
        &[
            ("step", vec![batch, t, d]),
            ("cache", vec![batch, layers, 2, slots, width]),
            ("cache_mask", vec![batch, slots]),
        ],
        keep,
    )?;
    if inputs != ["step", "cache", "cache_mask"] {
        return Err(PolicyError::Model {
            path: path.to_path_buf(),
            problem: format!("inputs {inputs:?}, expected [\"step\", \"cache\", \"cache_mask\"]"),
        });
    }
    let outputs = if values {
        step::StepOutputs {
            action: 0,
            value: Some(1),
            entries: 2,
        }
    } else {
        step::StepOutputs {
            action: 0,
            value: None,
            entries: 1,
        }
    };
    Ok(step::Stepper {
        plan,
        outputs,
        layers,
        slots,
        width,
        cache: vec![0.0; batch * layers * 2 * slots * width],
        cache_mask: vec![0.0; batch * slots],
        last_obs: Vec::new(),
        last_mask: Vec::new(),
        stepped: 0,
        brake,
    })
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
/// by name; one the runtime does not know is refused. With `keep` the plan computes those
/// outputs alone, in that order (`action` falls back to the first output where none is so
/// named), and tract drops the nodes only the others need.
fn plan(
    path: &Path,
    inputs: &[(&str, Vec<usize>)],
    keep: Option<&[&str]>,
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
    if let Some(keep) = keep {
        let outputs = model.output_outlets().map_err(fail)?.to_vec();
        let mut selected = Vec::new();
        for name in keep {
            let found = model
                .find_outlet_label(name)
                .filter(|o| outputs.contains(o))
                .or(outputs.first().copied().filter(|_| *name == "action"));
            let Some(outlet) = found else {
                return Err(PolicyError::Model {
                    path: path.to_path_buf(),
                    problem: format!("no output named `{name}`"),
                });
            };
            selected.push(outlet);
        }
        model.select_output_outlets(&selected).map_err(fail)?;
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
