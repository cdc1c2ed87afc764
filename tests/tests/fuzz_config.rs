//! Fuzzing of the configuration loaders (the daemon's stack file and the compass table):
//! random text and mutations of the shipped files (flipped, inserted and deleted characters,
//! duplicated and cut lines) are either accepted or refused with an error naming the file and
//! a line inside it; never a panic.
//!
//! `RECKON_FUZZ_CASES` sets the number of inputs per target (default 4000).

use proptest::prelude::*;
use reckon_kit::config::{ConfigError, Loaded};
use std::path::Path;

fn cases() -> u32 {
    std::env::var("RECKON_FUZZ_CASES")
        .ok()
        .and_then(|c| c.parse().ok())
        .unwrap_or(4000)
}

const SIM: &str = include_str!("../../config/sim.toml");
const ROBOT: &str = include_str!("../../config/robot.toml");

#[derive(Debug, Clone)]
enum Edit {
    Flip(usize, u8),
    Insert(usize, char),
    Delete(usize, usize),
    DuplicateLine(usize),
    CutLine(usize),
}

fn edit() -> impl Strategy<Value = Edit> {
    let interesting = prop_oneof![
        Just('['),
        Just(']'),
        Just('"'),
        Just('='),
        Just('\n'),
        Just('#'),
        Just('-'),
        Just('.'),
        Just('{'),
        any::<char>(),
    ];
    prop_oneof![
        (any::<usize>(), 0u8..7).prop_map(|(at, bit)| Edit::Flip(at, bit)),
        (any::<usize>(), interesting).prop_map(|(at, c)| Edit::Insert(at, c)),
        (any::<usize>(), 1usize..30).prop_map(|(at, n)| Edit::Delete(at, n)),
        any::<usize>().prop_map(Edit::DuplicateLine),
        any::<usize>().prop_map(Edit::CutLine),
    ]
}

fn apply(text: &str, edits: &[Edit]) -> String {
    let mut bytes = text.as_bytes().to_vec();
    for e in edits {
        if bytes.is_empty() {
            break;
        }
        let len = bytes.len();
        match *e {
            Edit::Flip(at, bit) => bytes[at % len] ^= 1 << bit,
            Edit::Insert(at, c) => {
                let mut buf = [0u8; 4];
                let at = at % (len + 1);
                bytes.splice(at..at, c.encode_utf8(&mut buf).bytes());
            }
            Edit::Delete(at, n) => {
                let at = at % len;
                bytes.drain(at..(at + n).min(len));
            }
            Edit::DuplicateLine(at) | Edit::CutLine(at) => {
                let text = String::from_utf8_lossy(&bytes).to_string();
                let mut lines: Vec<&str> = text.lines().collect();
                if lines.is_empty() {
                    continue;
                }
                let i = at % lines.len();
                if matches!(e, Edit::DuplicateLine(_)) {
                    lines.insert(i, lines[i]);
                } else {
                    lines.remove(i);
                }
                bytes = lines.join("\n").into_bytes();
            }
        }
    }
    String::from_utf8_lossy(&bytes).to_string()
}

/// The error names the file and a line of it (or no line when the key is absent).
fn check_error(error: &ConfigError, text: &str) -> Result<(), TestCaseError> {
    let message = error.to_string();
    prop_assert!(message.starts_with("fuzz.toml"), "{}", message);
    let lines = text.lines().count() + 1;
    match error {
        ConfigError::Invalid { line, .. } => prop_assert!(*line >= 1 && *line <= lines),
        ConfigError::Rejected { line, .. } => prop_assert!(*line <= lines),
        _ => {}
    }
    Ok(())
}

fn daemon_config(text: &str) -> Result<(), TestCaseError> {
    let path = Path::new("fuzz.toml");
    let parsed = reckon_kit::config::parse::<reckond::config::DaemonConfig>(path, text);
    let result = parsed.and_then(|value| {
        reckond::config::validate(Loaded {
            value,
            path: path.to_path_buf(),
            text: text.to_string(),
        })
        .map(|_| ())
    });
    match result {
        Ok(()) => Ok(()),
        Err(error) => check_error(&error, text),
    }
}

fn compass_config(text: &str) -> Result<(), TestCaseError> {
    match reckon_compass_driver::config::parse(Path::new("fuzz.toml"), text) {
        Ok(_) => Ok(()),
        Err(error) => check_error(&error, text),
    }
}

#[test]
fn the_shipped_files_are_accepted() {
    daemon_config(SIM).unwrap();
    daemon_config(ROBOT).unwrap();
    compass_config(SIM).unwrap();
    compass_config(ROBOT).unwrap();
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn mutated_stack_configs(robot in any::<bool>(), edits in proptest::collection::vec(edit(), 1..8)) {
        let text = apply(if robot { ROBOT } else { SIM }, &edits);
        daemon_config(&text)?;
    }

    #[test]
    fn mutated_compass_tables(robot in any::<bool>(), edits in proptest::collection::vec(edit(), 1..8)) {
        let text = apply(if robot { ROBOT } else { SIM }, &edits);
        compass_config(&text)?;
    }

    #[test]
    fn random_text(text in "\\PC{0,400}") {
        daemon_config(&text)?;
        compass_config(&text)?;
    }
}
