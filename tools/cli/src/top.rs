//! `reckon top`: a live view of the stack: services (state, uptime, restarts, restart latency,
//! CPU, RSS), topics (rate, age of the last sample, gaps) and the robot (pose, heading, speed,
//! battery, link). It only subscribes: it never publishes and never slows a publisher.

use ratatui::crossterm::event::{self, Event, KeyCode, KeyModifiers};
use ratatui::layout::{Constraint, Layout};
use ratatui::style::{Modifier, Style};
use ratatui::widgets::{Block, Borders, Paragraph, Row, Table};
use reckon_ipc_types::constants::wrap_angle;
use reckon_ipc_types::registry::{self, Sample, TOPICS, Topic, TopicVisitor};
use reckon_ipc_types::sequence::SequenceGaps;
use reckon_ipc_types::{Compass, Create2Sensors, DaemonStatus, Pose, link_state, service_state};
use reckon_kit::topic::TopicReader;
use reckon_kit::topic::{Access, SubscriberOptions, pubsub_service};
use reckon_kit::{IpcNode, Prefix, monotonic_ns};
use std::collections::HashMap;
use std::time::Duration;

#[derive(Debug, clap::Args)]
pub struct TopArgs {
    /// Refresh period [ms].
    #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(10..=60_000))]
    period_ms: u64,
    /// Print one plain-text frame after the first period and exit (for scripts).
    #[arg(long)]
    once: bool,
}

/// What one topic looked like since the last refresh.
#[derive(Debug, Default, Clone)]
struct TopicStats {
    received: u64,
    rate_hz: f64,
    last_published_ns: u64,
    gaps: u64,
    publishers: usize,
    present: bool,
}

type Drain = Box<dyn FnMut(&mut TopicStats) -> bool>;

/// Opens a read-only subscriber of a topic (once it exists) and drains it into stats.
struct Watch<'a>(&'a IpcNode);
impl TopicVisitor for Watch<'_> {
    type Output = Option<Drain>;
    fn visit<T: Sample>(self, topic: &'static Topic) -> Self::Output {
        let options = SubscriberOptions {
            buffer_size: reckon_kit::topic::max_buffer_size(topic),
            history: 0,
        };
        let subscriber = TopicReader::<T>::open_existing(self.0, topic, options).ok()?;
        let service = pubsub_service::<T>(self.0, topic, Access::OpenOnly).ok()?;
        // Gaps by sequence, per publisher (a restarted or standby publisher is another stream).
        let mut streams: HashMap<u64, SequenceGaps> = HashMap::new();
        Some(Box::new(move |stats| {
            use iceoryx2::service::port_factory::PortFactory;
            stats.publishers = service.dynamic_config().number_of_publishers();
            if streams.len() > 64 {
                streams.clear();
            }
            let drained = subscriber.drain_with_origin(|sample, origin| {
                let header = sample.header();
                stats.received += 1;
                stats.last_published_ns = stats.last_published_ns.max(header.published_ns);
                stats.gaps += streams.entry(origin).or_default().observe(header.sequence);
            });
            drained.is_ok()
        }))
    }
}

struct Robot {
    pose: Option<TopicReader<Pose>>,
    sensors: Option<TopicReader<Create2Sensors>>,
    compass: Option<TopicReader<Compass>>,
    last_pose: Option<Pose>,
    last_sensors: Option<Create2Sensors>,
    last_compass: Option<Compass>,
}

struct Top {
    node: IpcNode,
    status: Option<TopicReader<DaemonStatus>>,
    last_status: Option<DaemonStatus>,
    watches: Vec<Option<Drain>>,
    stats: Vec<TopicStats>,
    robot: Robot,
    cpu: HashMap<u32, (f64, u64)>,
    cpu_percent: HashMap<u32, f64>,
    last_refresh_ns: u64,
}

fn latest<T: Sample>(
    node: &IpcNode,
    slot: &mut Option<TopicReader<T>>,
    topic: &'static Topic,
    last: &mut Option<T>,
) {
    if slot.is_none() {
        *slot = TopicReader::<T>::open_existing(
            node,
            topic,
            SubscriberOptions {
                buffer_size: 4,
                history: 1,
            },
        )
        .ok();
    }
    if let Some(subscriber) = slot
        && let Ok(Some(sample)) = subscriber.latest()
    {
        *last = Some(sample);
    }
}

impl Top {
    fn new(prefix: &Prefix) -> anyhow::Result<Self> {
        let node = IpcNode::attach(prefix, &format!("reckon-top-{}", std::process::id()))?;
        Ok(Self {
            node,
            status: None,
            last_status: None,
            watches: TOPICS.iter().map(|_| None).collect(),
            stats: vec![TopicStats::default(); TOPICS.len()],
            robot: Robot {
                pose: None,
                sensors: None,
                compass: None,
                last_pose: None,
                last_sensors: None,
                last_compass: None,
            },
            cpu: HashMap::new(),
            cpu_percent: HashMap::new(),
            last_refresh_ns: monotonic_ns(),
        })
    }

    fn refresh(&mut self) {
        let now = monotonic_ns();
        let interval_s = ((now - self.last_refresh_ns) as f64 * 1e-9).max(1e-3);
        self.last_refresh_ns = now;
        latest(
            &self.node,
            &mut self.status,
            registry::DAEMON_STATUS,
            &mut self.last_status,
        );
        let robot = &mut self.robot;
        latest(
            &self.node,
            &mut robot.pose,
            registry::FUSED_POSE,
            &mut robot.last_pose,
        );
        latest(
            &self.node,
            &mut robot.sensors,
            registry::CREATE2_SENSORS,
            &mut robot.last_sensors,
        );
        latest(
            &self.node,
            &mut robot.compass,
            registry::COMPASS_HEADING,
            &mut robot.last_compass,
        );
        for (index, topic) in TOPICS.iter().enumerate() {
            if self.watches[index].is_none() {
                self.watches[index] = registry::visit(topic, Watch(&self.node));
            }
            let stats = &mut self.stats[index];
            let before = stats.received;
            stats.present = match self.watches[index].as_mut() {
                Some(drain) => drain(stats),
                None => false,
            };
            stats.rate_hz = (stats.received - before) as f64 / interval_s;
        }
        if let Some(status) = &self.last_status {
            for row in status.rows() {
                if row.pid == 0 {
                    continue;
                }
                let Some(cpu_s) = reckon_kit::procfs::cpu_seconds(row.pid) else {
                    continue;
                };
                if let Some((before_s, at_ns)) = self.cpu.insert(row.pid, (cpu_s, now)) {
                    let elapsed_s = (now - at_ns) as f64 * 1e-9;
                    if elapsed_s > 0.0 {
                        self.cpu_percent
                            .insert(row.pid, (cpu_s - before_s) / elapsed_s * 100.0);
                    }
                }
            }
        }
    }

    fn service_rows(&self) -> Vec<[String; 9]> {
        let Some(status) = &self.last_status else {
            return Vec::new();
        };
        status
            .rows()
            .iter()
            .map(|row| {
                let cpu = self
                    .cpu_percent
                    .get(&row.pid)
                    .map_or("-".into(), |c| format!("{c:.1}"));
                let rss = reckon_kit::procfs::rss_kib(row.pid)
                    .filter(|_| row.pid > 0)
                    .map_or("-".into(), |kib| format!("{:.1}", kib as f64 / 1024.0));
                [
                    row.name.as_str().to_string(),
                    service_state::name(row.state).to_string(),
                    if row.pid > 0 {
                        row.pid.to_string()
                    } else {
                        "-".into()
                    },
                    format!("{:.1}", row.uptime_ms as f64 / 1000.0),
                    row.restarts.to_string(),
                    if row.last_restart_latency_us > 0 {
                        format!("{:.1}", row.last_restart_latency_us as f64 / 1000.0)
                    } else {
                        "-".into()
                    },
                    cpu,
                    rss,
                    crate::stack::sched_text(row),
                ]
            })
            .collect()
    }

    fn topic_rows(&self) -> Vec<[String; 5]> {
        let now = monotonic_ns();
        TOPICS
            .iter()
            .zip(&self.stats)
            .filter(|(_, s)| s.present)
            .map(|(topic, s)| {
                let age = if s.last_published_ns > 0 {
                    format!(
                        "{:.0}",
                        now.saturating_sub(s.last_published_ns) as f64 * 1e-6
                    )
                } else {
                    "-".into()
                };
                [
                    topic.name.to_string(),
                    format!("{:.1}", s.rate_hz),
                    age,
                    s.gaps.to_string(),
                    s.publishers.to_string(),
                ]
            })
            .collect()
    }

    fn robot_lines(&self) -> Vec<String> {
        let robot = &self.robot;
        let mut lines = Vec::new();
        match &robot.last_pose {
            Some(pose) => {
                lines.push(format!(
                    "pose  x {:+.3} m  y {:+.3} m  yaw {:+.1}°  speed {:.0} mm/s  odometer {:.2} m  {}",
                    pose.x_m,
                    pose.y_m,
                    wrap_angle(pose.yaw_rad).to_degrees(),
                    pose.linear_speed_m_s * 1000.0,
                    pose.odometer_m,
                    if pose.valid == 1 { "valid" } else { "NOT valid" }
                ));
                lines.push(format!(
                    "estimator  glitches rejected {}  compass fused {} rejected {}",
                    pose.glitches_rejected, pose.compass_accepted, pose.compass_rejected
                ));
                lines.push(format!(
                    "calibration  E_d {:.5} ± {:.5}  E_b {:.4} ± {:.4}",
                    pose.diameter_ratio,
                    pose.diameter_ratio_variance.max(0.0).sqrt(),
                    pose.wheelbase_scale,
                    pose.wheelbase_scale_variance.max(0.0).sqrt()
                ));
            }
            None => lines.push("pose  (no odometry/fused)".into()),
        }
        match &robot.last_sensors {
            Some(sensors) => {
                let percent = if sensors.battery_capacity_mah > 0 {
                    100.0 * f64::from(sensors.battery_charge_mah)
                        / f64::from(sensors.battery_capacity_mah)
                } else {
                    0.0
                };
                lines.push(format!(
                    "robot  battery {:.0} % ({:.2} V)  link {}  frames good {} bad {}",
                    percent,
                    f64::from(sensors.battery_voltage_mv) / 1000.0,
                    link_state::name(sensors.link_state),
                    sensors.good_frames,
                    sensors.bad_frames
                ));
                if sensors.safe_stop_latched == 1 || sensors.commands_ignored_latched > 0 {
                    lines.push(format!(
                        "safe stop  {}  {} wheel commands ignored",
                        if sensors.safe_stop_latched == 1 {
                            "LATCHED: wheels stopped"
                        } else {
                            "cleared"
                        },
                        sensors.commands_ignored_latched
                    ));
                }
            }
            None => lines.push("robot  (no create2/sensors)".into()),
        }
        if let Some(compass) = &robot.last_compass {
            lines.push(format!(
                "compass  heading {:.1}°  field ratio {:.2}  {}",
                compass.heading_deg,
                compass.field_norm_ratio,
                if compass.valid == 1 {
                    "valid"
                } else {
                    "not valid"
                }
            ));
        }
        lines
    }

    fn title(&self, prefix: &Prefix) -> String {
        match &self.last_status {
            Some(status) => format!(
                "reckon top — prefix {:?} — reckond pid {} — q quits",
                prefix.as_str(),
                status.daemon_pid
            ),
            None => format!(
                "reckon top — prefix {:?} — no daemon (reckon up starts one) — q quits",
                prefix.as_str()
            ),
        }
    }
}

const SERVICE_HEADER: [&str; 9] = [
    "SERVICE",
    "STATE",
    "PID",
    "UPTIME_S",
    "RESTARTS",
    "RESTART_MS",
    "CPU_%",
    "RSS_MIB",
    "SCHED",
];
const TOPIC_HEADER: [&str; 5] = ["TOPIC", "RATE_HZ", "AGE_MS", "GAPS", "PUBS"];

fn plain(prefix: &Prefix, top: &Top) -> String {
    let mut out = format!("{}\n\n", top.title(prefix));
    let widths8 = [20, 9, 8, 10, 9, 11, 7, 8, 10];
    let line = |cells: &[String], widths: &[usize]| {
        cells
            .iter()
            .zip(widths)
            .map(|(c, w)| format!("{c:<w$}"))
            .collect::<Vec<_>>()
            .join(" ")
            .trim_end()
            .to_string()
    };
    let header: Vec<String> = SERVICE_HEADER.iter().map(|s| s.to_string()).collect();
    out += &(line(&header, &widths8) + "\n");
    for row in top.service_rows() {
        out += &(line(&row, &widths8) + "\n");
    }
    let widths5 = [26, 9, 8, 6, 5];
    let header: Vec<String> = TOPIC_HEADER.iter().map(|s| s.to_string()).collect();
    out += &format!("\n{}\n", line(&header, &widths5));
    for row in top.topic_rows() {
        out += &(line(&row, &widths5) + "\n");
    }
    out += "\n";
    for robot in top.robot_lines() {
        out += &(robot + "\n");
    }
    out
}

pub fn top(prefix: &Prefix, args: &TopArgs) -> anyhow::Result<()> {
    let period = Duration::from_millis(args.period_ms.clamp(100, 10_000));
    let mut top = Top::new(prefix)?;
    top.refresh();
    if args.once {
        // Two intervals: the first opens the subscribers, the second measures rates and CPU.
        for _ in 0..2 {
            std::thread::sleep(period);
            top.refresh();
        }
        print!("{}", plain(prefix, &top));
        return Ok(());
    }
    let mut terminal = ratatui::try_init()
        .map_err(|e| anyhow::anyhow!("reckon top needs a terminal ({e}); try --once"))?;
    let result = (|| -> anyhow::Result<()> {
        loop {
            terminal.draw(|frame| draw(frame, prefix, &top))?;
            if event::poll(period)? {
                if let Event::Key(key) = event::read()?
                    && (key.code == KeyCode::Char('q')
                        || key.code == KeyCode::Esc
                        || (key.code == KeyCode::Char('c')
                            && key.modifiers.contains(KeyModifiers::CONTROL)))
                {
                    return Ok(());
                }
                continue;
            }
            top.refresh();
        }
    })();
    ratatui::restore();
    result
}

fn draw(frame: &mut ratatui::Frame<'_>, prefix: &Prefix, top: &Top) {
    let services = top.service_rows();
    let topics = top.topic_rows();
    let robot = top.robot_lines();
    let [title, services_area, topics_area, robot_area] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(services.len() as u16 + 3),
        Constraint::Min(4),
        Constraint::Length(robot.len() as u16 + 2),
    ])
    .areas(frame.area());
    frame.render_widget(
        Paragraph::new(top.title(prefix)).style(Style::default().add_modifier(Modifier::BOLD)),
        title,
    );
    let bold = Style::default().add_modifier(Modifier::BOLD);
    frame.render_widget(
        Table::new(
            services.into_iter().map(Row::new),
            [20, 9, 8, 10, 9, 11, 7, 8, 10].map(Constraint::Length),
        )
        .header(Row::new(SERVICE_HEADER).style(bold))
        .block(Block::default().borders(Borders::ALL).title(" services ")),
        services_area,
    );
    frame.render_widget(
        Table::new(
            topics.into_iter().map(Row::new),
            [26, 9, 8, 6, 5].map(Constraint::Length),
        )
        .header(Row::new(TOPIC_HEADER).style(bold))
        .block(Block::default().borders(Borders::ALL).title(" topics ")),
        topics_area,
    );
    frame.render_widget(
        Paragraph::new(robot.join("\n"))
            .block(Block::default().borders(Borders::ALL).title(" robot ")),
        robot_area,
    );
}
