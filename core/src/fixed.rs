//! Fixed-capacity building blocks for messages that travel zero-copy.
//!
//! A message in shared memory may hold no pointer, so strings, optional
//! values and variable-length lists get a fixed capacity here. On the JSON
//! side each one looks like the plain value (a string, a value or null, a
//! list), so that MCAP readers and Zenoh clients in other languages never see
//! the padding.

use std::borrow::Cow;
use std::fmt;

use iceoryx2::prelude::ZeroCopySend;
use schemars::{json_schema, JsonSchema, Schema, SchemaGenerator};
use serde::de::Error as _;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// A UTF-8 string of at most `N` bytes stored inline.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
#[repr(C)]
pub struct FixedStr<const N: usize> {
    len: u32,
    bytes: [u8; N],
}

/// Why a value does not fit its fixed capacity.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CapacityError {
    #[error("text of {len} bytes exceeds the capacity of {cap} bytes: {text:?}")]
    Text {
        len: usize,
        cap: usize,
        text: String,
    },
    #[error("list of {len} items exceeds the capacity of {cap} items")]
    List { len: usize, cap: usize },
}

impl<const N: usize> FixedStr<N> {
    /// The capacity in bytes.
    pub const CAPACITY: usize = N;

    pub const fn empty() -> Self {
        Self {
            len: 0,
            bytes: [0; N],
        }
    }

    pub fn new(text: &str) -> Result<Self, CapacityError> {
        if text.len() > N {
            return Err(CapacityError::Text {
                len: text.len(),
                cap: N,
                text: text.to_string(),
            });
        }
        let mut bytes = [0u8; N];
        bytes[..text.len()].copy_from_slice(text.as_bytes());
        Ok(Self {
            len: text.len() as u32,
            bytes,
        })
    }

    pub fn as_str(&self) -> &str {
        // A FixedStr is only built from a &str, but shared memory is written
        // by other processes: never trust len or the bytes blindly.
        let len = (self.len as usize).min(N);
        match std::str::from_utf8(&self.bytes[..len]) {
            Ok(s) => s,
            Err(e) => std::str::from_utf8(&self.bytes[..e.valid_up_to()]).unwrap_or(""),
        }
    }
}

impl<const N: usize> Default for FixedStr<N> {
    fn default() -> Self {
        Self::empty()
    }
}

impl<const N: usize> fmt::Debug for FixedStr<N> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self.as_str(), f)
    }
}

impl<const N: usize> fmt::Display for FixedStr<N> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

// SAFETY: plain bytes and a length, repr(C), no pointers.
unsafe impl<const N: usize> ZeroCopySend for FixedStr<N> {}

impl<const N: usize> Serialize for FixedStr<N> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

impl<'de, const N: usize> Deserialize<'de> for FixedStr<N> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = Cow::<str>::deserialize(d)?;
        Self::new(&text).map_err(D::Error::custom)
    }
}

impl<const N: usize> JsonSchema for FixedStr<N> {
    fn schema_name() -> Cow<'static, str> {
        format!("FixedStr{N}").into()
    }
    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        // maxLength counts characters, the capacity bytes: bound by bytes
        // in the decoder, and by the looser character count here.
        json_schema!({ "type": "string", "maxLength": N })
    }
    fn inline_schema() -> bool {
        true
    }
}

/// An optional value with a fixed layout: a presence flag and the value.
/// JSON: the value, or `null`.
#[derive(Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct Maybe<T> {
    present: bool,
    value: T,
}

impl<T: Copy + Default> Maybe<T> {
    pub fn some(value: T) -> Self {
        Self {
            present: true,
            value,
        }
    }
    pub fn none() -> Self {
        Self {
            present: false,
            value: T::default(),
        }
    }
    pub fn get(&self) -> Option<T> {
        self.present.then_some(self.value)
    }
}

impl<T: Copy + Default> From<Option<T>> for Maybe<T> {
    fn from(v: Option<T>) -> Self {
        v.map_or_else(Self::none, Self::some)
    }
}

impl<T: Copy + Default + fmt::Debug> fmt::Debug for Maybe<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(&self.get(), f)
    }
}

// SAFETY: a bool and a ZeroCopySend value, repr(C).
unsafe impl<T: ZeroCopySend> ZeroCopySend for Maybe<T> {}

impl<T: Copy + Default + Serialize> Serialize for Maybe<T> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.get().serialize(s)
    }
}

impl<'de, T: Copy + Default + Deserialize<'de>> Deserialize<'de> for Maybe<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Ok(Option::<T>::deserialize(d)?.into())
    }
}

impl<T: JsonSchema> JsonSchema for Maybe<T> {
    fn schema_name() -> Cow<'static, str> {
        Option::<T>::schema_name()
    }
    fn json_schema(g: &mut SchemaGenerator) -> Schema {
        Option::<T>::json_schema(g)
    }
    fn inline_schema() -> bool {
        true
    }
}

/// A list of at most `N` items stored inline; JSON shows only the `len`
/// items in use.
#[derive(Clone, Copy, PartialEq)]
#[repr(C)]
pub struct BoundedVec<T, const N: usize> {
    len: u32,
    items: [T; N],
}

impl<T: Copy + Default, const N: usize> BoundedVec<T, N> {
    pub const CAPACITY: usize = N;

    pub fn new() -> Self {
        Self {
            len: 0,
            items: [T::default(); N],
        }
    }

    pub fn from_slice(items: &[T]) -> Result<Self, CapacityError> {
        let mut v = Self::new();
        for &item in items {
            v.push(item)?;
        }
        Ok(v)
    }

    pub fn push(&mut self, item: T) -> Result<(), CapacityError> {
        let len = self.len as usize;
        if len >= N {
            return Err(CapacityError::List {
                len: len + 1,
                cap: N,
            });
        }
        self.items[len] = item;
        self.len += 1;
        Ok(())
    }

    pub fn as_slice(&self) -> &[T] {
        &self.items[..(self.len as usize).min(N)]
    }

    pub fn as_mut_slice(&mut self) -> &mut [T] {
        let len = (self.len as usize).min(N);
        &mut self.items[..len]
    }

    pub fn len(&self) -> usize {
        self.as_slice().len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl<T: Copy + Default, const N: usize> Default for BoundedVec<T, N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Copy + Default + fmt::Debug, const N: usize> fmt::Debug for BoundedVec<T, N> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list().entries(self.as_slice()).finish()
    }
}

// SAFETY: a length and an inline array of ZeroCopySend items, repr(C).
unsafe impl<T: ZeroCopySend, const N: usize> ZeroCopySend for BoundedVec<T, N> {}

impl<T: Copy + Default + Serialize, const N: usize> Serialize for BoundedVec<T, N> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.as_slice().serialize(s)
    }
}

impl<'de, T: Copy + Default + Deserialize<'de>, const N: usize> Deserialize<'de>
    for BoundedVec<T, N>
{
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let items = Vec::<T>::deserialize(d)?;
        Self::from_slice(&items).map_err(D::Error::custom)
    }
}

impl<T: JsonSchema, const N: usize> JsonSchema for BoundedVec<T, N> {
    fn schema_name() -> Cow<'static, str> {
        format!("BoundedVec{N}_{}", T::schema_name()).into()
    }
    fn json_schema(g: &mut SchemaGenerator) -> Schema {
        let items = g.subschema_for::<T>();
        json_schema!({ "type": "array", "items": items, "maxItems": N })
    }
    fn inline_schema() -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_str_round_trips_and_refuses_overflow() {
        let s = FixedStr::<8>::new("ensemble").unwrap();
        assert_eq!(s.as_str(), "ensemble");
        assert_eq!(serde_json::to_string(&s).unwrap(), "\"ensemble\"");
        let back: FixedStr<8> = serde_json::from_str("\"ensemble\"").unwrap();
        assert_eq!(back, s);
        let err = FixedStr::<4>::new("toolong").unwrap_err();
        assert!(err.to_string().contains("capacity of 4"), "{err}");
        assert!(serde_json::from_str::<FixedStr<4>>("\"toolong\"").is_err());
    }

    #[test]
    fn fixed_str_survives_garbage_length_from_shared_memory() {
        let mut s = FixedStr::<4>::new("ab").unwrap();
        s.len = 999;
        assert_eq!(s.as_str(), "ab\0\0");
        s.bytes = [b'a', 0xff, b'b', b'c'];
        assert_eq!(s.as_str(), "a");
    }

    #[test]
    fn maybe_is_null_or_value() {
        let none = Maybe::<u32>::none();
        assert_eq!(serde_json::to_string(&none).unwrap(), "null");
        let some = Maybe::some(3u32);
        assert_eq!(serde_json::to_string(&some).unwrap(), "3");
        assert_eq!(serde_json::from_str::<Maybe<u32>>("3").unwrap(), some);
        assert_eq!(serde_json::from_str::<Maybe<u32>>("null").unwrap(), none);
    }

    #[test]
    fn bounded_vec_shows_only_used_items() {
        let v = BoundedVec::<u8, 4>::from_slice(&[1, 2]).unwrap();
        assert_eq!(serde_json::to_string(&v).unwrap(), "[1,2]");
        assert!(BoundedVec::<u8, 2>::from_slice(&[1, 2, 3]).is_err());
        assert!(serde_json::from_str::<BoundedVec<u8, 2>>("[1,2,3]").is_err());
        let back: BoundedVec<u8, 4> = serde_json::from_str("[1,2]").unwrap();
        assert_eq!(back, v);
    }
}
