//! # reckon-foxglove: the live view
//!
//! Every registry topic over the Foxglove WebSocket protocol with the same schemas and
//! encodings as the MCAP files (ros2msg + CDR), the logger's Foxglove views (poses in `odom`,
//! `/tf`, daemon events as log lines), the estimates' errors against the simulator's truth,
//! and a 3D scene of the robot. Clients may publish setpoints only when the configuration
//! allows it, and then every value is checked.
//!
//! - [`config`]: the `[foxglove]` table;
//! - [`views`]: samples in, messages out (pure);
//! - [`scene`]: the robot, the compass arrow and the trajectories as `foxglove.SceneUpdate`;
//! - [`command`]: clients' setpoints, checked and rate-limited per client;
//! - [`gate`]: each topic's rate limit;
//! - [`server`]: the I/O shell: the topics drained, the channels, the clients' callbacks and
//!   the setpoint thread.

pub mod command;
pub mod config;
pub mod gate;
pub mod scene;
pub mod server;
pub mod views;

/// The scene's topic.
pub const SCENE_TOPIC: &str = "/scene";

/// Every topic the server advertises: the registry's (`/` + name), the views', the scene.
pub fn advertised_topics() -> Vec<String> {
    reckon_ipc_types::TOPICS
        .iter()
        .map(|topic| format!("/{}", topic.name))
        .chain(views::View::ALL.iter().map(|view| view.topic().to_string()))
        .chain([SCENE_TOPIC.to_string()])
        .collect()
}

#[cfg(test)]
mod layout_tests {
    //! The shipped layout (docs/foxglove/reckon.json) must only name what the server sends.

    use serde_json::Value;

    const LAYOUT: &str = include_str!("../../../docs/foxglove/reckon.json");

    /// Every topic the layout refers to: panel topic keys and message paths (`/topic.field`).
    fn referenced(value: &Value, key: Option<&str>, found: &mut Vec<String>) {
        match value {
            Value::Object(map) => {
                for (k, v) in map {
                    if matches!(key, Some("topics")) {
                        found.push(k.clone());
                    }
                    referenced(v, Some(k), found);
                }
            }
            Value::Array(items) => items.iter().for_each(|v| referenced(v, key, found)),
            Value::String(text)
                if matches!(
                    key,
                    Some("value" | "topicPath" | "topicName" | "topicToRender")
                ) && text.starts_with('/') =>
            {
                found.push(text.split('.').next().unwrap_or(text).to_string());
            }
            _ => {}
        }
    }

    #[test]
    fn the_layout_names_only_advertised_topics() {
        let layout: Value = serde_json::from_str(LAYOUT).expect("the layout is JSON");
        let mut found = Vec::new();
        referenced(&layout["configById"], None, &mut found);
        assert!(found.len() >= 8, "{found:?}");
        let advertised = super::advertised_topics();
        for topic in &found {
            assert!(
                advertised.contains(topic),
                "the layout names {topic}, which nobody sends"
            );
        }
        for needed in [
            "/scene",
            "/odometry/heading_error",
            "/daemon/events/log",
            "/daemon/status",
        ] {
            assert!(
                found.iter().any(|t| t == needed),
                "the layout lacks {needed}"
            );
        }
    }

    #[test]
    fn the_layout_publishes_a_setpoint_the_server_accepts() {
        let layout: Value = serde_json::from_str(LAYOUT).unwrap();
        let publish = &layout["configById"]["Publish!setpoint"];
        assert_eq!(publish["datatype"], "reckon_msgs/msg/HeadingSetpoint");
        let value = publish["value"].as_str().unwrap();
        let mut commands = crate::command::Commands::new(true, 1_000_000_000, 10.0);
        let setpoint = commands.receive(0u8, "json", value.as_bytes(), 0).unwrap();
        assert_eq!(
            setpoint.mode,
            reckon_ipc_types::setpoint_mode::TURN_IN_PLACE
        );
    }
}
