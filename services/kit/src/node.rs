//! iceoryx2 node creation under reckon's prefix.

use crate::Ipc;
use anyhow::{Context, bail};
use iceoryx2::config::Config;
use iceoryx2::prelude::*;
use iceoryx2::waitset::{WaitSetRunError, WaitSetRunResult};

/// Default iceoryx2 prefix of a reckon stack.
pub const DEFAULT_PREFIX: &str = "reckon_";

/// Command-line options every reckon process accepts.
#[derive(Debug, Clone, clap::Args)]
pub struct CommonArgs {
    /// iceoryx2 prefix: every shared-memory file of this stack starts with it. Give each
    /// test and each independent stack on one machine its own.
    #[arg(long, global = true, env = "RECKON_PREFIX", default_value = DEFAULT_PREFIX)]
    pub prefix: String,
}

impl CommonArgs {
    /// The validated prefix.
    pub fn prefix(&self) -> anyhow::Result<Prefix> {
        Prefix::new(&self.prefix)
    }
}

/// A validated iceoryx2 prefix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Prefix(String);

impl Prefix {
    /// Checks that `prefix` can begin a file name in `/dev/shm`.
    pub fn new(prefix: &str) -> anyhow::Result<Self> {
        if prefix.is_empty() || prefix.len() > 64 {
            bail!("prefix must have 1 to 64 characters, got {:?}", prefix);
        }
        if let Some(bad) = prefix
            .chars()
            .find(|c| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-' || *c == '.'))
        {
            bail!("prefix {prefix:?} contains {bad:?}; use letters, digits, '_', '-' or '.'");
        }
        Ok(Self(prefix.to_string()))
    }

    /// The prefix text.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The iceoryx2 configuration of this prefix.
    pub fn iceoryx2_config(&self) -> anyhow::Result<Config> {
        let mut config = Config::default();
        config.global.prefix = FileName::new(self.0.as_bytes())
            .map_err(|error| anyhow::anyhow!("prefix {:?}: {error:?}", self.0))?;
        Ok(config)
    }
}

/// An iceoryx2 node of this prefix, and the config it was made with.
pub struct IpcNode {
    /// The node.
    pub node: Node<Ipc>,
    /// Its configuration (prefix applied).
    pub config: Config,
    /// The prefix.
    pub prefix: Prefix,
}

impl std::fmt::Debug for IpcNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IpcNode")
            .field("prefix", &self.prefix)
            .finish()
    }
}

impl IpcNode {
    /// Creates a node named `name` under `prefix`. iceoryx2's own signal handling is left on:
    /// WaitSets of this node report SIGTERM/SIGINT as a termination request, which the
    /// service loop turns into a clean stop.
    pub fn new(prefix: &Prefix, name: &str) -> anyhow::Result<Self> {
        tracing::debug!("creating node {name}");
        let config = prefix.iceoryx2_config()?;
        let node_name = NodeName::new(name)
            .map_err(|error| anyhow::anyhow!("node name {name:?}: {error:?}"))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .create::<Ipc>()
            .map_err(|error| anyhow::anyhow!("{error:?}"))
            .with_context(|| {
                format!(
                    "creating iceoryx2 node {name:?} under prefix {:?}",
                    prefix.0
                )
            })?;
        Ok(Self {
            node,
            config,
            prefix: prefix.clone(),
        })
    }

    /// A WaitSet that reports SIGTERM/SIGINT as termination requests.
    pub fn waitset(&self) -> anyhow::Result<WaitSet<Ipc>> {
        waitset()
    }
}

/// A WaitSet that reports SIGTERM/SIGINT as termination requests.
pub fn waitset() -> anyhow::Result<WaitSet<Ipc>> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<Ipc>()
        .map_err(|error| anyhow::anyhow!("creating WaitSet: {error:?}"))
}

/// Turns a WaitSet result into "keep going?": `false` on SIGTERM/SIGINT or a stop request.
pub fn keep_running(result: Result<WaitSetRunResult, WaitSetRunError>) -> anyhow::Result<bool> {
    match result {
        Ok(WaitSetRunResult::AllEventsHandled) => Ok(true),
        Ok(WaitSetRunResult::TerminationRequest) | Ok(WaitSetRunResult::Interrupt) => {
            tracing::info!("termination requested, stopping");
            Ok(false)
        }
        Ok(WaitSetRunResult::StopRequest) => Ok(false),
        Err(error) => bail!("WaitSet failed: {error:?}"),
    }
}

/// Checks a robot id, the robot's name on the network: 1 to 32 ASCII letters, digits, `-` or
/// `_` (one chunk of a Zenoh key, no wildcard).
pub fn validate_robot_id(id: &str) -> Result<(), String> {
    if id.is_empty() || id.len() > 32 {
        return Err(format!(
            "robot id {id:?}: 1 to 32 characters (letters, digits, '-', '_')"
        ));
    }
    if let Some(bad) = id
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || *c == '-' || *c == '_'))
    {
        return Err(format!(
            "robot id {id:?}: {bad:?} is not allowed (letters, digits, '-', '_')"
        ));
    }
    Ok(())
}

/// Where iceoryx2 keeps a prefix's files: shared memory and its root folder.
const RESOURCE_DIRS: &[&str] = &[
    "/dev/shm",
    "/tmp/iceoryx2/nodes",
    "/tmp/iceoryx2/services",
    "/tmp/iceoryx2",
];

/// Every file and folder of `prefix` in `/dev/shm` and iceoryx2's root folder.
pub fn prefix_files(prefix: &str) -> Vec<std::path::PathBuf> {
    let mut found = Vec::new();
    for dir in RESOURCE_DIRS {
        if let Ok(entries) = std::fs::read_dir(dir) {
            for entry in entries.flatten() {
                if entry.file_name().to_string_lossy().starts_with(prefix) {
                    found.push(entry.path());
                }
            }
        }
    }
    found
}

/// Removes every file of `prefix` (for tests and benchmarks, after their processes ended; a
/// 16-byte `…global_mgmt` file per prefix is never removed by iceoryx2 itself).
pub fn remove_prefix_files(prefix: &str) {
    for path in prefix_files(prefix) {
        let _ = std::fs::remove_file(&path).or_else(|_| std::fs::remove_dir_all(&path));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_prefixes_that_cannot_name_a_file() {
        assert!(Prefix::new("reckon_").is_ok());
        assert!(Prefix::new("test-1.a_").is_ok());
        assert!(Prefix::new("").is_err());
        let error = Prefix::new("a/b").unwrap_err().to_string();
        assert!(error.contains("'/'"), "{error}");
    }
}
