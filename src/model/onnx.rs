//! A small ONNX graph writer over tract's protobuf messages (opset 13),
//! and the encoder graph built from [`EncoderWeights`]. Written here because
//! burn's exporter lacks ReduceMax and LayerNorm (DEPENDENCIES.md); the ops
//! used — MatMul, Add, Relu, ReduceMax, ReduceSum, Mul, Sqrt, Div, Reshape,
//! Slice, Concat, Transpose, Sub — are the plain core of ONNX that tract and onnxruntime run.

use prost::Message;
use tract_onnx::pb;

use super::spec::{ArchSpec, ENCODER_OUTPUTS};
use super::weights::{EncoderWeights, Linear, QUAT_EPS};

/// Accumulates nodes and initialisers.
#[derive(Default)]
pub struct GraphBuilder {
    nodes: Vec<pb::NodeProto>,
    inits: Vec<pb::TensorProto>,
    counter: usize,
}

fn attr_int(name: &str, v: i64) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Int as i32,
        i: v,
        ..Default::default()
    }
}

fn attr_ints(name: &str, v: &[i64]) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Ints as i32,
        ints: v.to_vec(),
        ..Default::default()
    }
}

/// A float tensor value-info with symbolic or fixed dims.
pub fn value_info(name: &str, dims: &[Dim]) -> pb::ValueInfoProto {
    use pb::tensor_shape_proto::{dimension::Value, Dimension};
    pb::ValueInfoProto {
        name: name.into(),
        r#type: Some(pb::TypeProto {
            denotation: String::new(),
            value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
                elem_type: pb::tensor_proto::DataType::Float as i32,
                shape: Some(pb::TensorShapeProto {
                    dim: dims
                        .iter()
                        .map(|d| Dimension {
                            denotation: String::new(),
                            value: Some(match d {
                                Dim::Fixed(n) => Value::DimValue(*n as i64),
                                Dim::Symbol(s) => Value::DimParam((*s).into()),
                            }),
                        })
                        .collect(),
                }),
            })),
        }),
        doc_string: String::new(),
    }
}

/// A tensor dimension.
#[derive(Debug, Clone, Copy)]
pub enum Dim {
    /// Known size.
    Fixed(usize),
    /// Named symbol (batch `B`, points `N`).
    Symbol(&'static str),
}

impl GraphBuilder {
    fn fresh(&mut self, hint: &str) -> String {
        self.counter += 1;
        format!("{hint}_{}", self.counter)
    }

    /// Adds a float initialiser; returns its name.
    pub fn floats(&mut self, hint: &str, dims: &[usize], data: &[f32]) -> String {
        let name = self.fresh(hint);
        let mut raw = Vec::with_capacity(data.len() * 4);
        for v in data {
            raw.extend_from_slice(&v.to_le_bytes());
        }
        self.inits.push(pb::TensorProto {
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: pb::tensor_proto::DataType::Float as i32,
            name: name.clone(),
            raw_data: raw,
            ..Default::default()
        });
        name
    }

    /// Adds an int64 initialiser (shapes, axes, slice bounds).
    pub fn ints(&mut self, hint: &str, data: &[i64]) -> String {
        let name = self.fresh(hint);
        let mut raw = Vec::with_capacity(data.len() * 8);
        for v in data {
            raw.extend_from_slice(&v.to_le_bytes());
        }
        self.inits.push(pb::TensorProto {
            dims: vec![data.len() as i64],
            data_type: pb::tensor_proto::DataType::Int64 as i32,
            name: name.clone(),
            raw_data: raw,
            ..Default::default()
        });
        name
    }

    /// Adds a node; returns its (first) output name, or `output` when given.
    pub fn node(
        &mut self,
        op: &str,
        inputs: &[&str],
        output: Option<&str>,
        attrs: Vec<pb::AttributeProto>,
    ) -> String {
        let out = output
            .map(str::to_string)
            .unwrap_or_else(|| self.fresh(&op.to_lowercase()));
        let name = self.fresh(op);
        self.nodes.push(pb::NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![out.clone()],
            name,
            op_type: op.into(),
            attribute: attrs,
            ..Default::default()
        });
        out
    }

    /// `x W + b`, then ReLU if asked.
    pub fn linear(&mut self, x: &str, l: &Linear, relu: bool, output: Option<&str>) -> String {
        let w = self.floats("w", &[l.inputs, l.outputs], &l.w);
        let b = self.floats("b", &[l.outputs], &l.b);
        let m = self.node("MatMul", &[x, &w], None, vec![]);
        if relu {
            let a = self.node("Add", &[&m, &b], None, vec![]);
            self.node("Relu", &[&a], output, vec![])
        } else {
            self.node("Add", &[&m, &b], output, vec![])
        }
    }

    /// Max over `axis`, dropping it.
    pub fn reduce_max(&mut self, x: &str, axis: i64) -> String {
        self.node(
            "ReduceMax",
            &[x],
            None,
            vec![attr_ints("axes", &[axis]), attr_int("keepdims", 0)],
        )
    }

    /// `x[..., start..end]` on the last axis.
    pub fn slice_last(&mut self, x: &str, start: i64, end: i64, output: &str) -> String {
        let (s, e, a) = (
            self.ints("starts", &[start]),
            self.ints("ends", &[end]),
            self.ints("axes", &[-1]),
        );
        self.node("Slice", &[x, &s, &e, &a], Some(output), vec![])
    }

    /// `x[start..end]` along `axis`.
    pub fn slice_axis(&mut self, x: &str, start: i64, end: i64, axis: i64) -> String {
        let (s, e, a) = (
            self.ints("starts", &[start]),
            self.ints("ends", &[end]),
            self.ints("axes", &[axis]),
        );
        self.node("Slice", &[x, &s, &e, &a], None, vec![])
    }

    /// Concatenation along `axis`.
    pub fn concat(&mut self, xs: &[&str], axis: i64) -> String {
        self.node("Concat", xs, None, vec![attr_int("axis", axis)])
    }

    /// Axis permutation.
    pub fn transpose(&mut self, x: &str, perm: &[i64]) -> String {
        self.node("Transpose", &[x], None, vec![attr_ints("perm", perm)])
    }

    /// Rows of `[B, K]` divided by `sqrt(Σ x² + eps)`, named `output`.
    pub fn unit_rows(&mut self, q: &str, eps: f32, output: &str) -> String {
        let sq = self.node("Mul", &[q, q], None, vec![]);
        let axes = self.ints("axes", &[1]);
        let ss = self.node(
            "ReduceSum",
            &[&sq, &axes],
            None,
            vec![attr_int("keepdims", 1)],
        );
        let eps = self.floats("eps", &[1], &[eps]);
        let sse = self.node("Add", &[&ss, &eps], None, vec![]);
        let norm = self.node("Sqrt", &[&sse], None, vec![]);
        self.node("Div", &[q, &norm], Some(output), vec![])
    }

    /// The model with these inputs and outputs.
    pub fn finish(
        self,
        name: &str,
        inputs: Vec<pb::ValueInfoProto>,
        outputs: Vec<pb::ValueInfoProto>,
    ) -> pb::ModelProto {
        pb::ModelProto {
            ir_version: 8,
            opset_import: vec![pb::OperatorSetIdProto {
                domain: String::new(),
                version: 13,
            }],
            producer_name: "scantag".into(),
            producer_version: env!("CARGO_PKG_VERSION").into(),
            graph: Some(pb::GraphProto {
                node: self.nodes,
                name: name.into(),
                initializer: self.inits,
                input: inputs,
                output: outputs,
                ..Default::default()
            }),
            ..Default::default()
        }
    }
}

/// The encoder graph: `points [B, N, 3]` → `R [B, 4]`, `X [B, L]`,
/// `mu_r/logvar_r [B, |z_R|]`, `mu_e/logvar_e [B, |z_E|]`, `mu_i/logvar_i [B, |z_I|]`.
pub fn encoder_model(w: &EncoderWeights, spec: &ArchSpec) -> pb::ModelProto {
    let mut g = GraphBuilder::default();
    let mut h = "points".to_string();
    for (li, layer) in w.conv.iter().enumerate() {
        h = g.linear(&h, layer, true, None);
        for (_, t) in w.tnets.iter().filter(|(l, _)| *l == li) {
            let mut f = h.clone();
            for l in &t.conv {
                f = g.linear(&f, l, true, None);
            }
            let pooled = g.reduce_max(&f, 1);
            let hid = g.linear(&pooled, &t.fc, true, None);
            let flat = g.linear(&hid, &t.out, false, None);
            let shape = g.ints("shape", &[0, t.k as i64, t.k as i64]);
            let m = g.node("Reshape", &[&flat, &shape], None, vec![]);
            let mut eye = vec![0f32; t.k * t.k];
            for d in 0..t.k {
                eye[d * t.k + d] = 1.0;
            }
            let eye = g.floats("eye", &[t.k, t.k], &eye);
            let tm = g.node("Add", &[&m, &eye], None, vec![]);
            h = g.node("MatMul", &[&h, &tm], None, vec![]);
        }
    }
    let pooled = g.reduce_max(&h, 1);
    let mut f = pooled;
    for l in &w.fc {
        f = g.linear(&f, l, true, None);
    }
    let x = g.linear(&f, &w.x_head, false, Some("X"));
    let q = g.linear(&f, &w.r_head, false, None);
    let r = g.unit_rows(&q, QUAT_EPS, "R");
    let mut hr = r.clone();
    for l in &w.rot_shared {
        hr = g.linear(&hr, l, true, None);
    }
    g.linear(&hr, &w.rot_mu, false, Some("mu_r"));
    g.linear(&hr, &w.rot_logvar, false, Some("logvar_r"));
    let mut hs = x.clone();
    for l in &w.shape_shared {
        hs = g.linear(&hs, l, true, None);
    }
    let mh = g.linear(&hs, &w.shape_mu.0, true, None);
    let mu = g.linear(&mh, &w.shape_mu.1, false, None);
    let lh = g.linear(&hs, &w.shape_logvar.0, true, None);
    let lv = g.linear(&lh, &w.shape_logvar.1, false, None);
    let (ze, zx) = (spec.z_e as i64, (spec.z_e + spec.z_i) as i64);
    g.slice_last(&mu, 0, ze, "mu_e");
    g.slice_last(&lv, 0, ze, "logvar_e");
    g.slice_last(&mu, ze, zx, "mu_i");
    g.slice_last(&lv, ze, zx, "logvar_i");
    let b = Dim::Symbol("B");
    let widths = [
        4,
        spec.latent,
        spec.z_r,
        spec.z_r,
        spec.z_e,
        spec.z_e,
        spec.z_i,
        spec.z_i,
    ];
    let outputs = ENCODER_OUTPUTS
        .iter()
        .zip(widths)
        .map(|(n, w)| value_info(n, &[b, Dim::Fixed(w)]))
        .collect();
    g.finish(
        "scantag-encoder",
        vec![value_info("points", &[b, Dim::Symbol("N"), Dim::Fixed(3)])],
        outputs,
    )
}

/// Serialises a model.
pub fn to_bytes(m: &pb::ModelProto) -> Vec<u8> {
    m.encode_to_vec()
}
