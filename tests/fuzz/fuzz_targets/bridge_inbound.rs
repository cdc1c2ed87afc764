//! What the bridge accepts from the network as a setpoint: the command gate (the sender named
//! by the key, the fleet's roles, the envelope with its fingerprint and exact size, the one
//! check of a setpoint from outside, the sender's own rate limit), then its deadline moved onto
//! the robot's clock. Half the inputs carry this build's fingerprint, so the fuzzer reaches the
//! setpoint itself; the sender is one of an operator, an observer, a robot or a stranger.
#![no_main]

use libfuzzer_sys::fuzz_target;
use reckon_bridge::fleet::{Manifest, Member, Role, command_key};
use reckon_bridge::inbound::{Gate, Policy};
use reckon_bridge::wire::Envelope;
use reckon_ipc_types::registry;

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    let member = |name: &str, role| Member {
        name: name.into(),
        role,
    };
    let manifest = Manifest {
        fleet: "fuzz".into(),
        members: vec![
            member("r1", Role::Robot),
            member("op", Role::Operator),
            member("eye", Role::Observer),
        ],
    };
    let mut gate = Gate::new("r1", registry::SETPOINT, 20.0, Policy::Fleet(manifest));
    let sender = ["op", "eye", "r1", "nobody"][(mode as usize >> 2) % 4];
    let key = command_key("r1", registry::SETPOINT.name, sender);
    let envelope = Envelope::new();
    let ours = envelope.attachment();
    let (attachment, payload): (Option<&[u8]>, &[u8]) = match mode % 4 {
        0 => (None, rest),
        1 if rest.len() >= 8 => (Some(&rest[..8]), &rest[8..]),
        _ => (Some(&ours), rest),
    };
    let now_ns = u64::from_le_bytes(*b"reckon\0\0") >> (mode % 64);
    let Ok(setpoint) = gate.admit(&key, payload, attachment, now_ns) else {
        let (received, published, refused) = gate.totals();
        assert_eq!((received, published, refused), (1, 0, 1));
        return;
    };
    assert_eq!(sender, "op", "only the operator commands");
    assert!(reckon_ipc_types::command::check_setpoint(&setpoint).is_ok());
    let local = reckon_bridge::command::localise(&setpoint, now_ns, 1_000_000_000);
    // Bounded: a stop for ever, anything else within the validity of its arrival.
    assert!(
        local.deadline_ns == 0 && local.mode == reckon_ipc_types::setpoint_mode::STOP
            || (now_ns..=now_ns + 1_000_000_000).contains(&local.deadline_ns)
    );
});
