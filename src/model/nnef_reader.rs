//! The NNEF framework scantag reads its graphs with: of the NNEF stdlib,
//! only the operators our exported graphs use (`variable`, `reshape`,
//! `transpose`, `squeeze`, `matmul`, `sum_reduce`, `max_reduce`, `add`,
//! `mul`, `max`, `square`, `rsqrt`), and of tract's own `tract_core`
//! extension only `tract_core_external` (the input) and `tract_core_cast`
//! (in the properties fragment tract writes).
//!
//! Why not `tract_nnef::nnef()`: its registries deserialise every operator
//! tract has — convolutions and pools, FFT (with all of `rustfft`),
//! LSTM-like scans, einsum forms, quantised ops — and a deserialiser links
//! the operator it builds: 4.2 of the board binary's 15.2 MB, nearly as much as the
//! rest of scantag (#16 item 7, BENCHMARKS.md "Embedded binary size").
//! The patch of `vendor/tract-nnef/VENDORED.md` stops tract linking those
//! registries on its own. A graph with any other operator fails to load
//! here with tract's "No definition for operator" naming it;
//! `tests/model_forms.rs` loads every shipped model through this reader
//! and holds its codes to the ONNX form's. A model exported with a new
//! operator adds it to `STDLIB_PRIMITIVES` or the lists below.
//!
//! The registrations are tract-nnef 0.23.10's own (`ops/nnef/mod.rs`,
//! `ops/core/source.rs`, `ops/core/cast.rs`), the two `tract_core` loaders
//! without their quantisation-file branches: our graphs carry no
//! `graph.quant`.

use tract_nnef::framework::{stdlib, Nnef};
use tract_nnef::internal::*;
use tract_nnef::ops::nnef::deser;
use tract_nnef::tract_core::ops::cast::Cast;
use tract_nnef::tract_core::ops::math;

/// The stdlib primitives our graphs use, with tract's loaders.
const STDLIB_PRIMITIVES: [(&str, ToTract); 8] = [
    ("variable", deser::variable),
    ("reshape", deser::reshape),
    ("transpose", deser::transpose),
    ("squeeze", deser::squeeze),
    ("matmul", deser::matmul),
    ("sum_reduce", deser::reduce),
    ("max_reduce", deser::reduce),
    ("external", deser::external),
];

/// The reader: the NNEF stdlib's declarations, a `tract_nnef` registry of
/// the operators above, and a `tract_core` registry of two primitives.
pub fn nnef_reader() -> Nnef {
    Nnef {
        registries: vec![stdlib_registry(), core_registry()],
        ..Nnef::lean()
    }
}

/// What `tract_nnef::ops::tract_nnef()` registers, for our operators only.
fn stdlib_registry() -> Registry {
    let mut reg = Registry::new("tract_nnef");
    let decls = stdlib();
    for (id, load) in STDLIB_PRIMITIVES {
        // Every id above is declared in tract's stdlib.nnef (a unit test
        // says so); were one not, it is skipped, and a graph using it
        // fails to load with the operator named.
        if let Some(d) = decls.iter().find(|f| f.decl.id.0 == id) {
            reg.register_primitive(id, &d.decl.parameters, &d.decl.results, load);
        }
    }
    reg.register_binary("add", &math::Add {});
    reg.register_binary("mul", &math::Mul {});
    reg.register_binary("max", &math::Max {});
    reg.register_unit_element_wise("square", &math::Square {});
    reg.register_unit_element_wise("rsqrt", &math::Rsqrt {});
    reg
}

/// `tract_core_external` and `tract_core_cast`.
fn core_registry() -> Registry {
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
    core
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

    /// A graph folder (`graph.nnef` alone: no weights) in a temporary dir:
    /// input `x` [2, 3], `body`, outputs `outs`.
    fn graph_dir(body: &str, outs: &str) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        let text = format!(
            "version 1.0;\nextension tract_registry tract_core;\n\
             graph network(x) -> ({outs}) {{\n  x = tract_core_external(shape = [2, 3], datum_type = \"F32\");\n{body}\n}}\n"
        );
        std::fs::write(dir.path().join("graph.nnef"), text).unwrap();
        dir
    }

    #[test]
    fn every_listed_primitive_is_declared_in_tracts_stdlib() {
        let decls = stdlib();
        for (id, _) in STDLIB_PRIMITIVES {
            assert!(decls.iter().any(|f| f.decl.id.0 == id), "{id}");
        }
    }

    /// Each operator of the reader but `variable` (weights files; the
    /// shipped models load in `tests/model_forms.rs`), against values
    /// worked by hand for x = [[1, 2, 3], [4, 5, 6]].
    #[test]
    fn reads_a_graph_of_its_operators_and_runs_it() {
        let outputs = |body: &str, outs: &str| {
            let dir = graph_dir(body, outs);
            let plan = nnef_reader()
                .model_for_path(dir.path())
                .unwrap()
                .into_optimized()
                .unwrap()
                .into_runnable()
                .unwrap();
            let x = Tensor::from_shape(&[2, 3], &[1f32, 2., 3., 4., 5., 6.]).unwrap();
            plan.run(tvec!(x.into_tvalue()))
                .unwrap()
                .iter()
                .map(|t| {
                    t.to_plain_array_view::<f32>()
                        .unwrap()
                        .iter()
                        .copied()
                        .collect()
                })
                .collect::<Vec<Vec<f32>>>()
        };
        let got = outputs(
            "  t = transpose(x, axes = [1, 0]);\n  m = matmul(x, t, transposeA = false, transposeB = false);\n\
             \x20 s = sum_reduce(m, axes = [1]);\n  a = squeeze(s, axes = [1]);\n\
             \x20 r = reshape(x, shape = [3, 2]);\n  mr = max_reduce(r, axes = [0]);\n  b = squeeze(mr, axes = [0]);\n\
             \x20 c = rsqrt(square(max(mul(x, 2.0), add(x, 3.0))));",
            "a, b, c",
        );
        assert_eq!(got[0], vec![46.0, 109.0], "x xᵀ summed over rows");
        assert_eq!(got[1], vec![5.0, 6.0], "max over the rows of x as 3 × 2");
        let want = [0.25, 0.2, 1.0 / 6.0, 0.125, 0.1, 1.0 / 12.0];
        for (g, w) in got[2].iter().zip(want) {
            assert!((g - w).abs() < 1e-6, "{:?} against {want:?}", got[2]);
        }
    }

    #[test]
    fn a_tract_core_operator_it_does_not_carry_is_named_in_the_error() {
        let dir = graph_dir("  y = tract_core_fft(x, axis = 1, inverse = false);", "y");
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
