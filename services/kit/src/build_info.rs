//! What a binary was built with, for `reckon doctor`: every reckon binary answers
//! `--reckon-build-info` (hidden) with one line before it parses anything else.

/// The iceoryx2 version the workspace pins (checked against Cargo.lock by a test).
pub const ICEORYX2_VERSION: &str = "0.10.0";

/// The flag.
pub const FLAG: &str = "--reckon-build-info";

/// `version=… layout=0x… iceoryx2=…` of this build.
pub fn line() -> String {
    format!(
        "version={} layout={:#018x} iceoryx2={}",
        env!("CARGO_PKG_VERSION"),
        reckon_ipc_types::registry::layout_fingerprint(),
        ICEORYX2_VERSION
    )
}

/// Prints [`line`] and exits when the first argument is [`FLAG`]; call first in `main`.
pub fn answer_query() {
    if std::env::args().nth(1).as_deref() == Some(FLAG) {
        println!("{}", line());
        std::process::exit(0);
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_pinned_iceoryx2_version_is_the_one_in_cargo_lock() {
        let lock =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../Cargo.lock"))
                .expect("Cargo.lock");
        let entry = format!(
            "name = \"iceoryx2\"\nversion = \"{}\"",
            super::ICEORYX2_VERSION
        );
        assert!(lock.contains(&entry), "Cargo.lock pins another iceoryx2");
    }
}
