//! A fixed-size, zero-padded UTF-8 text field that can live in shared memory.

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// Text of at most `N` bytes, zero-padded. Longer input is cut at a character boundary.
#[repr(C)]
#[derive(
    Clone,
    Copy,
    PartialEq,
    Eq,
    ZeroCopySend,
    zerocopy::IntoBytes,
    zerocopy::FromBytes,
    zerocopy::Immutable,
)]
pub struct FixedText<const N: usize> {
    /// The bytes, zero-padded at the end.
    pub bytes: [u8; N],
}

impl<const N: usize> FixedText<N> {
    /// Copies `text`, cut to at most `N` bytes at a character boundary.
    pub fn new(text: &str) -> Self {
        let mut bytes = [0u8; N];
        let mut end = text.len().min(N);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        bytes[..end].copy_from_slice(&text.as_bytes()[..end]);
        Self { bytes }
    }

    /// The text up to the first zero byte; invalid UTF-8 is cut at the first bad byte.
    pub fn as_str(&self) -> &str {
        let end = self.bytes.iter().position(|b| *b == 0).unwrap_or(N);
        match core::str::from_utf8(&self.bytes[..end]) {
            Ok(text) => text,
            Err(error) => {
                // Never panics: `valid_up_to` is a character boundary by definition.
                core::str::from_utf8(&self.bytes[..error.valid_up_to()]).unwrap_or("")
            }
        }
    }

    /// True when the text is empty.
    pub fn is_empty(&self) -> bool {
        self.bytes[0] == 0
    }
}

impl<const N: usize> Default for FixedText<N> {
    fn default() -> Self {
        Self { bytes: [0u8; N] }
    }
}

impl<const N: usize> core::fmt::Debug for FixedText<N> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl<const N: usize> Serialize for FixedText<N> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(self.as_str())
    }
}

impl<'de, const N: usize> Deserialize<'de> for FixedText<N> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let text = String::deserialize(deserializer)?;
        if text.len() > N {
            return Err(serde::de::Error::custom(format!(
                "text of {} bytes does not fit in {N}",
                text.len()
            )));
        }
        Ok(Self::new(&text))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cuts_long_text_at_a_character_boundary() {
        let text = FixedText::<4>::new("abé!");
        assert_eq!(text.as_str(), "abé");
        assert_eq!(FixedText::<8>::new("odometry").as_str(), "odometry");
        assert!(FixedText::<8>::default().is_empty());
    }
}
