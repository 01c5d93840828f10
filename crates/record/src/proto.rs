//! Protobuf channels: the schema (a `FileDescriptorSet` built at run time from a field list, so
//! no `protoc` and no `.proto` files), an allocation-free wire writer, and the transcoder that
//! turns a recorded protobuf message back into the JSON payload the `json` encoding writes for
//! the same record (every reader of this crate's recordings works on that JSON).
//!
//! MCAP conventions (what Foxglove and Python's `mcap-protobuf-support` read): message encoding
//! `protobuf`, schema encoding `protobuf`, schema name the message's full name
//! (`hitchbench.PlantState`), schema data the serialised `google.protobuf.FileDescriptorSet`.
//!
//! Wire form: proto3. Scalars without presence are left out when they hold their default (0,
//! +0.0 by bits, false, empty), as every proto3 encoder does; `optional` fields are written
//! when set; repeated numbers and booleans are packed. Doubles are the IEEE bits: a decoded
//! value equals the recorded one exactly.

use std::collections::BTreeMap;

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as BASE64;
use prost::Message as _;
use prost_reflect::{
    DescriptorPool, DynamicMessage, Kind, MessageDescriptor, ReflectMessage, Value,
};
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{
    DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet,
    OneofDescriptorProto,
};

use crate::json::JsonObject;

/// Message encoding of a recording's high-rate channels (`/plant/state`, `/ecu/state`,
/// `/can/decoded/*`, `/can/rx`, `/can/tx`); `/run/events`, `/run/timing` and the bus channels
/// are JSON in both.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Encoding {
    /// `json` messages with `jsonschema` schemas.
    Json,
    /// `protobuf` messages with `protobuf` schemas (a `FileDescriptorSet`): about a fifth of the
    /// recorder's CPU per `/plant/state` record and half the file (docs/performance.md).
    #[default]
    Protobuf,
}

impl Encoding {
    /// The name in run files (`[record] encoding`) and MCAP (`json`, `protobuf`).
    pub fn as_str(self) -> &'static str {
        match self {
            Encoding::Json => "json",
            Encoding::Protobuf => "protobuf",
        }
    }

    /// Parses `json` or `protobuf`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "json" => Some(Encoding::Json),
            "protobuf" => Some(Encoding::Protobuf),
            _ => None,
        }
    }
}

impl std::fmt::Display for Encoding {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The MCAP message and schema encoding name of protobuf channels.
pub const PROTOBUF: &str = "protobuf";

/// A field's type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FieldKind {
    /// `double`.
    Double,
    /// `uint64`.
    Uint64,
    /// `uint32`.
    Uint32,
    /// `bool`.
    Bool,
    /// `string`.
    String,
    /// `bytes` (JSON: base64).
    Bytes,
    /// A nested message of the enclosing message (its index in [`ProtoMessage::nested`]).
    Message(usize),
}

/// One field of a [`ProtoMessage`]. Field numbers are the position in the list, from 1.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProtoField {
    /// Name: a protobuf identifier, and the JSON key.
    pub name: String,
    /// Type.
    pub kind: FieldKind,
    /// `repeated` (numbers and booleans packed).
    pub repeated: bool,
    /// proto3 `optional` (explicit presence: JSON `null` when absent).
    pub optional: bool,
}

/// A message schema: fields in order (numbered from 1) and nested message types.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct ProtoMessage {
    /// Message name (a protobuf identifier).
    pub name: String,
    /// Fields in order; field `i` has number `i + 1`.
    pub fields: Vec<ProtoField>,
    /// Nested message types, referred to by [`FieldKind::Message`].
    pub nested: Vec<ProtoMessage>,
}

impl ProtoMessage {
    /// An empty message `name`.
    pub fn new(name: impl Into<String>) -> Self {
        ProtoMessage {
            name: name.into(),
            ..Default::default()
        }
    }

    fn push(mut self, name: &str, kind: FieldKind, repeated: bool, optional: bool) -> Self {
        self.fields.push(ProtoField {
            name: name.to_string(),
            kind,
            repeated,
            optional,
        });
        self
    }

    /// Adds a field.
    pub fn field(self, name: &str, kind: FieldKind) -> Self {
        self.push(name, kind, false, false)
    }

    /// Adds a proto3 `optional` field.
    pub fn optional(self, name: &str, kind: FieldKind) -> Self {
        self.push(name, kind, false, true)
    }

    /// Adds a `repeated` field.
    pub fn repeated(self, name: &str, kind: FieldKind) -> Self {
        self.push(name, kind, true, false)
    }

    /// Adds a nested message type and a field of it.
    pub fn message(mut self, name: &str, nested: ProtoMessage) -> Self {
        let i = self.nested.len();
        self.nested.push(nested);
        self.push(name, FieldKind::Message(i), false, false)
    }

    /// Whether every name is a protobuf identifier (`[A-Za-z_][A-Za-z0-9_]*`) and field names
    /// are unique.
    pub fn is_valid(&self) -> bool {
        let mut seen = std::collections::BTreeSet::new();
        is_identifier(&self.name)
            && self
                .fields
                .iter()
                .all(|f| is_identifier(&f.name) && seen.insert(f.name.as_str()))
            && self.fields.iter().all(|f| match f.kind {
                FieldKind::Message(i) => i < self.nested.len(),
                _ => true,
            })
            && self.nested.iter().all(ProtoMessage::is_valid)
    }

    fn descriptor(&self, scope: &str) -> DescriptorProto {
        let full = format!("{scope}.{}", self.name);
        let mut oneofs = Vec::new();
        let fields = self
            .fields
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let (ty, type_name) = match &f.kind {
                    FieldKind::Double => (Type::Double, None),
                    FieldKind::Uint64 => (Type::Uint64, None),
                    FieldKind::Uint32 => (Type::Uint32, None),
                    FieldKind::Bool => (Type::Bool, None),
                    FieldKind::String => (Type::String, None),
                    FieldKind::Bytes => (Type::Bytes, None),
                    FieldKind::Message(n) => (
                        Type::Message,
                        self.nested.get(*n).map(|m| format!(".{full}.{}", m.name)),
                    ),
                };
                let oneof_index = f.optional.then(|| {
                    oneofs.push(OneofDescriptorProto {
                        name: Some(format!("_{}", f.name)),
                        options: None,
                    });
                    (oneofs.len() - 1) as i32
                });
                FieldDescriptorProto {
                    name: Some(f.name.clone()),
                    number: Some(i as i32 + 1),
                    label: Some(if f.repeated {
                        Label::Repeated
                    } else {
                        Label::Optional
                    } as i32),
                    r#type: Some(ty as i32),
                    type_name,
                    json_name: Some(f.name.clone()),
                    oneof_index,
                    proto3_optional: f.optional.then_some(true),
                    ..Default::default()
                }
            })
            .collect();
        DescriptorProto {
            name: Some(self.name.clone()),
            field: fields,
            nested_type: self.nested.iter().map(|m| m.descriptor(&full)).collect(),
            oneof_decl: oneofs,
            ..Default::default()
        }
    }

    /// The serialised `FileDescriptorSet` of this message in `package`: the MCAP schema data.
    /// The schema name is `<package>.<name>`.
    pub fn file_descriptor_set(&self, package: &str) -> Vec<u8> {
        let file = FileDescriptorProto {
            name: Some(format!("{package}.{}.proto", self.name)),
            package: Some(package.to_string()),
            message_type: vec![self.descriptor(package)],
            syntax: Some("proto3".to_string()),
            ..Default::default()
        };
        FileDescriptorSet { file: vec![file] }.encode_to_vec()
    }
}

fn is_identifier(s: &str) -> bool {
    let mut b = s.bytes();
    matches!(b.next(), Some(c) if c.is_ascii_alphabetic() || c == b'_')
        && b.all(|c| c.is_ascii_alphanumeric() || c == b'_')
}

/// Writes one protobuf message into a buffer, field by field, without allocating. Field
/// numbers are the caller's (the position in its [`ProtoMessage`] from 1).
pub struct ProtoWriter<'a> {
    out: &'a mut Vec<u8>,
}

fn varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn varint_len(v: u64) -> usize {
    (64 - (v | 1).leading_zeros() as usize).div_ceil(7)
}

const WIRE_VARINT: u32 = 0;
const WIRE_I64: u32 = 1;
const WIRE_LEN: u32 = 2;

impl<'a> ProtoWriter<'a> {
    /// Appends to `out`.
    pub fn new(out: &'a mut Vec<u8>) -> Self {
        ProtoWriter { out }
    }

    /// The buffer written to (for a nested writer).
    pub fn buffer(&mut self) -> &mut Vec<u8> {
        self.out
    }

    fn tag(&mut self, field: u32, wire: u32) {
        varint(self.out, u64::from((field << 3) | wire));
    }

    /// A `double` (left out when +0.0).
    pub fn double(&mut self, field: u32, v: f64) {
        if v.to_bits() != 0 {
            self.tag(field, WIRE_I64);
            self.out.extend_from_slice(&v.to_le_bytes());
        }
    }

    /// An `optional double`: written when `Some`.
    pub fn opt_double(&mut self, field: u32, v: Option<f64>) {
        if let Some(v) = v {
            self.tag(field, WIRE_I64);
            self.out.extend_from_slice(&v.to_le_bytes());
        }
    }

    /// A `uint64` (or `uint32`) (left out when 0).
    pub fn uint(&mut self, field: u32, v: u64) {
        if v != 0 {
            self.tag(field, WIRE_VARINT);
            varint(self.out, v);
        }
    }

    /// An `optional uint64`: written when `Some`.
    pub fn opt_uint(&mut self, field: u32, v: Option<u64>) {
        if let Some(v) = v {
            self.tag(field, WIRE_VARINT);
            varint(self.out, v);
        }
    }

    /// A `bool` (left out when false).
    pub fn bool(&mut self, field: u32, v: bool) {
        if v {
            self.tag(field, WIRE_VARINT);
            self.out.push(1);
        }
    }

    /// `bytes` or a `string` (left out when empty).
    pub fn bytes(&mut self, field: u32, v: &[u8]) {
        if !v.is_empty() {
            self.tag(field, WIRE_LEN);
            varint(self.out, v.len() as u64);
            self.out.extend_from_slice(v);
        }
    }

    /// A packed `repeated double` (left out when empty).
    pub fn doubles(&mut self, field: u32, v: &[f64]) {
        if !v.is_empty() {
            self.tag(field, WIRE_LEN);
            varint(self.out, 8 * v.len() as u64);
            for x in v {
                self.out.extend_from_slice(&x.to_le_bytes());
            }
        }
    }

    /// A packed `repeated bool` (left out when empty).
    pub fn bools(&mut self, field: u32, v: &[bool]) {
        if !v.is_empty() {
            self.tag(field, WIRE_LEN);
            varint(self.out, v.len() as u64);
            self.out.extend(v.iter().map(|b| u8::from(*b)));
        }
    }

    /// A nested message written by `f` (left out when it writes nothing). The length prefix
    /// is reserved as one byte and widened afterwards if the message is 128 bytes or longer.
    pub fn message(&mut self, field: u32, f: impl FnOnce(&mut ProtoWriter<'_>)) {
        let start = self.out.len();
        self.tag(field, WIRE_LEN);
        let len_at = self.out.len();
        self.out.push(0);
        f(&mut ProtoWriter { out: self.out });
        let len = self.out.len() - len_at - 1;
        if len == 0 {
            self.out.truncate(start);
            return;
        }
        let n = varint_len(len as u64);
        if n > 1 {
            self.out
                .splice(len_at + 1..len_at + 1, std::iter::repeat_n(0u8, n - 1));
        }
        let mut v = len as u64;
        for i in 0..n {
            if let Some(b) = self.out.get_mut(len_at + i) {
                *b = (v as u8 & 0x7F) | if i + 1 < n { 0x80 } else { 0 };
            }
            v >>= 7;
        }
    }
}

/// A protobuf channel's decoder: the message descriptor from the recording's schema.
#[derive(Debug, Clone)]
pub struct ProtoDecoder {
    message: MessageDescriptor,
}

impl ProtoDecoder {
    /// From a schema record: `data` a serialised `FileDescriptorSet`, `name` the message's
    /// full name.
    pub fn from_schema(name: &str, data: &[u8]) -> Result<Self, String> {
        let pool = DescriptorPool::decode(data)
            .map_err(|e| format!("schema {name} is not a protobuf FileDescriptorSet: {e}"))?;
        let message = pool
            .get_message_by_name(name)
            .ok_or_else(|| format!("schema {name}: no message of that name in its descriptors"))?;
        Ok(ProtoDecoder { message })
    }

    /// The message's descriptor (for [`crate::pick::ProtoPicker`]).
    pub fn descriptor(&self) -> &MessageDescriptor {
        &self.message
    }

    /// Decodes `bytes` and appends the JSON payload of the same record to `out`: fields in
    /// declaration order, numbers as the `json` encoding writes them (shortest round trip;
    /// non-finite as `null`), an absent `optional` as `null`, `bytes` as base64.
    pub fn to_json(&self, bytes: &[u8], out: &mut Vec<u8>) -> Result<(), String> {
        let msg = DynamicMessage::decode(self.message.clone(), bytes)
            .map_err(|e| format!("not a {} protobuf message: {e}", self.message.full_name()))?;
        if msg.unknown_fields().next().is_some() {
            return Err(format!(
                "protobuf message has fields {} does not declare",
                self.message.full_name()
            ));
        }
        write_message(&msg, out);
        Ok(())
    }
}

fn write_message(msg: &DynamicMessage, out: &mut Vec<u8>) {
    out.push(b'{');
    for (i, f) in msg.descriptor().fields().enumerate() {
        if i > 0 {
            out.push(b',');
        }
        // Names are identifiers: no escapes.
        out.push(b'"');
        out.extend_from_slice(f.name().as_bytes());
        out.extend_from_slice(b"\":");
        let scalar_with_presence =
            f.supports_presence() && !f.is_list() && !matches!(f.kind(), Kind::Message(_));
        if scalar_with_presence && !msg.has_field(&f) {
            out.extend_from_slice(b"null");
            continue;
        }
        write_value(&msg.get_field(&f), out);
    }
    out.push(b'}');
}

fn write_value(v: &Value, out: &mut Vec<u8>) {
    let mut ibuf = itoa::Buffer::new();
    match v {
        Value::Bool(b) => out.extend_from_slice(if *b { b"true" } else { b"false" }),
        Value::I32(x) => out.extend_from_slice(ibuf.format(*x).as_bytes()),
        Value::I64(x) => out.extend_from_slice(ibuf.format(*x).as_bytes()),
        Value::U32(x) => out.extend_from_slice(ibuf.format(*x).as_bytes()),
        Value::U64(x) => out.extend_from_slice(ibuf.format(*x).as_bytes()),
        Value::F32(x) => JsonObject::num(out, f64::from(*x)),
        Value::F64(x) => JsonObject::num(out, *x),
        Value::String(s) => {
            if serde_json::to_writer(&mut *out, s).is_err() {
                out.extend_from_slice(b"null");
            }
        }
        Value::Bytes(b) => {
            out.push(b'"');
            out.extend_from_slice(BASE64.encode(b).as_bytes());
            out.push(b'"');
        }
        Value::EnumNumber(n) => out.extend_from_slice(ibuf.format(*n).as_bytes()),
        Value::Message(m) => write_message(m, out),
        Value::List(items) => {
            out.push(b'[');
            for (i, x) in items.iter().enumerate() {
                if i > 0 {
                    out.push(b',');
                }
                write_value(x, out);
            }
            out.push(b']');
        }
        Value::Map(m) => {
            // Not used by this crate's schemas; keys as JSON strings.
            let sorted: BTreeMap<String, &Value> = m
                .iter()
                .map(|(k, v)| (format!("{k:?}"), v))
                .collect::<BTreeMap<_, _>>();
            out.push(b'{');
            for (i, (k, v)) in sorted.iter().enumerate() {
                if i > 0 {
                    out.push(b',');
                }
                let _ = serde_json::to_writer(&mut *out, k);
                out.push(b':');
                write_value(v, out);
            }
            out.push(b'}');
        }
    }
}

/// Schema of `/can/rx` and `/can/tx` in protobuf (the JSON schema's fields, in its order).
pub fn can_frame_proto() -> ProtoMessage {
    ProtoMessage::new("CanFrame")
        .field("id", FieldKind::Uint32)
        .field("extended", FieldKind::Bool)
        .field("rtr", FieldKind::Bool)
        .field("error", FieldKind::Bool)
        .field("dlc", FieldKind::Uint32)
        .field("data", FieldKind::Bytes)
        .field("interface", FieldKind::String)
        .optional("kernel_timestamp_ns", FieldKind::Uint64)
}

/// Schema of a `/can/decoded/<message>` channel: one `double` per signal (NaN when not
/// available; the JSON form writes `null`). `None` when a name is not a protobuf identifier
/// (the channel is then recorded as JSON).
pub fn decoded_proto(message_name: &str, signals: &[crate::SignalSpec]) -> Option<ProtoMessage> {
    let mut m = ProtoMessage::new(message_name);
    for s in signals {
        m = m.field(&s.name, FieldKind::Double);
    }
    m.is_valid().then_some(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> ProtoMessage {
        ProtoMessage::new("Sample")
            .field("step", FieldKind::Uint64)
            .field("x", FieldKind::Double)
            .optional("maybe", FieldKind::Double)
            .repeated("xs", FieldKind::Double)
            .repeated("flags", FieldKind::Bool)
            .field("name", FieldKind::String)
            .message(
                "inner",
                ProtoMessage::new("Inner")
                    .field("a", FieldKind::Double)
                    .field("b", FieldKind::Bool),
            )
    }

    #[test]
    fn written_message_transcodes_to_the_json_form() {
        let m = sample();
        assert!(m.is_valid());
        let dec = ProtoDecoder::from_schema("hb.Sample", &m.file_descriptor_set("hb")).unwrap();
        let mut buf = Vec::new();
        let mut w = ProtoWriter::new(&mut buf);
        w.uint(1, 7);
        w.double(2, -0.0);
        w.opt_double(3, None);
        w.doubles(4, &[0.1, 2.0, f64::NAN]);
        w.bools(5, &[true, false]);
        w.bytes(6, "q\"uote".as_bytes());
        w.message(7, |w| {
            w.double(1, 0.0);
            w.bool(2, true);
        });
        let mut json = Vec::new();
        dec.to_json(&buf, &mut json).unwrap();
        assert_eq!(
            String::from_utf8(json).unwrap(),
            r#"{"step":7,"x":-0.0,"maybe":null,"xs":[0.1,2.0,null],"flags":[true,false],"name":"q\"uote","inner":{"a":0.0,"b":true}}"#
        );
    }

    #[test]
    fn long_nested_message_gets_a_wide_length_prefix() {
        let m = ProtoMessage::new("Outer").message(
            "inner",
            ProtoMessage::new("Inner").repeated("v", FieldKind::Double),
        );
        let dec = ProtoDecoder::from_schema("hb.Outer", &m.file_descriptor_set("hb")).unwrap();
        let values: Vec<f64> = (0..40).map(f64::from).collect();
        let mut buf = Vec::new();
        ProtoWriter::new(&mut buf).message(1, |w| w.doubles(1, &values));
        let mut json = Vec::new();
        dec.to_json(&buf, &mut json).unwrap();
        let v: serde_json::Value = serde_json::from_slice(&json).unwrap();
        assert_eq!(v["inner"]["v"].as_array().unwrap().len(), 40);
        assert_eq!(v["inner"]["v"][39], 39.0);
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        let m = sample();
        let dec = ProtoDecoder::from_schema("hb.Sample", &m.file_descriptor_set("hb")).unwrap();
        let mut out = Vec::new();
        for bytes in [
            &[0xFFu8, 0xFF, 0xFF][..],
            &[0x0A, 0x40],
            &[0x7A, 0x01, 0x00],
        ] {
            assert!(dec.to_json(bytes, &mut out).is_err(), "{bytes:?}");
        }
        assert!(ProtoDecoder::from_schema("hb.Sample", b"\x01\x02").is_err());
        assert!(ProtoDecoder::from_schema("hb.Nope", &m.file_descriptor_set("hb")).is_err());
    }

    #[test]
    fn names_must_be_identifiers() {
        assert!(!ProtoMessage::new("1x").is_valid());
        assert!(
            !ProtoMessage::new("M")
                .field("a-b", FieldKind::Double)
                .is_valid()
        );
        assert!(
            !ProtoMessage::new("M")
                .field("a", FieldKind::Double)
                .field("a", FieldKind::Bool)
                .is_valid()
        );
    }
}
