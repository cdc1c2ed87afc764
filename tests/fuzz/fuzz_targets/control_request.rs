//! The daemon's control-request decoder on arbitrary request bytes, with fault injection
//! allowed and not: a command or a refusal, never a panic; never a kill or hang when it is
//! not allowed.
#![no_main]

use libfuzzer_sys::fuzz_target;
use reckon_ipc_types::ControlRequest;
use reckond::control::{ControlCommand, decode_request};

const SERVICES: &[&str] = &[
    "simulator",
    "serial-driver",
    "odometry",
    "heading-controller",
];

fuzz_target!(|data: &[u8]| {
    let mut bytes = vec![0u8; core::mem::size_of::<ControlRequest>()];
    let n = data.len().min(bytes.len());
    bytes[..n].copy_from_slice(&data[..n]);
    let Some(request) = reckon_ipc_types::layout::from_bytes::<ControlRequest>(&bytes) else {
        return;
    };
    for allow in [false, true] {
        match decode_request(&request, SERVICES, allow) {
            Ok(ControlCommand::Kill { service, .. } | ControlCommand::Hang { service, .. }) => {
                assert!(allow, "fault injection decoded while it is off");
                assert!(service < SERVICES.len());
            }
            Ok(_) => {}
            Err(refusal) => {
                let _ = refusal.message(std::path::Path::new("robot.toml"));
            }
        }
    }
});
