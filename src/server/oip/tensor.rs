//! Tensors of the Open Inference Protocol: datatypes, an input made into a frame's f32 values
//! (from JSON elements, from little-endian binary data, from gRPC's typed contents) and an
//! output's values written as binary data. Knows the protocol's tensor rules, nothing of HTTP,
//! gRPC messages or the server.
//!
//! An input's numbers become f32 exactly as the native JSON path makes them (serde_json's
//! conversion: the number as f64, or as a u64 / i64 integer, then `as f32`), so FP64 and the
//! integer types give the same frame as the same numbers posted as JSON. Binary data is
//! little-endian, as the binary tensor data extension and gRPC's raw contents say; there is no
//! marker of byte order to check, so big-endian data is read as little-endian (and then is
//! another frame, which the model's checks may refuse).

use serde::de::{Deserializer, SeqAccess, Visitor};

/// The protocol's tensor datatypes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Datatype {
    Bool,
    U8,
    U16,
    U32,
    U64,
    I8,
    I16,
    I32,
    I64,
    F16,
    F32,
    F64,
    Bf16,
    Bytes,
}

impl Datatype {
    pub fn parse(name: &str) -> Option<Datatype> {
        Some(match name {
            "BOOL" => Datatype::Bool,
            "UINT8" => Datatype::U8,
            "UINT16" => Datatype::U16,
            "UINT32" => Datatype::U32,
            "UINT64" => Datatype::U64,
            "INT8" => Datatype::I8,
            "INT16" => Datatype::I16,
            "INT32" => Datatype::I32,
            "INT64" => Datatype::I64,
            "FP16" => Datatype::F16,
            "FP32" => Datatype::F32,
            "FP64" => Datatype::F64,
            "BF16" => Datatype::Bf16,
            "BYTES" => Datatype::Bytes,
            _ => return None,
        })
    }

    pub fn name(self) -> &'static str {
        match self {
            Datatype::Bool => "BOOL",
            Datatype::U8 => "UINT8",
            Datatype::U16 => "UINT16",
            Datatype::U32 => "UINT32",
            Datatype::U64 => "UINT64",
            Datatype::I8 => "INT8",
            Datatype::I16 => "INT16",
            Datatype::I32 => "INT32",
            Datatype::I64 => "INT64",
            Datatype::F16 => "FP16",
            Datatype::F32 => "FP32",
            Datatype::F64 => "FP64",
            Datatype::Bf16 => "BF16",
            Datatype::Bytes => "BYTES",
        }
    }

    /// The integer range of an integer type (`None` for the others).
    fn integer_range(self) -> Option<(i128, i128)> {
        Some(match self {
            Datatype::U8 => (0, u8::MAX.into()),
            Datatype::U16 => (0, u16::MAX.into()),
            Datatype::U32 => (0, u32::MAX.into()),
            Datatype::U64 => (0, u64::MAX.into()),
            Datatype::I8 => (i8::MIN.into(), i8::MAX.into()),
            Datatype::I16 => (i16::MIN.into(), i16::MAX.into()),
            Datatype::I32 => (i32::MIN.into(), i32::MAX.into()),
            Datatype::I64 => (i64::MIN.into(), i64::MAX.into()),
            _ => return None,
        })
    }

    /// Whether a frame may be sent in this type: FP32, and the types converted exactly as the
    /// JSON path converts numbers.
    pub fn is_frame_type(self) -> bool {
        matches!(self, Datatype::F32 | Datatype::F64) || self.integer_range().is_some()
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TensorError {
    #[error("unknown datatype {0:?}")]
    UnknownDatatype(String),
    #[error("input {input:?} is {datatype}; send FP32 (FP64, INT8 to INT64 and UINT8 to UINT64 are converted)")]
    Datatype { input: String, datatype: &'static str },
    #[error("input {input:?} has shape {shape:?}; model {model} takes shape [{rows}, {cols}]")]
    Shape { input: String, shape: Vec<i64>, model: String, rows: usize, cols: usize },
    #[error("input {input:?} holds {got} elements; its shape needs {expected}")]
    Count { input: String, expected: usize, got: usize },
    #[error("input {input:?} has {got} bytes of binary data; {expected} elements of {datatype} are {} bytes", expected * size)]
    BinarySize { input: String, datatype: &'static str, expected: usize, size: usize, got: usize },
    #[error("input {input:?}: element {index} is not a {datatype} number")]
    Element { input: String, index: usize, datatype: &'static str },
    #[error("input {input:?} has no data (give \"data\", or binary data with the binary_data_size parameter)")]
    NoData { input: String },
    #[error("the binary data is {got} bytes, but the inputs' binary_data_size add up to {expected}")]
    BinaryTotal { expected: usize, got: usize },
    #[error("model {model} takes one input, \"frame\"; got {got:?}")]
    Inputs { model: String, got: Vec<String> },
    #[error("model {model} has no output {name:?} (GET /v2/models/{model} lists them)")]
    UnknownOutput { model: String, name: String },
    #[error("parameter {name:?} must be {expected}")]
    Parameter { name: &'static str, expected: &'static str },
}

/// What a frame's input says of itself, checked against the model before its data is read.
pub struct InputHead<'a> {
    pub name: &'a str,
    pub datatype: &'a str,
    pub shape: &'a [i64],
}

/// The frame input's datatype and element count, once its name, datatype and shape are those
/// a model of `rows` × `cols` takes.
pub fn check_input(head: &InputHead<'_>, model: &str, rows: usize, cols: usize) -> Result<(Datatype, usize), TensorError> {
    let datatype = Datatype::parse(head.datatype).ok_or_else(|| TensorError::UnknownDatatype(head.datatype.to_string()))?;
    if !datatype.is_frame_type() {
        return Err(TensorError::Datatype { input: head.name.to_string(), datatype: datatype.name() });
    }
    let fits = head.shape.len() == 2 && head.shape[0] == rows as i64 && head.shape[1] == cols as i64;
    if !fits {
        return Err(TensorError::Shape {
            input: head.name.to_string(),
            shape: head.shape.to_vec(),
            model: model.to_string(),
            rows,
            cols,
        });
    }
    Ok((datatype, rows * cols))
}

/// One JSON element as serde_json reads a number: an unsigned, a negative or a float; or
/// anything else (a string or a boolean, which no frame type takes).
#[derive(Clone, Copy, Debug)]
pub enum Number {
    UInt(u64),
    Int(i64),
    Float(f64),
    Other,
}

/// An input's `"data"`: numbers, flat or nested (row-major), flattened.
#[derive(Debug, Default)]
pub struct Elements(pub Vec<Number>);

impl<'de> serde::Deserialize<'de> for Elements {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Elements, D::Error> {
        let mut out = Vec::new();
        deserializer.deserialize_seq(Flatten(&mut out))?;
        Ok(Elements(out))
    }
}

struct Flatten<'v>(&'v mut Vec<Number>);

/// One element, or a nested array of them appended to the same list.
struct Element<'v>(&'v mut Vec<Number>);

impl<'de> serde::de::DeserializeSeed<'de> for Element<'_> {
    type Value = ();
    fn deserialize<D: Deserializer<'de>>(self, deserializer: D) -> Result<(), D::Error> {
        deserializer.deserialize_any(Flatten(self.0))
    }
}

impl<'de> Visitor<'de> for Flatten<'_> {
    type Value = ();

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("numbers, or arrays of them")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        while seq.next_element_seed(Element(&mut *self.0))?.is_some() {}
        Ok(())
    }

    fn visit_u64<E>(self, v: u64) -> Result<(), E> {
        self.0.push(Number::UInt(v));
        Ok(())
    }

    fn visit_i64<E>(self, v: i64) -> Result<(), E> {
        self.0.push(Number::Int(v));
        Ok(())
    }

    fn visit_f64<E>(self, v: f64) -> Result<(), E> {
        self.0.push(Number::Float(v));
        Ok(())
    }

    fn visit_bool<E>(self, _: bool) -> Result<(), E> {
        self.0.push(Number::Other);
        Ok(())
    }

    fn visit_str<E>(self, _: &str) -> Result<(), E> {
        self.0.push(Number::Other);
        Ok(())
    }
}

/// A JSON input's elements as the frame: FP32 and FP64 take any number, the integer types
/// integers within their range; each becomes f32 as serde_json makes an f32 of it.
pub fn from_numbers(input: &str, datatype: Datatype, numbers: &[Number], expected: usize) -> Result<Vec<f32>, TensorError> {
    count(input, expected, numbers.len())?;
    let range = datatype.integer_range();
    numbers
        .iter()
        .enumerate()
        .map(|(index, n)| {
            let value = match (*n, range) {
                (Number::Float(v), None) => Some(v as f32),
                (Number::UInt(v), None) => Some(v as f32),
                (Number::Int(v), None) => Some(v as f32),
                (Number::UInt(v), Some((_, high))) => (i128::from(v) <= high).then_some(v as f32),
                (Number::Int(v), Some((low, high))) => (low..=high).contains(&i128::from(v)).then_some(v as f32),
                (Number::Float(_), Some(_)) | (Number::Other, _) => None,
            };
            value.ok_or_else(|| TensorError::Element { input: input.to_string(), index, datatype: datatype.name() })
        })
        .collect()
}

fn count(input: &str, expected: usize, got: usize) -> Result<(), TensorError> {
    match expected == got {
        true => Ok(()),
        false => Err(TensorError::Count { input: input.to_string(), expected, got }),
    }
}

/// Binary data (little-endian, row-major) as the frame.
pub fn from_binary(input: &str, datatype: Datatype, bytes: &[u8], expected: usize) -> Result<Vec<f32>, TensorError> {
    let size = match datatype {
        Datatype::U8 | Datatype::I8 => 1,
        Datatype::U16 | Datatype::I16 => 2,
        Datatype::U32 | Datatype::I32 | Datatype::F32 => 4,
        Datatype::U64 | Datatype::I64 | Datatype::F64 => 8,
        _ => return Err(TensorError::Datatype { input: input.to_string(), datatype: datatype.name() }),
    };
    if bytes.len() != expected * size {
        return Err(TensorError::BinarySize {
            input: input.to_string(),
            datatype: datatype.name(),
            expected,
            size,
            got: bytes.len(),
        });
    }
    let chunks = bytes.chunks_exact(size);
    Ok(match datatype {
        Datatype::F32 => chunks.map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
        Datatype::F64 => chunks.map(|c| f64::from_le_bytes(eight(c)) as f32).collect(),
        Datatype::U8 => bytes.iter().map(|&b| f32::from(b)).collect(),
        Datatype::I8 => bytes.iter().map(|&b| f32::from(b as i8)).collect(),
        Datatype::U16 => chunks.map(|c| f32::from(u16::from_le_bytes([c[0], c[1]]))).collect(),
        Datatype::I16 => chunks.map(|c| f32::from(i16::from_le_bytes([c[0], c[1]]))).collect(),
        Datatype::U32 => chunks.map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f32).collect(),
        Datatype::I32 => chunks.map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f32).collect(),
        Datatype::U64 => chunks.map(|c| u64::from_le_bytes(eight(c)) as f32).collect(),
        _ => chunks.map(|c| i64::from_le_bytes(eight(c)) as f32).collect(),
    })
}

fn eight(c: &[u8]) -> [u8; 8] {
    [c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]
}

/// gRPC's typed contents of an input, one list per field: the one its datatype names is read
/// (INT8 to INT32 in `int_contents`, UINT8 to UINT32 in `uint_contents`).
pub struct Contents<'a> {
    pub int: &'a [i32],
    pub int64: &'a [i64],
    pub uint: &'a [u32],
    pub uint64: &'a [u64],
    pub fp32: &'a [f32],
    pub fp64: &'a [f64],
}

pub fn from_contents(input: &str, datatype: Datatype, c: &Contents<'_>, expected: usize) -> Result<Vec<f32>, TensorError> {
    let numbers: Vec<Number> = match datatype {
        Datatype::F32 => {
            count(input, expected, c.fp32.len())?;
            return Ok(c.fp32.to_vec());
        }
        Datatype::F64 => c.fp64.iter().map(|&v| Number::Float(v)).collect(),
        Datatype::I8 | Datatype::I16 | Datatype::I32 => c.int.iter().map(|&v| Number::Int(v.into())).collect(),
        Datatype::I64 => c.int64.iter().map(|&v| Number::Int(v)).collect(),
        Datatype::U8 | Datatype::U16 | Datatype::U32 => c.uint.iter().map(|&v| Number::UInt(v.into())).collect(),
        Datatype::U64 => c.uint64.iter().map(|&v| Number::UInt(v)).collect(),
        _ => return Err(TensorError::Datatype { input: input.to_string(), datatype: datatype.name() }),
    };
    from_numbers(input, datatype, &numbers, expected)
}

/// An output's values: f32 (FP32) or one integer (INT64).
#[derive(Clone, Debug, PartialEq)]
pub enum Values<'a> {
    F32(&'a [f32]),
    Owned(Vec<f32>),
    I64(i64),
}

impl Values<'_> {
    pub fn datatype(&self) -> Datatype {
        match self {
            Values::F32(_) | Values::Owned(_) => Datatype::F32,
            Values::I64(_) => Datatype::I64,
        }
    }

    pub fn floats(&self) -> &[f32] {
        match self {
            Values::F32(v) => v,
            Values::Owned(v) => v,
            Values::I64(_) => &[],
        }
    }

    /// Bytes of its binary data.
    pub fn binary_len(&self) -> usize {
        match self {
            Values::I64(_) => 8,
            _ => self.floats().len() * 4,
        }
    }

    /// Appends its binary data: little-endian, as the extension and gRPC's raw contents say.
    pub fn push_binary(&self, out: &mut Vec<u8>) {
        match self {
            Values::I64(v) => out.extend_from_slice(&v.to_le_bytes()),
            _ => {
                for v in self.floats() {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn le(values: &[f32]) -> Vec<u8> {
        values.iter().flat_map(|v| v.to_le_bytes()).collect()
    }

    #[test]
    fn json_elements_flatten_and_convert_as_serde_json_converts_numbers() {
        let text = "[[0.1, -2], [3e-3, 18446744073709551615], [1.0000001, 16777217]]";
        let Elements(numbers) = serde_json::from_str(text).expect("elements");
        let frame = from_numbers("frame", Datatype::F32, &numbers, 6).expect("FP32");
        // The native JSON path reads a frame as serde_json reads a Vec<f32>.
        let native: Vec<f32> = serde_json::from_str("[0.1, -2, 3e-3, 18446744073709551615, 1.0000001, 16777217]").expect("flat");
        assert_eq!(frame.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), native.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
        // FP64 is the same numbers, the same bits.
        assert_eq!(from_numbers("frame", Datatype::F64, &numbers, 6).expect("FP64"), frame);
        assert!(matches!(from_numbers("frame", Datatype::F32, &numbers, 5), Err(TensorError::Count { expected: 5, got: 6, .. })));
    }

    #[test]
    fn integer_types_take_integers_within_their_range_only() {
        let Elements(ints) = serde_json::from_str("[-128, 127, 0]").expect("elements");
        assert_eq!(from_numbers("frame", Datatype::I8, &ints, 3).expect("INT8"), [-128.0, 127.0, 0.0]);
        assert!(matches!(from_numbers("frame", Datatype::U8, &ints, 3), Err(TensorError::Element { index: 0, .. })));
        let Elements(wide) = serde_json::from_str("[128]").expect("elements");
        assert!(from_numbers("frame", Datatype::I8, &wide, 1).is_err());
        let Elements(float) = serde_json::from_str("[1.5]").expect("elements");
        assert!(matches!(from_numbers("frame", Datatype::I32, &float, 1), Err(TensorError::Element { datatype: "INT32", .. })));
        let Elements(big) = serde_json::from_str("[9007199254740993]").expect("elements");
        assert_eq!(from_numbers("frame", Datatype::I64, &big, 1).expect("INT64"), [9_007_199_254_740_993_i64 as f32]);
    }

    #[test]
    fn binary_data_is_little_endian_and_sized_by_its_datatype() {
        let values = [0.5f32, -1.25, 3.0e-7, f32::MIN_POSITIVE];
        assert_eq!(from_binary("frame", Datatype::F32, &le(&values), 4).expect("LE"), values);
        // The same values big-endian are other numbers: the byte order is the extension's, not guessed.
        let be: Vec<u8> = values.iter().flat_map(|v| v.to_be_bytes()).collect();
        assert_ne!(from_binary("frame", Datatype::F32, &be, 4).expect("read as LE"), values);
        let wide: Vec<u8> = values.iter().flat_map(|&v| f64::from(v).to_le_bytes()).collect();
        assert_eq!(from_binary("frame", Datatype::F64, &wide, 4).expect("FP64"), values);
        let ints: Vec<u8> = [-3i16, 700].iter().flat_map(|v| v.to_le_bytes()).collect();
        assert_eq!(from_binary("frame", Datatype::I16, &ints, 2).expect("INT16"), [-3.0, 700.0]);
        assert!(matches!(
            from_binary("frame", Datatype::F32, &le(&values)[..15], 4),
            Err(TensorError::BinarySize { expected: 4, size: 4, got: 15, .. })
        ));
        assert!(matches!(from_binary("frame", Datatype::F16, &[0; 8], 4), Err(TensorError::Datatype { datatype: "FP16", .. })));
    }

    #[test]
    fn an_input_must_be_a_frame_type_of_the_models_shape() {
        let head = |datatype, shape| InputHead { name: "frame", datatype, shape };
        assert_eq!(check_input(&head("FP32", &[10, 10]), "cross", 10, 10).expect("fits"), (Datatype::F32, 100));
        assert!(matches!(check_input(&head("FP32", &[100]), "cross", 10, 10), Err(TensorError::Shape { .. })));
        assert!(matches!(check_input(&head("FP32", &[1, 10, 10]), "cross", 10, 10), Err(TensorError::Shape { .. })));
        assert!(matches!(check_input(&head("BYTES", &[10, 10]), "cross", 10, 10), Err(TensorError::Datatype { .. })));
        assert!(matches!(check_input(&head("FP8", &[10, 10]), "cross", 10, 10), Err(TensorError::UnknownDatatype(_))));
        for name in [
            "BOOL", "UINT8", "UINT16", "UINT32", "UINT64", "INT8", "INT16", "INT32", "INT64", "FP16", "FP32", "FP64", "BF16",
            "BYTES",
        ] {
            assert_eq!(Datatype::parse(name).map(Datatype::name), Some(name));
        }
    }

    #[test]
    fn typed_contents_are_read_from_their_datatypes_field() {
        let (fp32, int) = ([1.0f32, 2.0], [-1i32, 40_000]);
        let contents = Contents { int: &int, int64: &[], uint: &[], uint64: &[], fp32: &fp32, fp64: &[] };
        assert_eq!(from_contents("frame", Datatype::F32, &contents, 2).expect("FP32"), fp32);
        assert_eq!(from_contents("frame", Datatype::I32, &contents, 2).expect("INT32"), [-1.0, 40_000.0]);
        assert!(from_contents("frame", Datatype::I16, &contents, 2).is_err(), "40000 is beyond INT16");
        assert!(matches!(from_contents("frame", Datatype::F64, &contents, 2), Err(TensorError::Count { got: 0, .. })));
    }

    #[test]
    fn outputs_write_little_endian_binary() {
        let mut out = Vec::new();
        Values::F32(&[1.5, -2.0]).push_binary(&mut out);
        Values::I64(-2).push_binary(&mut out);
        assert_eq!(out.len(), Values::F32(&[1.5, -2.0]).binary_len() + Values::I64(-2).binary_len());
        assert_eq!(&out[..4], &1.5f32.to_le_bytes());
        assert_eq!(&out[8..], &(-2i64).to_le_bytes());
    }
}
