//! The protobuf wire format, as much of it as an ONNX writer needs: varints, length-delimited fields
//! (strings, bytes, nested messages, packed repeated scalars) and fixed32 floats.
//!
//! Encoding reference: <https://protobuf.dev/programming-guides/encoding/>. A field is a key
//! `(field_number << 3) | wire_type` (a varint) followed by its payload. Parsers accept packed and unpacked
//! repeated scalars alike, so repeated numbers are always written packed (one length-delimited field).

/// The wire types this encoder writes (64-bit fixed values are not needed by ONNX's writers here).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum WireType {
    /// int32, int64, uint64, bool, enum.
    Varint = 0,
    /// string, bytes, nested messages, packed repeated scalars.
    LengthDelimited = 2,
    /// float, fixed32.
    Fixed32 = 5,
}

/// An append-only buffer of protobuf fields. A nested message is encoded into its own `Encoder` and
/// written with [`Encoder::message`].
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Encoder {
    buf: Vec<u8>,
}

impl Encoder {
    pub fn new() -> Self {
        Encoder { buf: Vec::new() }
    }

    /// The bytes written so far.
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf
    }

    pub fn into_bytes(self) -> Vec<u8> {
        self.buf
    }

    pub fn len(&self) -> usize {
        self.buf.len()
    }

    pub fn is_empty(&self) -> bool {
        self.buf.is_empty()
    }

    /// A bare base-128 varint: 7 bits per byte, least significant group first, high bit set on every
    /// byte but the last (300 = `[0xAC, 0x02]`).
    pub fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.buf.push((v as u8 & 0x7F) | 0x80);
            v >>= 7;
        }
        self.buf.push(v as u8);
    }

    /// A field key: `(field << 3) | wire_type`.
    pub fn key(&mut self, field: u32, wire_type: WireType) {
        self.varint(((field as u64) << 3) | wire_type as u64);
    }

    /// An `int64` / `int32` / enum field. Negative values take ten bytes (two's complement as `u64`), as
    /// protobuf specifies for the non-zigzag integer types.
    pub fn int64(&mut self, field: u32, v: i64) {
        self.key(field, WireType::Varint);
        self.varint(v as u64);
    }

    /// A `bytes` field.
    pub fn bytes(&mut self, field: u32, v: &[u8]) {
        self.key(field, WireType::LengthDelimited);
        self.varint(v.len() as u64);
        self.buf.extend_from_slice(v);
    }

    /// A `string` field (UTF-8).
    pub fn string(&mut self, field: u32, v: &str) {
        self.bytes(field, v.as_bytes());
    }

    /// A nested message field.
    pub fn message(&mut self, field: u32, msg: &Encoder) {
        self.bytes(field, &msg.buf);
    }

    /// A `float` field: fixed32, little-endian IEEE 754.
    pub fn float(&mut self, field: u32, v: f32) {
        self.key(field, WireType::Fixed32);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A repeated `float` field, packed: one length-delimited field of little-endian fixed32 values.
    /// Nothing is written for an empty slice.
    pub fn packed_floats(&mut self, field: u32, v: &[f32]) {
        if v.is_empty() {
            return;
        }
        self.key(field, WireType::LengthDelimited);
        self.varint(4 * v.len() as u64);
        for x in v {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
    }

    /// A repeated `int64` field, packed: one length-delimited field of varints. Nothing is written for an
    /// empty slice.
    pub fn packed_int64s(&mut self, field: u32, v: &[i64]) {
        if v.is_empty() {
            return;
        }
        let mut inner = Encoder::new();
        for &x in v {
            inner.varint(x as u64);
        }
        self.bytes(field, &inner.buf);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn varint(v: u64) -> Vec<u8> {
        let mut e = Encoder::new();
        e.varint(v);
        e.into_bytes()
    }

    #[test]
    fn varints_hand_computed() {
        assert_eq!(varint(0), [0x00]);
        assert_eq!(varint(1), [0x01]);
        assert_eq!(varint(127), [0x7F]);
        assert_eq!(varint(128), [0x80, 0x01]);
        assert_eq!(varint(300), [0xAC, 0x02]);
        assert_eq!(varint(16_384), [0x80, 0x80, 0x01]);
        let mut max = vec![0xFF; 9];
        max.push(0x01);
        assert_eq!(varint(u64::MAX), max);
    }

    #[test]
    fn negative_int64_takes_ten_bytes() {
        let mut e = Encoder::new();
        e.int64(3, -1);
        let mut want = vec![0x18]; // field 3, varint
        want.extend([0xFF; 9]);
        want.push(0x01);
        assert_eq!(e.as_bytes(), want.as_slice());
    }

    #[test]
    fn keys_hand_computed() {
        let mut e = Encoder::new();
        e.key(1, WireType::Varint); // 1 << 3 = 0x08
        e.key(2, WireType::LengthDelimited); // 0x12
        e.key(2, WireType::Fixed32); // 0x15
        e.key(20, WireType::Varint); // 160 = [0xA0, 0x01]
        assert_eq!(e.as_bytes(), [0x08, 0x12, 0x15, 0xA0, 0x01]);
    }

    #[test]
    fn length_delimited_fields_hand_computed() {
        let mut e = Encoder::new();
        e.string(2, "ab");
        e.bytes(9, &[]);
        assert_eq!(e.as_bytes(), [0x12, 0x02, b'a', b'b', 0x4A, 0x00]);

        let mut inner = Encoder::new();
        inner.int64(1, 150); // [0x08, 0x96, 0x01], the protobuf guide's example
        let mut outer = Encoder::new();
        outer.message(3, &inner);
        assert_eq!(outer.as_bytes(), [0x1A, 0x03, 0x08, 0x96, 0x01]);
    }

    #[test]
    fn a_long_payload_gets_a_multi_byte_length() {
        let mut e = Encoder::new();
        e.bytes(1, &[7u8; 300]);
        assert_eq!(&e.as_bytes()[..3], [0x0A, 0xAC, 0x02]);
        assert_eq!(e.len(), 3 + 300);
    }

    #[test]
    fn floats_fixed32_little_endian() {
        let mut e = Encoder::new();
        e.float(2, 1.0); // 0x3F800000
        assert_eq!(e.as_bytes(), [0x15, 0x00, 0x00, 0x80, 0x3F]);

        let mut e = Encoder::new();
        e.packed_floats(7, &[1.0, -2.0]); // -2.0 = 0xC0000000
        assert_eq!(e.as_bytes(), [0x3A, 0x08, 0x00, 0x00, 0x80, 0x3F, 0x00, 0x00, 0x00, 0xC0]);

        let mut e = Encoder::new();
        e.packed_floats(7, &[]);
        assert!(e.is_empty());
    }

    #[test]
    fn packed_int64s_hand_computed() {
        let mut e = Encoder::new();
        e.packed_int64s(8, &[1, 300, 0]);
        assert_eq!(e.as_bytes(), [0x42, 0x04, 0x01, 0xAC, 0x02, 0x00]);

        let mut e = Encoder::new();
        e.packed_int64s(1, &[-1]);
        let mut want = vec![0x0A, 0x0A];
        want.extend([0xFF; 9]);
        want.push(0x01);
        assert_eq!(e.as_bytes(), want.as_slice());
    }
}
