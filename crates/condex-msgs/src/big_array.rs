//! serde for fixed arrays longer than serde's built-in 32 (crops, setpoint chunks): a JSON
//! array; a wrong length is an error naming both lengths.

use serde::de::{Deserialize, Deserializer, Error};
use serde::ser::{Serialize, Serializer};

pub fn serialize<S: Serializer, T: Serialize, const N: usize>(value: &[T; N], s: S) -> Result<S::Ok, S::Error> {
    s.collect_seq(value.iter())
}

pub fn deserialize<'de, D: Deserializer<'de>, T: Deserialize<'de>, const N: usize>(d: D) -> Result<[T; N], D::Error> {
    let v: Vec<T> = Vec::deserialize(d)?;
    let n = v.len();
    v.try_into().map_err(|_| D::Error::custom(format!("expected an array of {N} values, got {n}")))
}
