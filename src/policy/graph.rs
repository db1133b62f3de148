//! tract plans of a model's ONNX graphs: loaded at a fixed batch with their inputs matched
//! by name, their outputs checked, and fed in their input order.

use std::path::Path;

use tract_onnx::prelude::*;

use super::PolicyError;

/// A run state of the tract plan for the ONNX file at `path`, each input fixed to the shape
/// `inputs` gives for its name, and the model's input names in its order. An exporter drops inputs a graph
/// does not use (older heads read `ego`, newer ones do not), so inputs are matched
/// by name; one the runtime does not know is refused. With `keep` the plan computes those
/// outputs alone, in that order (`action` falls back to the first output where none is so
/// named), and tract drops the nodes only the others need.
pub(super) fn plan(
    path: &Path,
    inputs: &[(&str, Vec<usize>)],
    keep: Option<&[&str]>,
) -> Result<(TypedSimpleState, Vec<String>), PolicyError> {
    let fail = |e: TractError| PolicyError::Model {
        path: path.to_path_buf(),
        problem: format!("{e:#}"),
    };
    // tract opens the file as it finds it: a FIFO would block the load for ever, and a
    // folder fails as "No such device".
    swarmpilot_sitl::text_file::check_regular(path).map_err(|e| PolicyError::Model {
        path: path.to_path_buf(),
        problem: e.to_string(),
    })?;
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

/// Refuses a plan whose first outputs are not of the `expected` names' shapes: an action
/// of another width would be read out of bounds, or flown as the wrong axes, on the
/// first tick.
pub(super) fn check_outputs(
    state: &TypedSimpleState,
    expected: &[(&str, Vec<usize>)],
    path: &Path,
) -> Result<(), PolicyError> {
    let model = state.model();
    for (i, (name, want)) in expected.iter().enumerate() {
        let problem = match model.output_fact(i) {
            Ok(f) if f.shape.as_concrete() == Some(want.as_slice()) => continue,
            Ok(f) => format!("output `{name}` is {:?}, expected {want:?}", f.shape),
            Err(_) => format!("no output `{name}` (expected {want:?})"),
        };
        return Err(PolicyError::Model {
            path: path.to_path_buf(),
            problem,
        });
    }
    Ok(())
}

/// The tensors in `by_name` that the model takes, in its input order.
pub(super) fn feed(names: &[String], by_name: Vec<(&str, TValue)>) -> TVec<TValue> {
    let mut by_name = by_name;
    names
        .iter()
        .filter_map(|n| {
            let i = by_name.iter().position(|(m, _)| m == n)?;
            Some(by_name.swap_remove(i).1)
        })
        .collect()
}
