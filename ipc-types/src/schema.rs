//! ros2msg schema texts, with their dependencies, for the MCAP logger.

use crate::layout::Layout;
use crate::samples::{SampleHeader, ServiceStatusRow};

const SEPARATOR: &str =
    "================================================================================";

/// The full ros2msg schema of `T`: its own definition, then every nested message type it
/// uses, each after a line of 80 `=` and `MSG: pkg/Type`.
pub fn ros2msg_text<T: Layout>() -> String {
    let own = T::schema_msg();
    let mut text = own.clone();
    for (short_name, msg) in dependencies(&own) {
        text.push_str(SEPARATOR);
        text.push('\n');
        text.push_str("MSG: ");
        text.push_str(short_name);
        text.push('\n');
        text.push_str(&msg);
    }
    text
}

fn dependencies(msg: &str) -> Vec<(&'static str, String)> {
    let mut found = Vec::new();
    for (short_name, text) in NESTED {
        if msg.lines().any(|line| line.starts_with(short_name)) {
            found.push((*short_name, text()));
        }
    }
    found
}

/// Makes a message type's own definition text.
pub type MakeMsg = fn() -> String;

/// Nested message types: (short ros2msg name, its definition).
pub const NESTED: &[(&str, MakeMsg)] = &[
    ("reckon_msgs/SampleHeader", SampleHeader::schema_msg),
    ("reckon_msgs/ServiceStatusRow", ServiceStatusRow::schema_msg),
];
