//! The shell of every reckon process's `main`: answer the build-info query, start logging,
//! parse the command line (a usage error is one line and exit 2), run, and print a failure
//! once (exit 2 when a configuration was refused, 1 for a failure at run time).
//!
//! ```ignore
//! fn main() {
//!     reckon_kit::service::main(|args: Args| run(&args));
//! }
//! ```

use crate::config::ConfigError;

/// Exit code of a usage or configuration error.
pub const EXIT_USAGE: i32 = 2;
/// Exit code of a failure at run time.
pub const EXIT_FAILURE: i32 = 1;

/// The exit code for `error`: [`EXIT_USAGE`] if a configuration was refused anywhere in its
/// chain, else [`EXIT_FAILURE`].
pub fn exit_code(error: &anyhow::Error) -> i32 {
    if error
        .chain()
        .any(|cause| cause.downcast_ref::<ConfigError>().is_some())
    {
        EXIT_USAGE
    } else {
        EXIT_FAILURE
    }
}

/// Runs a process: see the module's description. Returns only if `run` succeeded.
pub fn main<A: clap::Parser>(run: impl FnOnce(A) -> anyhow::Result<()>) {
    crate::build_info::answer_query();
    crate::paths::restrict_umask();
    crate::logging::init();
    let args = crate::cli::parse_or_exit::<A>();
    crate::realtime::lock_memory_if_asked();
    if let Err(error) = run(args) {
        tracing::error!("{error:#}");
        std::process::exit(exit_code(&error));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    #[test]
    fn a_refused_configuration_exits_2_anything_else_1() {
        let config = ConfigError::Rejected {
            path: PathBuf::from("robot.toml"),
            line: 3,
            key: "pid.kp".into(),
            message: "must be positive".into(),
        };
        let error = anyhow::Error::from(config).context("starting the controller");
        assert_eq!(exit_code(&error), EXIT_USAGE);
        assert_eq!(
            exit_code(&anyhow::anyhow!("the port vanished")),
            EXIT_FAILURE
        );
    }
}
