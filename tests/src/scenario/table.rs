//! The result table of the fault-injection run.

use super::Outcome;

/// Prints the result table.
pub fn table(outcomes: &[Outcome]) -> String {
    let mut text = String::new();
    let width = |f: fn(&Outcome) -> usize, title: &str| {
        outcomes.iter().map(f).max().unwrap_or(0).max(title.len())
    };
    let name_w = width(|o| o.name.len(), "SCENARIO");
    let fault_w = width(|o| o.fault.chars().count(), "FAULT");
    text.push_str(&format!(
        "{:<name_w$}  {:<fault_w$}  {:<6}  EXPECTATION / MEASURED\n",
        "SCENARIO", "FAULT", "RESULT"
    ));
    for o in outcomes {
        text.push_str(&format!(
            "{:<name_w$}  {:<fault_w$}  {:<6}  {}\n",
            o.name,
            o.fault,
            o.result(),
            o.expect
        ));
        let pad = " ".repeat(name_w + fault_w + 12);
        if !o.figures.is_empty() {
            text.push_str(&format!("{pad}measured: {}\n", o.figures.join("; ")));
        }
        for failure in &o.failures {
            text.push_str(&format!("{pad}FAILED: {failure}\n"));
        }
    }
    text
}
