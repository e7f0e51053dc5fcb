//! The codec: every message crosses the wire as bincode 2 (standard configuration) of its
//! serde form, through [`encode`] and [`decode`] and nowhere else; files (checkpoints) use the
//! same encoding without the message size limit, through [`encode_file`] and [`decode_file`].

use serde::{Serialize, de::DeserializeOwned};

/// Largest message [`decode`] accepts, in bytes; anything larger is refused before decoding.
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;

/// Why a message could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    #[error("message of {len} bytes is larger than the {limit}-byte limit")]
    TooLarge { len: usize, limit: usize },
    #[error("malformed message: {0}")]
    Malformed(String),
    #[error("malformed message: {extra} trailing bytes after a complete message")]
    TrailingBytes { extra: usize },
    #[error("cannot encode message: {0}")]
    Encode(String),
}

/// The little-endian bytes of `values`: their own memory on a little-endian machine (no copy),
/// else a copy.
pub fn le_bytes(values: &[f32]) -> std::borrow::Cow<'_, [u8]> {
    if cfg!(target_endian = "little") {
        // SAFETY: `f32` has no padding and every byte pattern is a valid `u8`; the slice covers
        // exactly the values' memory and borrows them.
        std::borrow::Cow::Borrowed(unsafe {
            std::slice::from_raw_parts(values.as_ptr().cast::<u8>(), std::mem::size_of_val(values))
        })
    } else {
        std::borrow::Cow::Owned(values.iter().flat_map(|v| v.to_le_bytes()).collect())
    }
}

/// The serde form of a `Vec<f32>` as one byte string of its little-endian values (`#[serde(with =
/// "crate::codec::f32_bytes")]`): serde's value-at-a-time form costs about 2 ns a value, this one
/// a copy (a blob of the paper's network: 120-160 us to encode, against a few).
pub mod f32_bytes {
    use serde::{Deserializer, Serializer, de};

    pub fn serialize<S: Serializer>(values: &[f32], s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(&super::le_bytes(values))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
        d.deserialize_bytes(Values)
    }

    struct Values;

    impl de::Visitor<'_> for Values {
        type Value = Vec<f32>;

        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("a byte string of little-endian f32 values")
        }

        fn visit_bytes<E: de::Error>(self, bytes: &[u8]) -> Result<Vec<f32>, E> {
            if !bytes.len().is_multiple_of(4) {
                return Err(E::custom(format!(
                    "{} bytes are not a whole number of f32 values (4 bytes each)",
                    bytes.len()
                )));
            }
            Ok(bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
        }
    }
}

fn config() -> impl bincode::config::Config {
    bincode::config::standard().with_limit::<MAX_MESSAGE_BYTES>()
}

/// Encodes `value` for the wire.
pub fn encode<T: Serialize>(value: &T) -> Result<Vec<u8>, CodecError> {
    let bytes = bincode::serde::encode_to_vec(value, config()).map_err(|e| CodecError::Encode(e.to_string()))?;
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(CodecError::TooLarge { len: bytes.len(), limit: MAX_MESSAGE_BYTES });
    }
    Ok(bytes)
}

/// Decodes one complete message of at most `limit` bytes (and at most [`MAX_MESSAGE_BYTES`]).
pub fn decode<T: DeserializeOwned>(bytes: &[u8], limit: usize) -> Result<T, CodecError> {
    let limit = limit.min(MAX_MESSAGE_BYTES);
    if bytes.len() > limit {
        return Err(CodecError::TooLarge { len: bytes.len(), limit });
    }
    let (value, used) =
        bincode::serde::decode_from_slice(bytes, config()).map_err(|e| CodecError::Malformed(e.to_string()))?;
    if used != bytes.len() {
        return Err(CodecError::TrailingBytes { extra: bytes.len() - used });
    }
    Ok(value)
}

/// Encodes `value` for a file (no size limit).
pub fn encode_file<T: Serialize>(value: &T) -> Result<Vec<u8>, CodecError> {
    bincode::serde::encode_to_vec(value, bincode::config::standard()).map_err(|e| CodecError::Encode(e.to_string()))
}

/// Decodes a whole file's payload (every byte must belong to the value).
pub fn decode_file<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, CodecError> {
    let (value, used) =
        bincode::serde::decode_from_slice(bytes, bincode::config::standard().with_limit::<{ 1 << 40 }>())
            .map_err(|e| CodecError::Malformed(e.to_string()))?;
    if used != bytes.len() {
        return Err(CodecError::TrailingBytes { extra: bytes.len() - used });
    }
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Serialize, Deserialize, Debug, PartialEq)]
    struct Msg {
        id: u64,
        fitness: f64,
        blob: Vec<f32>,
        name: String,
    }

    #[test]
    fn round_trip() {
        let m = Msg { id: 7, fitness: -1.5, blob: vec![1.0, f32::MIN_POSITIVE], name: "x".into() };
        let bytes = encode(&m).unwrap();
        assert_eq!(decode::<Msg>(&bytes, 1 << 20).unwrap(), m);
    }

    #[test]
    fn refuses_garbage_truncation_trailing_and_oversize() {
        let m = Msg { id: 7, fitness: 2.0, blob: vec![0.5; 100], name: "worker".into() };
        let bytes = encode(&m).unwrap();
        assert!(matches!(decode::<Msg>(&bytes[..bytes.len() - 3], 1 << 20), Err(CodecError::Malformed(_))));
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(matches!(decode::<Msg>(&longer, 1 << 20), Err(CodecError::TrailingBytes { extra: 1 })));
        assert!(matches!(decode::<Msg>(&bytes, 10), Err(CodecError::TooLarge { .. })));
        // A length prefix claiming a huge vector must not allocate it.
        let mut lying = vec![7u8, 0, 0, 0, 0, 0, 0, 0, 0];
        lying.extend_from_slice(&[0xfc, 0xff, 0xff, 0xff, 0x7f]);
        assert!(decode::<Msg>(&lying, 1 << 20).is_err());
        for seed in 0..200u64 {
            let junk: Vec<u8> =
                (0..seed % 37).map(|i| (seed.wrapping_mul(31).wrapping_add(i * 17) % 251) as u8).collect();
            let _ = decode::<Msg>(&junk, 1 << 20); // must return, never panic
        }
    }
}
