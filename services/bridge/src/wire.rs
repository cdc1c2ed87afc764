//! The bytes on the wire. The payload is the sample exactly as it is in shared memory (its
//! little-endian CDR body, as in the MCAP logs); the attachment is the sender's layout
//! fingerprint (8 bytes, little endian). A receiver takes a sample only when the fingerprint
//! is its own and the size is the type's: two builds whose sample layouts differ never mix.

use reckon_ipc_types::Sample;

/// Why a received message was not taken.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Rejected {
    /// No attachment, or not 8 bytes: not sent by a reckon bridge.
    NoFingerprint,
    /// Sent by a build with other sample layouts.
    Layout {
        /// The sender's fingerprint.
        theirs: u64,
        /// Ours.
        ours: u64,
    },
    /// The payload is not one sample of the topic's type.
    Size {
        /// Bytes received.
        got: usize,
        /// The type's size.
        expected: usize,
    },
}

impl std::fmt::Display for Rejected {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Rejected::NoFingerprint => write!(
                f,
                "no layout fingerprint attached (not from a reckon bridge)"
            ),
            Rejected::Layout { theirs, ours } => write!(
                f,
                "layout fingerprint {theirs:016x} differs from this build's {ours:016x} (build both from the same reckon version)"
            ),
            Rejected::Size { got, expected } => {
                write!(f, "{got} bytes where a sample has {expected}")
            }
        }
    }
}

/// This build's envelope.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Envelope {
    /// The layout fingerprint ([`reckon_ipc_types::layout_fingerprint`]).
    pub fingerprint: u64,
}

impl Default for Envelope {
    fn default() -> Self {
        Self::new()
    }
}

impl Envelope {
    /// The envelope of this build.
    pub fn new() -> Self {
        Self {
            fingerprint: reckon_ipc_types::layout_fingerprint(),
        }
    }

    /// The attachment every message carries.
    pub fn attachment(&self) -> [u8; 8] {
        self.fingerprint.to_le_bytes()
    }

    /// The payload of `sample`: its bytes.
    pub fn payload<'a, T: Sample>(&self, sample: &'a T) -> &'a [u8] {
        // Every reckon type has no padding (the layout tests pin it), so this is never empty.
        reckon_ipc_types::layout::as_bytes(sample)
    }

    /// The sample in a received message.
    pub fn open<T: Sample>(
        &self,
        payload: &[u8],
        attachment: Option<&[u8]>,
    ) -> Result<T, Rejected> {
        let theirs = attachment
            .and_then(|bytes| <[u8; 8]>::try_from(bytes).ok())
            .map(u64::from_le_bytes)
            .ok_or(Rejected::NoFingerprint)?;
        if theirs != self.fingerprint {
            return Err(Rejected::Layout {
                theirs,
                ours: self.fingerprint,
            });
        }
        reckon_ipc_types::layout::from_bytes(payload).ok_or(Rejected::Size {
            got: payload.len(),
            expected: core::mem::size_of::<T>(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use reckon_ipc_types::{HeadingSetpoint, Pose};

    #[test]
    fn a_sample_survives_the_envelope() {
        let envelope = Envelope::new();
        let mut pose = Pose {
            x_m: 1.25,
            yaw_rad: -0.5,
            ..Pose::default()
        };
        pose.header.sequence = 42;
        let payload = envelope.payload(&pose).to_vec();
        assert_eq!(payload.len(), core::mem::size_of::<Pose>());
        let back: Pose = envelope
            .open(&payload, Some(&envelope.attachment()))
            .unwrap();
        assert_eq!(back, pose);
    }

    #[test]
    fn foreign_layouts_sizes_and_senders_are_refused() {
        let envelope = Envelope::new();
        let pose = Pose::default();
        let payload = envelope.payload(&pose).to_vec();
        let other = (envelope.fingerprint ^ 1).to_le_bytes();
        assert!(matches!(
            envelope.open::<Pose>(&payload, Some(&other)),
            Err(Rejected::Layout { .. })
        ));
        assert_eq!(
            envelope.open::<Pose>(&payload, None),
            Err(Rejected::NoFingerprint)
        );
        assert_eq!(
            envelope.open::<Pose>(&payload, Some(&[1, 2, 3])),
            Err(Rejected::NoFingerprint)
        );
        let error = envelope
            .open::<HeadingSetpoint>(&payload, Some(&envelope.attachment()))
            .unwrap_err();
        assert_eq!(
            error,
            Rejected::Size {
                got: payload.len(),
                expected: core::mem::size_of::<HeadingSetpoint>()
            }
        );
        assert!(error.to_string().contains("bytes where a sample has"));
    }
}
