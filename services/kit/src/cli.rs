//! Command-line numbers checked where they enter: a float option is finite and in its range,
//! so `nan`, `inf`, `1e309` or `99999999999999999999` get clap's one-line error and exit 2
//! instead of reaching `Duration::from_secs_f64` or a clamp.
//!
//! ```ignore
//! #[arg(long, default_value_t = 5.0, value_parser = reckon_kit::cli::f64_in(0.001, 86_400.0))]
//! timeout_s: f64,
//! ```

/// A parser of a finite float within `[low, high]`.
pub fn f64_in(
    low: f64,
    high: f64,
) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    move |text: &str| {
        let value: f64 = text
            .trim()
            .parse()
            .map_err(|_| format!("{text:?} is not a number"))?;
        if value.is_finite() && (low..=high).contains(&value) {
            Ok(value)
        } else {
            Err(format!("must be a number from {low} to {high}"))
        }
    }
}

/// Parses the command line of `C`: help and version as clap prints them, any other error as
/// one line on stderr (`NAME: error: …`) and exit 2, the code of every usage error.
pub fn parse_or_exit<C: clap::Parser>() -> C {
    match C::try_parse() {
        Ok(parsed) => parsed,
        Err(error) => exit_on(&error),
    }
}

/// Ends the process for a clap error: help and version go out as clap prints them; anything
/// else as its first line, exit 2.
pub fn exit_on(error: &clap::Error) -> ! {
    use clap::error::ErrorKind;
    if matches!(
        error.kind(),
        ErrorKind::DisplayHelp
            | ErrorKind::DisplayVersion
            | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
    ) {
        error.exit();
    }
    let text = error.render().to_string();
    let line = text
        .lines()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("invalid arguments");
    let name = std::env::args()
        .next()
        .and_then(|path| path.rsplit('/').next().map(str::to_string))
        .unwrap_or_else(|| "reckon".into());
    eprintln!("{name}: {line} (see --help)");
    std::process::exit(2);
}

/// Writing to a closed pipe (`reckon echo … | head`) ends the process quietly, as Unix tools
/// do, instead of a "Broken pipe" error or a panic in `println!`.
pub fn quiet_broken_pipe() {
    use nix::sys::signal::{SigHandler, Signal, signal};
    // SAFETY: restoring the default disposition of SIGPIPE installs no handler: no code runs
    // in signal context. Called at the start of main, before any thread is started.
    #[allow(unsafe_code)]
    let _ = unsafe { signal(Signal::SIGPIPE, SigHandler::SigDfl) };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_finite_numbers_in_range_pass() {
        let parse = f64_in(-1.0, 10.0);
        assert_eq!(parse("2.5"), Ok(2.5));
        assert_eq!(parse(" -1 "), Ok(-1.0));
        for bad in [
            "nan",
            "NaN",
            "inf",
            "-inf",
            "infinity",
            "1e309",
            "99999999999999999999",
            "-1.0001",
            "10.5",
            "",
            "five",
            "0x10",
        ] {
            assert!(parse(bad).is_err(), "{bad}");
        }
    }
}
