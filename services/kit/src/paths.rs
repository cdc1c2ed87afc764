//! Where a stack keeps its files, in one place: private directories, checked before use.
//!
//! - **Runtime** (lock, pty link, I2C socket, iceoryx2's root folder, the embedded config):
//!   `$RECKON_RUN_DIR` if set; else `$RUNTIME_DIRECTORY` (systemd's `RuntimeDirectory=`, the
//!   robot's `/run/reckon`); else `/run/reckon` when it exists and the prefix is the default
//!   (tools on the robot find the service's stack); else `$XDG_RUNTIME_DIR/reckon-<prefix>`;
//!   else `/tmp/reckon-<prefix>`.
//! - **State** (checkpoints, calibration overrides): `$STATE_DIRECTORY`, else the runtime dir.
//! - **Logs** (the daemon's log, MCAP files): `$LOGS_DIRECTORY`, else the runtime dir.
//!
//! A runtime directory is created exclusively (mode 0700) or, when it exists, accepted only if
//! `lstat` shows a directory (not a symbolic link) owned by this user that neither group nor
//! others can write; anything else is refused with one line naming the path and its owner.
//! Files in it are opened with `O_NOFOLLOW`, temp files with `O_EXCL`, and every process
//! runs with umask 0027 (data 0640, directories 0750).

use crate::node::{DEFAULT_PREFIX, Prefix};
use anyhow::{Context, bail};
use std::ffi::OsString;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// An explicit runtime directory for one stack (tests, tools of a stack started elsewhere).
pub const RUN_DIR_ENV: &str = "RECKON_RUN_DIR";
/// The robot's runtime directory, made by systemd (`RuntimeDirectory=reckon`).
pub const SYSTEM_RUN_DIR: &str = "/run/reckon";
/// iceoryx2's root folder (node and service files, event sockets) inside the runtime dir.
pub const ICEORYX2_ROOT: &str = "iox";
/// The umask of every reckon process: no write for the group, nothing for others.
pub const UMASK: u32 = 0o027;
/// Longest path of a Unix socket (`sun_path` is 108 bytes with its NUL).
const SOCKET_PATH_MAX: usize = 107;
/// What iceoryx2 adds to the prefix in an event socket's name: a decimal u128 and ".event".
const EVENT_SOCKET_NAME_EXTRA: usize = 39 + ".event".len();

/// Sets this process's umask to [`UMASK`].
pub fn restrict_umask() {
    nix::sys::stat::umask(nix::sys::stat::Mode::from_bits_truncate(UMASK));
}

/// The runtime dir of `prefix` from the environment (`var`) and whether `/run/reckon` exists.
/// Pure: the rule of the module's description.
pub fn resolve_runtime_dir(
    prefix: &str,
    var: impl Fn(&str) -> Option<OsString>,
    system_dir_exists: bool,
) -> PathBuf {
    let set = |name: &str| var(name).filter(|v| !v.is_empty());
    if let Some(dir) = set(RUN_DIR_ENV) {
        return PathBuf::from(dir);
    }
    // systemd may list several directories separated by ':'; the first is ours.
    if let Some(dirs) = set("RUNTIME_DIRECTORY") {
        return first_of(&dirs);
    }
    if system_dir_exists && prefix == DEFAULT_PREFIX {
        return PathBuf::from(SYSTEM_RUN_DIR);
    }
    if let Some(xdg) = set("XDG_RUNTIME_DIR") {
        return PathBuf::from(xdg).join(format!("reckon-{prefix}"));
    }
    PathBuf::from(format!("/tmp/reckon-{prefix}"))
}

fn first_of(dirs: &OsString) -> PathBuf {
    let text = dirs.to_string_lossy();
    PathBuf::from(text.split(':').next().unwrap_or_default())
}

/// The runtime dir of `prefix` (not created; see [`ensure_private_dir`]).
pub fn runtime_dir(prefix: &Prefix) -> PathBuf {
    resolve_runtime_dir(
        prefix.as_str(),
        |name| std::env::var_os(name),
        Path::new(SYSTEM_RUN_DIR).is_dir(),
    )
}

/// The robot's state directory (`StateDirectory=reckon`).
pub const SYSTEM_STATE_DIR: &str = "/var/lib/reckon";
/// The robot's logs directory (`LogsDirectory=reckon`).
pub const SYSTEM_LOGS_DIR: &str = "/var/log/reckon";

/// The state dir of `prefix`: `$STATE_DIRECTORY`; else `/var/lib/reckon` for the robot's
/// stack (runtime dir `/run/reckon`, so tools find the service's state); else the runtime dir.
pub fn state_dir(prefix: &Prefix) -> PathBuf {
    beside_runtime("STATE_DIRECTORY", SYSTEM_STATE_DIR, prefix)
}

/// The logs dir of `prefix`: `$LOGS_DIRECTORY`; else `/var/log/reckon` for the robot's stack;
/// else the runtime dir.
pub fn logs_dir(prefix: &Prefix) -> PathBuf {
    beside_runtime("LOGS_DIRECTORY", SYSTEM_LOGS_DIR, prefix)
}

fn beside_runtime(variable: &str, system: &str, prefix: &Prefix) -> PathBuf {
    if let Some(dirs) = std::env::var_os(variable).filter(|v| !v.is_empty()) {
        return first_of(&dirs);
    }
    let runtime = runtime_dir(prefix);
    if runtime == Path::new(SYSTEM_RUN_DIR) {
        PathBuf::from(system)
    } else {
        runtime
    }
}

/// iceoryx2's root folder for a stack whose runtime dir is `runtime`; refused when its event
/// sockets' paths would not fit a Unix socket address.
pub fn iceoryx2_root(runtime: &Path, prefix: &Prefix) -> anyhow::Result<PathBuf> {
    let root = runtime.join(ICEORYX2_ROOT);
    let longest = root.as_os_str().len() + 1 + prefix.as_str().len() + EVENT_SOCKET_NAME_EXTRA;
    if longest > SOCKET_PATH_MAX {
        let room =
            SOCKET_PATH_MAX.saturating_sub(root.as_os_str().len() + 1 + EVENT_SOCKET_NAME_EXTRA);
        bail!(
            "prefix {:?} is too long for iceoryx2's sockets under {} (at most {room} characters there; \
             use a shorter prefix or set {RUN_DIR_ENV} to a shorter directory)",
            prefix.as_str(),
            root.display()
        );
    }
    Ok(root)
}

/// Who owns a file, for messages: "uid 1001 (mallory)".
pub fn owner_text(uid: u32) -> String {
    match nix::unistd::User::from_uid(nix::unistd::Uid::from_raw(uid)) {
        Ok(Some(user)) => format!("uid {uid} ({})", user.name),
        _ => format!("uid {uid}"),
    }
}

/// Why `path` (lstat'ed as `meta`) is not a private directory of this user, if it is not.
pub fn private_dir_problem(path: &Path, meta: &std::fs::Metadata) -> Option<String> {
    let euid = nix::unistd::geteuid().as_raw();
    let owner = owner_text(meta.uid());
    if meta.file_type().is_symlink() {
        let target = std::fs::read_link(path)
            .map(|t| t.display().to_string())
            .unwrap_or_else(|_| "?".into());
        return Some(format!(
            "{} is a symbolic link (to {target}, owned by {owner}), not a directory of this stack: refusing it",
            path.display()
        ));
    }
    if !meta.is_dir() {
        return Some(format!(
            "{} is not a directory (owned by {owner}): refusing it",
            path.display()
        ));
    }
    if meta.uid() != euid {
        return Some(format!(
            "{} is owned by {owner}, not by this user ({}): refusing it; remove it or choose another prefix",
            path.display(),
            owner_text(euid)
        ));
    }
    let mode = meta.permissions().mode() & 0o7777;
    if mode & 0o022 != 0 {
        return Some(format!(
            "{} can be written by group or others (mode {mode:04o}, owned by {owner}): refusing it; \
             chmod 0700 it or remove it",
            path.display()
        ));
    }
    None
}

/// Makes `path` a private directory: created (0700) if missing, else checked (see the module's
/// description). The parent must exist unless `create_parents`.
pub fn ensure_private_dir(path: &Path, create_parents: bool) -> anyhow::Result<()> {
    if create_parents && let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
    }
    let mut builder = std::fs::DirBuilder::new();
    std::os::unix::fs::DirBuilderExt::mode(&mut builder, 0o700);
    match builder.create(path) {
        Ok(()) => return Ok(()),
        Err(error) if error.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(error) => bail!("creating {}: {error}", path.display()),
    }
    check_private_dir(path)
}

/// Checks that `path` exists and is a private directory of this user.
pub fn check_private_dir(path: &Path) -> anyhow::Result<()> {
    let meta = std::fs::symlink_metadata(path)
        .with_context(|| format!("looking at {}", path.display()))?;
    match private_dir_problem(path, &meta) {
        Some(problem) => bail!("{problem}"),
        None => Ok(()),
    }
}

/// Options that never follow a symbolic link in the last component and close on exec.
pub fn no_follow() -> OpenOptions {
    let mut options = OpenOptions::new();
    options.custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC);
    options
}

/// Opens (creating, 0640 under the umask) `path` for reading and writing without following a
/// link and without truncating it.
pub fn open_rw(path: &Path) -> anyhow::Result<File> {
    no_follow()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .mode(0o640)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))
}

/// Opens `path` for appending (created 0640), never following a link.
pub fn open_append(path: &Path) -> std::io::Result<File> {
    no_follow().append(true).create(true).mode(0o640).open(path)
}

/// Writes `bytes` to `path` atomically: a new temp file next to it (`O_EXCL`; the mode of the
/// file it replaces, else 0640), synced, then renamed over it (a link at `path` is replaced,
/// never followed).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let mode = std::fs::symlink_metadata(path)
        .ok()
        .filter(|m| m.is_file())
        .map_or(0o640, |m| m.permissions().mode() & 0o777);
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let temp = path.with_file_name(format!(".{name}.{}.tmp", std::process::id()));
    let _ = std::fs::remove_file(&temp);
    let result = (|| -> anyhow::Result<()> {
        let mut file = no_follow()
            .write(true)
            .create_new(true)
            .mode(mode)
            .open(&temp)
            .with_context(|| format!("creating {}", temp.display()))?;
        file.write_all(bytes)
            .and_then(|()| file.sync_all())
            .with_context(|| format!("writing {}", temp.display()))?;
        std::fs::rename(&temp, path)
            .with_context(|| format!("renaming {} to {}", temp.display(), path.display()))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&temp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(pairs: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<OsString> + 'a {
        move |name| {
            pairs
                .iter()
                .find(|(k, _)| *k == name)
                .map(|(_, v)| OsString::from(v))
        }
    }

    #[test]
    fn the_runtime_dir_follows_the_rule() {
        let p = "reckon_";
        assert_eq!(
            resolve_runtime_dir(p, env(&[]), false),
            Path::new("/tmp/reckon-reckon_")
        );
        assert_eq!(
            resolve_runtime_dir(p, env(&[("XDG_RUNTIME_DIR", "/run/user/7")]), false),
            Path::new("/run/user/7/reckon-reckon_")
        );
        assert_eq!(
            resolve_runtime_dir(p, env(&[("XDG_RUNTIME_DIR", "/run/user/7")]), true),
            Path::new(SYSTEM_RUN_DIR)
        );
        // Another prefix never lands in the robot's directory.
        assert_eq!(
            resolve_runtime_dir("t1_", env(&[]), true),
            Path::new("/tmp/reckon-t1_")
        );
        assert_eq!(
            resolve_runtime_dir(
                p,
                env(&[("RUNTIME_DIRECTORY", "/run/reckon:/run/x")]),
                false
            ),
            Path::new("/run/reckon")
        );
        assert_eq!(
            resolve_runtime_dir(
                p,
                env(&[
                    ("RECKON_RUN_DIR", "/srv/r"),
                    ("RUNTIME_DIRECTORY", "/run/reckon")
                ]),
                true
            ),
            Path::new("/srv/r")
        );
        // Empty values count as unset.
        assert_eq!(
            resolve_runtime_dir(
                p,
                env(&[("RECKON_RUN_DIR", ""), ("XDG_RUNTIME_DIR", "")]),
                false
            ),
            Path::new("/tmp/reckon-reckon_")
        );
    }

    #[test]
    fn a_prefix_too_long_for_the_sockets_is_refused() {
        let short = Prefix::new("reckon_").unwrap();
        assert!(iceoryx2_root(Path::new("/tmp/reckon-reckon_"), &short).is_ok());
        let long = Prefix::new(&"p".repeat(50)).unwrap();
        let error = iceoryx2_root(Path::new("/tmp/reckon-x"), &long)
            .unwrap_err()
            .to_string();
        assert!(error.contains("too long"), "{error}");
    }

    #[test]
    fn private_dirs_are_made_and_foreign_ones_refused() {
        let base = std::env::temp_dir().join(format!("reckon-kit-paths-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        std::fs::create_dir(&base).unwrap();
        let dir = base.join("run");
        ensure_private_dir(&dir, false).unwrap();
        let mode = std::fs::metadata(&dir).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o700);
        // Again: accepted as it is.
        ensure_private_dir(&dir, false).unwrap();

        let open = base.join("open");
        std::fs::create_dir(&open).unwrap();
        std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o777)).unwrap();
        let error = ensure_private_dir(&open, false).unwrap_err().to_string();
        assert!(error.contains("mode 0777"), "{error}");

        let link = base.join("link");
        std::os::unix::fs::symlink(&dir, &link).unwrap();
        let error = ensure_private_dir(&link, false).unwrap_err().to_string();
        assert!(error.contains("symbolic link"), "{error}");

        // write_atomic replaces a planted link instead of writing through it.
        let victim = base.join("victim");
        std::fs::write(&victim, "keep").unwrap();
        let planted = dir.join("config.toml");
        std::os::unix::fs::symlink(&victim, &planted).unwrap();
        write_atomic(&planted, b"new").unwrap();
        assert_eq!(std::fs::read_to_string(&victim).unwrap(), "keep");
        assert_eq!(std::fs::read_to_string(&planted).unwrap(), "new");
        // open_rw refuses to follow one.
        let lock = dir.join("lock");
        std::os::unix::fs::symlink(&victim, &lock).unwrap();
        assert!(open_rw(&lock).is_err());
        std::fs::remove_dir_all(&base).unwrap();
    }
}
