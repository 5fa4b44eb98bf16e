//! Integer settings read the way JSON Schema defines an integer: `16` and `16.0` alike
//! (docs/design.md §5.1 "Conformance"). serde's own `usize` refuses `16.0`, so a document that
//! says "integer" and a parser that refuses some integers would disagree.
use serde::de::{self, Deserializer, SeqAccess, Visitor};
use std::fmt;

struct Integral;

impl Visitor<'_> for Integral {
    type Value = usize;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a non-negative integer")
    }

    fn visit_u64<E: de::Error>(self, v: u64) -> Result<usize, E> {
        usize::try_from(v).map_err(|_| E::custom(format!("{v} is too large")))
    }

    fn visit_i64<E: de::Error>(self, v: i64) -> Result<usize, E> {
        usize::try_from(v).map_err(|_| E::custom(format!("{v} is negative")))
    }

    fn visit_f64<E: de::Error>(self, v: f64) -> Result<usize, E> {
        // Every f64 below 2^64 with no fraction is an exact u64. Larger ones exceed every
        // setting's range, so they saturate and the setting's own rule refuses them by name.
        if v.fract() == 0.0 && v >= 0.0 {
            Ok(if v >= 18_446_744_073_709_551_616.0 {
                usize::MAX
            } else {
                v as usize
            })
        } else {
            Err(E::invalid_value(de::Unexpected::Float(v), &self))
        }
    }
}

/// A `usize` from a JSON integer, or from a number with no fractional part. Binary formats
/// (postcard, in stored policies) are not self-describing and keep serde's own reading.
pub fn usize<'de, D: Deserializer<'de>>(d: D) -> Result<usize, D::Error> {
    if d.is_human_readable() {
        d.deserialize_any(Integral)
    } else {
        <usize as de::Deserialize>::deserialize(d)
    }
}

struct Element(usize);

impl<'de> de::Deserialize<'de> for Element {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        usize(d).map(Element)
    }
}

/// An optional list of such integers (`support.shape`); binary formats as [`usize`].
pub fn option_vec_usize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Vec<usize>>, D::Error> {
    if !d.is_human_readable() {
        return <Option<Vec<usize>> as de::Deserialize>::deserialize(d);
    }
    struct List;
    impl<'de> Visitor<'de> for List {
        type Value = Option<Vec<usize>>;
        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("null or a list of non-negative integers")
        }
        fn visit_unit<E: de::Error>(self) -> Result<Self::Value, E> {
            Ok(None)
        }
        fn visit_none<E: de::Error>(self) -> Result<Self::Value, E> {
            Ok(None)
        }
        fn visit_some<D: Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
            d.deserialize_seq(self)
        }
        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
            let mut out = Vec::with_capacity(seq.size_hint().unwrap_or(0).min(64));
            while let Some(Element(v)) = seq.next_element()? {
                out.push(v);
            }
            Ok(Some(out))
        }
    }
    d.deserialize_option(List)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Deserialize, Debug, PartialEq)]
    struct Probe {
        #[serde(deserialize_with = "usize")]
        k: usize,
        #[serde(default, deserialize_with = "option_vec_usize")]
        shape: Option<Vec<usize>>,
    }

    fn parse(text: &str) -> Result<Probe, String> {
        serde_json::from_str(text).map_err(|e| e.to_string())
    }

    #[test]
    fn integral_numbers_are_integers_and_others_are_refused() {
        assert_eq!(parse(r#"{"k": 16}"#).unwrap().k, 16);
        assert_eq!(parse(r#"{"k": 16.0}"#).unwrap().k, 16);
        assert_eq!(parse(r#"{"k": 1e3}"#).unwrap().k, 1000);
        assert_eq!(
            parse(r#"{"k": 1, "shape": [2.0, 3]}"#).unwrap().shape,
            Some(vec![2, 3])
        );
        assert_eq!(parse(r#"{"k": 1, "shape": null}"#).unwrap().shape, None);
        assert_eq!(parse(r#"{"k": 1e300}"#).unwrap().k, usize::MAX);
        for bad in [
            r#"{"k": 16.5}"#,
            r#"{"k": -1}"#,
            r#"{"k": "16"}"#,
            r#"{"k": -2.0}"#,
        ] {
            let err = parse(bad).unwrap_err();
            assert!(
                err.contains("non-negative integer") || err.contains("negative"),
                "{bad}: {err}"
            );
        }
        assert!(parse(r#"{"k": 1, "shape": [2.5]}"#).is_err());
    }

    #[test]
    fn binary_formats_read_as_before() {
        #[derive(serde::Serialize)]
        struct Written {
            k: usize,
            shape: Option<Vec<usize>>,
        }
        let bytes = postcard::to_allocvec(&Written {
            k: 7,
            shape: Some(vec![4, 5]),
        })
        .unwrap();
        let back: Probe = postcard::from_bytes(&bytes).unwrap();
        assert_eq!(
            back,
            Probe {
                k: 7,
                shape: Some(vec![4, 5])
            }
        );
    }
}
