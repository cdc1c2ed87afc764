//! Key expressions. Samples: `reckon/<robot>/<topic>` (e.g. `reckon/sim2/odometry/fused`);
//! the bridge's liveliness token `reckon/<robot>/@alive` and queryable `reckon/<robot>/@info`.
//! `@` chunks are verbatim in Zenoh: `reckon/*/**` matches every sample and none of them.

use reckon_ipc_types::{Topic, registry};

/// First chunk of every reckon key.
pub const ROOT: &str = "reckon";
/// Last chunk of the liveliness token.
pub const ALIVE: &str = "@alive";
/// Last chunk of the info queryable.
pub const INFO: &str = "@info";

pub use reckon_kit::validate_robot_id;

/// The key of `topic` on `robot` (`*` for every robot).
pub fn topic_key(robot: &str, topic: &str) -> String {
    format!("{ROOT}/{robot}/{topic}")
}

/// The liveliness token of `robot`'s bridge (`*` for every robot).
pub fn alive_key(robot: &str) -> String {
    format!("{ROOT}/{robot}/{ALIVE}")
}

/// The info queryable of `robot`'s bridge (`*` for every robot).
pub fn info_key(robot: &str) -> String {
    format!("{ROOT}/{robot}/{INFO}")
}

/// `robot` or `*`.
pub fn robot_or_all(robot: Option<&str>) -> &str {
    robot.unwrap_or("*")
}

/// The robot and the topic of a sample key, if it is one of reckon's.
pub fn parse_topic_key(key: &str) -> Option<(&str, &'static Topic)> {
    let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?;
    let (robot, topic) = rest.split_once('/')?;
    validate_robot_id(robot).ok()?;
    Some((robot, registry::find(topic)?))
}

/// The robot of a `reckon/<robot>/<last>` key.
pub fn parse_robot<'a>(key: &'a str, last: &str) -> Option<&'a str> {
    let robot = key
        .strip_prefix(ROOT)?
        .strip_prefix('/')?
        .strip_suffix(last)?
        .strip_suffix('/')?;
    validate_robot_id(robot).ok()?;
    Some(robot)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_round_trip() {
        let key = topic_key("sim2", "odometry/fused");
        assert_eq!(key, "reckon/sim2/odometry/fused");
        let (robot, topic) = parse_topic_key(&key).unwrap();
        assert_eq!((robot, topic.name), ("sim2", "odometry/fused"));
        assert_eq!(parse_robot(&alive_key("r-1"), ALIVE), Some("r-1"));
        assert_eq!(parse_robot(&info_key("r_1"), INFO), Some("r_1"));
        assert_eq!(parse_robot("reckon/a/b/@alive", ALIVE), None);
    }

    #[test]
    fn rejects_foreign_keys_and_bad_ids() {
        assert!(parse_topic_key("reckon/sim1/no/such").is_none());
        assert!(parse_topic_key("other/sim1/odometry/fused").is_none());
        assert!(parse_topic_key("reckon/si*m/odometry/fused").is_none());
        assert!(validate_robot_id("").is_err());
        assert!(validate_robot_id("a/b").unwrap_err().contains("'/'"));
        assert!(validate_robot_id(&"x".repeat(33)).is_err());
        assert!(validate_robot_id("sim-1_A").is_ok());
    }
}
