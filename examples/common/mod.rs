//! What the plan-timing examples share: an ONNX file's optimised tract plan with its inputs
//! fixed to shapes given on the command line, and synthetic inputs of those shapes.

use anyhow::Context;
use tract_onnx::prelude::*;

/// The optimised plan of the ONNX file at `path`, each input fixed to the shape of `shapes`
/// (`8,20,48`) in order, and inputs of those shapes.
pub fn plan_with_inputs(
    path: &str,
    shapes: &[String],
) -> anyhow::Result<(Arc<TypedSimplePlan>, TVec<TValue>)> {
    let mut model = tract_onnx::onnx().model_for_path(path)?;
    let mut inputs: TVec<TValue> = tvec![];
    for (i, s) in shapes.iter().enumerate() {
        let shape: Vec<usize> = s
            .split(',')
            .map(|x| x.parse().with_context(|| format!("shape {s:?}")))
            .collect::<anyhow::Result<_>>()?;
        model = model.with_input_fact(i, f32::fact(shape.as_slice()).into())?;
        let n: usize = shape.iter().product();
        // Values in [0, 1): flags read as valid, ranges and the rest as plausible magnitudes.
        let data: Vec<f32> = (0..n).map(|k| ((k * 7919) % 100) as f32 / 100.0).collect();
        inputs.push(Tensor::from_shape(&shape, &data)?.into());
    }
    Ok((model.into_optimized()?.into_runnable()?, inputs))
}
