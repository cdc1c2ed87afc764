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

    /// The iceoryx2 configuration of this prefix: its files start with the prefix, and its
    /// root folder is inside the stack's private runtime dir ([`crate::paths`]).
    pub fn iceoryx2_config(&self) -> anyhow::Result<Config> {
        let mut config = Config::default();
        config.global.prefix = FileName::new(self.0.as_bytes())
            .map_err(|error| anyhow::anyhow!("prefix {:?}: {error:?}", self.0))?;
        let root = crate::paths::iceoryx2_root(&crate::paths::runtime_dir(self), self)?;
        let root_text = root.display().to_string();
        let root_path = iceoryx2::prelude::Path::new(root_text.as_bytes())
            .map_err(|error| anyhow::anyhow!("iceoryx2 root {root_text}: {error:?}"))?;
        config.global.set_root_path(&root_path);
        if std::env::var_os(crate::heartbeat::GENERATION_ENV).is_some() {
            // Started by reckond, which removes dead nodes (off its loop) before it starts a
            // service: a service need not list every node of the stack each time it creates or
            // drops one of its own (two thirds of a restart's time).
            config.global.node.cleanup_dead_nodes_on_creation = false;
            config.global.node.cleanup_dead_nodes_on_destruction = false;
        }
        Ok(config)
    }

    /// The stack's runtime dir, created private if missing, refused if someone else's.
    pub fn ensure_runtime_dir(&self) -> anyhow::Result<std::path::PathBuf> {
        let dir = crate::paths::runtime_dir(self);
        crate::paths::ensure_private_dir(&dir, false)?;
        Ok(dir)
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
    /// a WaitSet (the daemon's, the tools') reports SIGTERM/SIGINT as a termination request,
    /// which its loop turns into a clean stop. The services' [`crate::wait::Waiter`] has its
    /// own handlers.
    /// A member of the stack: makes the stack's private runtime dir when it is missing.
    pub fn new(prefix: &Prefix, name: &str) -> anyhow::Result<Self> {
        prefix.ensure_runtime_dir()?;
        Self::create(prefix, name)
    }

    /// A tool looking at a stack: creates nothing (no directory, no management segment) when
    /// no stack runs under `prefix`, and says so.
    pub fn attach(prefix: &Prefix, name: &str) -> anyhow::Result<Self> {
        let dir = crate::paths::runtime_dir(prefix);
        crate::paths::iceoryx2_root(&dir, prefix)?;
        let no_stack = || {
            anyhow::anyhow!(
                "no reckon stack runs under prefix {:?} (no live process in {}); start one with \
                 `reckon up`, or give the stack's --prefix",
                prefix.as_str(),
                dir.display()
            )
        };
        if std::fs::symlink_metadata(&dir).is_err() {
            return Err(no_stack());
        }
        crate::paths::check_private_dir(&dir)?;
        // Listing the nodes creates nothing; a node would create the management segment.
        if live_nodes(prefix)? == 0 {
            return Err(no_stack());
        }
        Self::create(prefix, name)
    }

    fn create(prefix: &Prefix, name: &str) -> anyhow::Result<Self> {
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
        // iceoryx2 makes the prefix's management segment 0666; whoever owns it closes it.
        for problem in tighten_management_segments(prefix) {
            tracing::warn!("{problem}");
        }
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
///
/// iceoryx2 reports any interrupted wait (EINTR) as `Interrupt`, not only SIGINT: a SIGCONT
/// after a SIGSTOP, a debugger or `strace` attaching. That is no reason to stop: the next wait
/// reports a real SIGTERM/SIGINT as `TerminationRequest` (its handler records the signal).
pub fn keep_running(result: Result<WaitSetRunResult, WaitSetRunError>) -> anyhow::Result<bool> {
    match result {
        Ok(WaitSetRunResult::AllEventsHandled) => Ok(true),
        Ok(WaitSetRunResult::Interrupt) => {
            tracing::debug!("wait interrupted (EINTR); going on");
            Ok(true)
        }
        Ok(WaitSetRunResult::TerminationRequest) => {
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

/// Every file of `prefix` in `/dev/shm` (shared memory stays there whatever the root folder),
/// and the stack's iceoryx2 root folder if it exists.
pub fn prefix_files(prefix: &str) -> Vec<std::path::PathBuf> {
    let mut found = Vec::new();
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for entry in entries.flatten() {
            if entry.file_name().to_string_lossy().starts_with(prefix) {
                found.push(entry.path());
            }
        }
    }
    if let Ok(valid) = Prefix::new(prefix) {
        let root = crate::paths::runtime_dir(&valid).join(crate::paths::ICEORYX2_ROOT);
        if root.is_dir() {
            found.push(root);
        }
    }
    found
}

/// Removes every file of `prefix` and its whole runtime dir (for benchmarks and tools that
/// made a stack of their own, after its processes ended).
pub fn remove_stack_files(prefix: &str) {
    remove_prefix_files(prefix);
    if let Ok(valid) = Prefix::new(prefix) {
        let _ = std::fs::remove_dir_all(crate::paths::runtime_dir(&valid));
    }
}

/// Removes every file of `prefix` (for tests and benchmarks, after their processes ended; a
/// 16-byte `…global_mgmt` file per prefix is never removed by iceoryx2 itself).
pub fn remove_prefix_files(prefix: &str) {
    for path in prefix_files(prefix) {
        let _ = std::fs::remove_file(&path).or_else(|_| std::fs::remove_dir_all(&path));
    }
}

/// Whether iceoryx2's node folder of the prefix's stack exists (something ran under it).
pub fn stack_exists(prefix: &Prefix) -> bool {
    crate::paths::runtime_dir(prefix)
        .join(crate::paths::ICEORYX2_ROOT)
        .join("nodes")
        .is_dir()
}

/// The suffix of iceoryx2's per-prefix management segment in `/dev/shm` (one node counter).
pub const MANAGEMENT_SEGMENT_SUFFIX: &str = ".global_mgmt";
/// Its size in iceoryx2 0.10: a version word and the counter.
pub const MANAGEMENT_SEGMENT_BYTES: u64 = 16;

/// The management segments of `prefix` in `/dev/shm`.
pub fn management_segments(prefix: &Prefix) -> Vec<std::path::PathBuf> {
    let mut found: Vec<std::path::PathBuf> = std::fs::read_dir("/dev/shm")
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            name.starts_with(prefix.as_str()) && name.ends_with(MANAGEMENT_SEGMENT_SUFFIX)
        })
        .map(|e| e.path())
        .collect();
    found.sort();
    found
}

/// Closes the prefix's management segments to group and others (iceoryx2 creates them 0666:
/// any local user could truncate one and make every later node creation hang). Only the
/// owner can; what stays open is returned as messages.
pub fn tighten_management_segments(prefix: &Prefix) -> Vec<String> {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let euid = nix::unistd::geteuid().as_raw();
    let mut problems = Vec::new();
    for path in management_segments(prefix) {
        let Ok(meta) = std::fs::symlink_metadata(&path) else {
            continue;
        };
        if meta.permissions().mode() & 0o077 == 0 {
            continue;
        }
        if meta.uid() != euid || !meta.is_file() {
            problems.push(format!(
                "{} belongs to {}: it stays open to it",
                path.display(),
                crate::paths::owner_text(meta.uid())
            ));
            continue;
        }
        // Through the open file (fchmod), never through a link.
        let result = crate::paths::no_follow()
            .read(true)
            .open(&path)
            .and_then(|file| file.set_permissions(std::fs::Permissions::from_mode(0o600)));
        if let Err(error) = result {
            problems.push(format!("closing {}: {error}", path.display()));
        }
    }
    problems
}

/// Before a stack starts (its daemon holds the prefix's lock, so no stack runs): a
/// management segment of the wrong size (truncated: node creation would hang on it) or made
/// by another user is removed when this process may, else refused with the reason. Returns
/// what was removed.
pub fn check_management_segments(prefix: &Prefix) -> anyhow::Result<Vec<String>> {
    use std::os::unix::fs::MetadataExt;
    let euid = nix::unistd::geteuid();
    let mut removed = Vec::new();
    for path in management_segments(prefix) {
        let Ok(meta) = std::fs::symlink_metadata(&path) else {
            continue;
        };
        let foreign = meta.uid() != euid.as_raw();
        let damaged = !meta.is_file() || meta.len() != MANAGEMENT_SEGMENT_BYTES;
        if !foreign && !damaged {
            continue;
        }
        let why = if foreign {
            format!("made by {}", crate::paths::owner_text(meta.uid()))
        } else {
            format!("{} bytes instead of {MANAGEMENT_SEGMENT_BYTES}", meta.len())
        };
        if foreign && !euid.is_root() {
            bail!(
                "{} ({why}) is in the way of this stack's shared memory: refusing to start; \
                 its owner or root must remove it, or choose another prefix",
                path.display()
            );
        }
        std::fs::remove_file(&path)
            .with_context(|| format!("removing the damaged {} ({why})", path.display()))?;
        removed.push(format!("{} ({why})", path.display()));
    }
    Ok(removed)
}

/// Nodes of `prefix` whose process is alive (dead ones are not counted).
pub fn live_nodes(prefix: &Prefix) -> anyhow::Result<usize> {
    if !stack_exists(prefix) {
        return Ok(0);
    }
    let config = prefix.iceoryx2_config()?;
    let mut alive = 0;
    Node::<Ipc>::list(&config, |state| {
        if matches!(state, NodeState::Alive(_)) {
            alive += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(|error| anyhow::anyhow!("listing the nodes of {:?}: {error:?}", prefix.as_str()))?;
    Ok(alive)
}

/// At the end of a stack: removes the prefix's management segments when no node of the prefix
/// is alive any more (iceoryx2 itself never removes them). Returns what was removed.
pub fn remove_unused_management_segments(prefix: &Prefix) -> Vec<std::path::PathBuf> {
    // Without the stack's node folder here, a stack may run elsewhere (another run dir): keep.
    if !stack_exists(prefix) || live_nodes(prefix).map_or(true, |n| n > 0) {
        return Vec::new();
    }
    management_segments(prefix)
        .into_iter()
        .filter(|path| std::fs::remove_file(path).is_ok())
        .collect()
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
