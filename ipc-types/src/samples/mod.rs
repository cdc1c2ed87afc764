//! Every sample that crosses a process boundary.
//!
//! Rules (docs/design-notes.md, "Samples"): `#[repr(C)]`, `Copy`, `ZeroCopySend`, a stable `#[type_name]`, the
//! common [`SampleHeader`] first, units in field names, the ENU frame (x forward/east,
//! y left/north, yaw counter-clockwise from +x in radians). Every struct is laid out with
//! explicit `reserved` bytes so that it has no implicit padding: its bytes are then exactly
//! its little-endian CDR body, which the logger relies on. Enumerations travel as `u8`
//! with named constants (an out-of-range byte in shared memory can never be undefined
//! behaviour).

//!
//! By domain: [`robot`] (the Create 2 and the compass), [`estimation`], [`control`],
//! [`supervision`] (the daemon and its services), [`simulation`]; everything is re-exported
//! here.

use crate::layout::wire_struct;
use crate::text::FixedText;
use iceoryx2::prelude::ZeroCopySend;

pub mod control;
pub mod estimation;
pub mod robot;
pub mod simulation;
pub mod supervision;

pub use control::*;
pub use estimation::*;
pub use robot::*;
pub use simulation::*;
pub use supervision::*;

/// A service name as carried in samples (at most 32 bytes).
pub type ServiceNameText = FixedText<32>;
/// A human-readable message carried in events (at most 128 bytes).
pub type MessageText = FixedText<128>;

wire_struct! {
    /// The header every sample starts with.
    #[type_name("reckon.SampleHeader")]
    #[schema("reckon_msgs/msg/SampleHeader")]
    pub struct SampleHeader {
        /// Per-topic, per-publisher sequence number, starting at 1. A gap means loss.
        pub sequence: u64,
        /// When the data was acquired (CLOCK_MONOTONIC, ns).
        pub acquired_ns: u64,
        /// When the sample was published (CLOCK_MONOTONIC, ns).
        pub published_ns: u64,
    }
}
