//! Every configuration loader on the same arbitrary text: the daemon's file (its own tables
//! and, through them, every service's), each service's table, the compass driver's, the
//! calibration override and its merge. Each must refuse with an error, never panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let path = Path::new("fuzz.toml");
    if let Ok(value) = reckon_kit::config::parse::<reckond::config::DaemonConfig>(path, text) {
        let loaded = reckon_kit::config::Loaded {
            value,
            path: path.to_path_buf(),
            text: text.to_string(),
        };
        if let Ok(validated) = reckond::config::validate(loaded) {
            let _ = reckond::config::robot_id(None, &validated.config);
        }
    }
    let _ = reckon_config::pid::parse(path, text);
    let _ = reckon_config::serial::parse(path, text);
    let _ = reckon_config::bridge::parse(path, text);
    let _ = reckon_config::foxglove::parse(path, text);
    let _ = reckon_config::odometry::parse(path, text);
    let _ = reckon_compass_driver::config::parse(path, text);
    if let Ok(overrides) = reckond::overlay::parse_override(path, text) {
        let _ = reckond::overlay::merge(reckond::config::EMBEDDED_SIM_CONFIG, &overrides);
    }
});
