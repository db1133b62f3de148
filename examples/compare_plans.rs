//! Times several tract plans in turns, so a noisy machine slows them alike: the tool the
//! exported graphs' variants were compared with (docs/benchmarks.md, policy section).
//!
//!     cargo run --release --example compare_plans -- FILE.onnx SHAPE... [-- FILE.onnx SHAPE...]...
//!
//! Each group is one ONNX file and the shapes (`8,20,48`) that fix its inputs in order. The
//! plans run with their state kept (as `Policy` runs them) in blocks of 20 runs, 5 untimed,
//! for 40 rounds; prints each plan's median and its rounds' quartiles in microseconds.

use std::time::Instant;

use anyhow::Context;
use tract_onnx::prelude::*;

mod common;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut plans = Vec::new();
    for group in args.split(|a| a == "--") {
        let (path, shapes) = group
            .split_first()
            .context("a group needs FILE.onnx SHAPE...")?;
        let (plan, inputs) = common::plan_with_inputs(path, shapes)?;
        let nodes = plan.model().nodes().len();
        plans.push((path.clone(), nodes, TypedSimpleState::new(&plan)?, inputs));
    }
    let mut times = vec![Vec::new(); plans.len()];
    for _ in 0..40 {
        for (i, (_, _, state, inputs)) in plans.iter_mut().enumerate() {
            for k in 0..20 {
                let t = Instant::now();
                state.run(inputs.clone())?;
                if k >= 5 {
                    times[i].push(t.elapsed().as_secs_f64() * 1e6);
                }
            }
        }
    }
    for ((path, nodes, ..), t) in plans.iter().zip(&mut times) {
        t.sort_by(f64::total_cmp);
        let q = |p: f64| t[((t.len() - 1) as f64 * p) as usize];
        println!(
            "{path}: {nodes} nodes, median {:.1} us (quartiles {:.1}-{:.1})",
            q(0.5),
            q(0.25),
            q(0.75)
        );
    }
    Ok(())
}
