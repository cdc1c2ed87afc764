//! The Foxglove live view: what `reckon-foxglove` costs at the shipped rates (every topic at
//! its own rate, the scene at 10 Hz) with no, one and four viewers, and what the rest of the
//! robot pays for it. The viewers are Foxglove's own protocol client (`tests/node`, Node.js)
//! subscribed to every channel.

use crate::cost::{ProcessCost, StackExtras, whole_stack};
use anyhow::Context;
use std::path::{Path, PathBuf};

fn client_script() -> anyhow::Result<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/node");
    anyhow::ensure!(
        dir.join("node_modules").is_dir(),
        "{}/node_modules is missing: `cd tests/node && npm ci` (or run ./tests/run-all.sh)",
        dir.display()
    );
    Ok(dir.join("foxglove_client.mjs"))
}

/// One run: the stack's costs and what each viewer received [messages/s, bytes/s].
struct Run {
    costs: Vec<ProcessCost>,
    viewers: Vec<(f64, f64)>,
}

fn with_viewers(bin_dir: &Path, seconds: f64, viewers: usize) -> anyhow::Result<Run> {
    let port = crate::bridge::free_port()?;
    let dir = std::env::temp_dir().join(format!(
        "reckon-bench-foxglove-{}-{viewers}",
        std::process::id()
    ));
    std::fs::create_dir_all(&dir)?;
    let config = dir.join("sim.toml");
    std::fs::write(
        &config,
        include_str!("../../../config/sim.toml").replace("port = 8765", &format!("port = {port}")),
    )?;
    let script = client_script()?;
    let reports: Vec<PathBuf> = (0..viewers)
        .map(|i| dir.join(format!("viewer{i}.json")))
        .collect();
    let tools = reports
        .iter()
        .map(|report| {
            vec![
                "node".to_string(),
                script.display().to_string(),
                "--url".into(),
                format!("ws://127.0.0.1:{port}"),
                "--watch-s".into(),
                format!("{:.1}", (seconds - 0.5).max(1.0)),
                "--report".into(),
                report.display().to_string(),
            ]
        })
        .collect();
    let extras = StackExtras {
        args: vec![
            config.display().to_string(),
            "--enable".into(),
            "foxglove".into(),
        ],
        env: Vec::new(),
        tools,
    };
    let (costs, _) = whole_stack(bin_dir, seconds, crate::pipeline::Watchers::NONE, &extras)?;
    let mut received = Vec::new();
    for report in &reports {
        let text = std::fs::read_to_string(report)
            .with_context(|| format!("a viewer wrote no report ({})", report.display()))?;
        let value: serde_json::Value = serde_json::from_str(&text)?;
        let watch = &value["watch"];
        let seconds = watch["seconds"].as_f64().unwrap_or(f64::NAN);
        received.push((
            watch["messages"].as_f64().unwrap_or(0.0) / seconds,
            watch["bytes"].as_f64().unwrap_or(0.0) / seconds,
        ));
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(Run {
        costs,
        viewers: received,
    })
}

fn robot_cpu(costs: &[ProcessCost]) -> f64 {
    crate::cost::robot_cpu(costs, &["reckon-sim", "reckon-foxglove"])
}

/// The Markdown section.
pub fn report(bin_dir: &Path, seconds: f64) -> anyhow::Result<String> {
    eprintln!("  the stack without the live view, {seconds:.0} s");
    let (plain, _) = whole_stack(
        bin_dir,
        seconds,
        crate::pipeline::Watchers::NONE,
        &StackExtras::default(),
    )?;
    let base = robot_cpu(&plain);
    let mut rows = vec![
        "| run | reckon-foxglove CPU | its RSS | the other robot processes' CPU | each viewer receives |".to_string(),
        "|---|---|---|---|---|".to_string(),
        format!("| without the live view | – | – | {base:.2} % | – |"),
    ];
    for viewers in [0, 1, 4] {
        eprintln!("  the live view with {viewers} viewer(s), {seconds:.0} s");
        let run = with_viewers(bin_dir, seconds, viewers)?;
        let (cpu, rss) = crate::cost::process_cost(&run.costs, "reckon-foxglove");
        let received = if run.viewers.is_empty() {
            "–".to_string()
        } else {
            let messages = run.viewers.iter().map(|v| v.0).sum::<f64>() / run.viewers.len() as f64;
            let bytes = run.viewers.iter().map(|v| v.1).sum::<f64>() / run.viewers.len() as f64;
            format!("{messages:.0} msg/s, {:.1} KiB/s", bytes / 1024.0)
        };
        rows.push(format!(
            "| {viewers} viewer{} | {cpu:.2} % | {:.1} MiB | {:.2} % ({:+.2}) | {received} |",
            if viewers == 1 { "" } else { "s" },
            rss as f64 / 1024.0,
            robot_cpu(&run.costs),
            robot_cpu(&run.costs) - base,
        ));
    }
    Ok(format!(
        "The whole simulator stack driving a square (as in the cost section) for {seconds:.0} s each: without \
the live view, and with `reckon-foxglove` at the shipped settings (`config/sim.toml` `[foxglove]`: every \
topic at its own rate under a 100 Hz cap, the scene at 10 Hz, trajectories at 1 Hz) serving none, one and \
four viewers. Each viewer is Foxglove's own protocol client (`@foxglove/ws-protocol`, \
`tests/node/foxglove_client.mjs --watch-s`) subscribed to every channel; the viewers run on this machine \
and their own CPU is not counted. CPU in % of one core; \"the other robot processes\" are every process \
under the daemon but the simulator and the live view.\n\n{}\n",
        rows.join("\n")
    ))
}
