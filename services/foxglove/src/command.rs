//! Setpoints from Foxglove clients (the Publish panel), made safe for the robot: only
//! `control/setpoint`, one exact `reckon.HeadingSetpoint` (CDR, as the server advertises it)
//! or a small JSON object, every value checked as the Zenoh bridge checks it, a rate limit per
//! client, and a deadline on the robot's clock bounded by the configured validity.
//!
//! JSON, for the Publish panel (`mode` by name or number; `yaw_deg` or `yaw_rad`):
//!
//! ```json
//! {"mode": "turn-in-place", "yaw_deg": 90}
//! {"mode": "hold-heading", "yaw_rad": 0.0, "speed_mm_s": 150}
//! {"mode": "stop"}
//! ```

use reckon_ipc_types::command::{SetpointRefusal, check_setpoint};
use reckon_ipc_types::{HeadingSetpoint, setpoint_mode};
use reckon_kit::rate::RateLimit;
use reckon_logger::cdr::CDR_HEADER;
use std::collections::{BTreeMap, HashMap};
use std::hash::Hash;

/// The one topic clients may publish on (with or without the leading `/`).
pub fn is_setpoint_topic(topic: &str) -> bool {
    topic.strip_prefix('/').unwrap_or(topic) == reckon_ipc_types::registry::SETPOINT.name
}

/// The setpoint in one client message of `encoding` (`cdr` or `json`); values not yet checked.
pub fn decode(encoding: &str, payload: &[u8]) -> Result<HeadingSetpoint, SetpointRefusal> {
    match encoding {
        "cdr" => {
            let body = payload
                .strip_prefix(&CDR_HEADER)
                .ok_or(SetpointRefusal::Malformed)?;
            reckon_ipc_types::layout::from_bytes::<HeadingSetpoint>(body)
                .ok_or(SetpointRefusal::Malformed)
        }
        "json" => decode_json(payload),
        _ => Err(SetpointRefusal::Malformed),
    }
}

/// A JSON setpoint. A `null` (what JavaScript makes of NaN) is refused, never read as 0.
fn decode_json(payload: &[u8]) -> Result<HeadingSetpoint, SetpointRefusal> {
    use serde_json::Value;
    let Ok(Value::Object(fields)) = serde_json::from_slice::<Value>(payload) else {
        return Err(SetpointRefusal::Malformed);
    };
    let number = |key: &str| -> Result<Option<f64>, SetpointRefusal> {
        match fields.get(key) {
            None => Ok(None),
            Some(Value::Number(n)) => n.as_f64().map(Some).ok_or(SetpointRefusal::Malformed),
            Some(_) => Err(SetpointRefusal::Malformed),
        }
    };
    // What `reckon echo` prints besides is accepted and ignored (the robot stamps and times it).
    const KEYS: [&str; 7] = [
        "mode",
        "yaw_rad",
        "yaw_deg",
        "speed_mm_s",
        "header",
        "deadline_ns",
        "reserved",
    ];
    if fields.keys().any(|key| !KEYS.contains(&key.as_str())) {
        return Err(SetpointRefusal::Malformed);
    }
    let mode = match fields.get("mode") {
        Some(Value::Number(n)) => n
            .as_u64()
            .and_then(|m| u8::try_from(m).ok())
            .ok_or(SetpointRefusal::UnknownMode)?,
        Some(Value::String(name)) => {
            setpoint_mode::from_name(name).ok_or(SetpointRefusal::UnknownMode)?
        }
        _ => return Err(SetpointRefusal::Malformed),
    };
    let yaw_rad = match (number("yaw_rad")?, number("yaw_deg")?) {
        (Some(_), Some(_)) => return Err(SetpointRefusal::Malformed),
        (Some(rad), None) => rad,
        (None, Some(deg)) => deg.to_radians(),
        (None, None) => 0.0,
    };
    Ok(HeadingSetpoint {
        mode,
        yaw_rad,
        speed_mm_s: number("speed_mm_s")?.unwrap_or(0.0),
        ..HeadingSetpoint::default()
    })
}

/// What the server does with clients' setpoints, and what it refused, by reason.
#[derive(Debug)]
pub struct Commands<K> {
    allowed: bool,
    validity_ns: u64,
    rate_hz: f64,
    limits: HashMap<K, RateLimit>,
    /// Setpoints accepted.
    pub accepted: u64,
    /// Setpoints refused, by reason.
    pub refused: BTreeMap<SetpointRefusal, u64>,
}

impl<K: Hash + Eq> Commands<K> {
    /// Commands `allowed` or not; each valid for `validity_ns`; at most `rate_hz` per client.
    pub fn new(allowed: bool, validity_ns: u64, rate_hz: f64) -> Self {
        Self {
            allowed,
            validity_ns,
            rate_hz,
            limits: HashMap::new(),
            accepted: 0,
            refused: BTreeMap::new(),
        }
    }

    /// The setpoint to publish for a message from `client` at `now_ns`, or why not.
    pub fn receive(
        &mut self,
        client: K,
        encoding: &str,
        payload: &[u8],
        now_ns: u64,
    ) -> Result<HeadingSetpoint, SetpointRefusal> {
        let result = self.accept(client, encoding, payload, now_ns);
        match result {
            Ok(_) => self.accepted += 1,
            Err(reason) => *self.refused.entry(reason).or_insert(0) += 1,
        }
        result
    }

    fn accept(
        &mut self,
        client: K,
        encoding: &str,
        payload: &[u8],
        now_ns: u64,
    ) -> Result<HeadingSetpoint, SetpointRefusal> {
        if !self.allowed {
            return Err(SetpointRefusal::CommandsOff);
        }
        let remote = decode(encoding, payload)?;
        check_setpoint(&remote)?;
        let rate_hz = self.rate_hz;
        if !self
            .limits
            .entry(client)
            .or_insert_with(|| RateLimit::new(rate_hz))
            .admit(now_ns)
        {
            return Err(SetpointRefusal::RateLimited);
        }
        let mut local = remote;
        local.header = Default::default();
        local.reserved = [0; 7];
        // A stop is safe for ever; anything else ends unless the client keeps sending.
        local.deadline_ns = if remote.mode == setpoint_mode::STOP {
            0
        } else {
            now_ns + self.validity_ns
        };
        Ok(local)
    }

    /// Forgets a client that left.
    pub fn forget(&mut self, client: &K) {
        self.limits.remove(client);
    }

    /// Refusals so far, e.g. `non-finite-yaw 2, malformed 1` (empty: none).
    pub fn refusals_text(&self) -> String {
        self.refused
            .iter()
            .map(|(reason, count)| format!("{} {count}", reason.name()))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const SECOND: u64 = 1_000_000_000;

    fn cdr(setpoint: &HeadingSetpoint) -> Vec<u8> {
        let mut bytes = CDR_HEADER.to_vec();
        bytes.extend_from_slice(reckon_ipc_types::layout::as_bytes(setpoint));
        bytes
    }

    fn turn(yaw_rad: f64) -> HeadingSetpoint {
        HeadingSetpoint {
            mode: setpoint_mode::TURN_IN_PLACE,
            yaw_rad,
            deadline_ns: 7,
            ..HeadingSetpoint::default()
        }
    }

    #[test]
    fn only_the_setpoint_topic_takes_commands() {
        assert!(is_setpoint_topic("/control/setpoint"));
        assert!(is_setpoint_topic("control/setpoint"));
        assert!(!is_setpoint_topic("/control/wheel_speeds"));
        assert!(!is_setpoint_topic("/sim/faults"));
    }

    #[test]
    fn a_valid_setpoint_gets_a_bounded_deadline_on_the_robot_clock() {
        let mut commands = Commands::new(true, SECOND, 20.0);
        let local = commands
            .receive(1u32, "cdr", &cdr(&turn(1.5)), 40 * SECOND)
            .unwrap();
        assert_eq!(local.yaw_rad, 1.5);
        assert_eq!(local.deadline_ns, 41 * SECOND);
        let stop = commands
            .receive(1u32, "json", br#"{"mode":"stop"}"#, 40 * SECOND)
            .unwrap();
        assert_eq!((stop.mode, stop.deadline_ns), (setpoint_mode::STOP, 0));
        let degrees = commands
            .receive(
                1u32,
                "json",
                br#"{"mode":"turn-in-place","yaw_deg":90}"#,
                41 * SECOND,
            )
            .unwrap();
        assert!((degrees.yaw_rad - core::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(commands.accepted, 3);
    }

    #[test]
    fn refuses_everything_when_commands_are_off() {
        let mut commands = Commands::new(false, SECOND, 20.0);
        assert_eq!(
            commands.receive(1u32, "cdr", &cdr(&turn(1.0)), 0),
            Err(SetpointRefusal::CommandsOff)
        );
        assert_eq!(commands.refusals_text(), "commands-off 1");
    }

    #[test]
    fn refuses_bad_values_sizes_and_encodings() {
        use SetpointRefusal::*;
        let mut commands = Commands::new(true, SECOND, 1000.0);
        let mut long = cdr(&turn(1.0));
        long.push(0);
        let mut unknown = turn(1.0);
        unknown.mode = 9;
        let cases: Vec<(&str, Vec<u8>, SetpointRefusal)> = vec![
            ("cdr", cdr(&turn(f64::NAN)), NonFiniteYaw),
            ("cdr", cdr(&turn(f64::INFINITY)), NonFiniteYaw),
            ("cdr", cdr(&turn(f64::NEG_INFINITY)), NonFiniteYaw),
            ("cdr", cdr(&unknown), UnknownMode),
            ("cdr", long, Malformed),
            ("cdr", cdr(&turn(1.0))[4..].to_vec(), Malformed),
            ("cdr", vec![0; 1 << 20], Malformed),
            (
                "json",
                br#"{"mode":"hold-heading","speed_mm_s":900}"#.to_vec(),
                SpeedOutOfRange,
            ),
            ("json", br#"{"mode":"fly"}"#.to_vec(), UnknownMode),
            ("json", br#"{"mode":1,"yaw_rad":1e999}"#.to_vec(), Malformed),
            ("json", br#"{"mode":1,"yaw_rad":null}"#.to_vec(), Malformed),
            (
                "json",
                br#"{"mode":1,"yaw_rad":1,"yaw_deg":1}"#.to_vec(),
                Malformed,
            ),
            ("json", br#"{"mode":1,"speed":3}"#.to_vec(), Malformed),
            ("protobuf", cdr(&turn(1.0)), Malformed),
        ];
        for (encoding, payload, reason) in cases {
            assert_eq!(
                commands.receive(1u32, encoding, &payload, 0),
                Err(reason),
                "{encoding} {:?}",
                String::from_utf8_lossy(&payload[..payload.len().min(60)])
            );
        }
        assert_eq!(commands.accepted, 0);
        assert_eq!(commands.refused[&Malformed], 8);
    }

    #[test]
    fn one_flooding_client_does_not_starve_another() {
        let mut commands = Commands::new(true, SECOND, 10.0);
        let payload = cdr(&turn(1.0));
        // Client 1 sends 1000 in 100 ms: its burst (10) passes, the rest is limited.
        let flooded = (0..1000u64)
            .filter(|i| commands.receive(1u32, "cdr", &payload, i * 100_000).is_ok())
            .count();
        assert_eq!(flooded, 10);
        assert!(commands.receive(2u32, "cdr", &payload, 50_000_000).is_ok());
        assert_eq!(commands.refused[&SetpointRefusal::RateLimited], 990);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(20_000))]

        #[test]
        fn arbitrary_values_are_refused_or_safe(
            mode in any::<u8>(),
            yaw in reckon_ipc_types::hostile::f64_around(-10.0, 10.0),
            speed in reckon_ipc_types::hostile::f64_around(-600.0, 600.0),
            deadline in any::<u64>(),
            now in 0u64..u64::MAX / 2,
        ) {
            let mut commands = Commands::new(true, SECOND, 1000.0);
            let setpoint = HeadingSetpoint { mode, yaw_rad: yaw, speed_mm_s: speed, deadline_ns: deadline, ..HeadingSetpoint::default() };
            if let Ok(local) = commands.receive(0u8, "cdr", &cdr(&setpoint), now) {
                prop_assert!(local.yaw_rad.is_finite() && local.speed_mm_s.is_finite());
                prop_assert!(local.speed_mm_s.abs() <= 500.0);
                prop_assert!(mode <= 3);
                prop_assert!(local.deadline_ns <= now + SECOND);
            }
        }

        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..128)) {
            let mut commands = Commands::new(true, SECOND, 1000.0);
            let _ = commands.receive(0u8, "cdr", &bytes, 0);
            let _ = commands.receive(0u8, "json", &bytes, 0);
        }
    }
}
