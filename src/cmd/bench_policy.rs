//! `swarmpilot bench-policy`: latency of one control tick (the whole swarm's batch) in tract.

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use swarmpilot_sitl::task::TaskConfig;

use crate::policy::Policy;

/// `swarmpilot bench-policy` flags.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Model folder (model.toml + model.onnx); several are timed tick by tick in turn, so
    /// that a noisy machine slows them alike and their ratios hold.
    #[arg(long, required = true)]
    pub model: Vec<PathBuf>,
    /// Drones per tick (the batch).
    #[arg(long, default_value_t = 8, value_parser = super::args::parse_drones)]
    pub drones: usize,
    /// Timed ticks.
    #[arg(long, default_value_t = 300, value_parser = super::args::parse_ticks)]
    pub ticks: usize,
    /// Time only the runtime's own way of running each model, not also the one-graph
    /// `model.onnx` (its `full_*` fields are then absent).
    #[arg(long)]
    pub no_full: bool,
}

/// The models take turns in blocks of BLOCK ticks, the first WARM of each untimed: turns
/// per tick would time every tick with the other models' weights in the cache, which no
/// flight sees.
const BLOCK: usize = 25;
/// The untimed ticks that open each block.
const WARM: usize = 5;

/// Times `ticks` control ticks after a warm-up; prints one JSON line per model
/// (milliseconds). Each tick the windows slide by one step with a new synthetic step, as in
/// flight, so a split model encodes one step per drone; `full_*` times the one-graph
/// `model.onnx` on the same windows for comparison. The models take turns on every tick.
pub fn run(a: &BenchArgs) -> anyhow::Result<()> {
    let mut policies = Vec::new();
    let mut load_ms = Vec::new();
    for m in &a.model {
        let t0 = Instant::now();
        policies.push(Policy::load(m, a.drones)?);
        load_ms.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let mut fulls = if a.no_full {
        Vec::new()
    } else {
        a.model
            .iter()
            .map(|m| Policy::load_full(m, a.drones))
            .collect::<Result<Vec<_>, _>>()?
    };
    let task = TaskConfig::default();
    let (l, step) = (task.history, task.step_obs_len());
    let mask = vec![1.0f32; a.drones * l];
    let (times, encoded) = time(a, (l, step), &mask, &mut policies)?;
    let (full_times, _) = time(a, (l, step), &mask, &mut fulls)?;
    let pct = |t: &[f64], p: f64| t[((t.len() - 1) as f64 * p).round() as usize];
    for (i, m) in a.model.iter().enumerate() {
        let t = &times[i];
        let mut out = serde_json::json!({
            "runtime": "tract",
            "model": m.display().to_string(),
            "split": policies[i].is_split(),
            "engine": policies[i].engine_name(),
            "drones": a.drones,
            "ticks": a.ticks,
            "load_ms": load_ms[i],
            "median_ms": pct(t, 0.5),
            "p95_ms": pct(t, 0.95),
            "mean_ms": t.iter().sum::<f64>() / t.len() as f64,
            "encoded_steps_per_tick": encoded[i] as f64 / a.ticks as f64,
        });
        if let Some(f) = full_times.get(i) {
            out["full_median_ms"] = pct(f, 0.5).into();
            out["full_p95_ms"] = pct(f, 0.95).into();
        }
        println!("{out}");
    }
    Ok(())
}

/// Synthetic step `k` of every drone (`[drones][step]`), of plausible magnitudes: the
/// values do not change the work a dense network does.
fn synth(drones: usize, step: usize, k: usize) -> Vec<f32> {
    (0..drones * step)
        .map(|i| (((i + k * 131) * 7919) % 1000) as f32 / 100.0 - 5.0)
        .collect()
}

/// Every drone's window (`[drones][l][step]`) of the `l` steps in `steps`.
fn window(drones: usize, (l, step): (usize, usize), steps: &[Vec<f32>]) -> Vec<f32> {
    let mut w = vec![0.0f32; drones * l * step];
    for (j, s) in steps.iter().enumerate() {
        for b in 0..drones {
            w[(b * l + j) * step..(b * l + j + 1) * step]
                .copy_from_slice(&s[b * step..(b + 1) * step]);
        }
    }
    w
}

/// Every model's sorted tick times, and the steps it encoded in them (the untimed ticks,
/// the first window's among them, not counted), the models taking turns in blocks; `dims`
/// is the window's `(steps, step length)`.
fn time(
    a: &BenchArgs,
    dims: (usize, usize),
    mask: &[f32],
    ps: &mut [Policy],
) -> anyhow::Result<(Vec<Vec<f64>>, Vec<u64>)> {
    let (l, step) = dims;
    let mut steps: Vec<Vec<Vec<f32>>> = ps
        .iter()
        .map(|_| (0..l).map(|k| synth(a.drones, step, k)).collect())
        .collect();
    let mut next = vec![l; ps.len()];
    let mut times = vec![Vec::with_capacity(a.ticks); ps.len()];
    let mut encoded = vec![0u64; ps.len()];
    while times.iter().any(|t| t.len() < a.ticks) {
        for (i, p) in ps.iter_mut().enumerate() {
            for k in 0..BLOCK {
                steps[i].remove(0);
                steps[i].push(synth(a.drones, step, next[i]));
                next[i] += 1;
                let obs = window(a.drones, dims, &steps[i]);
                let (before, start) = (p.encoded_steps(), Instant::now());
                p.run(&obs, mask)?;
                if k >= WARM && times[i].len() < a.ticks {
                    times[i].push(start.elapsed().as_secs_f64() * 1e3);
                    encoded[i] += p.encoded_steps() - before;
                }
            }
        }
    }
    for t in &mut times {
        t.sort_by(f64::total_cmp);
    }
    Ok((times, encoded))
}
