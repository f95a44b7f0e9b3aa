//! The NNEF framework scantag reads its graphs with: the NNEF stdlib
//! (matmul, add, max, reshape, the reductions, ...) and, of tract's own
//! `tract_core` extension, only the two primitives our exported graphs
//! use — `tract_core_external` (the input) and `tract_core_cast` (in the
//! properties fragment tract writes).
//!
//! Why not `tract_nnef::nnef()`: it carries the whole `tract_core`
//! registry, every deserialiser with the operators it builds (FFT and all
//! of `rustfft`, LSTM-like scans, einsum, quantised ops), about 3 MB of a
//! board binary (#16 item 7; with the patch of
//! `vendor/tract-nnef/VENDORED.md`, which stops tract linking that registry
//! on its own). A graph with any other `tract_core_*` operator fails to
//! load here with tract's "unknown" error naming it; `tests/model_forms.rs`
//! loads every shipped model through this reader.
//!
//! The two loaders follow tract-nnef 0.23.10's own (`ops/core/source.rs`,
//! `ops/core/cast.rs`), without their quantisation-file branches: our
//! graphs carry no `graph.quant`.

use tract_nnef::framework::Nnef;
use tract_nnef::internal::*;
use tract_nnef::tract_core::ops::cast::Cast;

/// The reader: NNEF stdlib, the `tract_nnef` registry, and a `tract_core`
/// registry of two primitives.
pub fn nnef_reader() -> Nnef {
    let mut core = Registry::new("tract_core");
    core.register_primitive(
        "tract_core_external",
        &[
            TypeName::String.named("datum_type"),
            TypeName::Integer.array().named("shape"),
        ],
        &[("output", TypeName::Any.tensor())],
        external_load,
    );
    core.register_primitive(
        "tract_core_cast",
        &[
            TypeName::Scalar.tensor().named("input"),
            TypeName::String.named("to"),
        ],
        &[("output", TypeName::Scalar.tensor())],
        cast_load,
    );
    Nnef {
        registries: vec![tract_nnef::ops::tract_nnef(), core],
        ..Nnef::lean()
    }
}

/// A graph input of the named datum type and (symbolic) shape.
fn external_load(
    builder: &mut ModelBuilder,
    invocation: &ResolvedInvocation,
) -> TractResult<Value> {
    let shape: TVec<TDim> =
        builder.allowing_new_symbols(|builder| invocation.named_arg_as(builder, "shape"))?;
    let dt: DatumType = invocation
        .named_arg_as::<String>(builder, "datum_type")?
        .parse()?;
    Ok(Value::Wire(builder.model.add_source("", dt.fact(&*shape))?))
}

/// A cast to the named datum type.
fn cast_load(builder: &mut ModelBuilder, invocation: &ResolvedInvocation) -> TractResult<Value> {
    let input = invocation.named_arg_as(builder, "input")?;
    let to: DatumType = invocation.named_arg_as::<String>(builder, "to")?.parse()?;
    builder.wire(Cast { to }, &[input])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A graph folder (`graph.nnef` alone: no weights) in a temporary dir.
    fn graph_dir(body: &str) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        let text = format!(
            "version 1.0;\nextension tract_registry tract_core;\n\
             graph network(x) -> (y) {{\n  x = tract_core_external(shape = [2, 3], datum_type = \"F32\");\n{body}\n}}\n"
        );
        std::fs::write(dir.path().join("graph.nnef"), text).unwrap();
        dir
    }

    #[test]
    fn reads_a_graph_of_stdlib_operators_and_runs_it() {
        let dir = graph_dir("  y = sum_reduce(x, axes = [1]);");
        let plan = nnef_reader()
            .model_for_path(dir.path())
            .unwrap()
            .into_optimized()
            .unwrap()
            .into_runnable()
            .unwrap();
        let x = Tensor::from_shape(&[2, 3], &[1f32, 2., 3., 4., 5., 6.]).unwrap();
        let y = plan.run(tvec!(x.into_tvalue())).unwrap();
        let got: Vec<f32> = y[0]
            .to_plain_array_view::<f32>()
            .unwrap()
            .iter()
            .copied()
            .collect();
        assert_eq!(got, vec![6.0, 15.0]);
    }

    #[test]
    fn a_tract_core_operator_it_does_not_carry_is_named_in_the_error() {
        let dir = graph_dir("  y = tract_core_fft(x, axis = 1, inverse = false);");
        let lean = format!(
            "{:#}",
            nnef_reader().model_for_path(dir.path()).unwrap_err()
        );
        assert!(
            lean.contains("No definition for operator") && lean.contains("tract_core_fft"),
            "the error names the operator: {lean}"
        );
        // tract's full registry knows the operator (it fails later, on the
        // input's shape): what this reader leaves out, not a broken graph.
        let full = format!(
            "{:#}",
            tract_nnef::nnef().model_for_path(dir.path()).unwrap_err()
        );
        assert!(
            full.contains("Deserializing op `tract_core_fft'") && !full.contains("No definition"),
            "{full}"
        );
    }
}
