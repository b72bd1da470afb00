//! The parts of an ONNX file (`onnx.ModelProto`, protobuf) that a model card describes: the
//! graph's inputs and outputs with their element types and shapes, the opset, the producer,
//! and the metadata properties. Read with prost from hand-written message definitions that
//! keep only these fields (protobuf skips the rest, weights included), so nothing runs the
//! model to describe it. The field numbers are those of onnx/onnx.proto3.

use prost::Message;

#[derive(Clone, PartialEq, Message)]
pub struct ModelProto {
    #[prost(int64, tag = "1")]
    pub ir_version: i64,
    #[prost(string, tag = "2")]
    pub producer_name: String,
    #[prost(string, tag = "3")]
    pub producer_version: String,
    #[prost(message, optional, tag = "7")]
    pub graph: Option<GraphProto>,
    #[prost(message, repeated, tag = "8")]
    pub opset_import: Vec<OperatorSetId>,
    #[prost(message, repeated, tag = "14")]
    pub metadata_props: Vec<StringStringEntry>,
}

#[derive(Clone, PartialEq, Message)]
pub struct OperatorSetId {
    #[prost(string, tag = "1")]
    pub domain: String,
    #[prost(int64, tag = "2")]
    pub version: i64,
}

#[derive(Clone, PartialEq, Message)]
pub struct StringStringEntry {
    #[prost(string, tag = "1")]
    pub key: String,
    #[prost(string, tag = "2")]
    pub value: String,
}

#[derive(Clone, PartialEq, Message)]
pub struct GraphProto {
    #[prost(message, repeated, tag = "1")]
    pub node: Vec<NodeProto>,
    #[prost(string, tag = "2")]
    pub name: String,
    /// Only the names: older exporters list initializers among the inputs.
    #[prost(message, repeated, tag = "5")]
    pub initializer: Vec<NamedTensor>,
    #[prost(message, repeated, tag = "11")]
    pub input: Vec<ValueInfoProto>,
    #[prost(message, repeated, tag = "12")]
    pub output: Vec<ValueInfoProto>,
}

/// A node, kept only so that a graph with none can be told apart from a model.
#[derive(Clone, PartialEq, Message)]
pub struct NodeProto {
    #[prost(string, repeated, tag = "1")]
    pub input: Vec<String>,
    #[prost(string, repeated, tag = "2")]
    pub output: Vec<String>,
    #[prost(string, tag = "4")]
    pub op_type: String,
}

#[derive(Clone, PartialEq, Message)]
pub struct NamedTensor {
    #[prost(string, tag = "8")]
    pub name: String,
}

#[derive(Clone, PartialEq, Message)]
pub struct ValueInfoProto {
    #[prost(string, tag = "1")]
    pub name: String,
    #[prost(message, optional, tag = "2")]
    pub r#type: Option<TypeProto>,
}

#[derive(Clone, PartialEq, Message)]
pub struct TypeProto {
    #[prost(message, optional, tag = "1")]
    pub tensor_type: Option<TensorTypeProto>,
}

#[derive(Clone, PartialEq, Message)]
pub struct TensorTypeProto {
    #[prost(int32, tag = "1")]
    pub elem_type: i32,
    #[prost(message, optional, tag = "2")]
    pub shape: Option<TensorShapeProto>,
}

#[derive(Clone, PartialEq, Message)]
pub struct TensorShapeProto {
    #[prost(message, repeated, tag = "1")]
    pub dim: Vec<Dimension>,
}

#[derive(Clone, PartialEq, Message)]
pub struct Dimension {
    #[prost(int64, optional, tag = "1")]
    pub dim_value: Option<i64>,
    #[prost(string, optional, tag = "2")]
    pub dim_param: Option<String>,
}

/// One axis of a tensor: a size, or a named (dynamic) axis.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Dim {
    Fixed(i64),
    Named(String),
}

impl Dim {
    /// The size, -1 for a dynamic axis (the registry's convention).
    pub fn size(&self) -> i64 {
        match self {
            Dim::Fixed(n) => *n,
            Dim::Named(_) => -1,
        }
    }
}

impl std::fmt::Display for Dim {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Dim::Fixed(n) => write!(f, "{n}"),
            Dim::Named(s) => write!(f, "{s}"),
        }
    }
}

/// A graph input or output.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Tensor {
    pub name: String,
    pub dtype: &'static str,
    pub dims: Vec<Dim>,
}

impl Tensor {
    pub fn shape(&self) -> Vec<i64> {
        self.dims.iter().map(Dim::size).collect()
    }
}

/// What a card needs of an ONNX file.
#[derive(Debug, Clone)]
pub struct Graph {
    pub ir_version: i64,
    pub opset: i64,
    pub producer: String,
    pub inputs: Vec<Tensor>,
    pub outputs: Vec<Tensor>,
    /// The metadata properties, in file order, verbatim.
    pub metadata: Vec<(String, String)>,
}

impl Graph {
    pub fn metadata(&self, key: &str) -> Option<&str> {
        self.metadata
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

/// The element type's name (onnx.TensorProto.DataType).
pub fn dtype_name(elem_type: i32) -> &'static str {
    match elem_type {
        1 => "float32",
        2 => "uint8",
        3 => "int8",
        6 => "int32",
        7 => "int64",
        9 => "bool",
        10 => "float16",
        11 => "float64",
        16 => "bfloat16",
        _ => "unknown",
    }
}

/// Parses an ONNX file's bytes; the error says why it is not a model.
pub fn parse(bytes: &[u8]) -> Result<Graph, String> {
    let m = ModelProto::decode(bytes).map_err(|e| format!("not an ONNX model (protobuf: {e})"))?;
    let g = m
        .graph
        .as_ref()
        .filter(|g| !g.node.is_empty() && !g.output.is_empty())
        .ok_or("not an ONNX model: it has no graph (no nodes or no outputs)")?;
    if m.ir_version <= 0 {
        return Err("not an ONNX model: no ir_version".into());
    }
    let weights: std::collections::BTreeSet<&str> =
        g.initializer.iter().map(|t| t.name.as_str()).collect();
    let tensor = |v: &ValueInfoProto| -> Result<Tensor, String> {
        let t = v
            .r#type
            .as_ref()
            .and_then(|t| t.tensor_type.as_ref())
            .ok_or_else(|| format!("tensor {:?} is not a tensor", v.name))?;
        let dims = t
            .shape
            .as_ref()
            .map(|s| s.dim.iter().map(dim).collect())
            .unwrap_or_default();
        Ok(Tensor {
            name: v.name.clone(),
            dtype: dtype_name(t.elem_type),
            dims,
        })
    };
    let opset = m
        .opset_import
        .iter()
        .find(|o| o.domain.is_empty() || o.domain == "ai.onnx")
        .map(|o| o.version)
        .unwrap_or(0);
    Ok(Graph {
        ir_version: m.ir_version,
        opset,
        producer: format!("{} {}", m.producer_name, m.producer_version)
            .trim()
            .to_string(),
        inputs: g
            .input
            .iter()
            .filter(|i| !weights.contains(i.name.as_str()))
            .map(tensor)
            .collect::<Result<_, _>>()?,
        outputs: g.output.iter().map(tensor).collect::<Result<_, _>>()?,
        metadata: m
            .metadata_props
            .iter()
            .map(|p| (p.key.clone(), p.value.clone()))
            .collect(),
    })
}

fn dim(d: &Dimension) -> Dim {
    match (&d.dim_value, &d.dim_param) {
        (Some(n), _) if *n > 0 => Dim::Fixed(*n),
        (_, Some(p)) if !p.is_empty() => Dim::Named(p.clone()),
        _ => Dim::Named("?".into()),
    }
}
