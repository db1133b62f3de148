//! The model card (`model.toml`): what the runtime reads of it.

use std::fmt::Display;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::PolicyError;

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
    /// The file and its text, for errors that name a refused value's line.
    #[serde(skip)]
    path: PathBuf,
    #[serde(skip)]
    text: String,
}

/// `[brake]`: the constants of the braking layer (tools/trainer/brake.py) the policy was
/// trained through; tests/models/ checks them against the daemon's braking rule.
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
        // A card is a page of TOML; its graphs are files of their own.
        let text =
            swarmpilot_sitl::text_file::read(&path, 1 << 20).map_err(|e| PolicyError::Card {
                path: path.clone(),
                problem: format!("cannot read: {e}"),
            })?;
        let mut card: Self = toml::from_str(&text).map_err(|e| PolicyError::Card {
            path: path.clone(),
            problem: e.to_string(),
        })?;
        (card.path, card.text) = (path, text);
        Ok(card)
    }

    /// The card's refusal of its `field` (dotted: `brake.accel`, `io.obs_shape`), naming
    /// the field's line where the card has it.
    pub(super) fn refuse(&self, field: &str, problem: impl Display) -> PolicyError {
        let line = swarmpilot_sitl::toml_line::line_of(&self.text, field)
            .map_or_else(String::new, |l| format!("line {l}, "));
        PolicyError::Card {
            path: self.path.clone(),
            problem: format!("{line}`{field}`: {problem}"),
        }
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
    /// `step [B, 1 + n, D], cache [K, 2, L - 1, B, E], cache_mask [L - 1, B] -> action
    /// [B, 3], value [B], entries [K, 2, B, E]`.
    pub graph: String,
    /// `[K, 2, L - 1, -1, E]`: slot-major.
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

/// Refuses a goal (named, shared-frame NED) more than the task's goal radius outside the
/// altitudes the model's braking layer holds drones in (its card's `[brake]` floor and
/// ceiling less its keep): the drone would never arrive. `model` names the folder.
pub fn goals_within_band<'a>(
    card: &ModelCard,
    model: &Path,
    goals: impl IntoIterator<Item = (&'a str, swarmpilot_sitl::Vec3)>,
) -> Result<(), String> {
    let Some(b) = &card.brake else {
        return Ok(());
    };
    let reach = swarmpilot_sitl::task::TaskConfig::default().goal_radius;
    let (lo, hi) = (b.floor + b.keep, b.ceiling - b.keep);
    for (name, goal) in goals {
        let alt = -goal.z;
        if !(lo - reach..=hi + reach).contains(&alt) {
            return Err(format!(
                "{name}: goal at {alt:.1} m is more than the goal radius ({reach} m) outside \
                 {lo:.1}-{hi:.1} m, the altitudes {} holds drones in (model.toml [brake] floor \
                 {} and ceiling {}, less keep {}): it would never be reached",
                model.display(),
                b.floor,
                b.ceiling,
                b.keep
            ));
        }
    }
    Ok(())
}
