//! `reckon swarm`: a live table of every robot seen on the network (pose, heading, battery,
//! services up/failed, last seen), and the moments robots are lost and come back.

use anyhow::anyhow;
use reckon_bridge::info::BridgeInfo;
use reckon_bridge::keys;
use reckon_bridge::session::ZenohArgs;
use reckon_bridge::swarm::{Event, Swarm};
use reckon_kit::cli::f64_in;
use std::io::{IsTerminal, Write};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::sample::SampleKind;

#[derive(Debug, clap::Args)]
pub struct SwarmArgs {
    /// Listen for --wait-s, print the table once and exit.
    #[arg(long)]
    once: bool,
    /// JSON lines instead of the table: one per robot seen, lost or recovered
    /// ({"event": …}), and one with every robot at each refresh ({"robots": […]}).
    #[arg(long)]
    json: bool,
    /// Refresh period [ms].
    #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(10..=60_000))]
    refresh_ms: u64,
    /// A robot from which nothing was heard for this long is lost [ms] (a robot whose bridge
    /// leaves is lost at once).
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(10..=3_600_000))]
    silence_ms: u64,
    /// With --once: how long to listen first [s].
    #[arg(long, default_value_t = 2.0, value_parser = f64_in(0.0, 3600.0))]
    wait_s: f64,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

enum Message {
    Sample {
        key: String,
        payload: Vec<u8>,
        attachment: Option<Vec<u8>>,
    },
    Token {
        robot: String,
        present: bool,
    },
    Info(BridgeInfo),
}

/// How often the bridges' `@info` is asked for (their certificates and refused commands).
const INFO_PERIOD: Duration = Duration::from_secs(2);

pub fn swarm(args: &SwarmArgs) -> anyhow::Result<()> {
    let session = crate::remote::open(&args.zenoh)?;
    let (sender, receiver) = mpsc::sync_channel::<Message>(4096);
    let samples = sender.clone();
    let sender_for_info = sender.clone();
    // Every sample of every robot: the bridges forward a few per second each.
    let _subscriber = session
        .declare_subscriber(keys::topic_key("*", "**"))
        .callback(move |sample| {
            let _ = samples.try_send(Message::Sample {
                key: sample.key_expr().as_str().to_string(),
                payload: sample.payload().to_bytes().into_owned(),
                attachment: sample.attachment().map(|a| a.to_bytes().into_owned()),
            });
        })
        .wait()
        .map_err(|e| anyhow!("subscribing to the robots: {e}"))?;
    let _tokens = session
        .liveliness()
        .declare_subscriber(keys::alive_key("*"))
        .history(true)
        .callback(move |sample| {
            if let Some(robot) = keys::parse_robot(sample.key_expr().as_str(), keys::ALIVE) {
                let _ = sender.try_send(Message::Token {
                    robot: robot.to_string(),
                    present: sample.kind() == SampleKind::Put,
                });
            }
        })
        .wait()
        .map_err(|e| anyhow!("watching the robots' bridges: {e}"))?;

    // The bridges' info, on a thread of its own: a slow reply never holds the table back.
    let infos = sender_for_info;
    {
        let session = session.clone();
        std::thread::Builder::new()
            .name("swarm-info".into())
            .spawn(move || {
                loop {
                    if let Ok(replies) = session
                        .get(keys::info_key("*"))
                        .timeout(Duration::from_secs(1))
                        .wait()
                    {
                        while let Ok(reply) = replies.recv() {
                            let Ok(sample) = reply.result() else { continue };
                            let text = sample.payload().try_to_string().unwrap_or_default();
                            if let Some(info) = BridgeInfo::parse(&text)
                                && infos.send(Message::Info(info)).is_err()
                            {
                                return;
                            }
                        }
                    }
                    std::thread::sleep(INFO_PERIOD);
                }
            })?;
    }

    let stop = reckon_kit::signals::StopFlag::install()?;
    let mut swarm = Swarm::new(reckon_ipc_types::time::ms_to_ns(args.silence_ms.max(1)));
    let refresh = Duration::from_millis(args.refresh_ms.clamp(20, 60_000));
    let started = Instant::now();
    let mut next_refresh = started + refresh;
    let mut recent: Vec<String> = Vec::new();
    let terminal = std::io::stdout().is_terminal() && !args.json && !args.once;
    let mut out = std::io::stdout().lock();
    while !stop.is_set() {
        let wait = next_refresh.saturating_duration_since(Instant::now());
        let events = match receiver.recv_timeout(wait) {
            Ok(Message::Sample {
                key,
                payload,
                attachment,
            }) => swarm.on_message(
                &key,
                &payload,
                attachment.as_deref(),
                reckon_kit::monotonic_ns(),
            ),
            Ok(Message::Token { robot, present }) => {
                swarm.on_token(&robot, present, reckon_kit::monotonic_ns())
            }
            Ok(Message::Info(info)) => swarm.on_info(&info, reckon_kit::monotonic_ns()),
            Err(mpsc::RecvTimeoutError::Timeout) => Vec::new(),
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        };
        report(&mut out, args, &events, &mut recent, started)?;
        if Instant::now() < next_refresh {
            continue;
        }
        next_refresh += refresh;
        let now_ns = reckon_kit::monotonic_ns();
        let events = swarm.tick(now_ns);
        report(&mut out, args, &events, &mut recent, started)?;
        // With --once: one snapshot (table or JSON line) after --wait-s, then exit.
        let once_done = args.once && started.elapsed().as_secs_f64() >= args.wait_s;
        if args.once && !once_done {
            continue;
        }
        if args.json {
            let robots: Vec<_> = swarm.robots().map(|r| r.json(now_ns)).collect();
            let flagged: Vec<_> = swarm.flagged().map(|r| r.json(now_ns)).collect();
            writeln!(
                out,
                "{}",
                serde_json::json!({"robots": robots, "flagged": flagged, "at_ns": now_ns})
            )?;
            out.flush()?;
            if once_done {
                return Ok(());
            }
        } else if once_done {
            write!(out, "{}", table(&swarm, now_ns))?;
            return Ok(());
        } else {
            if terminal {
                write!(out, "\x1b[H\x1b[2J")?;
            }
            write!(out, "{}", table(&swarm, now_ns))?;
            if !recent.is_empty() {
                writeln!(out)?;
                for line in &recent {
                    writeln!(out, "{line}")?;
                }
            }
            if terminal {
                writeln!(out, "\n(Ctrl-C quits)")?;
            }
            out.flush()?;
        }
    }
    Ok(())
}

/// Prints events as JSON lines, or keeps the last few for under the table.
fn report(
    out: &mut impl Write,
    args: &SwarmArgs,
    events: &[Event],
    recent: &mut Vec<String>,
    started: Instant,
) -> anyhow::Result<()> {
    for event in events {
        if args.json {
            writeln!(out, "{}", event.json())?;
            out.flush()?;
        } else {
            let value = event.json();
            let detail = value["detail"]
                .as_str()
                .map(|d| format!(": {d}"))
                .unwrap_or_default();
            recent.push(format!(
                "{:>8.1} s  {} {}{detail}",
                started.elapsed().as_secs_f64(),
                event.robot,
                value["event"].as_str().unwrap_or("")
            ));
            if recent.len() > 8 {
                recent.remove(0);
            }
        }
    }
    Ok(())
}

/// The table.
fn table(swarm: &Swarm, now_ns: u64) -> String {
    let mut text = format!(
        "{:<12} {:<5} {:>8} {:>8} {:>8} {:>7} {:>8}  {:<24} {:>9}  {}\n",
        "ROBOT",
        "STATE",
        "X_M",
        "Y_M",
        "YAW_DEG",
        "SPEED",
        "BATTERY",
        "SERVICES",
        "LAST_SEEN",
        "CERTIFICATE"
    );
    let number = |value: Option<f64>, digits: usize| {
        value.map_or("-".to_string(), |v| format!("{v:.digits$}"))
    };
    let mut any = false;
    for robot in swarm.robots() {
        any = true;
        let services = match robot.services() {
            Some((up, total, failed)) if failed.is_empty() => format!("{up}/{total} up"),
            Some((up, total, failed)) => format!("{up}/{total} up, failed: {}", failed.join(",")),
            None => "-".into(),
        };
        text.push_str(&format!(
            "{:<12} {:<5} {:>8} {:>8} {:>8} {:>7} {:>8}  {:<24} {:>7.1} s  {}\n",
            robot.id,
            if robot.lost() { "LOST" } else { "ok" },
            number(robot.pose.map(|p| p.x_m), 3),
            number(robot.pose.map(|p| p.y_m), 3),
            number(robot.pose.map(|p| p.yaw_rad.to_degrees()), 1),
            number(robot.pose.map(|p| p.linear_speed_m_s), 2),
            robot
                .battery_percent()
                .map_or("-".to_string(), |b| format!("{b:.0}%")),
            services,
            now_ns.saturating_sub(robot.last_seen_ns) as f64 / 1e9,
            robot.certificate.as_deref().unwrap_or("-"),
        ));
        if !robot.commands_refused.is_empty() {
            let senders: Vec<String> = robot
                .commands_refused
                .iter()
                .map(|(sender, n)| format!("{sender} {n}"))
                .collect();
            text.push_str(&format!(
                "{:<12} commands refused: {}\n",
                "",
                senders.join(", ")
            ));
        }
        if let Some(rejection) = &robot.last_rejection {
            text.push_str(&format!(
                "{:<12} refused {} messages: {rejection}\n",
                "", robot.rejected
            ));
        }
    }
    for robot in swarm.flagged() {
        text.push_str(&format!(
            "FLAGGED {}: {}\n",
            robot.id,
            robot.flagged.as_deref().unwrap_or("")
        ));
    }
    if !any {
        text.push_str("(no robot seen yet: give --connect tls/HOST:PORT of a robot, or run on the machine of a `reckon up --robots N`)\n");
    }
    text
}
