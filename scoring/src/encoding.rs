//! The stable, versioned byte encoding of scoring states: JSON in an envelope
//! `{"format": "sitecap-scoring-state", "version": 2, "state": ...}`, in which every
//! floating-point number is written as the hex of its IEEE-754 bits (`"f3ff0000000000000"`)
//! and every string with an `s` before it, so that a decoded state holds exactly the bits
//! that were encoded (JSON's decimal numbers do not promise that) and no string can pass for
//! a number. Integers stay JSON integers. Non-finite numbers cannot be encoded: states hold
//! none.

use crate::error::{Error, Result};
use serde::de::DeserializeOwned;
use serde::Serialize;
use serde_json::{Map, Number, Value};

/// The `format` of the envelope.
pub const FORMAT: &str = "sitecap-scoring-state";
/// The encoding's version; a decoder refuses any other. Version 2: the localization family
/// (ALE as eq. 2.3 defines it, the position error apart, the unscaled count) replaced
/// version 1's `ale`.
pub const VERSION: u64 = 2;

fn tag(v: Value) -> Value {
    match v {
        Value::Number(n) if n.is_f64() => Value::String(format!(
            "f{:016x}",
            n.as_f64().unwrap_or(f64::NAN).to_bits()
        )),
        Value::String(s) => Value::String(format!("s{s}")),
        Value::Array(a) => Value::Array(a.into_iter().map(tag).collect()),
        Value::Object(m) => Value::Object(m.into_iter().map(|(k, v)| (k, tag(v))).collect()),
        other => other,
    }
}

fn untag(v: Value) -> Result<Value> {
    Ok(match v {
        Value::String(s) => match s.split_at_checked(1) {
            Some(("s", rest)) => Value::String(rest.to_string()),
            Some(("f", hex)) => {
                let bits = u64::from_str_radix(hex, 16)
                    .map_err(|_| Error::Encoding(format!("bad number {s:?}")))?;
                let n = Number::from_f64(f64::from_bits(bits))
                    .ok_or_else(|| Error::Encoding(format!("non-finite number {s:?}")))?;
                Value::Number(n)
            }
            _ => return Err(Error::Encoding(format!("untagged string {s:?}"))),
        },
        Value::Array(a) => Value::Array(a.into_iter().map(untag).collect::<Result<_>>()?),
        Value::Object(m) => Value::Object(
            m.into_iter()
                .map(|(k, v)| Ok((k, untag(v)?)))
                .collect::<Result<Map<_, _>>>()?,
        ),
        other => other,
    })
}

fn json_error(e: serde_json::Error) -> Error {
    Error::Encoding(e.to_string())
}

/// Encodes a state in the envelope.
pub fn encode<T: Serialize>(state: &T) -> Result<Vec<u8>> {
    let value = serde_json::to_value(state).map_err(json_error)?;
    let mut env = Map::new();
    env.insert("format".into(), Value::String(FORMAT.into()));
    env.insert("version".into(), Value::from(VERSION));
    env.insert("state".into(), tag(value));
    serde_json::to_vec(&Value::Object(env)).map_err(json_error)
}

/// Decodes a state from its envelope, refusing another format or version.
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T> {
    let mut env: Map<String, Value> = serde_json::from_slice(bytes).map_err(json_error)?;
    if env.get("format").and_then(Value::as_str) != Some(FORMAT) {
        return Err(Error::Encoding(format!("no \"format\": \"{FORMAT}\"")));
    }
    let found = env.get("version").and_then(Value::as_u64).unwrap_or(0);
    if found != VERSION {
        return Err(Error::Version {
            found,
            expected: VERSION,
        });
    }
    let state = env
        .remove("state")
        .ok_or_else(|| Error::Encoding("no \"state\"".into()))?;
    serde_json::from_value(untag(state)?).map_err(json_error)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floats_round_trip_bit_for_bit() {
        // Values whose shortest decimal forms JSON readers are known to misread.
        let v: Vec<f64> = vec![0.1 + 0.2, 2.2250738585072014e-308, 5e-324, 1.0, -0.0, 1e300];
        let back: Vec<f64> = decode(&encode(&v).unwrap()).unwrap();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back), bits(&v));
        let s: Vec<String> = decode(&encode(&vec!["f00".to_string()]).unwrap()).unwrap();
        assert_eq!(
            s,
            vec!["f00".to_string()],
            "a string never reads as a number"
        );
    }

    #[test]
    fn another_version_is_refused_by_name() {
        let mut bytes = encode(&1u64).unwrap();
        let text = String::from_utf8(bytes.clone())
            .unwrap()
            .replace("\"version\":2", "\"version\":3");
        bytes = text.into_bytes();
        let e = decode::<u64>(&bytes).unwrap_err();
        assert!(
            matches!(
                e,
                Error::Version {
                    found: 3,
                    expected: 2
                }
            ),
            "{e}"
        );
        assert!(decode::<u64>(b"{}").is_err());
    }
}
