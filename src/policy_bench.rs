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

/// Times `ticks` runs on synthetic windows after a warm-up; prints JSON (milliseconds).
pub fn run(a: &BenchArgs) -> anyhow::Result<()> {
    let t0 = Instant::now();
    let policy = Policy::load(&a.model, a.drones)?;
    let load_ms = t0.elapsed().as_secs_f64() * 1e3;
    let task = TaskConfig::default();
    let n = a.drones * task.history * task.step_obs_len();
    // Plausible magnitudes: the values do not change the work a dense network does.
    let obs: Vec<f32> = (0..n)
        .map(|i| ((i * 7919) % 1000) as f32 / 100.0 - 5.0)
        .collect();
    let mask = vec![1.0f32; a.drones * task.history];
    for _ in 0..20 {
        policy.run(&obs, &mask)?;
    }
    let mut times = Vec::with_capacity(a.ticks);
    for _ in 0..a.ticks {
        let t = Instant::now();
        policy.run(&obs, &mask)?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    let pct = |p: f64| times[((times.len() - 1) as f64 * p).round() as usize];
    let out = serde_json::json!({
        "runtime": "tract",
        "model": a.model.display().to_string(),
        "drones": a.drones,
        "ticks": a.ticks,
        "load_ms": load_ms,
        "median_ms": pct(0.5),
        "p95_ms": pct(0.95),
        "mean_ms": times.iter().sum::<f64>() / times.len() as f64,
    });
    println!("{out}");
    Ok(())
}
