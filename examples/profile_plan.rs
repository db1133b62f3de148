//! Where one tract plan spends its time, node by node: the tool the exported graphs were
//! tuned with (docs/benchmarks.md, policy section).
//!
//!     cargo run --release --example profile_plan -- FILE.onnx SHAPE... [--by op|node|scope] [--top N]
//!
//! Each SHAPE (`8,20,48`) fixes the ONNX file's inputs in order. Prints the plan's node
//! count, its median run time with the run state kept (as `Policy` runs it) and with a new
//! state per call, then the 30 (or N) costliest ops, nodes or name scopes (`/temporal/...`). The
//! per-node timer adds its own overhead, so the column sums exceed the plain run.

use std::collections::HashMap;
use std::time::Instant;

use anyhow::{Context, bail};
use tract_onnx::prelude::*;

mod common;
use tract_onnx::tract_core::plan::{SimpleState, eval};

fn median_us(mut run: impl FnMut() -> TractResult<()>) -> TractResult<f64> {
    let mut ts = Vec::with_capacity(1000);
    for _ in 0..1000 {
        let t = Instant::now();
        run()?;
        ts.push(t.elapsed().as_secs_f64() * 1e6);
    }
    ts.sort_by(f64::total_cmp);
    Ok(ts[ts.len() / 2])
}

fn main() -> anyhow::Result<()> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let by = match args.iter().position(|a| a == "--by") {
        Some(i) => {
            let v = args
                .get(i + 1)
                .context("--by needs op, node or scope")?
                .clone();
            args.drain(i..i + 2);
            v
        }
        None => "op".to_string(),
    };
    let top = match args.iter().position(|a| a == "--top") {
        Some(i) => {
            let v = args.get(i + 1).context("--top needs a count")?.parse()?;
            args.drain(i..i + 2);
            v
        }
        None => 30,
    };
    let Some((path, shapes)) = args.split_first() else {
        bail!("usage: profile_plan FILE.onnx SHAPE... [--by op|node|scope] [--top N]");
    };
    let (plan, inputs) = common::plan_with_inputs(path, shapes)?;
    println!("optimized nodes: {}", plan.model().nodes().len());
    let mut state = SimpleState::new(&plan)?;
    let kept = median_us(|| state.run(inputs.clone()).map(|_| ()))?;
    let fresh = median_us(|| plan.run(inputs.clone()).map(|_| ()))?;
    println!("median run: {kept:.1} us with the state kept, {fresh:.1} us with a new one per call");
    let mut cost: HashMap<String, (f64, usize)> = HashMap::new();
    let runs = 300;
    for r in 0..runs + 20 {
        state.run_plan_with_eval(inputs.clone(), |ctx, st, node, input| {
            let t = Instant::now();
            let out = eval(ctx, st, node, input);
            if r >= 20 {
                let key = match by.as_str() {
                    "node" => format!(
                        "{} [{}] {:?}",
                        node.name,
                        node.op().name(),
                        node.outputs[0].fact.shape
                    ),
                    "scope" => node
                        .name
                        .trim_start_matches('/')
                        .split_once('/')
                        .map_or("(top)", |(scope, _)| scope)
                        .to_string(),
                    _ => node.op().name().to_string(),
                };
                let e = cost.entry(key).or_default();
                e.0 += t.elapsed().as_secs_f64() * 1e6;
                e.1 += 1;
            }
            out
        })?;
    }
    let mut rows: Vec<_> = cost.into_iter().collect();
    rows.sort_by(|a, b| b.1.0.total_cmp(&a.1.0));
    for (k, (us, n)) in rows.iter().take(top) {
        println!("  {k:80} {:8.1} us  {} nodes", us / runs as f64, n / runs);
    }
    Ok(())
}
