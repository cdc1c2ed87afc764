//! The MCAP readers behind `reckon log info`, `reckon log check`, `reckon replay` and
//! `reckon report` (all read through reckon-logger: `info`, `check_union`, `for_each_message`
//! and the samples' `from_bytes`), and the logger's salvage of a crashed file (one input in eight), on
//! arbitrary file contents.
#![no_main]

use libfuzzer_sys::fuzz_target;
use reckon_ipc_types::{Create2Sensors, Pose, SimTruth, registry};
use reckon_logger::files;
use std::path::PathBuf;
use std::sync::OnceLock;

/// A private directory of this fuzzing process, in tmpfs when there is one.
fn dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let base = if std::path::Path::new("/dev/shm").is_dir() {
            PathBuf::from("/dev/shm")
        } else {
            std::env::temp_dir()
        };
        let dir = base.join(format!("reckon-fuzz-mcap-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        reckon_kit::paths::ensure_private_dir(&dir, false).expect("fuzz dir");
        dir
    })
}

fuzz_target!(|data: &[u8]| {
    let path = dir().join("input.mcap");
    std::fs::write(&path, data).expect("write input");
    let _ = files::info(&path);
    let _ = files::check_union(std::slice::from_ref(&path));
    // What replay and report do with each message.
    files::read_messages(data, |message| {
        let Some(topic) = message
            .channel
            .topic
            .strip_prefix('/')
            .and_then(registry::find)
        else {
            return;
        };
        let payload = message.data.get(4..).unwrap_or(&[]);
        let _ = files::payload_header(payload);
        if topic.name == registry::FUSED_POSE.name {
            let _ = reckon_ipc_types::layout::from_bytes::<Pose>(payload);
        } else if topic.name == registry::CREATE2_SENSORS.name {
            let _ = reckon_ipc_types::layout::from_bytes::<Create2Sensors>(payload);
        } else if topic.name == registry::SIM_TRUTH.name {
            let _ = reckon_ipc_types::layout::from_bytes::<SimTruth>(payload);
        }
    });
    // A crashed file salvaged at the logger's start (it writes a compressed copy and reads it
    // back: slow, so for one input in eight, chosen by the input itself).
    if data.len() % 8 == 0 {
        let active = dir().join("crashed.mcap.active");
        std::fs::write(&active, data).expect("write active");
        let _ = files::salvage(&active);
        for entry in std::fs::read_dir(dir()).into_iter().flatten().flatten() {
            let _ = std::fs::remove_file(entry.path());
        }
    }
});
