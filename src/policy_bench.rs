//! `swarmpilot bench-policy`: latency of one control tick (the whole swarm's batch) in tract.

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use swarmpilot_sitl::task::TaskConfig;

use crate::policy::Policy;

/// `swarmpilot bench-policy` flags.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Model folder (model.toml + model.onnx).
    #[arg(long)]
    pub model: PathBuf,
    /// Drones per tick (the batch).
    #[arg(long, default_value_t = 8)]
    pub drones: usize,
    /// Timed ticks.
    #[arg(long, default_value_t = 300)]
    pub ticks: usize,
}

/// Times `ticks` control ticks after a warm-up; prints JSON (milliseconds). Each tick the
/// windows slide by one step with a new synthetic step, as in flight, so a split model
/// encodes one step per drone; `full_*` times the one-graph `model.onnx` on the same
/// windows for comparison.
pub fn run(a: &BenchArgs) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let mut policy = Policy::load(&a.model, a.drones)?;
    let load_ms = t0.elapsed().as_secs_f64() * 1e3;
    let mut full = Policy::load_full(&a.model, a.drones)?;
    let task = TaskConfig::default();
    let (l, step) = (task.history, task.step_obs_len());
    // Plausible magnitudes: the values do not change the work a dense network does.
    let synth = |k: usize| -> Vec<f32> {
        (0..a.drones * step)
            .map(|i| (((i + k * 131) * 7919) % 1000) as f32 / 100.0 - 5.0)
            .collect()
    };
    let mut steps: Vec<Vec<f32>> = (0..l).map(synth).collect();
    let window = |steps: &[Vec<f32>]| -> Vec<f32> {
        let mut w = vec![0.0f32; a.drones * l * step];
        for (j, s) in steps.iter().enumerate() {
            for b in 0..a.drones {
                w[(b * l + j) * step..(b * l + j + 1) * step]
                    .copy_from_slice(&s[b * step..(b + 1) * step]);
            }
        }
        w
    };
    let mask = vec![1.0f32; a.drones * l];
    let mut k = l;
    let mut tick = |p: &mut Policy, slide: bool| -> anyhow::Result<f64> {
        if slide {
            steps.remove(0);
            steps.push(synth(k));
            k += 1;
        }
        let obs = window(&steps);
        let t = Instant::now();
        p.run(&obs, &mask)?;
        Ok(t.elapsed().as_secs_f64() * 1e3)
    };
    let mut time = |p: &mut Policy| -> anyhow::Result<Vec<f64>> {
        for _ in 0..20 {
            tick(p, true)?;
        }
        let mut times = (0..a.ticks)
            .map(|_| tick(p, true))
            .collect::<anyhow::Result<Vec<f64>>>()?;
        times.sort_by(f64::total_cmp);
        Ok(times)
    };
    let times = time(&mut policy)?;
    let encoded_per_tick = policy.encoded_steps() as f64 / (a.ticks + 20) as f64;
    let full_times = time(&mut full)?;
    let pct = |t: &[f64], p: f64| t[((t.len() - 1) as f64 * p).round() as usize];
    let out = serde_json::json!({
        "runtime": "tract",
        "model": a.model.display().to_string(),
        "split": policy.is_split(),
        "drones": a.drones,
        "ticks": a.ticks,
        "load_ms": load_ms,
        "median_ms": pct(&times, 0.5),
        "p95_ms": pct(&times, 0.95),
        "mean_ms": times.iter().sum::<f64>() / times.len() as f64,
        "encoded_steps_per_tick": encoded_per_tick,
        "full_median_ms": pct(&full_times, 0.5),
        "full_p95_ms": pct(&full_times, 0.95),
    });
    println!("{out}");
    Ok(())
}
