//! What the bridge accepts from the network as a setpoint: the envelope (fingerprint in the
//! attachment, exact size), the one check of a setpoint from outside, and its deadline moved
//! onto the robot's clock. Half the inputs carry this build's fingerprint, so the fuzzer
//! reaches the setpoint itself.
#![no_main]

use libfuzzer_sys::fuzz_target;
use reckon_bridge::wire::Envelope;
use reckon_ipc_types::HeadingSetpoint;

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    let envelope = Envelope::new();
    let ours = envelope.attachment();
    let (attachment, payload): (Option<&[u8]>, &[u8]) = match mode % 4 {
        0 => (None, rest),
        1 if rest.len() >= 8 => (Some(&rest[..8]), &rest[8..]),
        _ => (Some(&ours), rest),
    };
    let Ok(setpoint) = envelope.open::<HeadingSetpoint>(payload, attachment) else {
        return;
    };
    if reckon_ipc_types::command::check_setpoint(&setpoint).is_ok() {
        let now_ns = u64::from_le_bytes(*b"reckon\0\0") >> (mode % 64);
        let local = reckon_bridge::command::localise(&setpoint, now_ns, 1_000_000_000);
        // Bounded: a stop for ever, anything else within the validity of its arrival.
        assert!(
            local.deadline_ns == 0 && local.mode == reckon_ipc_types::setpoint_mode::STOP
                || (now_ns..=now_ns + 1_000_000_000).contains(&local.deadline_ns)
        );
    }
});
