//! A minimal ONNX writer: it turns a network description (nodes, initializers, typed inputs and outputs,
//! metadata) into the bytes of an ONNX `ModelProto` file that ONNX Runtime, Rust's `ort` and Python's
//! `onnx` read. Plain data in, bytes out: it knows nothing of candle or of this project's networks (the
//! trainers describe their networks with it, see `fame_trainers::export`), and it has no dependencies
//! beyond `thiserror`: the protobuf encoding is hand-written ([`wire`]), so no protoc and no generated code.
//!
//! What it writes: IR version 8 ([`IR_VERSION`]), the default operator set at version 17
//! ([`OPSET_VERSION`]), producer `fame` at this crate's version; one graph with nodes whose attributes are
//! INT, INTS, FLOAT, FLOATS or STRING; FLOAT and INT64 initializers stored as little-endian `raw_data`;
//! inputs and outputs of FLOAT, UINT8 or INT64 elements with fixed or symbolic (`batch`) dimensions;
//! `metadata_props` and doc strings. Field numbers are those of `onnx/onnx.proto` (checked against onnx
//! 1.23's copy; the test `fame-trainers/tests/onnx_export.rs` has onnx's full checker and ONNX Runtime
//! read the output).
//!
//! ```
//! use fame_onnx::{Dim, ElemType, Graph, Model, Node, Tensor, ValueInfo};
//! let mut g = Graph::new("double");
//! g.inputs.push(ValueInfo::new("x", ElemType::Float, vec![Dim::symbolic("batch"), Dim::Fixed(2)]));
//! g.initializers.push(Tensor::float("two", &[], vec![2.0]).unwrap());
//! g.nodes.push(Node::new("Mul", "mul", &["x", "two"], &["y"]));
//! g.outputs.push(ValueInfo::new("y", ElemType::Float, vec![Dim::symbolic("batch"), Dim::Fixed(2)]));
//! let bytes = Model::new(g).with_metadata("purpose", "doc test").to_bytes();
//! assert_eq!(&bytes[..2], [0x08, 0x08]); // ir_version = 8
//! ```

pub mod wire;

use std::io::Write;
use std::path::{Path, PathBuf};

use wire::Encoder;

/// The IR version written: 8 (ONNX 1.10+, read by every ONNX Runtime since 1.10).
pub const IR_VERSION: i64 = 8;
/// The version of the default (`""`, `ai.onnx`) operator set imported.
pub const OPSET_VERSION: i64 = 17;
/// `ModelProto.producer_name`.
pub const PRODUCER_NAME: &str = "fame";
/// `ModelProto.producer_version`: this crate's version.
pub const PRODUCER_VERSION: &str = env!("CARGO_PKG_VERSION");

/// What can go wrong building or writing a model.
#[derive(Debug, thiserror::Error)]
pub enum OnnxError {
    #[error("tensor `{name}`: dims {dims:?} hold {expected} values, {got} given")]
    TensorLength { name: String, dims: Vec<usize>, expected: usize, got: usize },
    #[error("cannot write ONNX model to {}: the path has no file name", path.display())]
    NoFileName { path: PathBuf },
    #[error("cannot write ONNX model to {}: {source}", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// Element types of tensors (`TensorProto.DataType`), the ones this writer supports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(i32)]
pub enum ElemType {
    Float = 1,
    Uint8 = 2,
    Int64 = 7,
}

impl ElemType {
    /// The `TensorProto.DataType` number.
    pub fn code(self) -> i64 {
        self as i32 as i64
    }
}

/// One dimension of an input's or output's shape.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Dim {
    /// `dim_value`.
    Fixed(u64),
    /// `dim_param`: a named dimension fixed only at run time, such as `batch`.
    Symbolic(String),
}

impl Dim {
    pub fn symbolic(name: &str) -> Self {
        Dim::Symbolic(name.to_string())
    }
}

/// A graph input or output (`ValueInfoProto` with a tensor type).
#[derive(Clone, Debug, PartialEq)]
pub struct ValueInfo {
    pub name: String,
    pub elem_type: ElemType,
    pub dims: Vec<Dim>,
    pub doc_string: String,
}

impl ValueInfo {
    pub fn new(name: &str, elem_type: ElemType, dims: Vec<Dim>) -> Self {
        ValueInfo { name: name.to_string(), elem_type, dims, doc_string: String::new() }
    }

    pub fn with_doc_string(mut self, doc: &str) -> Self {
        self.doc_string = doc.to_string();
        self
    }

    fn encode(&self) -> Encoder {
        let mut shape = Encoder::new();
        for d in &self.dims {
            let mut dim = Encoder::new();
            match d {
                Dim::Fixed(v) => dim.int64(1, *v as i64),
                Dim::Symbolic(p) => dim.string(2, p),
            }
            shape.message(1, &dim);
        }
        let mut tensor = Encoder::new();
        tensor.int64(1, self.elem_type.code());
        tensor.message(2, &shape);
        let mut ty = Encoder::new();
        ty.message(1, &tensor);
        let mut e = Encoder::new();
        e.string(1, &self.name);
        e.message(2, &ty);
        if !self.doc_string.is_empty() {
            e.string(3, &self.doc_string);
        }
        e
    }
}

/// The value of a node attribute (`AttributeProto`), with its type.
#[derive(Clone, Debug, PartialEq)]
pub enum AttrValue {
    Float(f32),
    Int(i64),
    String(String),
    Floats(Vec<f32>),
    Ints(Vec<i64>),
}

impl AttrValue {
    /// The `AttributeProto.AttributeType` number.
    pub fn type_code(&self) -> i64 {
        match self {
            AttrValue::Float(_) => 1,
            AttrValue::Int(_) => 2,
            AttrValue::String(_) => 3,
            AttrValue::Floats(_) => 6,
            AttrValue::Ints(_) => 7,
        }
    }
}

/// A named node attribute.
#[derive(Clone, Debug, PartialEq)]
pub struct Attribute {
    pub name: String,
    pub value: AttrValue,
}

impl Attribute {
    pub fn int(name: &str, v: i64) -> Self {
        Attribute { name: name.to_string(), value: AttrValue::Int(v) }
    }
    pub fn ints(name: &str, v: &[i64]) -> Self {
        Attribute { name: name.to_string(), value: AttrValue::Ints(v.to_vec()) }
    }
    pub fn float(name: &str, v: f32) -> Self {
        Attribute { name: name.to_string(), value: AttrValue::Float(v) }
    }
    pub fn floats(name: &str, v: &[f32]) -> Self {
        Attribute { name: name.to_string(), value: AttrValue::Floats(v.to_vec()) }
    }
    pub fn string(name: &str, v: &str) -> Self {
        Attribute { name: name.to_string(), value: AttrValue::String(v.to_string()) }
    }

    fn encode(&self) -> Encoder {
        let mut e = Encoder::new();
        e.string(1, &self.name);
        match &self.value {
            AttrValue::Float(f) => e.float(2, *f),
            AttrValue::Int(i) => e.int64(3, *i),
            AttrValue::String(s) => e.string(4, s),
            AttrValue::Floats(v) => e.packed_floats(7, v),
            AttrValue::Ints(v) => e.packed_int64s(8, v),
        }
        e.int64(20, self.value.type_code());
        e
    }
}

/// One operator application (`NodeProto`). `domain` empty means the default operator set.
#[derive(Clone, Debug, PartialEq)]
pub struct Node {
    pub op_type: String,
    pub name: String,
    pub inputs: Vec<String>,
    pub outputs: Vec<String>,
    pub attributes: Vec<Attribute>,
    pub domain: String,
}

impl Node {
    pub fn new(op_type: &str, name: &str, inputs: &[&str], outputs: &[&str]) -> Self {
        Node {
            op_type: op_type.to_string(),
            name: name.to_string(),
            inputs: inputs.iter().map(|s| s.to_string()).collect(),
            outputs: outputs.iter().map(|s| s.to_string()).collect(),
            attributes: Vec::new(),
            domain: String::new(),
        }
    }

    pub fn with_attr(mut self, attr: Attribute) -> Self {
        self.attributes.push(attr);
        self
    }

    fn encode(&self) -> Encoder {
        let mut e = Encoder::new();
        for i in &self.inputs {
            e.string(1, i);
        }
        for o in &self.outputs {
            e.string(2, o);
        }
        e.string(3, &self.name);
        e.string(4, &self.op_type);
        for a in &self.attributes {
            e.message(5, &a.encode());
        }
        if !self.domain.is_empty() {
            e.string(7, &self.domain);
        }
        e
    }
}

/// The values of an initializer.
#[derive(Clone, Debug, PartialEq)]
pub enum TensorData {
    Float(Vec<f32>),
    Int64(Vec<i64>),
}

/// A constant tensor (`TensorProto`), stored as little-endian `raw_data`, C order.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    pub name: String,
    pub dims: Vec<usize>,
    pub data: TensorData,
}

impl Tensor {
    /// A FLOAT tensor; `data.len()` must be the product of `dims` (1 for a scalar, `dims == []`).
    pub fn float(name: &str, dims: &[usize], data: Vec<f32>) -> Result<Self, OnnxError> {
        Self::checked(name, dims, data.len(), TensorData::Float(data))
    }

    /// An INT64 tensor; `data.len()` must be the product of `dims`.
    pub fn int64(name: &str, dims: &[usize], data: Vec<i64>) -> Result<Self, OnnxError> {
        Self::checked(name, dims, data.len(), TensorData::Int64(data))
    }

    fn checked(name: &str, dims: &[usize], got: usize, data: TensorData) -> Result<Self, OnnxError> {
        let expected: usize = dims.iter().product();
        if expected != got {
            return Err(OnnxError::TensorLength { name: name.to_string(), dims: dims.to_vec(), expected, got });
        }
        Ok(Tensor { name: name.to_string(), dims: dims.to_vec(), data })
    }

    pub fn elem_type(&self) -> ElemType {
        match self.data {
            TensorData::Float(_) => ElemType::Float,
            TensorData::Int64(_) => ElemType::Int64,
        }
    }

    fn encode(&self) -> Encoder {
        let mut e = Encoder::new();
        let dims: Vec<i64> = self.dims.iter().map(|&d| d as i64).collect();
        e.packed_int64s(1, &dims);
        e.int64(2, self.elem_type().code());
        e.string(8, &self.name);
        let raw: Vec<u8> = match &self.data {
            TensorData::Float(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            TensorData::Int64(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        };
        e.bytes(9, &raw);
        e
    }
}

/// A computation graph (`GraphProto`): nodes in topological order, constants, inputs and outputs.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Graph {
    pub name: String,
    pub nodes: Vec<Node>,
    pub initializers: Vec<Tensor>,
    pub inputs: Vec<ValueInfo>,
    pub outputs: Vec<ValueInfo>,
    pub doc_string: String,
}

impl Graph {
    pub fn new(name: &str) -> Self {
        Graph { name: name.to_string(), ..Default::default() }
    }

    fn encode(&self) -> Encoder {
        let mut e = Encoder::new();
        for n in &self.nodes {
            e.message(1, &n.encode());
        }
        e.string(2, &self.name);
        for t in &self.initializers {
            e.message(5, &t.encode());
        }
        if !self.doc_string.is_empty() {
            e.string(10, &self.doc_string);
        }
        for v in &self.inputs {
            e.message(11, &v.encode());
        }
        for v in &self.outputs {
            e.message(12, &v.encode());
        }
        e
    }
}

/// A whole model file (`ModelProto`). [`Model::new`] fills in the IR version, operator set and producer.
#[derive(Clone, Debug, PartialEq)]
pub struct Model {
    pub ir_version: i64,
    /// `(domain, version)` pairs; `""` is the default operator set.
    pub opset_imports: Vec<(String, i64)>,
    pub producer_name: String,
    pub producer_version: String,
    pub domain: String,
    pub model_version: Option<i64>,
    pub doc_string: String,
    pub graph: Graph,
    /// `metadata_props`, in order (ONNX Runtime shows them as `custom_metadata_map`).
    pub metadata: Vec<(String, String)>,
}

impl Model {
    pub fn new(graph: Graph) -> Self {
        Model {
            ir_version: IR_VERSION,
            opset_imports: vec![(String::new(), OPSET_VERSION)],
            producer_name: PRODUCER_NAME.to_string(),
            producer_version: PRODUCER_VERSION.to_string(),
            domain: String::new(),
            model_version: None,
            doc_string: String::new(),
            graph,
            metadata: Vec::new(),
        }
    }

    pub fn with_doc_string(mut self, doc: &str) -> Self {
        self.doc_string = doc.to_string();
        self
    }

    pub fn with_metadata(mut self, key: &str, value: &str) -> Self {
        self.metadata.push((key.to_string(), value.to_string()));
        self
    }

    /// The serialised `ModelProto`.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut e = Encoder::new();
        e.int64(1, self.ir_version);
        e.string(2, &self.producer_name);
        e.string(3, &self.producer_version);
        if !self.domain.is_empty() {
            e.string(4, &self.domain);
        }
        if let Some(v) = self.model_version {
            e.int64(5, v);
        }
        if !self.doc_string.is_empty() {
            e.string(6, &self.doc_string);
        }
        e.message(7, &self.graph.encode());
        for (domain, version) in &self.opset_imports {
            let mut o = Encoder::new();
            o.string(1, domain);
            o.int64(2, *version);
            e.message(8, &o);
        }
        for (k, v) in &self.metadata {
            let mut kv = Encoder::new();
            kv.string(1, k);
            kv.string(2, v);
            e.message(14, &kv);
        }
        e.into_bytes()
    }

    /// Writes the model to `path` crash-safely: the bytes go to a temporary file in the same directory
    /// (`.<name>.tmp-<pid>-<k>`), which is flushed to disk and then renamed over `path`. A reader therefore sees
    /// either no file, the previous one, or the complete new one, never a half-written model. On error
    /// the temporary file is removed and the error names `path`.
    pub fn write(&self, path: impl AsRef<Path>) -> Result<(), OnnxError> {
        let path = path.as_ref();
        let name = path.file_name().ok_or_else(|| OnnxError::NoFileName { path: path.to_path_buf() })?;
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        let mut tmp_name = std::ffi::OsString::from(".");
        tmp_name.push(name);
        // Unique per process and per call, so concurrent writers never share a temporary file.
        static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let k = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        tmp_name.push(format!(".tmp-{}-{k}", std::process::id()));
        let tmp = dir.join(tmp_name);
        let err = |source| OnnxError::Write { path: path.to_path_buf(), source };
        let result = (|| {
            let mut f = std::fs::File::create(&tmp)?;
            f.write_all(&self.to_bytes())?;
            f.sync_all()?;
            drop(f);
            std::fs::rename(&tmp, path)?;
            // Persist the rename itself (best effort: not every platform opens directories).
            if let Ok(d) = std::fs::File::open(dir) {
                let _ = d.sync_all();
            }
            Ok(())
        })();
        if result.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        result.map_err(err)
    }
}

/// The `metadata_props` of a serialised `ModelProto`, in order, read without decoding the rest (its other
/// fields are skipped by their wire type): what a reader needs to tell where a model came from without
/// loading it in ONNX Runtime. The error says where the bytes stop being protobuf.
pub fn read_metadata(bytes: &[u8]) -> Result<Vec<(String, String)>, String> {
    let mut out = Vec::new();
    for field in fields(bytes) {
        let (number, value) = field?;
        if number != 14 {
            continue;
        }
        let Value::Bytes(entry) = value else { return Err("metadata_props (field 14) is not a message".into()) };
        let (mut key, mut val) = (String::new(), String::new());
        for f in fields(entry) {
            match f? {
                (1, Value::Bytes(b)) => key = String::from_utf8(b.to_vec()).map_err(|_| "a metadata key is not UTF-8")?,
                (2, Value::Bytes(b)) => val = String::from_utf8(b.to_vec()).map_err(|_| "a metadata value is not UTF-8")?,
                _ => {}
            }
        }
        out.push((key, val));
    }
    Ok(out)
}

/// A protobuf field's value: a varint or fixed-width number (not needed here) or length-delimited bytes.
enum Value<'a> {
    Number,
    Bytes(&'a [u8]),
}

/// The top-level fields of a protobuf message.
fn fields(mut bytes: &[u8]) -> impl Iterator<Item = Result<(u64, Value<'_>), String>> {
    std::iter::from_fn(move || {
        if bytes.is_empty() {
            return None;
        }
        let field = (|| {
            let key = varint(&mut bytes)?;
            let value = match key & 7 {
                0 => varint(&mut bytes).map(|_| Value::Number)?,
                1 | 5 => {
                    let n = if key & 7 == 1 { 8 } else { 4 };
                    bytes = bytes.get(n..).ok_or("a fixed-width field runs past the end")?;
                    Value::Number
                }
                2 => {
                    let n = usize::try_from(varint(&mut bytes)?).map_err(|_| "a length does not fit")?;
                    let (value, rest) = (bytes.get(..n).ok_or("a length-delimited field runs past the end")?, &bytes[n..]);
                    bytes = rest;
                    Value::Bytes(value)
                }
                w => return Err(format!("wire type {w} is not one ONNX uses")),
            };
            Ok((key >> 3, value))
        })();
        if field.is_err() {
            bytes = &[];
        }
        Some(field)
    })
}

fn varint(bytes: &mut &[u8]) -> Result<u64, String> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let (&b, rest) = bytes.split_first().ok_or("a varint runs past the end")?;
        *bytes = rest;
        v |= u64::from(b & 0x7f) << shift;
        if b & 0x80 == 0 {
            return Ok(v);
        }
    }
    Err("a varint longer than 10 bytes".into())
}

#[cfg(test)]
mod tests {

    #[test]
    fn metadata_reads_back_as_written() {
        let model = Model::new(Graph::new("g")).with_metadata("fame:a", "1").with_metadata("k", "héllo");
        let back = read_metadata(&model.to_bytes()).unwrap();
        assert_eq!(back, vec![("fame:a".to_string(), "1".to_string()), ("k".to_string(), "héllo".to_string())]);
        let bytes = model.to_bytes();
        assert!(read_metadata(&bytes[..bytes.len() - 3]).is_err());
    }

    use super::*;

    #[test]
    fn int_attribute_hand_computed() {
        let bytes = Attribute::int("axis", 1).encode().into_bytes();
        // name (1, len 4) "axis"; i (3) = 1; type (20 -> key [0xA0, 0x01]) = INT (2)
        assert_eq!(bytes, [0x0A, 0x04, b'a', b'x', b'i', b's', 0x18, 0x01, 0xA0, 0x01, 0x02]);
    }

    #[test]
    fn attribute_types_and_fields() {
        let f = Attribute::float("alpha", 1.0).encode().into_bytes();
        assert_eq!(f, [0x0A, 0x05, b'a', b'l', b'p', b'h', b'a', 0x15, 0, 0, 0x80, 0x3F, 0xA0, 0x01, 0x01]);
        let s = Attribute::string("m", "x").encode().into_bytes();
        assert_eq!(s, [0x0A, 0x01, b'm', 0x22, 0x01, b'x', 0xA0, 0x01, 0x03]);
        let fs = Attribute::floats("v", &[1.0]).encode().into_bytes();
        assert_eq!(fs, [0x0A, 0x01, b'v', 0x3A, 0x04, 0, 0, 0x80, 0x3F, 0xA0, 0x01, 0x06]);
        let is = Attribute::ints("p", &[0, 3, 1, 2]).encode().into_bytes();
        assert_eq!(is, [0x0A, 0x01, b'p', 0x42, 0x04, 0, 3, 1, 2, 0xA0, 0x01, 0x07]);
    }

    #[test]
    fn value_info_with_symbolic_and_fixed_dims() {
        let v = ValueInfo::new("x", ElemType::Uint8, vec![Dim::symbolic("b"), Dim::Fixed(4)]);
        let bytes = v.encode().into_bytes();
        let dim_b = [0x12, 0x01, b'b']; // Dimension.dim_param
        let dim_4 = [0x08, 0x04]; // Dimension.dim_value
        let mut shape = vec![0x0A, 3];
        shape.extend(dim_b);
        shape.extend([0x0A, 2]);
        shape.extend(dim_4);
        let mut tensor = vec![0x08, 0x02, 0x12, shape.len() as u8]; // elem_type UINT8, shape
        tensor.extend(&shape);
        let mut ty = vec![0x0A, tensor.len() as u8]; // TypeProto.tensor_type
        ty.extend(&tensor);
        let mut want = vec![0x0A, 0x01, b'x', 0x12, ty.len() as u8];
        want.extend(&ty);
        assert_eq!(bytes, want);
    }

    #[test]
    fn tensor_raw_data_little_endian_and_length_checked() {
        let t = Tensor::float("w", &[2], vec![1.0, -2.0]).unwrap();
        let bytes = t.encode().into_bytes();
        let want = [
            0x0A, 0x01, 0x02, // dims [2], packed
            0x10, 0x01, // data_type FLOAT
            0x42, 0x01, b'w', // name
            0x4A, 0x08, 0, 0, 0x80, 0x3F, 0, 0, 0, 0xC0, // raw_data
        ];
        assert_eq!(bytes, want);
        let t = Tensor::int64("s", &[1], vec![-2]).unwrap();
        let bytes = t.encode().into_bytes();
        assert_eq!(&bytes[3..5], [0x10, 0x07]);
        assert_eq!(&bytes[bytes.len() - 9..], [0x08, 0xFE, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF]);
        let scalar = Tensor::float("c", &[], vec![3.0]).unwrap();
        assert!(scalar.dims.is_empty());
        let err = Tensor::float("bad", &[2, 3], vec![0.0; 5]).unwrap_err();
        assert_eq!(err.to_string(), "tensor `bad`: dims [2, 3] hold 6 values, 5 given");
    }

    #[test]
    fn node_fields_in_order() {
        let n = Node::new("Relu", "r", &["a"], &["b"]);
        assert_eq!(
            n.encode().into_bytes(),
            [0x0A, 1, b'a', 0x12, 1, b'b', 0x1A, 1, b'r', 0x22, 4, b'R', b'e', b'l', b'u']
        );
    }

    #[test]
    fn model_header_opset_and_metadata() {
        let model = Model::new(Graph::new("g")).with_metadata("k", "v");
        let bytes = model.to_bytes();
        let mut want = vec![0x08, 0x08]; // ir_version 8
        want.extend([0x12, 4, b'f', b'a', b'm', b'e']);
        want.push(0x1A);
        want.push(PRODUCER_VERSION.len() as u8);
        want.extend(PRODUCER_VERSION.as_bytes());
        want.extend([0x3A, 3, 0x12, 1, b'g']); // graph { name: "g" }
        want.extend([0x42, 4, 0x0A, 0, 0x10, 17]); // opset_import { domain: "", version: 17 }
        want.extend([0x72, 6, 0x0A, 1, b'k', 0x12, 1, b'v']); // metadata_props (field 14)
        assert_eq!(bytes, want);
    }

    #[test]
    fn write_renames_a_complete_file_and_reports_the_path() {
        let dir = std::env::temp_dir().join(format!("fame-onnx-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("model.onnx");
        let model = Model::new(Graph::new("g")).with_doc_string("unit test");
        model.write(&path).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), model.to_bytes());
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("model.onnx")]);
        // Overwriting replaces the file whole.
        let model2 = model.clone().with_metadata("again", "yes");
        model2.write(&path).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), model2.to_bytes());

        let missing = dir.join("no/such/dir/model.onnx");
        let err = model.write(&missing).unwrap_err();
        assert!(matches!(err, OnnxError::Write { .. }));
        assert!(err.to_string().contains(&missing.display().to_string()), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
