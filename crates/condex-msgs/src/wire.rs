//! The one binary wire form of every message (zenoh, recordings), for any language:
//!
//! | offset | size | field |
//! | --- | --- | --- |
//! | 0 | 4 | magic `b"CDXM"` |
//! | 4 | 2 | wire format version, u16 LE (= [`WIRE_VERSION`]) |
//! | 6 | 2 | message type id, u16 LE ([`Message::TYPE_ID`]) |
//! | 8 | 4 | layout version of the message types, u32 LE (= [`LAYOUT_VERSION`]) |
//! | 12 | 4 | payload length in bytes, u32 LE (= the struct's size) |
//! | 16 | n | the message's `#[repr(C)]` bytes, little-endian, C alignment and padding |
//!
//! A decoder refuses a different magic, wire version, type id, layout version or length,
//! naming what it got and what it expected, and validates the decoded message.

use crate::{InvalidMessage, Message};

pub const MAGIC: [u8; 4] = *b"CDXM";
pub const WIRE_VERSION: u16 = 1;
/// Bumped whenever any message's field layout changes.
pub const LAYOUT_VERSION: u32 = 6;
pub const HEADER_LEN: usize = 16;

#[cfg(target_endian = "big")]
compile_error!("the condex wire format is the little-endian repr(C) layout; big-endian hosts need a converter");

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    #[error("{got} bytes is shorter than the 16-byte wire header")]
    Short { got: usize },
    #[error("bad magic {got:?} (expected \"CDXM\"): not a condex message")]
    Magic { got: [u8; 4] },
    #[error("wire format version {got}, this build speaks {WIRE_VERSION}; upgrade the older side")]
    WireVersion { got: u16 },
    #[error("message layout version {got}, this build has {LAYOUT_VERSION}; both sides must run the same condex message layout")]
    LayoutVersion { got: u32 },
    #[error("type id {got} is not {expected} ({name})")]
    Type { got: u16, expected: u16, name: &'static str },
    #[error("{name} payload is {got} bytes, expected {expected}")]
    Length { name: &'static str, got: usize, expected: usize },
    #[error("decoded but invalid: {0}")]
    Invalid(#[from] InvalidMessage),
}

/// The wire header of a message of type `T`.
pub fn header_of<T: Message>() -> [u8; HEADER_LEN] {
    let mut h = [0u8; HEADER_LEN];
    h[0..4].copy_from_slice(&MAGIC);
    h[4..6].copy_from_slice(&WIRE_VERSION.to_le_bytes());
    h[6..8].copy_from_slice(&T::TYPE_ID.to_le_bytes());
    h[8..12].copy_from_slice(&LAYOUT_VERSION.to_le_bytes());
    h[12..16].copy_from_slice(&(size_of::<T>() as u32).to_le_bytes());
    h
}

/// The message's bytes in place (no copy).
pub fn payload_bytes<T: Message>(msg: &T) -> &[u8] {
    // SAFETY: messages are repr(C) plain data; reading their bytes (padding included, which
    // the zeroed constructors keep zero) is sound.
    unsafe { std::slice::from_raw_parts((msg as *const T).cast::<u8>(), size_of::<T>()) }
}

/// Header and payload in one buffer.
pub fn encode<T: Message>(msg: &T) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER_LEN + size_of::<T>());
    out.extend_from_slice(&header_of::<T>());
    out.extend_from_slice(payload_bytes(msg));
    out
}

/// The type id of an encoded message, after checking magic and versions.
pub fn peek_type(bytes: &[u8]) -> Result<u16, WireError> {
    if bytes.len() < HEADER_LEN {
        return Err(WireError::Short { got: bytes.len() });
    }
    let magic: [u8; 4] = bytes[0..4].try_into().expect("4 bytes");
    if magic != MAGIC {
        return Err(WireError::Magic { got: magic });
    }
    let wire = u16::from_le_bytes([bytes[4], bytes[5]]);
    if wire != WIRE_VERSION {
        return Err(WireError::WireVersion { got: wire });
    }
    let layout = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    if layout != LAYOUT_VERSION {
        return Err(WireError::LayoutVersion { got: layout });
    }
    Ok(u16::from_le_bytes([bytes[6], bytes[7]]))
}

/// Decodes and validates a message of type `T` into `out` (reused, so a 1.2 MB frame is not
/// reallocated per message).
pub fn decode_into<T: Message>(bytes: &[u8], out: &mut T) -> Result<(), WireError> {
    let id = peek_type(bytes)?;
    if id != T::TYPE_ID {
        return Err(WireError::Type { got: id, expected: T::TYPE_ID, name: T::NAME });
    }
    let len = u32::from_le_bytes(bytes[12..16].try_into().expect("4 bytes")) as usize;
    let payload = &bytes[HEADER_LEN..];
    if len != size_of::<T>() || payload.len() != len {
        return Err(WireError::Length { name: T::NAME, got: payload.len().min(len), expected: size_of::<T>() });
    }
    // SAFETY: `out` is a valid T of exactly `len` bytes; every bit pattern is a valid value of
    // every message type (integers, floats, byte arrays), and the result is validated below.
    unsafe { std::ptr::copy_nonoverlapping(payload.as_ptr(), (out as *mut T).cast::<u8>(), len) };
    out.validate()?;
    Ok(())
}

/// Decodes and validates a message of type `T` onto the heap.
pub fn decode<T: Message>(bytes: &[u8]) -> Result<Box<T>, WireError> {
    let mut out = crate::boxed_zeroed::<T>();
    decode_into(bytes, out.as_mut())?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::*;
    use proptest::prelude::*;

    fn state() -> ArmState {
        let mut s = *boxed_zeroed::<ArmState>();
        s.tcp_in_base = Pose::IDENTITY;
        s.q[3] = -2.0;
        s
    }

    #[test]
    fn round_trip() {
        let s = state();
        let bytes = encode(&s);
        assert_eq!(bytes.len(), 16 + size_of::<ArmState>());
        assert_eq!(*decode::<ArmState>(&bytes).unwrap(), s);
    }

    #[test]
    fn mismatches_are_named() {
        let mut bytes = encode(&state());
        assert!(matches!(decode::<JointState>(&bytes), Err(WireError::Type { got: 3, expected: 12, .. })));
        bytes[8] = 9;
        bytes[9] = 0;
        let e = decode::<ArmState>(&bytes).unwrap_err();
        assert!(e.to_string().contains("layout version 9"), "{e}");
        assert!(matches!(decode::<ArmState>(&bytes[..10]), Err(WireError::Short { got: 10 })));
        let mut bytes = encode(&state());
        bytes.pop();
        assert!(matches!(decode::<ArmState>(&bytes), Err(WireError::Length { .. })));
    }

    #[test]
    fn a_decoded_nan_is_refused() {
        let mut s = state();
        s.dq[0] = f64::NAN;
        assert!(matches!(decode::<ArmState>(&encode(&s)), Err(WireError::Invalid(_))));
    }

    proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            let _ = decode::<ArmState>(&bytes);
            let _ = decode::<GripperState>(&bytes);
        }
    }
}
