//! ros2msg schema texts, with their dependencies, for the MCAP logger.

use crate::layout::Layout;
use crate::samples::{SampleHeader, ServiceStatusRow};

const SEPARATOR: &str =
    "================================================================================";

/// The full ros2msg schema of `T`: its own definition, then every nested message type it
/// uses, each after a line of 80 `=` and `MSG: pkg/Type`.
pub fn ros2msg_text<T: Layout>() -> String {
    let mut text = String::from(T::SCHEMA_MSG);
    for (short_name, msg) in dependencies(T::SCHEMA_MSG) {
        text.push_str(SEPARATOR);
        text.push('\n');
        text.push_str("MSG: ");
        text.push_str(short_name);
        text.push('\n');
        text.push_str(msg);
    }
    text
}

fn dependencies(msg: &str) -> Vec<(&'static str, &'static str)> {
    let mut found = Vec::new();
    for (short_name, text) in NESTED {
        if msg.lines().any(|line| line.starts_with(short_name)) {
            found.push((*short_name, *text));
        }
    }
    found
}

/// Nested message types: (short ros2msg name, definition).
pub const NESTED: &[(&str, &str)] = &[
    ("reckon_msgs/SampleHeader", SampleHeader::SCHEMA_MSG),
    ("reckon_msgs/ServiceStatusRow", ServiceStatusRow::SCHEMA_MSG),
];
