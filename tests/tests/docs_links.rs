//! Every `docs/…` path the code and the documents point to exists, and every section named
//! with it (`docs/design-notes.md, "Sources"`) is a heading there; every relative link of
//! the Markdown files resolves.

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The project's own sources and documents (no build output, no installed packages).
fn files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().to_string();
        if path.is_dir() {
            if !matches!(
                name.as_str(),
                "target" | "node_modules" | ".git" | ".venv" | "corpus" | "artifacts"
            ) {
                files(&path, out);
            }
        } else if name.ends_with(".rs") || name.ends_with(".md") || name.ends_with(".toml") {
            out.push(path);
        }
    }
}

/// Where `text` names `docs/PATH` (a path of the repository), with the section quoted after
/// it, if any.
fn docs_references(text: &str) -> Vec<(String, Option<String>)> {
    let mut found = Vec::new();
    let mut rest = text;
    while let Some(at) = rest.find("docs/") {
        // Only a path of this repository: not part of a URL or of a longer path.
        let before = rest[..at].chars().next_back();
        let tail = &rest[at..];
        rest = &rest[at + 5..];
        if before.is_some_and(|c| c.is_alphanumeric() || c == '/' || c == '.' || c == '-') {
            continue;
        }
        let path: String = tail
            .chars()
            .take_while(|c| c.is_alphanumeric() || "_./-".contains(*c))
            .collect();
        let path = path.trim_end_matches('.').to_string();
        let after = tail[path.len()..].trim_start_matches([',', ' ', '`']);
        let section = after
            .strip_prefix('"')
            .and_then(|s| s.split_once('"'))
            .map(|(name, _)| name.to_string());
        found.push((path, section));
    }
    found
}

#[test]
fn every_docs_path_and_section_named_exists() {
    let root = root();
    let mut all = Vec::new();
    files(&root, &mut all);
    let mut checked = 0;
    let mut broken = Vec::new();
    // This file's own examples are not references.
    for file in all.iter().filter(|f| !f.ends_with("tests/docs_links.rs")) {
        let text = std::fs::read_to_string(file).unwrap_or_default();
        for (path, section) in docs_references(&text) {
            let target = root.join(&path);
            if !target.exists() {
                broken.push(format!("{}: {path} does not exist", file.display()));
                continue;
            }
            if let Some(section) = section {
                let doc = std::fs::read_to_string(&target).unwrap_or_default();
                let heading = doc
                    .lines()
                    .filter(|l| l.starts_with('#'))
                    .any(|l| l.contains(section.as_str()));
                if !heading {
                    broken.push(format!(
                        "{}: {path} has no section {section:?}",
                        file.display()
                    ));
                }
            }
            checked += 1;
        }
    }
    assert!(broken.is_empty(), "{}", broken.join("\n"));
    assert!(checked >= 20, "only {checked} references found");
}

#[test]
fn every_relative_markdown_link_resolves() {
    let root = root();
    let mut all = Vec::new();
    files(&root, &mut all);
    let mut broken = Vec::new();
    let mut checked = 0;
    for file in all
        .iter()
        .filter(|f| f.extension().is_some_and(|e| e == "md"))
    {
        let text = std::fs::read_to_string(file).unwrap_or_default();
        let mut rest = text.as_str();
        while let Some(at) = rest.find("](") {
            rest = &rest[at + 2..];
            let Some(end) = rest.find(')') else {
                break;
            };
            let link = &rest[..end];
            if link.contains("://") || link.starts_with('#') || link.starts_with("mailto:") {
                continue;
            }
            let path = link.split('#').next().unwrap_or("");
            if path.is_empty() || path.contains(' ') {
                continue;
            }
            let target = file.parent().unwrap().join(path);
            if !target.exists() {
                broken.push(format!("{}: ({link})", file.display()));
            }
            checked += 1;
        }
    }
    assert!(broken.is_empty(), "{}", broken.join("\n"));
    assert!(checked >= 3, "only {checked} links found");
}

#[test]
fn the_reference_finder_reads_paths_and_sections() {
    assert_eq!(
        docs_references(r#"see docs/design-notes.md, "Sources"). and https://x.org/docs/a"#),
        vec![("docs/design-notes.md".into(), Some("Sources".into()))]
    );
    assert_eq!(
        docs_references("(docs/design-notes.md \"Calibration\")"),
        vec![("docs/design-notes.md".into(), Some("Calibration".into()))]
    );
    assert_eq!(
        docs_references("`docs/soak.md`."),
        vec![("docs/soak.md".into(), None)]
    );
}
