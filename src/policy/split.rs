//! The split engine: the per-step spatial encoder and the temporal transformer + heads,
//! each step's code kept and reused while it stays in a drone's window.

use std::path::{Path, PathBuf};

use tract_onnx::prelude::*;

use super::graph::{check_outputs, feed, plan};
use super::{CardSplit, Engine, PolicyBrake, PolicyError, action_and_values, heads_outputs};

/// The two plans and the codes kept between calls.
pub(super) struct Split {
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
    pub(super) encoded: u64,
    /// The braking layer the runtime applies to the heads' action.
    pub(super) brake: Option<PolicyBrake>,
}

/// The split engine (encoder + heads) and the heads' path.
pub(super) fn load_split(
    dir: &Path,
    sp: &CardSplit,
    batch: usize,
    [l, t, d]: [usize; 3],
    values: bool,
    brake: Option<PolicyBrake>,
) -> Result<(Engine, PathBuf), PolicyError> {
    let enc_path = dir.join(&sp.encoder);
    let (encoder, _) = plan(&enc_path, &[("step", vec![batch, t, d])], None)?;
    check_outputs(
        &encoder,
        &[("codes", vec![batch, sp.code_width])],
        &enc_path,
    )?;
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
    check_outputs(&heads, &heads_outputs(batch, values), &heads_path)?;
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

impl Split {
    /// Actions `[B][3]` (before any brake) and values for the windows `obs` `[B][L][T][D]`:
    /// the codes refreshed, then the heads.
    pub(super) fn run(
        &mut self,
        obs: &[f32],
        mask: &[f32],
        [b, l, t, d]: [usize; 4],
    ) -> TractResult<(Vec<f32>, Option<Vec<f32>>)> {
        self.refresh(obs, mask, [b, l, t, d])?;
        let codes = self.codes.clone();
        let mask = Tensor::from_shape(&[b, l], mask)?;
        let mut inputs = vec![("codes", codes), ("step_mask", mask.into())];
        // Heads exported before the ego's terms moved into the encoder read the current
        // step's tokens too.
        let step = t * d;
        let current = |tokens: std::ops::Range<usize>| -> Vec<f32> {
            (0..b)
                .flat_map(|i| {
                    let at = (i * l + l - 1) * step;
                    obs[at + tokens.start * d..at + tokens.end * d]
                        .iter()
                        .copied()
                })
                .collect()
        };
        if self.heads_inputs.iter().any(|n| n == "ego") {
            inputs.push(("ego", Tensor::from_shape(&[b, d], &current(0..1))?.into()));
        }
        if self.heads_inputs.iter().any(|n| n == "neighbours") {
            let others = Tensor::from_shape(&[b, t - 1, d], &current(1..t))?;
            inputs.push(("neighbours", others.into()));
        }
        let out = self.heads.run(feed(&self.heads_inputs, inputs))?;
        action_and_values(&out)
    }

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
