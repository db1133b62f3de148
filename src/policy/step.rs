//! The causal model's step engine: `step.onnx` run once per new step, with each drone's
//! cached keys and values kept between calls.
//!
//! The runtime still takes L-step windows ([`super::Policy::run`]); a drone's window that
//! is its previous one slid by k steps (the daemon skips ticks while the policy is busy)
//! feeds only its k new steps. Any other window (an episode start, a first call) clears the
//! drone's cache and feeds the window's real steps from the oldest: the window read as if
//! its episode began there, which is what `model.onnx` computes.

use tract_onnx::prelude::*;

use std::path::Path;
use std::sync::Arc;

use super::graph::{check_outputs, plan};
use super::{CardStep, ModelCard, PolicyBrake, PolicyError, heads_outputs};

/// One drone's window `[L][T * D]` and mask `[L]`.
struct Window<'a> {
    obs: &'a [f32],
    mask: &'a [f32],
}

/// The step plan, the per-drone cache and the previous call's windows.
pub(super) struct Stepper {
    /// Inputs `step`, `cache`, `cache_mask`, in that order.
    plan: TypedSimpleState,
    /// Where `action`, `value` (if kept) and `entries` are among the plan's outputs.
    outputs: StepOutputs,
    /// Layers K, slots S = L - 1, drones B, width E.
    layers: usize,
    slots: usize,
    batch: usize,
    width: usize,
    /// `[K][2][S][B][E]`, oldest slot first: slot-major, so the graph sums over slots
    /// along a leading axis (tools/trainer/halves.py `causal_step`). Tensors the plan
    /// shares while it runs and drops after, so a tick edits them in place, uncopied.
    cache: Arc<Tensor>,
    /// `[S][B]`: 1 where a slot holds a step of the drone's episode.
    cache_mask: Arc<Tensor>,
    /// The previous call's windows and masks (empty before the first call).
    last_obs: Vec<f32>,
    last_mask: Vec<f32>,
    /// Rows the step graph has computed for a drone (for tests and benchmarks).
    pub(super) stepped: u64,
    pub(super) brake: Option<PolicyBrake>,
}

/// Output positions of the step plan.
struct StepOutputs {
    action: usize,
    value: Option<usize>,
    entries: usize,
}

impl Stepper {
    /// Actions `[B][3]` (before any brake) and values for the windows `obs` `[B][L][T][D]`.
    pub(super) fn run(
        &mut self,
        obs: &[f32],
        mask: &[f32],
        [b, l, t, d]: [usize; 4],
    ) -> TractResult<(Vec<f32>, Option<Vec<f32>>)> {
        let step = t * d;
        // The window position each drone feeds from this call.
        let first: Vec<usize> = (0..b)
            .map(|i| {
                let now = window(obs, mask, i, l, step);
                let kept = (!self.last_obs.is_empty())
                    .then(|| {
                        slid_by(
                            &now,
                            &window(&self.last_obs, &self.last_mask, i, l, step),
                            step,
                        )
                    })
                    .flatten();
                kept.map_or_else(|| self.reset(i, &now), |k| l - k)
            })
            .collect();
        let passes = first.iter().map(|&f| l - f).max().unwrap_or(1);
        let mut out = None;
        for p in 0..passes {
            // Every drone's newest step is fed in the last pass, so pass p feeds window
            // position j to the drones whose feed starts at or before it.
            let j = l - passes + p;
            let mut input = vec![0.0f32; b * step];
            for i in (0..b).filter(|&i| j >= first[i]) {
                let src = (i * l + j) * step;
                input[i * step..(i + 1) * step].copy_from_slice(&obs[src..src + step]);
            }
            let got = self.plan.run(tvec!(
                Tensor::from_shape(&[b, t, d], &input)?.into(),
                self.cache.clone().into_tvalue(),
                self.cache_mask.clone().into_tvalue(),
            ))?;
            let view = got[self.outputs.entries].to_plain_array_view::<f32>()?;
            // A tract output is laid out in order; a graph that left it otherwise is refused.
            let entries = view
                .as_slice()
                .ok_or_else(|| anyhow::anyhow!("step graph: `entries` is not contiguous"))?;
            if first.iter().all(|&f| j >= f) {
                self.append_all(entries);
                self.stepped += b as u64;
            } else {
                for i in (0..b).filter(|&i| j >= first[i]) {
                    self.append(i, entries);
                    self.stepped += 1;
                }
            }
            out = Some(got);
        }
        self.last_obs.clear();
        self.last_obs.extend_from_slice(obs);
        self.last_mask.clear();
        self.last_mask.extend_from_slice(mask);
        let Some(out) = out else {
            return Ok((vec![0.0; 3 * b], None));
        };
        let flat = |k: usize| -> TractResult<Vec<f32>> {
            Ok(out[k]
                .to_plain_array_view::<f32>()?
                .iter()
                .copied()
                .collect())
        };
        let values = self.outputs.value.map(flat).transpose()?;
        Ok((flat(self.outputs.action)?, values))
    }

    /// Clears drone `i`'s cache; returns the window position to feed from (its oldest real
    /// step, or the newest where none is marked real).
    fn reset(&mut self, i: usize, now: &Window) -> usize {
        let (e, b) = (self.width, self.batch);
        let cache = floats(&mut self.cache);
        for row in 0..self.layers * 2 * self.slots {
            let at = (row * b + i) * e;
            cache[at..at + e].fill(0.0);
        }
        let cache_mask = floats(&mut self.cache_mask);
        for s in 0..self.slots {
            cache_mask[s * b + i] = 0.0;
        }
        let l = now.mask.len();
        now.mask.iter().position(|&m| m > 0.5).unwrap_or(l - 1)
    }

    /// Appends drone `i`'s entries (of the graph's `[K][2][B][E]`) to its cache, dropping
    /// its oldest slot.
    fn append(&mut self, i: usize, entries: &[f32]) {
        let (s, b, e) = (self.slots, self.batch, self.width);
        // Element (kv, slot) of drone i.
        let at = |kv: usize, slot: usize| ((kv * s + slot) * b + i) * e;
        let cache = floats(&mut self.cache);
        for kv in 0..self.layers * 2 {
            for slot in 1..s {
                cache.copy_within(at(kv, slot)..at(kv, slot) + e, at(kv, slot - 1));
            }
            let new = (kv * b + i) * e;
            let last = at(kv, s - 1);
            cache[last..last + e].copy_from_slice(&entries[new..new + e]);
        }
        let cache_mask = floats(&mut self.cache_mask);
        for slot in 1..s {
            cache_mask[(slot - 1) * b + i] = cache_mask[slot * b + i];
        }
        cache_mask[(s - 1) * b + i] = 1.0;
    }

    /// [`Stepper::append`] for every drone at once: one move per layer's keys or values
    /// rather than one per drone and slot (a tick of a whole swarm's new steps).
    fn append_all(&mut self, entries: &[f32]) {
        let (s, b, e) = (self.slots, self.batch, self.width);
        let block = b * e; // one slot of every drone
        let cache = floats(&mut self.cache);
        for kv in 0..self.layers * 2 {
            let at = kv * s * block;
            cache.copy_within(at + block..at + s * block, at);
            cache[at + (s - 1) * block..at + s * block]
                .copy_from_slice(&entries[kv * block..(kv + 1) * block]);
        }
        let cache_mask = floats(&mut self.cache_mask);
        cache_mask.copy_within(b..s * b, 0);
        cache_mask[(s - 1) * b..].fill(1.0);
    }
}

/// A zeroed f32 tensor (an empty cache) of `shape`.
fn zeros(shape: &[usize], path: &Path) -> Result<Arc<Tensor>, PolicyError> {
    Tensor::zero::<f32>(shape)
        .map(Arc::new)
        .map_err(|e| PolicyError::Model {
            path: path.to_path_buf(),
            problem: format!("cache {shape:?}: {e:#}"),
        })
}

/// The floats of a cache tensor, to edit in place: the plan has dropped its share by the
/// time a call edits them (were one kept, `make_mut` would copy rather than alias it).
fn floats(t: &mut Arc<Tensor>) -> &mut [f32] {
    Arc::make_mut(t)
        .to_plain_array_view_mut::<f32>()
        .ok()
        .and_then(|v| v.into_slice())
        .expect("a cache tensor is f32, plain and contiguous")
}

/// Drone `i`'s window in the batch `obs`, `mask`.
fn window<'a>(obs: &'a [f32], mask: &'a [f32], i: usize, l: usize, step: usize) -> Window<'a> {
    Window {
        obs: &obs[i * l * step..(i + 1) * l * step],
        mask: &mask[i * l..(i + 1) * l],
    }
}

/// The k (1 <= k < L) such that `now` is `last` slid by k steps with k new real steps, if
/// any: then the cache, which holds `last`'s steps, stays valid and only the k are fed.
fn slid_by(now: &Window, last: &Window, step: usize) -> Option<usize> {
    let l = now.mask.len();
    (1..l).find(|&k| {
        now.mask[l - k..].iter().all(|&m| m > 0.5)
            && (0..l - k).all(|j| {
                let (m, was) = (now.mask[j] > 0.5, last.mask[j + k] > 0.5);
                m == was
                    && (!m
                        || same_bits(
                            &now.obs[j * step..(j + 1) * step],
                            &last.obs[(j + k) * step..(j + k + 1) * step],
                        ))
            })
    })
}

/// Whether two steps hold the same bits, 16 floats at a time without an exit between them,
/// so it runs as vector code (`==` on float slices tests one pair at a time).
fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len()
        && a.chunks(16).zip(b.chunks(16)).all(|(x, y)| {
            x.iter()
                .zip(y)
                .fold(0, |acc, (p, q)| acc | (p.to_bits() ^ q.to_bits()))
                == 0
        })
}

/// The step engine for the graph at `path`, its cache shaped as the card says.
pub(super) fn load_step(
    path: &Path,
    card: &ModelCard,
    st: &CardStep,
    batch: usize,
    [l, t, d]: [usize; 3],
    values: bool,
    brake: Option<PolicyBrake>,
) -> Result<Stepper, PolicyError> {
    let shape = &st.cache_shape;
    let fits = shape.len() == 5
        && shape[0] > 0
        && shape[1] == 2
        && shape[2] == l as i64 - 1
        && shape[3] == -1
        && shape[4] > 0;
    if !fits {
        return Err(card.refuse(
            "step.cache_shape",
            format!(
                "{shape:?} is not [K, 2, {}, -1, E] (slot-major; a step graph exported before \
                 that layout needs `python -m tools.trainer.export` again)",
                l - 1
            ),
        ));
    }
    let (layers, slots, width) = (shape[0] as usize, l - 1, shape[4] as usize);
    let keep = if values {
        None
    } else {
        Some(["action", "entries"].as_slice())
    };
    let (plan, inputs) = plan(
        path,
        &[
            ("step", vec![batch, t, d]),
            ("cache", vec![layers, 2, slots, batch, width]),
            ("cache_mask", vec![slots, batch]),
        ],
        keep,
    )?;
    let mut outputs = heads_outputs(batch, values);
    outputs.push(("entries", vec![layers, 2, batch, width]));
    check_outputs(&plan, &outputs, path)?;
    if inputs != ["step", "cache", "cache_mask"] {
        return Err(PolicyError::Model {
            path: path.to_path_buf(),
            problem: format!("inputs {inputs:?}, expected [\"step\", \"cache\", \"cache_mask\"]"),
        });
    }
    let outputs = if values {
        StepOutputs {
            action: 0,
            value: Some(1),
            entries: 2,
        }
    } else {
        StepOutputs {
            action: 0,
            value: None,
            entries: 1,
        }
    };
    Ok(Stepper {
        plan,
        outputs,
        layers,
        slots,
        batch,
        width,
        cache: zeros(&[layers, 2, slots, batch, width], path)?,
        cache_mask: zeros(&[slots, batch], path)?,
        last_obs: Vec::new(),
        last_mask: Vec::new(),
        stepped: 0,
        brake,
    })
}
