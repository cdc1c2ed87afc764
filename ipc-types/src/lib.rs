//! # reckon-ipc-types: the wire contract
//!
//! Every sample type that crosses a process boundary, the topic registry, the layout
//! fingerprint and the robot's constants. No I/O: this crate only describes.

pub mod command;
pub mod constants;
#[cfg(feature = "hostile")]
pub mod hostile;
pub mod layout;
pub mod registry;
pub mod samples;
pub mod schema;
pub mod sequence;
pub mod text;
pub mod time;
pub mod wire_enum;

pub use layout::{Field, Layout};
pub use registry::{Sample, TOPICS, Topic, TopicVisitor, layout_fingerprint};
pub use samples::*;
pub use text::FixedText;

#[cfg(test)]
mod layout_tests;
