//! Distribution summaries.

/// Median, p99, p99.9 and max of a set of measurements.
#[derive(Debug, Clone, Copy)]
pub struct Summary {
    /// Number of measurements.
    pub count: usize,
    /// 50th percentile.
    pub median: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest.
    pub max: f64,
    /// Missed periods, when the caller counts them: loops whose answer came after the next
    /// sensor frame was due (15 ms), or never.
    pub missed: usize,
}

/// Summarises `values` (any order).
pub fn summarise(values: &mut [f64]) -> Summary {
    values.sort_by(|a, b| a.total_cmp(b));
    let at = |q: f64| {
        if values.is_empty() {
            return f64::NAN;
        }
        let index = ((values.len() as f64 - 1.0) * q).round() as usize;
        values[index.min(values.len() - 1)]
    };
    Summary {
        count: values.len(),
        median: at(0.5),
        p99: at(0.99),
        p999: at(0.999),
        max: at(1.0),
        missed: 0,
    }
}

impl Summary {
    /// A Markdown table row: `| label | n | median | p99 | p99.9 | max |`.
    pub fn row(&self, label: &str, unit: &str) -> String {
        format!(
            "| {label} | {} | {:.1} {unit} | {:.1} {unit} | {:.1} {unit} | {:.1} {unit} |",
            self.count, self.median, self.p99, self.p999, self.max
        )
    }
}
